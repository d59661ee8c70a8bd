"""The Ibeo LUX frame fused around Mitsuba's trace (railcert.sensors.lidar.velodyne_fast, issue 15) is the general
path's, byte for byte.

The Ibeo's plain frame (first echo of single-ray beams, no incidence cosine, no range quantisation, clear air)
goes through the Velodyne's fused kernels on the scan's own tables (``ibeo_firing._scan_tables``: layers as
lasers, mirror steps as firing sequences).  Each frame is simulated on the same Mitsuba scene through the
fused kernels (the engine's default) and through the general numpy path (``make_engine("mitsuba", ...,
fused=False)``); ``points.tobytes()`` and every other frame field must be equal.  Frames the kernels cannot
simulate must take the general path, and an open-loop case's batch of scans (``ibeo.simulate_batch``) must give
each scan's frame.
"""

import numpy as np
import pytest

from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh, constant_velocity, grid_mesh
from railcert.sensors.lidar import ibeo, velodyne_fast
from railcert.sensors.lidar.ibeo import draw_laser_bias, ibeo_spec, merge_frames, simulate, slice_bounds
from railcert.sensors.lidar.testing import assert_same_frame, frames_on_each, linear_pose_fn
from railcert.sensors.range import FrameRequest, SceneOptics

#: ground (240 m square), a car at ~12 m, a box at ~80 m (eq. 6.1's ramp: r_min(80 m) = 0.26), a black box
#: (reflectivity 0), a dark box at ~150 m (below r_min(150 m) = 0.63), a wall beyond the 200 m range
REFLECTIVITY = np.array([0.3, 0.9, 0.5, 0.0, 0.2, 0.95], dtype=np.float32)
MESHES = [
    MeshInstance(0, *grid_mesh(8, 8, 240.0, 240.0)),
    MeshInstance(1, *box_mesh([11.0, -2.0, 0.0], [15.0, 2.0, 1.6])),
    MeshInstance(2, *box_mesh([78.0, -30.0, 0.0], [80.0, -10.0, 8.0])),
    MeshInstance(3, *box_mesh([20.0, 8.0, 0.0], [22.0, 14.0, 4.0])),
    MeshInstance(4, *box_mesh([150.0, 20.0, 0.0], [152.0, 60.0, 12.0])),
    MeshInstance(5, *box_mesh([230.0, -80.0, 0.0], [232.0, -40.0, 30.0])),
]
SCENE = SceneOptics(reflectivity_by_object=REFLECTIVITY, object_table=[{"object_id": 1, "name": "car"}])
# mounted 1.2 m up, pitched down 0.5 deg (the upper layers miss the 240 m ground), moving: every block has its own
# pose (thesis §6.4.1)
POSE = linear_pose_fn(pose_matrix(rotation_rpy(0.004, 0.0087, 0.05), [0.0, 0.0, 1.2]), [13.8, 0.4, 0.0])
MOVING = [
    # a car crossing the field, a person walking ahead
    MeshInstance(6, *box_mesh([25.0, -8.0, 0.0], [29.0, -4.0, 1.6]),
                 motion=constant_velocity([0, 0, 0], [0.0, 9.0, 0.0])),
    MeshInstance(7, *box_mesh([8.0, 0.5, 0.0], [8.5, 1.0, 1.8]), motion=constant_velocity([0, 0, 0], [1.5, 0.0, 0.0])),
]
MOVING_SCENE = SceneOptics(reflectivity_by_object=np.concatenate([REFLECTIVITY, [0.4, 0.2]]).astype(np.float32),
                           object_table=[])


@pytest.fixture(scope="module")
def engines():
    return make_engine("mitsuba", MESHES), make_engine("mitsuba", MESHES, fused=False)


def _frames(engines, spec, *, scene=SCENE, **request):
    return frames_on_each(simulate, engines, spec, POSE, scene=scene, draw_bias=draw_laser_bias, **request)


def _no_general_path(monkeypatch):
    def general(*args, **kwargs):
        raise AssertionError("the general path ran")
    monkeypatch.setattr(ibeo, "_world_rays", general)


SPECS = {
    "four layers, noise": dict(noise=True),
    "no noise": dict(noise=False),
    "two layers over 110 deg": dict(noise=True, layers=2),
    "50 Hz": dict(noise=True, rate_hz=50.0),
    "every step its own pose, at its start": dict(noise=True, simulation_interval_s=0.0, pose_sample="start"),
}


@pytest.mark.parametrize("options", SPECS.values(), ids=SPECS.keys())
def test_the_fused_ibeo_frame_is_the_general_frame_byte_for_byte(engines, options, monkeypatch):
    spec = ibeo_spec(**options)
    general = _frames(engines[1:], spec)[0]
    _no_general_path(monkeypatch)
    fused = _frames(engines[:1], spec)[0]
    assert_same_frame(fused, general)
    # the scene exercises every branch of eq. 6.1 and 6.2
    assert len(fused.points) > 0.4 * fused.n_rays and fused.n_no_hit > 0 and fused.n_below_threshold > 0
    assert fused.header.sensor_model == "ibeo-lux" and len(fused.header.pose_world) > 1
    assert set(np.unique(fused.points["object_id"])) >= {0, 1, 2}
    assert set(np.unique(fused.points["laser_id"])) == set(spec.layer_ids)
    if spec.noise:
        assert not np.array_equal(fused.points["distance_noisy_m"], fused.points["distance_m"])


@pytest.mark.parametrize("n_slices", [2, 5])
def test_fused_ibeo_slices_are_the_general_slices_and_merge_to_the_scan(engines, n_slices):
    spec = ibeo_spec(noise=True)
    full = _frames(engines[:1], spec)[0]
    fused_parts = []
    for bounds in slice_bounds(spec, n_slices):
        fused, general = _frames(engines, spec, part=bounds)
        assert_same_frame(fused, general)
        fused_parts.append(fused)
    assert_same_frame(merge_frames(fused_parts), full)


@pytest.mark.parametrize("static", [True, False], ids=["static scene and actors", "actors only"])
def test_moving_actors_in_a_fused_ibeo_frame(static, monkeypatch):
    meshes = [*MESHES, *MOVING] if static else MOVING
    fused_engine, general_engine = make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)
    assert fused_engine.fused_trace().trace_blocks is not None
    spec = ibeo_spec(noise=True)
    general = _frames([general_engine], spec, scene=MOVING_SCENE)[0]
    _no_general_path(monkeypatch)
    fused = _frames([fused_engine], spec, scene=MOVING_SCENE)[0]
    assert_same_frame(fused, general)
    assert np.any(fused.points["object_id"] == 6) and np.any(fused.points["object_id"] == 7)


def test_an_ibeo_frame_on_a_kept_static_scene_is_the_general_frame(monkeypatch):
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    # a finer ground, kept with the far boxes; the car the case's own (a small part: a second scene)
    ground = MeshInstance(0, *grid_mesh(32, 32, 240.0, 240.0), geometry_key="test-ibeo/ground")
    kept = [ground, MESHES[1], *(MeshInstance(m.object_id, m.vertices, m.faces, geometry_key=f"test-ibeo/{m.object_id}")
                                 for m in MESHES[2:])]
    keyed_engine = make_engine("mitsuba", kept)
    assert len(keyed_engine._groups) == 2
    spec = ibeo_spec(noise=True)
    general = _frames([make_engine("mitsuba", kept, fused=False)], spec)[0]
    _no_general_path(monkeypatch)
    assert_same_frame(_frames([keyed_engine], spec)[0], general)
    mitsuba_engine.clear_shared_scenes()


OTHER_FRAMES = {
    "last echo": (dict(echo="last"), None),
    "first echo of a 3 x 5 footprint": (dict(subrays=(3, 5)), None),
    "range quantised": (dict(quantize_range=True), None),
    "incidence cosine": (dict(incidence_cosine=True), None),
    "fog": ({}, {"kind": "fog", "visibility_m": 80.0}),
}


@pytest.mark.parametrize("options, weather", OTHER_FRAMES.values(), ids=OTHER_FRAMES.keys())
def test_ibeo_frames_the_kernels_cannot_simulate_take_the_general_path(engines, options, weather, monkeypatch):
    spec = ibeo_spec(noise=True, **options)
    scan = type("Scan", (), {"weather": weather})()
    assert velodyne_fast.fusable(spec, engines[0], SCENE, scan) is None
    calls = []
    original = ibeo._world_rays
    monkeypatch.setattr(ibeo, "_world_rays", lambda *a, **k: calls.append(1) or original(*a, **k))
    fused, general = _frames(engines, spec, weather=weather)
    assert_same_frame(fused, general)
    assert len(calls) == 2  # both engines' frames took the general path


def test_the_plain_ibeo_frame_is_fusable(engines):
    scan = type("Scan", (), {"weather": None})()
    assert velodyne_fast.fusable(ibeo_spec(noise=True), engines[0], SCENE, scan) is not None
    assert velodyne_fast.fusable(ibeo_spec(noise=True), engines[1], SCENE, scan) is None  # fused=False


def _requests(spec, starts, seeds, weather=None):
    bias = draw_laser_bias(spec, np.random.default_rng(7)) if spec.noise else None
    return [FrameRequest(start_time_s=t, rng=np.random.default_rng(seed), laser_bias_m=bias, weather=weather)
            for t, seed in zip(starts, seeds)]


@pytest.mark.parametrize("options", [dict(noise=True), dict(noise=True, layers=2), dict(noise=False)],
                         ids=["four layers", "two layers", "no noise"])
def test_a_batch_of_ibeo_scans_is_each_scan_byte_for_byte(engines, options, monkeypatch):
    # an open-loop case's scans in one launch of the fused kernels (ibeo.simulate_batch), each scan simulate()'s
    spec = ibeo_spec(**options)
    starts, seeds = [0.08 * k for k in range(5)], list(range(40, 45))
    expected = [simulate(spec, engines[1], POSE, scene=SCENE, request=r) for r in _requests(spec, starts, seeds)]
    launches = []
    original = velodyne_fast.simulate_fused_batch
    monkeypatch.setattr(velodyne_fast, "simulate_fused_batch", lambda spec, geo, scans, *a, **k: launches.append(
        len(scans)) or original(spec, geo, scans, *a, **k))
    _no_general_path(monkeypatch)
    batch = ibeo.simulate_batch(spec, engines[0], POSE, scene=SCENE, requests=_requests(spec, starts, seeds))
    assert launches == [5]
    for frame, general in zip(batch, expected):
        assert_same_frame(frame, general)


def test_ibeo_scans_the_batch_cannot_simulate_go_one_by_one(engines):
    # a multi-echo footprint (several sub-rays per beam) and scans in fog: frame by frame, simulate()'s bytes
    for spec, weather in ((ibeo_spec(noise=True, echo="strongest"), None),
                          (ibeo_spec(noise=True), {"kind": "fog", "visibility_m": 80.0})):
        starts, seeds = [0.1, 0.2, 0.3], [1, 2, 3]
        expected = [simulate(spec, engines[1], POSE, scene=SCENE, request=r)
                    for r in _requests(spec, starts, seeds, weather)]
        batch = ibeo.simulate_batch(spec, engines[0], POSE, scene=SCENE,
                                    requests=_requests(spec, starts, seeds, weather))
        for frame, general in zip(batch, expected):
            assert_same_frame(frame, general)
