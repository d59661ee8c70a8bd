"""The fused Velodyne frame (railcert.sensors.lidar.velodyne_fast, issue 15) is the general path's, byte for byte.

Each frame is simulated twice on the same Mitsuba scene: through the fused
kernels (the engine's default) and through the general numpy path
(``make_engine("mitsuba", ..., fused=False)``); ``points.tobytes()`` and every
other frame field must be equal.  Frames the fused kernels cannot simulate
(weather, incidence cosine, moving actors, bad object ids) must take the
general path.
"""

import dataclasses
import pathlib
import types

import numpy as np
import pytest

from railcert import expand, load_scenario
from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.harness.scan import build_case_world, scan_case
from railcert.sensors.engines import EngineError, MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh, constant_velocity, grid_mesh
from railcert.sensors.lidar import LidarSpecError, draw_laser_bias, merge_frames, simulate, slice_bounds
from railcert.sensors.lidar import velodyne, velodyne_fast, velodyne_spec
from railcert.sensors.lidar.testing import assert_same_frame, frames_on_each, linear_pose_fn
from railcert.sensors.lidar.velodyne_model import RETURN_MODES
from railcert.sensors.range import FrameRequest, SceneOptics

ROOT = pathlib.Path(__file__).resolve().parents[3]

#: ground, a box at ~10 m, a box at ~80 m (eq. 6.1's ramp), a black box (reflectivity 0), one beyond 120 m
REFLECTIVITY = np.array([0.3, 0.9, 0.5, 0.0, 0.95], dtype=np.float32)
MESHES = [
    MeshInstance(0, *grid_mesh(8, 8, 400.0, 400.0)),
    MeshInstance(1, *box_mesh([8.0, -2.0, 0.0], [12.0, 2.0, 1.6])),
    MeshInstance(2, *box_mesh([78.0, -6.0, 0.0], [80.0, 6.0, 8.0])),
    MeshInstance(3, *box_mesh([-20.0, 5.0, 0.0], [-18.0, 9.0, 4.0])),
    MeshInstance(4, *box_mesh([-130.0, -20.0, 0.0], [-128.0, 20.0, 60.0])),
]
SCENE = SceneOptics(reflectivity_by_object=REFLECTIVITY, object_table=[{"object_id": 1, "name": "car"}])
# moving and turning: every block has its own pose (thesis §6.4.1)
POSE = linear_pose_fn(pose_matrix(rotation_rpy(0.01, -0.02, 0.3), [0.0, 0.0, 1.8]), [13.8, 0.5, 0.0])


@pytest.fixture(scope="module")
def engines():
    return make_engine("mitsuba", MESHES), make_engine("mitsuba", MESHES, fused=False)




def _frames(engines, spec, *, scene=SCENE, pose=POSE, **request):
    return frames_on_each(simulate, engines, spec, pose, scene=scene, draw_bias=draw_laser_bias, **request)


def _no_general_path(monkeypatch):
    def general(*args, **kwargs):
        raise AssertionError("the general path ran")
    monkeypatch.setattr(velodyne, "_world_rays", general)


SPECS = {
    "hdl64e, noise": dict(noise=True),
    "hdl64e, no noise": dict(noise=False),
    "hdl64e, forward sector": dict(noise=True, sector_deg=(-60.0, 60.0)),
    "hdl64e, every sequence its own block, pose at start": dict(noise=True, simulation_interval_s=0.0,
                                                                pose_sample="start"),
    "hdl64e, minimum range": dict(noise=True, min_range_m=9.0),
    "hdl32e": dict(model="velodyne-hdl32e", noise=True),
    "vlp16": dict(model="velodyne-vlp16", noise=True),
    "hdl64e-s3, strongest return": dict(model="velodyne-hdl64e-s3", noise=True, return_mode="strongest"),
}


@pytest.mark.parametrize("options", SPECS.values(), ids=SPECS.keys())
def test_the_fused_frame_is_the_general_frame_byte_for_byte(engines, options, monkeypatch):
    spec = velodyne_spec(**options)
    general = _frames(engines[1:], spec)[0]
    _no_general_path(monkeypatch)
    fused = _frames(engines[:1], spec)[0]
    assert_same_frame(fused, general)
    # the scene exercises every branch of eq. 6.1 and 6.2
    assert len(fused.points) > 1000 and fused.n_no_hit > 0 and fused.n_below_threshold > 0
    assert len(fused.header.pose_world) > 1
    assert set(np.unique(fused.points["object_id"])) >= {0, 1}
    if spec.noise:
        assert not np.array_equal(fused.points["distance_noisy_m"], fused.points["distance_m"])


def test_the_ramp_of_eq_6_1_decides_the_far_box(engines):
    # the 0.5 box at ~80 m returns (r_min(80 m) = 0.1 + 0.7 * 30 / 70 = 0.4), the black box never, nothing beyond 120 m
    fused = _frames(engines[:1], velodyne_spec(noise=False))[0]
    ids = fused.points["object_id"]
    assert np.any(ids == 2) and not np.any(ids == 3) and not np.any(ids == 4)
    assert fused.points["distance_m"][ids == 2].min() > 50.0


def test_a_scene_table_or_a_bias_changed_in_place_reaches_the_next_frames_kernels(engines, monkeypatch):
    # a frame's shared kernel inputs are kept by their content (velodyne_fast._shared_inputs), not by the
    # objects that hold it: the same scene and bias arrays, changed between two frames, give the second frame
    # the new values
    spec = velodyne_spec(noise=True)
    scene = SceneOptics(reflectivity_by_object=REFLECTIVITY.copy(), object_table=[{"object_id": 1, "name": "car"}])
    bias = draw_laser_bias(spec, np.random.default_rng(7))

    def frame(engine):
        return simulate(spec, engine, POSE, scene=scene,
                        request=FrameRequest(start_time_s=0.1, rng=np.random.default_rng(11), laser_bias_m=bias))

    with monkeypatch.context() as fused_only:
        _no_general_path(fused_only)
        before = frame(engines[0])
        scene.reflectivity_by_object[2] = 0.0  # the far box turns black: eq. 6.1 drops its returns
        bias += 0.05
        after = frame(engines[0])
    assert np.any(before.points["object_id"] == 2) and not np.any(after.points["object_id"] == 2)
    assert_same_frame(after, frame(engines[1]))  # the new bias in the noisy ranges too


@pytest.mark.parametrize("n_slices", [2, 3, 7])
def test_fused_slices_are_the_general_slices_and_merge_to_the_rotation(engines, n_slices):
    spec = velodyne_spec(noise=True)
    full = _frames(engines[:1], spec)[0]
    fused_parts, general_parts = [], []
    for bounds in slice_bounds(spec, n_slices):
        fused, general = _frames(engines, spec, part=bounds)
        assert_same_frame(fused, general)
        fused_parts.append(fused)
        general_parts.append(general)
    assert_same_frame(merge_frames(fused_parts), full)


def _kept_world() -> list[MeshInstance]:
    """MESHES with the ground finer and keyed (a kept static world, with the far boxes), the car the case's own."""
    ground = MeshInstance(0, *grid_mesh(32, 32, 400.0, 400.0), geometry_key="test/ground")
    far = [MeshInstance(m.object_id, m.vertices, m.faces, geometry_key=f"test/{m.object_id}") for m in MESHES[2:]]
    return [ground, MESHES[1], *far]


@pytest.mark.parametrize("moving", [False, True], ids=["static", "with actors"])
@pytest.mark.parametrize("options", [dict(noise=True), dict(noise=True, sector_deg=(-60.0, 60.0))],
                         ids=["full rotation", "forward sector"])
def test_the_fused_frame_on_a_kept_static_scene_is_the_one_scene_frame(options, moving, monkeypatch):
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    kept = _kept_world() + (MOVING if moving else [])
    one = [MeshInstance(m.object_id, m.vertices, m.faces, m.motion) for m in kept]
    reflectivity = np.concatenate([REFLECTIVITY, [0.4, 0.2]]).astype(np.float32)
    scene = SceneOptics(reflectivity_by_object=reflectivity, object_table=[])
    spec = velodyne_spec(**options)
    keyed_engine, one_engine = make_engine("mitsuba", kept), make_engine("mitsuba", one)
    assert len(keyed_engine._groups) == 2 and len(one_engine._groups) == 1
    general = _frames([make_engine("mitsuba", kept, fused=False)], spec, scene=scene)[0]
    _no_general_path(monkeypatch)
    fused_kept, fused_one = _frames([keyed_engine, one_engine], spec, scene=scene)
    assert_same_frame(fused_kept, fused_one)
    assert_same_frame(fused_kept, general)
    assert set(np.unique(fused_kept.points["object_id"])) >= {0, 1}  # the kept ground and the car of its own
    mitsuba_engine.clear_shared_scenes()


MOVING = [
    # a car driving toward and across the sensor's path, a person walking along it
    MeshInstance(5, *box_mesh([20.0, -2.0, 0.0], [24.0, 2.0, 1.6]),
                 motion=constant_velocity([0, 0, 0], [-12.0, 3.0, 0.0])),
    MeshInstance(6, *box_mesh([6.0, 1.0, 0.0], [6.5, 1.5, 1.8]), motion=constant_velocity([0, 0, 0], [1.5, 0.0, 0.0])),
]


@pytest.mark.parametrize("part", [None, (100, 900)])
@pytest.mark.parametrize("static", [True, False], ids=["static scene and actors", "actors only"])
def test_moving_actors_are_fused_and_unchanged(part, static, monkeypatch):
    meshes = [*MESHES, *MOVING] if static else MOVING
    engines = make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)
    assert engines[0].fused_trace().trace_blocks is not None
    reflectivity = np.concatenate([REFLECTIVITY, [0.4, 0.2]]).astype(np.float32)
    scene = SceneOptics(reflectivity_by_object=reflectivity, object_table=[])
    spec = velodyne_spec(noise=True)
    general = _frames(engines[1:], spec, scene=scene, part=part)[0]
    _no_general_path(monkeypatch)
    fused = _frames(engines[:1], spec, scene=scene, part=part)[0]
    assert_same_frame(fused, general)
    if part is None:  # (the slice looks away from the actors)
        assert np.any(fused.points["object_id"] == 5) and np.any(fused.points["object_id"] == 6)


def test_a_frame_without_returns(engines):
    # looking straight up from far above the scene: every ray misses
    pose = linear_pose_fn(pose_matrix(rotation_rpy(0.0, 0.0, 0.0), [0.0, 0.0, 5000.0]), [0.0, 0.0, 0.0])
    fused, general = _frames(engines, velodyne_spec(noise=True), pose=pose)
    assert_same_frame(fused, general)
    assert len(fused.points) == 0 and fused.n_no_hit == fused.n_rays


def test_frames_the_kernels_cannot_simulate_take_the_general_path(engines, monkeypatch):
    fused_engine = engines[0]
    spec = velodyne_spec(noise=True)
    # incidence cosine and weather: the general path runs on the fused engine too, with its bytes
    for options, weather in ((dict(incidence_cosine=True), None), ({}, {"kind": "fog", "visibility_m": 80.0})):
        s = velodyne_spec(noise=True, **options)
        fused, general = _frames(engines, s, weather=weather)
        assert_same_frame(fused, general)
    assert fused_engine.fused_trace() is not None
    assert make_engine("mitsuba", MESHES, fused=False).fused_trace() is None
    # an object id outside the scene's tables: the general path's error
    small = SceneOptics(reflectivity_by_object=REFLECTIVITY[:2], object_table=[])
    with pytest.raises(LidarSpecError, match="object id"):
        _frames(engines[:1], spec, scene=small)
    with pytest.raises(EngineError, match="fused="):
        make_engine("mitsuba", MESHES, fused="yes")


@pytest.mark.parametrize("mode", sorted(set(RETURN_MODES) - {"strongest", "last"}))
def test_other_return_modes_are_left_to_the_general_path(engines, mode):
    # only the strongest and the last echo are the hard return of each ray in clear air
    spec = velodyne_spec(noise=True, return_mode=mode)
    assert velodyne_fast.fusable(spec, engines[0], SCENE, types.SimpleNamespace(weather=None)) is None
    assert velodyne_fast.fusable(velodyne_spec(noise=True), engines[0], SCENE,
                                 types.SimpleNamespace(weather=None)) is not None


@pytest.fixture(scope="module")
def campaign_world(tmp_path_factory):
    spec = load_scenario(ROOT / "scenarios" / "person_on_track.yaml")
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    meshes = world.to_mesh_instances()
    return spec, case, world, make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)


@pytest.mark.parametrize("time_s, time_slice", [(0.0, None), (0.4, None), (0.4, (1, 3))])
def test_the_campaign_rig_frame_is_fused_and_unchanged(campaign_world, time_s, time_slice, monkeypatch):
    # the rig's forward sector, the train moving, noise on (scenarios/common/branch_line.yaml)
    spec, case, world, fused_engine, general_engine = campaign_world
    general = scan_case(spec, case, "roof_lidar", world=world, engine=general_engine, time_s=time_s,
                        time_slice=time_slice)
    _no_general_path(monkeypatch)
    fused = scan_case(spec, case, "roof_lidar", world=world, engine=fused_engine, time_s=time_s,
                      time_slice=time_slice)
    assert_same_frame(fused, general)
    assert len(fused.points) > 1000


def test_the_kernels_compile_once_whatever_the_frame_and_the_spec_constants(engines):
    # the start time, the noise draw and the spec's constants are data, not code: one kernel hash per kind of frame
    import drjit as dr  # heavy: only this test reads Dr.Jit's kernel history

    hashes = []
    previous = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        for start_s, max_range_m in ((0.1, 120.0), (0.35, 100.0), (0.6, 90.0)):
            _frames(engines[:1], velodyne_spec(noise=True, max_range_m=max_range_m), start_s=start_s)
            hashes.append(sorted(str(k["hash"]) for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, previous)
    # kernels 1 and 3, and the one-lane kernel of the totals
    assert len(hashes[0]) == 3 and hashes[1] == hashes[0] and hashes[2] == hashes[0]


def test_replayed_frames_read_the_current_frame_and_engine(monkeypatch):
    # dr.freeze replays the kernels after an engine's first frames: each replay must trace the engine it is
    # given (two cases' engines: the same kept world, their own car at two places, the same layout) and read
    # the frame's own start time, poses, noise draw and spec constants
    import drjit as dr  # heavy: only these tests look at the recordings
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    kept = _kept_world()
    moved_car = MeshInstance(1, *box_mesh([14.0, 1.0, 0.0], [18.0, 5.0, 1.6]))
    worlds = {"car at 10 m": kept, "car at 16 m": [kept[0], moved_car, *kept[2:]]}
    engines = {name: make_engine("mitsuba", meshes) for name, meshes in worlds.items()}
    general = {name: make_engine("mitsuba", meshes, fused=False) for name, meshes in worlds.items()}
    assert all(len(engine._groups) == 2 for engine in engines.values())
    replayed = velodyne_fast._replayed(dr)
    frames = [(name, velodyne_spec(noise=True, max_range_m=max_range_m), start_s, seed)
              for round_ in range(3) for name, max_range_m, start_s, seed in (
                  ("car at 10 m", 120.0 - 10 * round_, 0.1 + 0.2 * round_, 11 + round_),
                  ("car at 16 m", 110.0 - 10 * round_, 0.3 + 0.2 * round_, 21 + round_))]
    expected = [_frames([general[name]], spec, start_s=start_s, seed=seed)[0] for name, spec, start_s, seed in frames]
    _no_general_path(monkeypatch)
    recorded = []
    for (name, spec, start_s, seed), general_frame in zip(frames, expected):
        assert_same_frame(_frames([engines[name]], spec, start_s=start_s, seed=seed)[0], general_frame)
        recorded.append(replayed.n_recordings)
    cars = [np.flatnonzero(frame.points["object_id"] == 1) for frame in expected[:2]]
    assert all(len(car) > 100 for car in cars)  # each engine's car seen where it is
    assert not np.array_equal(expected[0].points["distance_m"][cars[0]][:100],
                              expected[1].points["distance_m"][cars[1]][:100])
    assert recorded[0] >= 1, "the frames ran under dr.freeze"
    assert recorded[-1] == recorded[-3], "the last round replayed both engines' recordings"


def test_frames_with_moving_actors_are_replayed_and_staged_frames_traced(engines, monkeypatch):
    # moving actors' poses enter the frozen kernels as tables at the blocks' pose times: their frames replay a
    # recording (two engines' actors, each frame the general path's); a staged frame waits between its kernels
    # and may neither replay a recording nor make one
    import drjit as dr  # heavy: only these tests look at the recordings

    replayed = velodyne_fast._replayed(dr)
    spec = velodyne_spec(noise=True)
    moving = make_engine("mitsuba", MESHES + MOVING)
    hook = moving.fused_trace()
    assert hook.groups == () and hook.trace_groups is None and hook.trace_blocks is not None
    scene = SceneOptics(reflectivity_by_object=np.concatenate([REFLECTIVITY, [0.4, 0.2]]).astype(np.float32),
                        object_table=[])
    general_moving = _frames([make_engine("mitsuba", MESHES + MOVING, fused=False)], spec, scene=scene)[0]
    general = _frames(engines[1:], spec)[0]
    faster = [MOVING[0], MeshInstance(6, MOVING[1].vertices, MOVING[1].faces,
                                      motion=constant_velocity([0, 0, 0], [-3.0, 0.5, 0.0]))]
    other = make_engine("mitsuba", MESHES + faster)
    general_other = _frames([make_engine("mitsuba", MESHES + faster, fused=False)], spec, scene=scene)[0]
    _no_general_path(monkeypatch)
    start = replayed.n_recordings
    for _ in range(3):  # a replay traces the engine it is given: each engine's actors where they are
        assert_same_frame(_frames([moving], spec, scene=scene)[0], general_moving)
        assert_same_frame(_frames([other], spec, scene=scene)[0], general_other)
    # one engine's frames, as a case's: after its recordings (two or three: Mitsuba swaps a scene variable after
    # the first frames, at a moment that varies), every frame replays
    counts = []
    for _ in range(6):
        assert_same_frame(_frames([moving], spec, scene=scene)[0], general_moving)
        counts.append(replayed.n_recordings)
    assert counts[-1] > start, "the frames ran under dr.freeze"
    assert counts[-3] == counts[-1], f"the last frames replayed (recordings after each frame: {counts})"
    assert (general_moving.points["object_id"] == 6).sum() > 20  # the walking person is in the frame
    before = replayed.n_recordings
    stage_s: dict = {}
    original = velodyne.simulate_fused
    monkeypatch.setattr(velodyne, "simulate_fused", lambda *a, **k: original(*a, **k, stage_s=stage_s))
    assert_same_frame(_frames(engines[:1], spec)[0], general)
    assert_same_frame(_frames([moving], spec, scene=scene)[0], general_moving)
    assert set(stage_s) == {"rays, trace, eq. 6.1 (kernel 1)", "slots of the returns (prefix sum)",
                            "records (kernel 3)"}
    assert replayed.n_recordings == before


BATCH_SPECS = {
    "hdl64e, noise": dict(noise=True),
    "hdl64e, no noise": dict(noise=False),
    "hdl64e, forward sector, minimum range": dict(noise=True, sector_deg=(-60.0, 60.0), min_range_m=9.0),
    "vlp16": dict(model="velodyne-vlp16", noise=True),
}


def _requests(spec, starts, seeds):
    bias = draw_laser_bias(spec, np.random.default_rng(7)) if spec.noise else None
    return [FrameRequest(start_time_s=start_s, rng=np.random.default_rng(seed), laser_bias_m=bias)
            for start_s, seed in zip(starts, seeds)]


@pytest.mark.parametrize("kept", [False, True], ids=["one scene", "kept static scene"])
@pytest.mark.parametrize("options", BATCH_SPECS.values(), ids=BATCH_SPECS.keys())
def test_a_batch_of_frames_is_each_frame_byte_for_byte(engines, options, kept, monkeypatch):
    # one launch for five frames of a moving sensor (issue 15): each frame its own start time, poses and noise
    # stream, every byte the general path's frame of its own; the batch path alone made them
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    meshes = _kept_world() if kept else MESHES
    fused_engine = make_engine("mitsuba", meshes)
    general_engine = engines[1] if not kept else make_engine("mitsuba", meshes, fused=False)
    spec = velodyne_spec(**options)
    starts, seeds = [0.1, 0.2, 0.35, 0.5, 1.3], [11, 12, 13, 14, 15]
    expected = [simulate(spec, general_engine, POSE, scene=SCENE, request=request)
                for request in _requests(spec, starts, seeds)]
    _no_general_path(monkeypatch)
    monkeypatch.setattr(velodyne, "simulate_fused", None)  # not frame by frame either
    batch = velodyne.simulate_batch(spec, fused_engine, POSE, scene=SCENE, requests=_requests(spec, starts, seeds))
    assert len(batch) == len(expected)
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)
    counts = [len(frame.points) for frame in batch]
    assert min(counts) > 1000 and len(set(counts)) > 1  # the frames differ (the sensor moves 16 m)
    mitsuba_engine.clear_shared_scenes()


def test_frames_a_batch_cannot_share_are_simulated_one_by_one(engines, monkeypatch):
    # moving actors (batched: their poses at every frame's blocks), a slice and weather in the same request list:
    # simulate's frames, in order
    spec = velodyne_spec(noise=True)
    moving = [*MESHES, *MOVING]
    scene = SceneOptics(reflectivity_by_object=np.concatenate([REFLECTIVITY, [0.4, 0.2]]).astype(np.float32),
                        object_table=[])
    fused_moving = make_engine("mitsuba", moving)
    requests = lambda: _requests(spec, [0.1, 0.2], [3, 4])  # noqa: E731
    expected_moving = [simulate(spec, make_engine("mitsuba", moving, fused=False), POSE, scene=scene, request=r)
                       for r in requests()]
    for frame, general in zip(velodyne.simulate_batch(spec, fused_moving, POSE, scene=scene, requests=requests()),
                              expected_moving):
        assert_same_frame(frame, general)
    assert [(f.points["object_id"] == 6).sum() > 20 for f in expected_moving] == [True, True]
    mixed = _requests(spec, [0.1, 0.2, 0.3, 0.4], [5, 6, 7, 8])
    mixed[1] = FrameRequest(start_time_s=0.2, rng=np.random.default_rng(6), laser_bias_m=mixed[0].laser_bias_m,
                            part=(100, 900))
    mixed[2] = FrameRequest(start_time_s=0.3, rng=np.random.default_rng(7), laser_bias_m=mixed[0].laser_bias_m,
                            weather={"kind": "fog", "visibility_m": 80.0})
    again = _requests(spec, [0.1, 0.2, 0.3, 0.4], [5, 6, 7, 8])
    again[1], again[2] = (FrameRequest(start_time_s=r.start_time_s, rng=np.random.default_rng(s),
                                       laser_bias_m=r.laser_bias_m, part=r.part, weather=r.weather)
                          for r, s in ((mixed[1], 6), (mixed[2], 7)))
    expected = [simulate(spec, engines[1], POSE, scene=SCENE, request=r) for r in again]
    batch = velodyne.simulate_batch(spec, engines[0], POSE, scene=SCENE, requests=mixed)
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)
    assert batch[1].sequence_range[:2] == (100, 900)
    # every frame in weather: nothing to batch, each frame simulate's
    def foggy():
        return [FrameRequest(start_time_s=t, rng=np.random.default_rng(s), laser_bias_m=mixed[0].laser_bias_m,
                             weather={"kind": "fog", "visibility_m": 80.0}) for t, s in ((0.1, 40), (0.2, 41))]

    for frame, general in zip(velodyne.simulate_batch(spec, engines[0], POSE, scene=SCENE, requests=foggy()),
                              [simulate(spec, engines[1], POSE, scene=SCENE, request=r) for r in foggy()]):
        assert_same_frame(frame, general)
    # the kernels' own refusals: one frame, biases that differ; moving actors go in one launch
    scans = [velodyne._begin(spec, velodyne._geometry(spec), r, POSE) for r in _requests(spec, [0.1, 0.2], [1, 2])]
    geo = velodyne._geometry(spec)
    rngs = [np.random.default_rng(1), np.random.default_rng(2)]
    assert velodyne_fast.simulate_fused_batch(spec, geo, scans[:1], engines[0], scene=SCENE, rngs=rngs) is None
    launched = velodyne_fast.simulate_fused_batch(spec, geo, scans, fused_moving, scene=scene,
                                                  rngs=[np.random.default_rng(3), np.random.default_rng(4)])
    for frame, general in zip(launched, expected_moving):
        assert_same_frame(frame, general)
    other_bias = scans[1].__class__(*[getattr(scans[1], f.name) if f.name != "bias" else scans[1].bias + 0.01
                                      for f in dataclasses.fields(scans[1])])
    assert velodyne_fast.simulate_fused_batch(spec, geo, [scans[0], other_bias], engines[0], scene=SCENE,
                                              rngs=rngs) is None
    assert rngs[0].bit_generator.state == np.random.default_rng(1).bit_generator.state  # nothing drawn


def test_the_campaign_rig_frames_batched_are_its_frames(campaign_world, monkeypatch):
    # railcert.harness.scan.scan_case_batch: the rig's forward sector at four start times, as scan_case gives each
    from railcert.harness.scan import scan_case_batch

    spec, case, world, fused_engine, general_engine = campaign_world
    times = [0.0, 0.1, 0.2, 0.7]
    expected = [scan_case(spec, case, "roof_lidar", world=world, engine=general_engine, time_s=t) for t in times]
    _no_general_path(monkeypatch)
    monkeypatch.setattr(velodyne, "simulate_fused", None)
    batch = scan_case_batch(spec, case, "roof_lidar", times_s=times, world=world, engine=fused_engine)
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)


#: The campaign's rig with a person crossing the track 12 m ahead (a track velocity: its pose function places it on
#: the ballast, rails and sleepers it walks over, ``harness/world/objects._pose_on_track``).
CROSSING = """
railcert: 1
campaign: crossing
extends: common/branch_line.yaml
world:
  train: {speed_kmh: 40, start_s_m: 0}
  objects:
    - {name: person, kind: person, height_m: 1.7, posture: standing, facing_deg: 90,
       at: {s_m: 12.0, lateral_m: -2.0}, motion: {lateral_mps: 4.0}}
"""


def test_a_person_crossing_the_track_batched_is_the_general_path_frame_by_frame(tmp_path, monkeypatch):
    # the crossing person's poses at 16 frames' blocks in one call of its track pose function: each frame's bytes
    # are those of the numpy path, frame by frame (the pose function works element by element)
    from railcert.harness.scan import scan_case_batch

    (tmp_path / "common").mkdir()
    (tmp_path / "common" / "branch_line.yaml").write_text(
        (ROOT / "scenarios" / "common" / "branch_line.yaml").read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "crossing.yaml").write_text(CROSSING, encoding="utf-8")
    spec = load_scenario(tmp_path / "crossing.yaml")
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    meshes = world.to_mesh_instances()
    times = [0.1 * k for k in range(16)]
    general = make_engine("mitsuba", meshes, fused=False)
    expected = [scan_case(spec, case, "roof_lidar", world=world, engine=general, time_s=t) for t in times]
    fused = make_engine("mitsuba", meshes)
    _no_general_path(monkeypatch)
    monkeypatch.setattr(velodyne, "simulate_fused", None)
    batch = scan_case_batch(spec, case, "roof_lidar", times_s=times, world=world, engine=fused)
    for frame, frame_by_frame in zip(batch, expected):
        assert_same_frame(frame, frame_by_frame)
    on_person = [int((f.points["object_id"] == world.object_id("person")).sum()) for f in expected]
    assert min(on_person[:5]) > 50 and on_person[-1] == 0  # it walks through the sector and out of it


def test_a_batch_launches_at_most_max_batch_rays(engines, monkeypatch):
    # the kernels' buffers grow with the rays of a launch: seven frames with room for two per launch go as
    # 1 + 2 + 2 + 2 (the one alone frame by frame), with room for three as 2 + 2 + 3 (launches whose sizes
    # differ by one at most), each frame still the general path's
    spec = velodyne_spec(model="velodyne-vlp16", noise=True)
    n_rays = velodyne._geometry(spec).n_lasers * velodyne._geometry(spec).n_sequences
    monkeypatch.setattr(velodyne_fast, "MAX_BATCH_RAYS", 2 * n_rays + 1)
    launches = []
    original = velodyne_fast.simulate_fused_batch

    def counting(spec, geo, scans, *args, **kwargs):
        launches.append(len(scans))
        return original(spec, geo, scans, *args, **kwargs)

    monkeypatch.setattr(velodyne_fast, "simulate_fused_batch", counting)
    starts, seeds = [0.1 * k for k in range(7)], list(range(30, 37))
    expected = [simulate(spec, engines[1], POSE, scene=SCENE, request=r) for r in _requests(spec, starts, seeds)]
    batch = velodyne.simulate_batch(spec, engines[0], POSE, scene=SCENE, requests=_requests(spec, starts, seeds))
    assert launches == [2, 2, 2]
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)
    monkeypatch.setattr(velodyne_fast, "MAX_BATCH_RAYS", 3 * n_rays)
    launches.clear()
    batch = velodyne.simulate_batch(spec, engines[0], POSE, scene=SCENE, requests=_requests(spec, starts, seeds))
    assert launches == [2, 2, 3]
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)


def test_a_batch_evaluates_its_block_poses_in_one_call_each_frame_its_own():
    # begin_scans (issue 15): one call of the pose function for every frame's block times, frame after frame,
    # and each frame's scan begin_scan's, bit for bit; every request is checked before any pose is evaluated
    from railcert.sensors.lidar.scan import begin_scans

    spec = load_scenario(ROOT / "scenarios" / "curve_radius.yaml")
    case = expand(spec)[0]
    assert case.params["radius_m"] == 150
    world = build_case_world(spec, case)
    sensor_spec = velodyne_spec(noise=True, sector_deg=(-60.0, 60.0))
    geo = velodyne._geometry(sensor_spec)
    calls = []

    def pose(times):  # the rig's trajectory: 30 m of straight, then the 150 m arc (from 2.7 s at 40 km/h)
        calls.append(np.array(times))
        return world.sensor_pose_at("roof_lidar", times)

    starts = [0.0, 0.1, 2.65, 3.7]
    scans = begin_scans(sensor_spec, _requests(sensor_spec, starts, [1, 2, 3, 4]), pose, geo,
                        **velodyne._scan_checks(geo))
    assert len(calls) == 1 and calls[0].shape == (len(starts) * len(geo.block_pose_offset_s),)
    for scan, start_s, alone in zip(scans, starts, (velodyne._begin(sensor_spec, geo, r, pose)
                                                    for r in _requests(sensor_spec, starts, [1, 2, 3, 4]))):
        assert scan.start_s == start_s
        for name in ("poses", "pose_times_s", "block_start_s", "bias"):
            assert getattr(scan, name).tobytes() == getattr(alone, name).tobytes(), name
    calls.clear()
    bad = _requests(sensor_spec, [0.0, 0.1], [1, 2])
    bad[1] = dataclasses.replace(bad[1], part=(5, 2))
    with pytest.raises(LidarSpecError, match="part"):
        begin_scans(sensor_spec, bad, pose, geo, **velodyne._scan_checks(geo))
    assert calls == []


@pytest.mark.parametrize("n_lasers, n_sequences", [(64, 2080), (64, 694), (32, 1808), (16, 1809), (3, 5)])
def test_kernel_1_reorders_whole_scan_line_packets_tile_by_tile(n_lasers, n_sequences):
    lanes = velodyne_fast._lane_order(n_lasers, n_sequences)
    n_rays, width = n_lasers * n_sequences, velodyne_fast._PACKET_LANES
    assert np.array_equal(np.sort(lanes), np.arange(n_rays))  # every ray once
    assert not lanes.flags.writeable  # cached and shared
    whole = n_rays // width * width
    packets = lanes[:whole].reshape(-1, width)
    # every packet is a scan-line packet (16 consecutive scan-line rays from a multiple of 16), kept whole
    assert np.all(packets[:, 0] % width == 0) and np.all(packets == packets[:, :1] + np.arange(width))
    assert np.array_equal(lanes[whole:], np.arange(whole, n_rays))  # a partial last packet stays last
    # tile by tile of the packets' first sequences, laser by laser within a tile
    first = packets[:, 0]
    key = (first % n_sequences) // velodyne_fast._TILE_SEQUENCES * n_lasers + first // n_sequences
    assert np.all(np.diff(key) >= 0)

