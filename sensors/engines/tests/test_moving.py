"""Moving instances equal static snapshots of the world at each ray's time.

Independent reference: for each distinct time, the moving meshes are
transformed into the world (vertices, not rays) and cast as a static scene.
Every code path for per-ray times is covered: one time, repeated times in
sorted runs, repeated times shuffled, and all times distinct.
"""

from __future__ import annotations

import numpy as np
import pytest

from railcert.harness.frames import transform_points
from railcert.sensors.engines import ENGINE_NAMES, MeshInstance, engine_status, make_engine
from railcert.sensors.engines.base import RayEngineBase
from railcert.sensors.engines.testing import box_mesh, constant_velocity, icosphere

TIMES = np.array([0.0, 0.3, 0.7, 1.1, 1.6])


@pytest.fixture(params=ENGINE_NAMES)
def name(request) -> str:
    ok, reason = engine_status(request.param)
    if not ok:
        pytest.fail(f"{request.param} not usable here: {reason} (a declared dependency; run .ci/setup)")
    return request.param


def scene(rng):
    static = [MeshInstance(0, *box_mesh([-30, -30, -1.0], [30, 30, 0.0]))]  # a ground slab
    static += [MeshInstance(1 + k, *icosphere(2, 1.0, [rng.uniform(-8, 8), rng.uniform(-8, 8), 1.0])) for k in range(6)]
    moving = []
    for k in range(5):
        v, f = box_mesh(-rng.uniform(0.3, 1.5, 3), rng.uniform(0.3, 1.5, 3))
        motion = constant_velocity([rng.uniform(-6, 6), rng.uniform(-6, 6), 1.5], rng.uniform(-4, 4, 3) * [1, 1, 0.1],
                                   rng.uniform(-2, 2))
        moving.append(MeshInstance(100 + k, v, f, motion=motion))
    return static, moving


def rays(rng, n):
    o = np.c_[rng.uniform(-12, 12, (n, 2)), rng.uniform(2, 6, n)]
    target = np.c_[rng.uniform(-8, 8, (n, 2)), rng.uniform(0, 2.5, n)]
    d = target - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def snapshot(static, moving, time):
    placed = [MeshInstance(m.object_id, transform_points(m.motion(np.array([time]))[0], m.vertices), m.faces)
              for m in moving]
    return static + placed


@pytest.mark.parametrize("pattern", ["scalar", "sorted_runs", "shuffled_repeats", "distinct"])
def test_moving_equals_static_snapshots(name, pattern):
    rng = np.random.default_rng(7)
    static, moving = scene(rng)
    n = 4000
    o, d = rays(rng, n)
    slot = {"scalar": np.full(n, 2), "sorted_runs": np.repeat(np.arange(5), n // 5),
            "shuffled_repeats": rng.integers(0, 5, n), "distinct": rng.integers(0, 5, n)}[pattern]
    times = TIMES[slot]
    if pattern == "distinct":
        times = times + np.arange(n) * 1e-12  # every time differs, poses by < 1 nm
    eng = make_engine(name, static + moving)
    h = eng.cast(o, d, TIMES[2] if pattern == "scalar" else times)
    assert np.isin(h.object_id, [m.object_id for m in moving]).sum() > 200
    for s in np.unique(slot):
        rows = slot == s
        ref = make_engine(name, snapshot(static, moving, TIMES[s])).cast(o[rows], d[rows])
        same = h.object_id[rows] == ref.object_id
        assert same.mean() >= 0.999, f"time {TIMES[s]}: {(~same).sum()} rays differ"
        np.testing.assert_allclose(h.t_hit[rows][same], ref.t_hit[same], atol=1e-4)
        np.testing.assert_allclose(h.normal[rows][same], ref.normal[same], atol=1e-5)
        np.testing.assert_allclose(h.uv[rows][same], ref.uv[same], atol=1e-4)
        np.testing.assert_array_equal(h.primitive_id[rows][same], ref.primitive_id[same])


def test_mitsuba_fused_moving_path_equals_generic_numpy_path():
    rng = np.random.default_rng(8)
    static, moving = scene(rng)
    o, d = rays(rng, 20_000)
    times = rng.uniform(0, 2, len(o))
    eng = make_engine("mitsuba", static + moving)
    fused = eng.cast(o, d, times)
    # The same engine through the base class's numpy path (compaction + _cast_moving).
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    generic = RayEngineBase._cast_scene(eng, o32, d32, times, None, False)
    same = fused.object_id == generic.object_id
    assert same.mean() >= 0.9999
    np.testing.assert_allclose(fused.t_hit[same], generic.t[same], atol=1e-4)
    np.testing.assert_allclose(fused.normal[same], generic.normal[same], atol=1e-5)
    np.testing.assert_array_equal(fused.primitive_id[same], generic.prim[same])


@pytest.mark.parametrize("world", ["one scene", "kept static scene"])
def test_mitsuba_fused_hits_trace_only_the_active_lanes(world):
    # FusedTrace.hits(ray, time, active=...) (the Kinect's projector rays of its in-range pixels): the active
    # lanes are cast()'s hits of the same rays bit for bit, the others misses (inf, -1, a zero normal), with the
    # static world kept apart (two scenes) or not and moving instances placed at the time
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    rng = np.random.default_rng(21)
    static, moving = scene(rng)
    if world == "kept static scene":  # the spheres keyed: a kept scene of their own, the slab the case's
        static = [static[0], *(MeshInstance(s.object_id, s.vertices, s.faces, geometry_key=f"test/sphere{k}")
                               for k, s in enumerate(static[1:]))]
    engine = make_engine("mitsuba", static + moving)
    assert len(engine._groups) == (2 if world == "kept static scene" else 1)
    o, d = (a.astype(np.float32) for a in rays(rng, 4096))
    active = rng.random(len(o)) < 0.6
    active[:64] = False  # whole packets inactive too
    expected = engine.cast(o, d, 0.7, coherent=True)
    fused = engine.fused_trace()
    dr, m = fused.dr, fused.m
    ray = m.Ray3f(m.Point3f(*(m.Float(np.ascontiguousarray(o[:, k])) for k in range(3))),
                  m.Vector3f(*(m.Float(np.ascontiguousarray(d[:, k])) for k in range(3))))
    t, oid, normal = fused.hits(ray, 0.7, active=m.Bool(active))
    n_flat = dr.ravel(normal, order="F")
    dr.eval(t, oid, n_flat)
    t, oid, normal = t.numpy(), oid.numpy(), n_flat.numpy().reshape(-1, 3)
    assert t[active].tobytes() == expected.t_hit[active].tobytes()
    assert oid[active].tobytes() == expected.object_id[active].tobytes()
    assert normal[active].tobytes() == expected.normal[active].tobytes()
    assert np.all(np.isposinf(t[~active])) and np.all(oid[~active] == -1) and not normal[~active].any()
    hit_ids = set(np.unique(expected.object_id[active]).tolist())
    assert 0 in hit_ids and any(1 <= i <= 6 for i in hit_ids) and any(i >= 100 for i in hit_ids)  # slab, spheres, boxes
    mitsuba_engine.clear_shared_scenes()
