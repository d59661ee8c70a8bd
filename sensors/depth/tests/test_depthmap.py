"""Ground-truth depth maps (thesis §6.3.7 mode 4) against analytic geometry on both engines."""

from __future__ import annotations

import math

import numpy as np
import pytest

import railcert.sensors.engines as engines
from railcert.harness.frames import (OPTICAL_FROM_BODY, invert_pose, pose_matrix, rotation_rpy, transform_directions,
                            transform_points)
from railcert.sensors.depth.depthmap import (DepthMap, camera_intrinsics, read_npz, read_pfm, read_png16, render_depth_map,
                                    write_npz, write_pfm, write_png16)
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh, grid_mesh, sensor_test_engines

#: A camera pose that is neither level nor at the origin, so frame mix-ups show.
CAMERA_POSE = pose_matrix(rotation_rpy(0.1, 0.2, -0.3), [1.0, 2.0, 3.0])


@pytest.fixture(params=sensor_test_engines())
def engine_name(request) -> str:
    ok, reason = engines.engine_status(request.param)
    if not ok:
        pytest.fail(f"{request.param} not usable here: {reason} (a declared dependency)")
    return request.param


def tilted_plane(distance_m=10.0, yaw_deg=30.0, pitch_deg=15.0, size_m=400.0, cells=1):
    """A big square plane in the camera's body frame through (distance, 0, 0), tilted; returns mesh and plane.

    Returns ``(vertices_body, faces, normal_body, offset)`` with ``normal . p = offset`` on the plane.
    """
    vertices, faces = grid_mesh(cells, cells, size_m, size_m)  # z = 0 plane, normal +z
    # Turn +z toward -x (facing the camera), then tilt; place through (distance, 0, 0).
    rotation = rotation_rpy(0.0, 0.0, math.radians(yaw_deg)) @ rotation_rpy(0.0, math.radians(pitch_deg), 0.0) \
        @ rotation_rpy(0.0, -math.pi / 2, 0.0)
    vertices = vertices @ rotation.T + [distance_m, 0.0, 0.0]
    normal = rotation @ [0.0, 0.0, 1.0]
    return vertices, faces, normal, float(normal @ [distance_m, 0.0, 0.0])


def body_rays(width, height, fov_h_deg):
    """Independent ray derivation in the body frame: (1, -(u - cx)/f, -(v - cy)/f), square pixels."""
    f = 0.5 * width / math.tan(math.radians(fov_h_deg) / 2)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([np.ones(u.shape), -(u - (width - 1) / 2) / f, -(v - (height - 1) / 2) / f], axis=-1)
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def test_intrinsics_are_opencv_pixel_centre():
    K = camera_intrinsics(640, 480, 90.0)
    assert K[0, 0] == pytest.approx(320.0) and K[1, 1] == pytest.approx(320.0)  # square pixels
    assert (K[0, 2], K[1, 2]) == (319.5, 239.5)
    K2 = camera_intrinsics(640, 480, 90.0, 60.0)
    assert K2[1, 1] == pytest.approx(240.0 / math.tan(math.radians(30.0)))


def test_tilted_plane_gives_analytic_depth(engine_name):
    vertices_b, faces, normal_b, offset = tilted_plane()
    engine = make_engine(engine_name, [MeshInstance(3, transform_points(CAMERA_POSE, vertices_b), faces)])
    width, height, fov = 160, 120, 70.0
    dm = render_depth_map(engine, CAMERA_POSE, width_px=width, height_px=height, fov_h_deg=fov)
    assert dm.depth_m.shape == (height, width) and dm.depth_m.dtype == np.float32
    assert dm.range_m.dtype == np.float32 and dm.object_id.dtype == np.int32
    assert dm.normal_world.shape == (height, width, 3) and dm.normal_world.dtype == np.float32
    assert np.all(dm.object_id == 3)
    # Analytic: in the optical frame the pixel's point is z (x', y', 1); plane n_opt . p = offset.
    K = dm.intrinsics
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    ray_opt = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1)
    normal_opt = OPTICAL_FROM_BODY @ normal_b
    depth = offset / (ray_opt @ normal_opt)
    np.testing.assert_allclose(dm.depth_m, depth, rtol=1e-4)
    np.testing.assert_allclose(dm.range_m, depth * np.linalg.norm(ray_opt, axis=-1), rtol=1e-4)
    # The normal faces the camera (plane normal is -x-ish in the body frame).
    normal_world = CAMERA_POSE[:3, :3] @ normal_b
    np.testing.assert_allclose(dm.normal_world, np.broadcast_to(normal_world, dm.normal_world.shape), atol=1e-5)


def test_box_gives_its_id_and_misses_are_inf(engine_name):
    lo, hi = np.array([6.0, -0.5, -0.5]), np.array([7.0, 0.5, 0.5])
    vertices, faces = box_mesh(lo, hi)
    engine = make_engine(engine_name, [MeshInstance(7, transform_points(CAMERA_POSE, vertices), faces)])
    dm = render_depth_map(engine, CAMERA_POSE, width_px=101, height_px=101, fov_h_deg=40.0)
    assert dm.object_id[50, 50] == 7
    assert dm.depth_m[50, 50] == pytest.approx(6.0, rel=1e-5)  # front face, perpendicular to the axis
    assert dm.object_id[0, 0] == -1 and dm.depth_m[0, 0] == np.inf and dm.range_m[0, 0] == np.inf
    assert np.all(dm.normal_world[0, 0] == 0.0)
    # Box front face subtends atan(0.5/6) either side: count the pixels the pinhole model predicts.
    f = dm.intrinsics[0, 0]
    half = 0.5 / 6.0 * f
    cols = np.abs(np.arange(101) - 50) <= half
    expected = np.outer(cols, cols)
    assert np.array_equal(dm.hit, expected)
    np.testing.assert_allclose(dm.depth_m[expected], 6.0, rtol=1e-5)


def test_max_distance_cuts_off_and_scales_png(engine_name, tmp_path):
    vertices_b, faces, _, _ = tilted_plane(distance_m=10.0, yaw_deg=0.0, pitch_deg=0.0)
    engine = make_engine(engine_name, [MeshInstance(0, transform_points(CAMERA_POSE, vertices_b), faces)])
    dm = render_depth_map(engine, CAMERA_POSE, width_px=64, height_px=64, fov_h_deg=90.0, max_distance_m=12.0)
    far = dm.range_m == np.inf
    assert far.any() and (~far).any()  # the corners (range 10 sqrt(3) ~ 17 m) are cut off
    assert np.all(dm.object_id[far] == -1) and np.all(dm.depth_m[far] == np.inf)
    assert np.all(dm.range_m[~far] <= 12.0)
    values = dm.depth16()
    assert values.dtype == np.uint16 and np.all(values[far] == 0)
    np.testing.assert_array_equal(values[~far], np.round(65535 * dm.depth_m[~far].astype(np.float64) / 12.0))
    path = write_png16(dm, tmp_path / "depth.png")
    np.testing.assert_array_equal(read_png16(path), values)
    depth = read_png16(path, max_distance_m=12.0)
    np.testing.assert_allclose(depth[~far], dm.depth_m[~far], atol=12.0 / 65535)
    assert np.all(depth[far] == np.inf)


def test_intrinsics_reproject_world_points_to_their_pixels(engine_name):
    """Round trip: hit points from range and independently derived rays project back through K."""
    vertices_b, faces, _, _ = tilted_plane(distance_m=8.0, yaw_deg=-25.0, pitch_deg=20.0)
    box_v, box_f = box_mesh([5.0, -1.0, -0.8], [5.5, 0.3, 0.4])
    meshes = [MeshInstance(0, transform_points(CAMERA_POSE, vertices_b), faces),
              MeshInstance(1, transform_points(CAMERA_POSE, box_v), box_f)]
    engine = make_engine(engine_name, meshes)
    width, height, fov = 120, 90, 80.0
    dm = render_depth_map(engine, CAMERA_POSE, width_px=width, height_px=height, fov_h_deg=fov)
    rng = np.random.default_rng(5)
    v = rng.integers(0, height, 300)
    u = rng.integers(0, width, 300)
    assert dm.hit[v, u].all() and {0, 1} <= set(dm.object_id[v, u].tolist())
    rays_world = transform_directions(CAMERA_POSE, body_rays(width, height, fov)[v, u])
    points_world = CAMERA_POSE[:3, 3] + dm.range_m[v, u, None].astype(np.float64) * rays_world
    # OpenCV projection: world -> body -> optical -> K.
    points_opt = transform_points(invert_pose(CAMERA_POSE), points_world) @ OPTICAL_FROM_BODY.T
    pixels = points_opt @ dm.intrinsics.T
    pixels = pixels[:, :2] / pixels[:, 2:]
    np.testing.assert_allclose(pixels, np.stack([u, v], axis=1), atol=1e-3)
    np.testing.assert_allclose(points_opt[:, 2], dm.depth_m[v, u], rtol=1e-5)
    # ...and back: K^-1 (u, v, 1) * depth is the same world point.
    back_opt = np.linalg.solve(dm.intrinsics, np.stack([u, v, np.ones(len(u))])).T * dm.depth_m[v, u, None]
    back_world = transform_points(CAMERA_POSE, back_opt @ OPTICAL_FROM_BODY)
    np.testing.assert_allclose(back_world, points_world, atol=1e-4)


def test_moving_object_is_posed_at_time_s(engine_name):
    vertices, faces = box_mesh([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])

    def motion(times):
        return pose_matrix(np.eye(3), np.stack([10.0 + 2.0 * times, 0 * times, 0 * times], axis=-1))

    engine = make_engine(engine_name, [MeshInstance(4, vertices, faces, motion=motion)])
    pose = np.eye(4)
    for t, depth in ((0.0, 9.5), (1.5, 12.5)):
        dm = render_depth_map(engine, pose, width_px=21, height_px=21, fov_h_deg=10.0, time_s=t)
        assert dm.object_id[10, 10] == 4 and dm.depth_m[10, 10] == pytest.approx(depth, rel=1e-5)
        assert dm.time_s == t


def test_npz_and_pfm_round_trips(engine_name, tmp_path):
    vertices_b, faces, _, _ = tilted_plane(distance_m=6.0, size_m=10.0)
    engine = make_engine(engine_name, [MeshInstance(2, transform_points(CAMERA_POSE, vertices_b), faces)])
    dm = render_depth_map(engine, CAMERA_POSE, width_px=33, height_px=17, fov_h_deg=100.0, fov_v_deg=60.0,
                          time_s=0.25, max_distance_m=50.0)
    assert np.isinf(dm.depth_m).any() and np.isfinite(dm.depth_m).any()  # both values survive PFM
    path = write_pfm(dm, tmp_path / "depth.pfm")
    raw = path.read_bytes()
    assert raw.startswith(b"Pf\n33 17\n-1.0\n") and len(raw) == len(b"Pf\n33 17\n-1.0\n") + 33 * 17 * 4
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.shape == (17, 33)
    np.testing.assert_array_equal(back, dm.depth_m)  # bit-exact, inf included
    loaded = read_npz(write_npz(dm, tmp_path / "depth.npz"))
    assert isinstance(loaded, DepthMap) and loaded.time_s == 0.25 and loaded.max_distance_m == 50.0
    for name in ("depth_m", "range_m", "object_id", "normal_world", "intrinsics", "pose_world"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(dm, name))
    assert list(tmp_path.iterdir()) and not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_pfm_reads_big_endian(tmp_path):
    data = np.array([[1.0, np.inf], [-2.5, 3.25]], dtype=np.float32)
    path = tmp_path / "be.pfm"
    path.write_bytes(b"Pf\n2 2\n1.0\n" + data[::-1].astype(">f4").tobytes())
    np.testing.assert_array_equal(read_pfm(path), data)


def test_rejects_bad_inputs():
    engine = make_engine(None, [MeshInstance(0, *box_mesh([1, -1, -1], [2, 1, 1]))])
    with pytest.raises(ValueError, match="rigid"):
        render_depth_map(engine, 2 * np.eye(4), width_px=4, height_px=4, fov_h_deg=60)
    with pytest.raises(ValueError, match="width_px"):
        render_depth_map(engine, np.eye(4), width_px=0, height_px=4, fov_h_deg=60)
    with pytest.raises(ValueError, match="fov_h_deg"):
        render_depth_map(engine, np.eye(4), width_px=4, height_px=4, fov_h_deg=180)
    dm = render_depth_map(engine, np.eye(4), width_px=4, height_px=4, fov_h_deg=60)
    with pytest.raises(ValueError, match="finite positive scale"):
        dm.depth16()


def test_2000x2000_render(engine_name):
    """4 M rays in one cast: a plane, a box and the rest misses; the arrays have the documented sizes."""
    vertices_b, faces, _, _ = tilted_plane(distance_m=20.0, size_m=30.0)
    box_v, box_f = box_mesh([8.0, -1.0, -1.0], [9.0, 1.0, 1.0])
    engine = make_engine(engine_name, [MeshInstance(0, transform_points(CAMERA_POSE, vertices_b), faces),
                                       MeshInstance(1, transform_points(CAMERA_POSE, box_v), box_f)])
    dm = render_depth_map(engine, CAMERA_POSE, width_px=2000, height_px=2000, fov_h_deg=90.0)
    assert dm.depth_m.shape == (2000, 2000)  # the time is measured in benchmarks/bench_sensors.py
    nbytes = sum(a.nbytes for a in (dm.depth_m, dm.range_m, dm.object_id, dm.normal_world))
    assert nbytes == 2000 * 2000 * (4 + 4 + 4 + 12)
    assert dm.object_id[1000, 1000] == 1 and dm.depth_m[1000, 1000] == pytest.approx(8.0, rel=1e-5)
    assert (dm.object_id == 0).any() and (dm.object_id == -1).any()


@pytest.mark.parametrize("world", ["one scene", "kept static scene", "moving box"])
def test_the_mitsuba_depth_map_made_in_dr_jit_is_the_numpy_path_byte_for_byte(world, monkeypatch):
    # issue 15: on the Mitsuba engine the pixel rays are made, cast and turned into depths in one Dr.Jit kernel
    # (FusedTrace.hits); every array is the numpy path's (fused=False), bit for bit, cut-off and misses included
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    # a plane of 512 triangles: the box's 12 beside it are few enough for the plane's scene to be kept
    vertices_b, faces, _, _ = tilted_plane(distance_m=20.0, size_m=30.0, cells=16)
    box_v, box_f = box_mesh([8.0, -1.0, -1.0], [9.0, 1.0, 1.0])
    key = {"geometry_key": "test/plane"} if world == "kept static scene" else {}
    meshes = [MeshInstance(0, transform_points(CAMERA_POSE, vertices_b), faces, **key),
              MeshInstance(1, transform_points(CAMERA_POSE, box_v), box_f)]
    if world == "moving box":
        def motion(times):
            return CAMERA_POSE @ pose_matrix(np.eye(3), np.stack([12.0 + 0 * times, 3.0 - times, 0 * times], axis=-1))

        meshes.append(MeshInstance(2, *box_mesh([-0.5] * 3, [0.5] * 3), motion=motion))
    fused, general = make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)
    if world == "kept static scene":
        assert len(fused._groups) == 2
    for options in (dict(width_px=320, height_px=240, fov_h_deg=90.0, time_s=0.3),
                    dict(width_px=257, height_px=123, fov_h_deg=70.0, fov_v_deg=40.0, max_distance_m=15.0)):
        expected = render_depth_map(general, CAMERA_POSE, **options)
        monkeypatch.setattr(fused, "cast", None)  # not through the numpy rays
        got = render_depth_map(fused, CAMERA_POSE, **options)
        monkeypatch.undo()
        for field in ("depth_m", "range_m", "object_id", "normal_world", "intrinsics", "pose_world"):
            assert getattr(got, field).tobytes() == getattr(expected, field).tobytes(), field
            assert getattr(got, field).shape == getattr(expected, field).shape
        seen = set(np.unique(expected.object_id).tolist())
        assert {-1, 1} <= seen and (world != "moving box" or 2 in seen)
        assert (0 in seen) == ("max_distance_m" not in options)  # the plane at 20 m lies beyond the cut-off
    mitsuba_engine.clear_shared_scenes()
