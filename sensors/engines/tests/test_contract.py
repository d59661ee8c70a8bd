"""Contract tests every ray engine passes (docs/ARCHITECTURE.md, "Core types": the ray engine contract).

Each test runs once per engine in :data:`ENGINE_NAMES`; an engine that is not
usable on this machine is skipped with its reason.  References are closed
forms or the float64 Möller–Trumbore intersector in
:mod:`railcert.sensors.engines.testing`.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

import railcert.sensors.engines as engines
from railcert.sensors.engines import (
    ENGINE_NAMES,
    Engine,
    EngineError,
    Hits,
    MeshInstance,
    RayInputError,
    available_engines,
    default_engine_name,
    make_engine,
)
from railcert.sensors.engines.testing import (
    BOX_FACE_NORMALS,
    box_mesh,
    constant_velocity,
    grid_mesh,
    icosphere,
    moller_trumbore,
)


@pytest.fixture(params=ENGINE_NAMES)
def name(request) -> str:
    ok, reason = engines.engine_status(request.param)
    if not ok:
        pytest.fail(f"{request.param} not usable here: {reason} (a declared dependency; run .ci/setup)")
    return request.param


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_directions(rng, n) -> np.ndarray:
    return unit(rng.normal(size=(n, 3)))


def square(centre, normal, half_m) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles forming a square of side ``2 half_m`` with the given normal (winding)."""
    n = unit(normal)
    a = unit(np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b = np.cross(n, a)
    c = np.asarray(centre, dtype=np.float64)
    v = np.array([c - half_m * a - half_m * b, c + half_m * a - half_m * b, c + half_m * a + half_m * b,
                  c - half_m * a + half_m * b])
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def check_hits_shape(h: Hits, n: int) -> None:
    assert h.t_hit.shape == (n,) and h.t_hit.dtype == np.float32
    assert h.object_id.shape == (n,) and h.object_id.dtype == np.int32
    assert h.primitive_id.shape == (n,) and h.primitive_id.dtype == np.int32
    assert h.normal.shape == (n, 3) and h.normal.dtype == np.float32
    assert h.uv.shape == (n, 2) and h.uv.dtype == np.float32
    miss = h.object_id < 0
    assert np.array_equal(miss, ~np.isfinite(h.t_hit))
    assert np.all(h.primitive_id[miss] == -1) and np.all(h.primitive_id[~miss] >= 0)
    assert np.all(h.normal[miss] == 0) and np.all(h.uv[miss] == 0)


def check_geometry(h: Hits, o, d, meshes: dict[int, MeshInstance], times=None, tol_m=1e-4) -> None:
    """uv reproduces o + t d, normals are unit, face normals, against the ray."""
    hit = np.flatnonzero(h.hit)
    p_ray = o[hit] + h.t_hit[hit, None].astype(np.float64) * d[hit]
    p_uv = np.empty_like(p_ray)
    n_true = np.empty_like(p_ray)
    for oid in np.unique(h.object_id[hit]):
        rows = np.flatnonzero(h.object_id[hit] == oid)
        m = meshes[int(oid)]
        tri = m.vertices[m.faces[h.primitive_id[hit[rows]]]].astype(np.float64)
        u, v = h.uv[hit[rows], 0, None], h.uv[hit[rows], 1, None]
        p = (1 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
        n = unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
        if m.motion is not None:
            tt = np.broadcast_to(np.asarray(times, dtype=np.float64), (len(o),))[hit[rows]]
            poses = m.motion(tt)
            p = np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]
            n = np.einsum("nij,nj->ni", poses[:, :3, :3], n)
        p_uv[rows], n_true[rows] = p, n
    np.testing.assert_allclose(p_uv, p_ray, atol=tol_m)
    normal = h.normal[hit].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    assert np.all(np.einsum("ij,ij->i", normal, d[hit]) <= 0)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", normal, n_true)), 1.0, atol=1e-5)


# -- analytic references -------------------------------------------------------


def test_plane_distance_matches_closed_form(name):
    rng = np.random.default_rng(1)
    n_plane = unit([0.3, -0.2, 1.0])
    centre = np.array([1.0, 2.0, -3.0])
    v, f = square(centre, n_plane, 100.0)  # float32 vertices: keep them near the rays
    eng = make_engine(name, [MeshInstance(4, v, f)])
    o = rng.uniform(-10, 10, size=(5000, 3))
    # Move each origin to a height of 0.5..10 m above the plane.
    o += (rng.uniform(0.5, 10.0, 5000) - (o - centre) @ n_plane)[:, None] * n_plane
    d = random_directions(rng, 5000)
    d[d @ n_plane > -0.2] *= -1  # towards the plane, not too grazing
    d = d[d @ n_plane < -0.2]
    o = o[: len(d)]
    expected = ((centre - o) @ n_plane) / (d @ n_plane)
    h = eng.cast(o, d)
    check_hits_shape(h, len(d))
    assert np.all(h.object_id == 4)
    np.testing.assert_allclose(h.t_hit, expected, rtol=1e-4)
    np.testing.assert_allclose(h.normal, np.broadcast_to(n_plane, h.normal.shape), atol=1e-6)
    np.testing.assert_allclose(eng.cast_raw(o, d), expected, rtol=1e-4)
    # From below, the same plane's normal is flipped to face the ray.
    h_below = eng.cast(2 * centre - o, -d)
    np.testing.assert_allclose(h_below.normal, np.broadcast_to(-n_plane, h_below.normal.shape), atol=1e-6)
    check_geometry(h, o, d, {4: MeshInstance(4, v, f)}, tol_m=1e-3)


def test_mesh_sphere_matches_moller_trumbore_and_analytic_sphere(name):
    rng = np.random.default_rng(2)
    radius, centre = 2.0, np.array([3.0, -1.0, 0.5])
    v, f = icosphere(3, radius, centre)
    eng = make_engine(name, [MeshInstance(11, v, f)])
    n = 1500
    o = centre + 10.0 * random_directions(rng, n)
    # Aim within 0.5 R of the centre: incidence <= 30 degrees, no silhouettes.
    target = centre + 0.5 * radius * random_directions(rng, n) * rng.uniform(0, 1, size=(n, 1))
    d = unit(target - o)
    h = eng.cast(o, d)
    check_hits_shape(h, n)
    t_ref, prim_ref, uv_ref = moller_trumbore(o, d, v, f)
    assert np.all(np.isfinite(t_ref)) and np.all(h.object_id == 11)
    np.testing.assert_allclose(h.t_hit, t_ref, rtol=1e-4)
    same = h.primitive_id == prim_ref
    assert same.mean() >= 0.995  # a ray exactly on a shared edge may pick either triangle
    np.testing.assert_allclose(h.uv[same], uv_ref[same], atol=1e-4)
    # Analytic sphere: the facets lie inside it, at most the sagitta away.
    v0, v1, v2 = (v[f[:, k]] - centre for k in range(3))
    nf = unit(np.cross(v1 - v0, v2 - v0))
    sagitta = radius - np.min(np.einsum("ij,ij->i", nf, v0))
    oc = o - centre
    b = np.einsum("ij,ij->i", oc, d)
    t_sphere = -b - np.sqrt(b * b - (np.einsum("ij,ij->i", oc, oc) - radius**2))
    gap = h.t_hit - t_sphere
    assert gap.min() >= -1e-5 and gap.max() <= 1.25 * sagitta
    check_geometry(h, o, d, {11: MeshInstance(11, v, f)})


def test_box_faces_and_exact_normals(name):
    lo, hi = np.array([1.0, -1.0, -0.5]), np.array([2.0, 1.0, 0.5])
    v, f = box_mesh(lo, hi)
    eng = make_engine(name, [MeshInstance(2, v, f)])
    c = (lo + hi) / 2
    offset = np.array([0.125, 0.25, -0.125])  # off the diagonals, so one triangle per ray
    o, d, face = [], [], []
    for k, n_out in enumerate(BOX_FACE_NORMALS):
        o.append(c + offset * (1 - np.abs(n_out)) + 5.0 * n_out)
        d.append(-n_out)
        face.append(k)
    o, d, face = np.array(o), np.array(d), np.array(face)
    h = eng.cast(o, d)
    check_hits_shape(h, 6)
    assert np.all(h.object_id == 2)
    assert np.all(h.primitive_id // 2 == face)
    np.testing.assert_array_equal(h.normal, BOX_FACE_NORMALS.astype(np.float32))
    half = (hi - lo) / 2
    np.testing.assert_allclose(h.t_hit, 5.0 - np.abs(BOX_FACE_NORMALS) @ half, atol=1e-6)
    check_geometry(h, o, d, {2: MeshInstance(2, v, f)})


def test_misses_are_inf_minus_one_and_zeros(name):
    v, f = box_mesh([-1, -1, -1], [1, 1, 1])
    eng = make_engine(name, [MeshInstance(0, v, f)])
    rng = np.random.default_rng(3)
    o = 5.0 * random_directions(rng, 200)
    d = unit(o + 0.1 * rng.normal(size=o.shape))  # pointing away from the box
    h = eng.cast(o, d)
    check_hits_shape(h, 200)
    assert np.all(np.isposinf(h.t_hit)) and np.all(h.object_id == -1) and np.all(h.primitive_id == -1)
    assert np.all(h.normal == 0) and np.all(h.uv == 0)
    assert np.all(np.isposinf(eng.cast_raw(o, d)))


def test_grazing_rays_parallel_to_a_plane(name):
    v, f = square([0, 0, 0], [0, 0, 1], 100.0)
    eng = make_engine(name, [MeshInstance(1, v, f)])
    rng = np.random.default_rng(4)
    az = rng.uniform(0, 2 * np.pi, 100)
    flat = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)
    # Parallel above the plane: never a hit.
    h = eng.cast(np.c_[rng.uniform(-5, 5, (100, 2)), np.full(100, 0.01)], flat)
    assert np.all(h.object_id == -1)
    # In the plane itself: hit or miss is the engine's call, but consistent.
    check_hits_shape(eng.cast(np.c_[rng.uniform(-5, 5, (100, 2)), np.zeros(100)], flat), 100)
    # Almost parallel (1 mrad) from 1 cm up: hits 10 m away.
    eps = 1e-3
    d = np.c_[flat[:, :2] * np.cos(eps), np.full(100, -np.sin(eps))]
    o = np.c_[rng.uniform(-5, 5, (100, 2)), np.full(100, 0.01)]
    h = eng.cast(o, d)
    assert np.all(h.object_id == 1)
    np.testing.assert_allclose(h.t_hit, 0.01 / np.sin(eps), rtol=1e-4)
    np.testing.assert_allclose(h.normal, np.broadcast_to([0, 0, 1], (100, 3)), atol=1e-6)


def test_ray_origin_inside_a_box(name):
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    v, f = box_mesh(lo, hi)
    eng = make_engine(name, [MeshInstance(8, v, f)])
    o = np.tile([0.125, 0.25, -0.375], (6, 1))
    d = BOX_FACE_NORMALS.copy()
    h = eng.cast(o, d)
    assert np.all(h.object_id == 8)
    assert np.all(h.primitive_id // 2 == np.arange(6))  # the face the ray leaves through
    expected = np.where(d.sum(axis=1) > 0, (d * (hi - o)).sum(axis=1), (d * (lo - o)).sum(axis=1))
    np.testing.assert_allclose(h.t_hit, expected, atol=1e-6)
    np.testing.assert_array_equal(h.normal, -BOX_FACE_NORMALS.astype(np.float32))  # inward, against the ray


def test_object_and_primitive_ids_of_specific_triangles(name):
    ids = [5, 17, 0, 123456]
    meshes = []
    for k, oid in enumerate(ids):
        v, f = grid_mesh(3, 2, 3.0, 2.0)
        v = v + [10.0 * k, 0.0, 0.5 * k]
        rng = np.random.default_rng(oid)
        f = f[rng.permutation(len(f))]  # primitive ids must follow the given face order
        meshes.append(MeshInstance(oid, v, f))
    moving = MeshInstance(99, *grid_mesh(1, 1, 1.0, 1.0), motion=constant_velocity([0, 10, 0], [1, 0, 0]))
    eng = make_engine(name, [*meshes, moving])
    o, d, want_id, want_prim = [], [], [], []
    for m in meshes:
        centroids = m.vertices[m.faces].mean(axis=1)
        o.append(centroids + [0, 0, 5])
        d.append(np.tile([0.0, 0.0, -1.0], (len(centroids), 1)))
        want_id += [m.object_id] * len(centroids)
        want_prim += list(range(len(centroids)))
    o, d = np.concatenate(o), np.concatenate(d)
    h = eng.cast(o, d)
    np.testing.assert_array_equal(h.object_id, want_id)
    np.testing.assert_array_equal(h.primitive_id, want_prim)
    check_geometry(h, o, d, {m.object_id: m for m in meshes})
    # The moving patch (faces 0: lower-right, 1: upper-left of its cell) at x = 2 when t = 2.
    h = eng.cast([[2.2, 9.9, 1.0], [1.8, 10.1, 1.0]], [[0, 0, -1.0], [0, 0, -1.0]], time=2.0)
    np.testing.assert_array_equal(h.object_id, [99, 99])
    np.testing.assert_array_equal(h.primitive_id, [0, 1])


def test_cast_raw_sees_static_scene_only(name):
    v, f = box_mesh([-1, -1, -1], [1, 1, 1])
    wall = MeshInstance(1, *square([20, 0, 0], [-1, 0, 0], 10.0))
    eng = make_engine(name, [wall, MeshInstance(2, v, f, motion=constant_velocity([10, 0, 0], [0, 0, 0]))])
    o, d = np.zeros((1, 3)), np.array([[1.0, 0, 0]])
    np.testing.assert_allclose(eng.cast(o, d).t_hit, [9.0], atol=1e-6)
    raw = eng.cast_raw(o, d)
    assert raw.dtype == np.float32 and raw.shape == (1,)
    np.testing.assert_allclose(raw, [20.0], atol=1e-5)


# -- moving objects -----------------------------------------------------------


def test_moving_box_constant_velocity_per_ray_times(name):
    half = 0.5
    box = MeshInstance(7, *box_mesh([-half] * 3, [half] * 3), motion=constant_velocity([10.0, 0, 0], [3.0, 0, 0]))
    wall = MeshInstance(3, *square([15.0, 0, 0], [-1, 0, 0], 20.0))
    ground = MeshInstance(4, *square([0, 0, -2.0], [0, 0, 1], 50.0))
    eng = make_engine(name, [box, wall, ground])
    times = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.3, 0.25, 0.75])
    o = np.array([[0.0, 0.2, -0.1]] * 6 + [[0.0, 0.0, 0.0]] * 2)
    d = np.array([[1.0, 0, 0]] * 6 + [unit([1.0, 0.0, -0.5])] * 2)
    h = eng.cast(o, d, times)
    front = 10.0 + 3.0 * times[:6] - half
    expected_id = np.where(front < 15.0, 7, 3)
    np.testing.assert_array_equal(h.object_id[:6], expected_id)
    np.testing.assert_allclose(h.t_hit[:6], np.minimum(front, 15.0), atol=1e-5)
    np.testing.assert_array_equal(h.normal[:6], np.tile([-1.0, 0, 0], (6, 1)).astype(np.float32))
    # Rays down to the ground never meet the box: the static answer, bit for bit.
    static = make_engine(name, [wall, ground]).cast(o[6:], d[6:])
    assert np.all(h.object_id[6:] == 4)
    np.testing.assert_array_equal(h.t_hit[6:], static.t_hit)
    check_geometry(h, o, d, {7: box, 3: wall, 4: ground}, times=times)
    # The static scene alone is untouched by the moving box.
    np.testing.assert_allclose(eng.cast_raw(o, d)[:6], 15.0, atol=1e-5)


def test_rotating_box_normals_return_to_world_frame(name):
    rate = 0.4  # rad/s
    box = MeshInstance(1, *box_mesh([-0.5] * 3, [0.5] * 3), motion=constant_velocity([5.0, 0, 0], [0, 0, 0], rate))
    eng = make_engine(name, [box])
    times = np.linspace(0.0, 1.5, 7)  # yaw up to 0.6 rad < 45 degrees: always the -x face
    n = len(times)
    h = eng.cast(np.zeros((n, 3)), np.tile([1.0, 0, 0], (n, 1)), times)
    yaw = rate * times
    np.testing.assert_allclose(h.t_hit, 5.0 - 0.5 / np.cos(yaw), atol=1e-5)
    np.testing.assert_allclose(h.normal, np.stack([-np.cos(yaw), -np.sin(yaw), 0 * yaw], axis=1), atol=1e-6)
    assert np.all(h.primitive_id // 2 == 0)
    check_geometry(h, np.zeros((n, 3)), np.tile([1.0, 0, 0], (n, 1)), {1: box}, times=times)


def test_time_scalar_equals_constant_array(name):
    rng = np.random.default_rng(5)
    box = MeshInstance(1, *box_mesh([-1] * 3, [1] * 3), motion=constant_velocity([0, 0, 0], [1.0, 0.5, 0], 0.3))
    sphere = MeshInstance(2, *icosphere(2, 1.0, [0, 0, 3]))
    eng = make_engine(name, [box, sphere])
    o = 8.0 * random_directions(rng, 3000)
    d = unit(rng.normal(scale=1.0, size=o.shape) - o)
    a = eng.cast(o, d, 0.7)
    b = eng.cast(o, d, np.full(len(o), 0.7))
    assert a.hit.sum() > 500
    for field in ("t_hit", "object_id", "primitive_id", "normal", "uv"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    check_geometry(a, o, d, {1: box, 2: sphere}, times=0.7)


def test_moving_object_hidden_behind_static_and_in_front(name):
    box = MeshInstance(2, *box_mesh([-1] * 3, [1] * 3), motion=constant_velocity([0, 0, 0], [0, 10.0, 0]))
    wall = MeshInstance(1, *square([5, 0, 0], [-1, 0, 0], 100.0))
    eng = make_engine(name, [wall, box])
    o = np.tile([-10.0, 0, 0], (3, 1))
    d = np.tile([1.0, 0, 0], (3, 1))
    h = eng.cast(o, d, np.array([0.0, 1.0, -1.0]))  # box in front at t = 0 only
    np.testing.assert_array_equal(h.object_id, [2, 1, 1])
    np.testing.assert_allclose(h.t_hit, [9.0, 15.0, 15.0], atol=1e-5)
    # From behind the wall, the wall comes before the box.
    h = eng.cast([[6.0, 0, 0]], [[-1.0, 0, 0]], 0.0)
    np.testing.assert_array_equal(h.object_id, [1])


# -- edge cases -------------------------------------------------------------------


def test_empty_scene(name):
    for meshes in ([], [MeshInstance(3, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32))]):
        eng = make_engine(name, meshes)
        h = eng.cast(np.zeros((4, 3)), np.tile([0, 0, 1.0], (4, 1)), np.arange(4.0))
        check_hits_shape(h, 4)
        assert np.all(h.object_id == -1)
        assert np.all(np.isposinf(eng.cast_raw(np.zeros((4, 3)), np.tile([0, 0, 1.0], (4, 1)))))
    box = MeshInstance(1, *box_mesh([-1] * 3, [1] * 3), motion=constant_velocity([5, 0, 0], [0, 0, 0]))
    only_moving = make_engine(name, [box])
    h = only_moving.cast(np.zeros((1, 3)), [[1.0, 0, 0]])
    np.testing.assert_allclose(h.t_hit, [4.0], atol=1e-6)
    assert np.isposinf(only_moving.cast_raw(np.zeros((1, 3)), [[1.0, 0, 0]])[0])


def test_zero_rays(name):
    box = MeshInstance(1, *box_mesh([-1] * 3, [1] * 3), motion=constant_velocity([5, 0, 0], [0, 0, 0]))
    eng = make_engine(name, [box, MeshInstance(2, *square([0, 0, 0], [0, 0, 1], 1.0))])
    for time in (0.0, np.zeros(0)):
        h = eng.cast(np.zeros((0, 3)), np.zeros((0, 3)), time)
        check_hits_shape(h, 0)
    assert eng.cast_raw(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)


def test_coherent_modes_agree(name):
    v, f = grid_mesh(40, 40, 20.0, 20.0, height=lambda x, y: 0.3 * np.sin(x) * np.cos(y))
    ground = MeshInstance(1, v, f)
    az, el = np.meshgrid(np.linspace(-np.pi, np.pi, 360), np.radians(np.linspace(-30, -2, 16)), indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    o = np.tile([0.0, 0.0, 2.0], (len(d), 1))
    results = [make_engine(name, [ground], coherent=c).cast(o, d) for c in (True, False, "auto")]
    for other in results[1:]:
        # Mitsuba's Embree 3 is not watertight and its coherent and single-ray
        # kernels leak through different edges, so a ray exactly on a grid
        # line (azimuth -pi here) may hit in one mode and miss in the other.
        same = other.object_id == results[0].object_id
        assert same.mean() >= 0.999
        np.testing.assert_allclose(other.t_hit[same], results[0].t_hit[same], rtol=1e-6)


def test_rays_from_one_point_as_a_broadcast_are_the_rays_in_full(name):
    # a camera's rays start at one point: np.broadcast_to(origin, (N, 3)) stays one point (check_rays, no N
    # copies) and every engine gives the same hits, bit for bit, as for N copies of it, moving instances included;
    # so do directions in Fortran order
    from railcert.sensors.engines.base import check_rays, shared_origin

    rng = np.random.default_rng(8)
    box = MeshInstance(5, *box_mesh([-1] * 3, [1] * 3), motion=constant_velocity([6.0, 0, 0], [0, 1.5, 0], 0.2))
    sphere = MeshInstance(2, *icosphere(2, 1.5, [0, 4.0, 0]))
    ground = MeshInstance(3, *square([0, 0, -2.0], [0, 0, 1], 30.0))
    eng = make_engine(name, [box, sphere, ground])
    origin = np.array([0.1, -0.2, 0.3], dtype=np.float32)
    d = random_directions(rng, 5000).astype(np.float32)
    shared = np.broadcast_to(origin, d.shape)
    o, _ = check_rays(shared, d)
    assert o.strides[0] == 0 and shared_origin(o).tolist() == origin.tolist()
    assert shared_origin(np.tile(origin, (len(d), 1))) is None and shared_origin(shared[:1]) is None
    for times in (0.4, np.linspace(0.0, 2.0, len(d))):
        full = eng.cast(np.tile(origin, (len(d), 1)), d, times)
        one = eng.cast(shared, d, times)
        assert full.hit.sum() > 1000 and set(full.object_id.tolist()) >= {5, 2, 3}
        for field in ("t_hit", "object_id", "primitive_id", "normal", "uv"):
            assert getattr(one, field).tobytes() == getattr(full, field).tobytes(), field
    assert eng.cast_raw(shared, d).tobytes() == eng.cast_raw(np.tile(origin, (len(d), 1)), d).tobytes()
    # directions whose components are contiguous (Fortran order) stay so (no interleaving copy), same hits
    columns = np.asfortranarray(d)
    assert check_rays(shared, columns)[1] is columns
    for origins in (shared, np.asfortranarray(np.tile(origin, (len(d), 1)))):
        hits = eng.cast(origins, columns, 0.4)
        assert hits.t_hit.tobytes() == eng.cast(np.tile(origin, (len(d), 1)), d, 0.4).t_hit.tobytes()
        assert hits.normal.tobytes() == eng.cast(np.tile(origin, (len(d), 1)), d, 0.4).normal.tobytes()


def test_engine_satisfies_protocol_and_accepts_float64_and_lists(name):
    eng = make_engine(name, [MeshInstance(1, *square([0, 0, 0], [0, 0, 1], 1.0))])
    assert isinstance(eng, Engine) and eng.name == name
    h = eng.cast([[0.1, 0.2, 1.0]], [[0.0, 0.0, -1.0]], 0)
    np.testing.assert_allclose(h.t_hit, [1.0], atol=1e-6)
    # Directions a float32 rounding away from unit length are accepted.
    d = unit(np.random.default_rng(6).normal(size=(100, 3))).astype(np.float32)
    eng.cast(np.zeros((100, 3)), d)


# -- input errors --------------------------------------------------------------------


def test_bad_rays_and_times_raise(name):
    eng = make_engine(name, [MeshInstance(1, *square([0, 0, 0], [0, 0, 1], 1.0))])
    with pytest.raises(RayInputError, match=r"unit vectors.*directions\[1\]"):
        eng.cast(np.zeros((2, 3)), [[0, 0, 1.0], [0, 0, 2.0]])
    with pytest.raises(RayInputError, match=r"unit vectors"):
        eng.cast(np.zeros((1, 3)), [[np.nan, 0, 1.0]])
    with pytest.raises(RayInputError, match=r"origins must be finite"):
        eng.cast([[0, np.inf, 0]], [[0, 0, 1.0]])
    with pytest.raises(RayInputError, match=r"shape \(N, 3\)"):
        eng.cast(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(RayInputError, match=r"shape of origins"):
        eng.cast(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(RayInputError, match=r"time must be a float or have shape \(2,\)"):
        eng.cast(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), np.zeros(3))


def test_bad_motion_raises(name):
    def wrong_shape(t):
        return np.eye(4)

    def scaled(t):
        return np.tile(np.diag([2.0, 2.0, 2.0, 1.0]), (len(t), 1, 1))

    for motion, pattern in ((wrong_shape, r"MeshInstance 5: motion.*must return shape \(1, 4, 4\)"),
                            (scaled, r"MeshInstance 5: motion must return rigid poses")):
        eng = make_engine(name, [MeshInstance(5, *box_mesh([-1] * 3, [1] * 3), motion=motion)])
        with pytest.raises(RayInputError, match=pattern):
            eng.cast(np.zeros((1, 3)), [[1.0, 0, 0]])


def test_engine_and_mesh_errors():
    with pytest.raises(EngineError, match=r"unknown engine 'embree'; allowed: 'blender', 'mitsuba', 'open3d'"):
        make_engine("embree", [])
    with pytest.raises(EngineError, match=r"unknown engine 'embree'"):
        engines.engine_status("embree")
    v, f = box_mesh([0] * 3, [1] * 3)
    with pytest.raises(EngineError, match=r"duplicated: \[3\]"):
        make_engine("open3d", [MeshInstance(3, v, f), MeshInstance(3, v, f)])
    with pytest.raises(EngineError, match=r"unknown option\(s\) 'variant' for engine 'open3d'; allowed"):
        make_engine("open3d", [], variant="llvm_ad_rgb")
    with pytest.raises(RayInputError, match=r"object_id must be an int >= 0, got -1|must be in \[0"):
        MeshInstance(-1, v, f)
    with pytest.raises(RayInputError, match=r"face indices must lie in \[0, 7\], got \[0, 8\]"):
        MeshInstance(1, v, np.array([[0, 1, 8]]))
    with pytest.raises(RayInputError, match=r"vertices must have shape \(V, 3\)"):
        MeshInstance(1, v[:, :2], f)
    with pytest.raises(EngineError, match=r"coherent must be one of"):
        make_engine("open3d", [], coherent="yes")


def test_default_engine_and_fallback_message(monkeypatch, caplog):
    assert default_engine_name() in available_engines()
    assert available_engines()[0] == default_engine_name()
    real = engines.engine_status

    def no_mitsuba(name):
        if name == "mitsuba":
            return False, "mitsuba needs libLLVM 19 (test)"
        return real(name)

    monkeypatch.setattr(engines, "engine_status", no_mitsuba)
    default_engine_name.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="railcert.sensors.engines"):
            assert default_engine_name() == "open3d"
            assert default_engine_name() == "open3d"  # said once, not per call
        records = [r for r in caplog.records if r.name == "railcert.sensors.engines"]
        assert len(records) == 1
        message = records[0].getMessage()
        assert "\n" not in message and "open3d" in message and "libLLVM 19" in message
    finally:
        default_engine_name.cache_clear()
