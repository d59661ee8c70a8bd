"""The time-of-flight camera model (thesis §6.3.3, eq. 6.3; §6.3.7 outputs) against closed forms.

Scenes are real engines over analytic geometry (planes, a box, walls), so every
expected range, amplitude, object id and fold is computed independently of the
model, in float64, from the ray-plane distance ``t = n.(p0 - o) / n.u``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

import railcert.sensors.engines as engines
from railcert.harness.frames import (OPTICAL_FROM_BODY, mount_pose, pose_matrix, rotation_rpy, transform_directions,
                                     transform_points)
from railcert.harness.scene import SceneError
from railcert.sensors.depth.frame import DepthFrame
from railcert.sensors.depth.tof import (
    MODELS,
    OPTION_NAMES,
    SPEED_OF_LIGHT_M_S,
    TofSpec,
    TofSpecError,
    amplitude,
    backfold_eq63,
    max_valid_range_m,
    non_ambiguity_range_m,
    phase_of_range,
    phase_wrap,
    pixel_rays,
    range_from_phase,
    simulate,
    tof_spec,
)
from railcert.sensors.engines import ENGINE_NAMES, MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh, constant_velocity, grid_mesh
from railcert.sensors.lidar.frame import ObjectEntry
from railcert.sensors.lidar.io import read_pcd, write_pcd
from railcert.sensors.lidar.testing import quad_mesh, wall_x
from railcert.sensors.depth.testing import assert_same_frame, numpy_and_fused_frames
from railcert.sensors.range import FrameRequest, SceneOptics, streams

C = SPEED_OF_LIGHT_M_S
R30 = C / (2 * 30e6)  # 4.99654 m: the SR4000's "5 m"
R15 = C / (2 * 15e6)  # 9.99308 m: its "10 m"


@pytest.fixture(params=ENGINE_NAMES)
def engine_name(request) -> str:
    ok, reason = engines.engine_status(request.param)
    if not ok:
        pytest.fail(f"{request.param} not usable here: {reason} (a declared dependency; run .ci/setup)")
    return request.param


def static(pose):
    pose = np.asarray(pose, dtype=np.float64)
    return lambda times: np.repeat(pose[None], len(times), axis=0)


def plane_quad(point, normal, half_m=30.0):
    """A square of side ``2 half_m`` in the plane through ``point`` with unit ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    p = np.asarray(point, dtype=np.float64)
    return quad_mesh([p + half_m * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def world_rays(spec, pose):
    """Pixel rays in the world frame, float64 (H, W, 3), through railcert.harness.frames."""
    rays = pixel_rays(spec).reshape(-1, 3).astype(np.float64)
    return transform_directions(pose, rays).reshape(spec.height_px, spec.width_px, 3)


def run(spec, meshes, pose=np.eye(4), *, reflectivity, name="open3d", rng=0, time_s=0.0, **tables):
    """One frame; ``tables``: the other SceneOptics tables (object_table ...)."""
    engine = make_engine(name, meshes)
    generator = np.random.default_rng(rng) if isinstance(rng, int) else rng
    return simulate(spec, engine, static(pose), scene=SceneOptics(reflectivity_by_object=reflectivity, **tables),
                    request=FrameRequest(start_time_s=time_s, rng=generator))


# ---------------------------------------------------------------------------------------------
# Spec, data sheet, options
# ---------------------------------------------------------------------------------------------


def test_defaults_are_the_sr4000_data_sheet():
    spec = tof_spec()
    assert spec == TofSpec.from_options() == TofSpec()
    assert spec.model == "tof-sr4000" and "tof-sr4000" in MODELS
    assert (spec.width_px, spec.height_px) == (176, 144)
    assert (spec.fov_h_deg, spec.fov_v_deg) == (43.6, 34.6)
    assert spec.modulation_frequency_hz == 30e6
    assert spec.sigma_m == 0.004 and spec.noise and spec.noise_model == "amplitude"
    assert spec.backfolding == "phase" and spec.rate_hz == 54.0
    # c / (2 f_mod): the data sheet's round 5 m and 10 m
    assert spec.non_ambiguity_range_m == pytest.approx(4.996541, abs=1e-6)
    assert spec.non_ambiguity_range_m == pytest.approx(5.0, rel=1e-3)
    assert non_ambiguity_range_m(15e6) == pytest.approx(9.993082, abs=1e-6)
    assert spec.scan_distance_m == pytest.approx(2 * R30)
    # pinhole focal lengths so that the outer pixel edges span the field of view
    fx, fy = spec.focal_length_px
    assert fx == pytest.approx(220.0157, abs=1e-4) and fy == pytest.approx(231.1654, abs=1e-4)
    k = spec.camera_matrix
    assert k[0, 2] == 87.5 and k[1, 2] == 71.5
    # amplitude threshold: a 10 % target facing the camera drops out at 4 m, inside the 5 m range
    assert spec.amplitude_threshold == pytest.approx(0.10 / 16)
    assert max_valid_range_m(spec, 0.10) == pytest.approx(4.0)
    assert max_valid_range_m(spec, 1.0) == pytest.approx(math.sqrt(160))


def test_15_mhz_variant_takes_its_own_repeatability():
    spec = tof_spec(modulation_frequency_hz=15e6)
    assert spec.sigma_m == 0.006
    assert spec.non_ambiguity_range_m == pytest.approx(R15)
    assert spec.scan_distance_m == pytest.approx(2 * R15)  # ~20 m: BlenSor's default scan distance
    assert tof_spec(modulation_frequency_hz=15e6, sigma_m=0.01).sigma_m == 0.01
    assert tof_spec(modulation_frequency_hz=20e6).sigma_m == 0.004  # not a variant: the default's
    variants = {v.modulation_frequency_hz: v for v in MODELS["tof-sr4000"].variants}
    assert variants[30e6].absolute_accuracy_m == 0.010 and variants[15e6].absolute_accuracy_m == 0.015


def test_unknown_options_are_rejected_by_name():
    with pytest.raises(TofSpecError) as err:
        TofSpec.from_options({"sigma": 0.01, "max_range_m": 4.0, "noise": False})
    message = str(err.value)
    assert "'max_range_m'" in message and "'sigma'" in message and "sigma_m" in message
    assert set(OPTION_NAMES) >= {"width_px", "height_px", "fov_h_deg", "fov_v_deg", "modulation_frequency_hz",
                                 "sigma_m", "amplitude_threshold", "noise", "rate_hz"}


@pytest.mark.parametrize("options, words", [
    ({"rate_hz": 60.0}, ["rate_hz", "54"]),
    ({"rate_hz": 0.0}, ["rate_hz"]),
    ({"width_px": 0}, ["width_px"]),
    ({"height_px": 14.5}, ["height_px"]),
    ({"fov_h_deg": 0.0}, ["fov_h_deg"]),
    ({"fov_v_deg": 180.0}, ["fov_v_deg"]),
    ({"modulation_frequency_hz": -3.0}, ["modulation_frequency_hz"]),
    ({"sigma_m": -0.001}, ["sigma_m"]),
    ({"amplitude_threshold": float("nan")}, ["amplitude_threshold"]),
    ({"noise": "yes"}, ["noise"]),
    ({"noise_model": "poisson"}, ["noise_model", "amplitude"]),
    ({"backfolding": "mod"}, ["backfolding", "eq6.3"]),
    ({"max_distance_m": 0.0}, ["max_distance_m"]),
    ({"model": "tof-sr3000"}, ["model", "tof-sr4000"]),
])
def test_bad_values_are_rejected_with_the_field(options, words):
    with pytest.raises(TofSpecError) as err:
        TofSpec.from_options(options)
    for word in words:
        assert word in str(err.value)


def test_replace_validates_again():
    with pytest.raises(TofSpecError, match="sigma_m"):
        tof_spec().replace(sigma_m=-1.0)


# ---------------------------------------------------------------------------------------------
# Pixel rays
# ---------------------------------------------------------------------------------------------


def test_pixel_rays_are_a_pinhole_looking_along_x():
    spec = tof_spec()
    rays = pixel_rays(spec).astype(np.float64)
    assert rays.shape == (144, 176, 3) and rays.dtype == np.float64
    assert not pixel_rays(spec).flags.writeable
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-6)
    assert np.all(rays[..., 0] > 0)  # REP 103: the camera looks along +x
    assert np.all(rays[0, :, 2] > 0) and np.all(rays[-1, :, 2] < 0)  # row 0 is the top
    assert np.all(rays[:, 0, 1] > 0) and np.all(rays[:, -1, 1] < 0)  # column 0 is the left
    # optical frame: x / z and y / z on the pixel grid, (u + 0.5 - W/2) / fx and (v + 0.5 - H/2) / fy
    optical = rays @ OPTICAL_FROM_BODY.T
    fx, fy = spec.focal_length_px
    u = np.arange(176) + 0.5 - 88
    v = np.arange(144) + 0.5 - 72
    np.testing.assert_allclose(optical[..., 0] / optical[..., 2], np.broadcast_to(u / fx, (144, 176)), atol=1e-6)
    np.testing.assert_allclose(optical[..., 1] / optical[..., 2], np.broadcast_to(v[:, None] / fy, (144, 176)),
                               atol=1e-6)
    # the outer pixel centres lie half a pixel inside the data sheet's field of view
    yaw_left = math.degrees(math.atan2(rays[72, 0, 1], rays[72, 0, 0]) - math.atan2(rays[72, -1, 1], rays[72, -1, 0]))
    assert yaw_left == pytest.approx(2 * math.degrees(math.atan(87.5 / fx)), abs=1e-4)
    assert 2 * math.degrees(math.atan(88 / fx)) == pytest.approx(43.6)
    pitch = math.degrees(math.asin(rays[0, 88, 2]) - math.asin(rays[-1, 88, 2]))
    assert pitch == pytest.approx(2 * math.degrees(math.atan(71.5 / fy)), abs=1e-4)


# ---------------------------------------------------------------------------------------------
# Geometry: a plane at a known angle, a box in front of a wall, the mount pose
# ---------------------------------------------------------------------------------------------

POSE = pose_matrix(rotation_rpy(0.05, -0.08, 0.3), [1.0, -0.5, 1.2])
# a plane 2.4 m ahead of the camera, turned 30 deg and tilted 15 deg against its optical axis
PLANE_NORMAL = transform_directions(POSE, rotation_rpy(0.0, math.radians(15), math.radians(30))[:, 0][None])[0]
PLANE_POINT = POSE[:3, 3] + 2.4 * POSE[:3, 0]


def plane_truth(spec, pose=POSE, point=PLANE_POINT, normal=PLANE_NORMAL):
    """Analytic range and |cos(incidence)| of every pixel ray on the plane."""
    u = world_rays(spec, pose)
    denom = u @ normal
    t = (normal @ (point - pose[:3, 3])) / denom
    return t, np.abs(denom)


def test_plane_ranges_and_amplitudes_are_analytic(engine_name):
    spec = tof_spec(noise=False, amplitude_threshold=0.0)
    frame = run(spec, [MeshInstance(0, *plane_quad(PLANE_POINT, PLANE_NORMAL))], POSE, reflectivity=[0.6],
                name=engine_name)
    assert isinstance(frame, DepthFrame) and frame.shape == (144, 176)
    t, cos = plane_truth(spec)
    assert 1.5 < t.min() and t.max() < 4.9  # no fold: inside the 30 MHz non-ambiguity range
    assert frame.valid.all() and np.all(frame.object_id == 0)
    np.testing.assert_allclose(frame.range_clean_m, t, atol=3e-4)
    np.testing.assert_allclose(frame.range_m, t, atol=3e-4)
    np.testing.assert_allclose(frame.intensity, 0.6 * cos / t**2, rtol=2e-4)
    np.testing.assert_array_equal(frame.extras["wraps"], 0)
    np.testing.assert_array_equal(frame.header.pose_world, POSE[None])
    assert frame.sensor_model == "tof-sr4000" and frame.max_distance_m == pytest.approx(2 * R30)
    # the points lie on the plane in the world frame
    world = frame.points_world(noisy=False)
    np.testing.assert_allclose((world - PLANE_POINT) @ PLANE_NORMAL, 0.0, atol=3e-4)


def test_constant_noise_has_the_data_sheet_sigma():
    spec = tof_spec(noise_model="constant", amplitude_threshold=0.0)  # noise on, sigma 4 mm
    engine = make_engine("open3d", [MeshInstance(0, *plane_quad(PLANE_POINT, PLANE_NORMAL))])
    frame = simulate(spec, engine, static(POSE), scene=SceneOptics(reflectivity_by_object=[0.6]),
                     request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(20121)))
    t, _ = plane_truth(spec)
    assert frame.valid.all()
    residual = (frame.range_m.astype(np.float64) - frame.range_clean_m).ravel()
    n = residual.size
    sigma = 0.004
    assert abs(residual.mean()) < 4 * sigma / math.sqrt(n)
    chi2 = (n - 1) * residual.var(ddof=1) / sigma**2
    assert stats.chi2.ppf(0.0005, n - 1) < chi2 < stats.chi2.ppf(0.9995, n - 1)
    assert stats.kstest(residual / sigma, "norm").pvalue > 1e-3
    np.testing.assert_array_equal(frame.extras["sigma_m"], np.float32(sigma))
    # the noise sits on the clean, analytic range
    np.testing.assert_allclose(frame.range_clean_m, t, atol=3e-4)
    # the same seed gives the same bytes, another seed other noise
    again = simulate(spec, engine, static(POSE), scene=SceneOptics(reflectivity_by_object=[0.6]),
                     request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(20121)))
    assert again.range_m.tobytes() == frame.range_m.tobytes()
    other = simulate(spec, engine, static(POSE), scene=SceneOptics(reflectivity_by_object=[0.6]),
                     request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(7)))
    assert not np.array_equal(other.range_m, frame.range_m)


def test_amplitude_noise_grows_as_the_signal_falls():
    spec = tof_spec(noise_model="amplitude", reference_amplitude=0.25, amplitude_threshold=0.0)
    frame = run(spec, [MeshInstance(0, *plane_quad(PLANE_POINT, PLANE_NORMAL))], POSE, reflectivity=[0.3],
                rng=np.random.default_rng(99))
    t, cos = plane_truth(spec)
    amp = 0.3 * cos / t**2
    expected_sigma = 0.004 * np.sqrt(0.25 / amp)  # shot noise: sigma ~ 1 / sqrt(A), 4 mm at A = 0.25
    np.testing.assert_allclose(frame.extras["sigma_m"], expected_sigma, rtol=5e-4)
    assert expected_sigma.max() / expected_sigma.min() > 1.3  # the tilted plane spans a range of amplitudes
    z = ((frame.range_m.astype(np.float64) - frame.range_clean_m) / expected_sigma).ravel()
    assert abs(z.mean()) < 4 / math.sqrt(z.size)
    chi2 = (z.size - 1) * z.var(ddof=1)
    assert stats.chi2.ppf(0.0005, z.size - 1) < chi2 < stats.chi2.ppf(0.9995, z.size - 1)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # the constant model's residuals, divided by this sigma, would not be standard normal
    flat = run(spec.replace(noise_model="constant"), [MeshInstance(0, *plane_quad(PLANE_POINT, PLANE_NORMAL))], POSE,
               reflectivity=[0.3], rng=np.random.default_rng(99))
    z_flat = ((flat.range_m.astype(np.float64) - flat.range_clean_m) / expected_sigma).ravel()
    assert stats.kstest(z_flat, "norm").pvalue < 1e-6


def test_box_in_front_of_a_wall_carries_its_object_id(engine_name):
    wall = MeshInstance(3, *wall_x(4.0, 10.0, -10.0, 10.0))
    box_lo, box_hi = np.array([2.0, -0.3, -0.25]), np.array([2.5, 0.3, 0.35])
    box = MeshInstance(7, *box_mesh(box_lo, box_hi))
    reflectivity = np.zeros(8)
    reflectivity[3], reflectivity[7] = 0.8, 0.5
    table = [ObjectEntry(3, "wall", "wall", "building"), ObjectEntry(7, "box", "box", "obstacle")]
    spec = tof_spec(noise=False)
    frame = run(spec, [wall, box], reflectivity=reflectivity, name=engine_name, object_table=table)
    u = world_rays(spec, np.eye(4))
    # where each ray crosses the box's front face x = 2
    y, z = 2.0 * u[..., 1] / u[..., 0], 2.0 * u[..., 2] / u[..., 0]
    margin = np.minimum.reduce([np.abs(y - box_lo[1]), np.abs(y - box_hi[1]), np.abs(z - box_lo[2]),
                                np.abs(z - box_hi[2])])
    on_box = (y > box_lo[1]) & (y < box_hi[1]) & (z > box_lo[2]) & (z < box_hi[2])
    clear = margin > 2e-3
    assert (on_box & clear).sum() > 500 and (~on_box & clear).sum() > 10000
    np.testing.assert_array_equal(frame.object_id[on_box & clear], 7)
    np.testing.assert_array_equal(frame.object_id[~on_box & clear], 3)
    np.testing.assert_allclose(frame.range_m[on_box & clear], (2.0 / u[..., 0])[on_box & clear], atol=2e-4)
    np.testing.assert_allclose(frame.range_m[~on_box & clear], (4.0 / u[..., 0])[~on_box & clear], atol=2e-4)
    assert frame.valid.all()
    assert [e.name for e in frame.object_table] == ["wall", "box"]


def test_the_mount_pose_points_the_camera_along_its_x_axis():
    # turned 90 deg left (REP 103 yaw) and pitched 10 deg down: the camera looks along world +y, at a
    # wall y = 3, its optical axis meeting the wall 3 tan(10 deg) below the mount height
    pose = mount_pose(x_m=0.5, z_m=1.0, pitch_deg=10.0, yaw_deg=90.0)
    ahead = MeshInstance(0, *plane_quad([0.0, 3.0, 0.0], [0.0, -1.0, 0.0]))
    behind = MeshInstance(1, *plane_quad([0.0, -3.0, 0.0], [0.0, 1.0, 0.0]))
    forward = MeshInstance(2, *plane_quad([4.0, 0.0, 0.0], [-1.0, 0.0, 0.0], half_m=2.5))
    frame = run(tof_spec(noise=False), [ahead, behind, forward], pose, reflectivity=[0.9, 0.9, 0.9])
    np.testing.assert_array_equal(frame.object_id, 0)
    centre = frame.range_m[71:73, 87:89]
    assert np.all(np.abs(centre - 3.0 / math.cos(math.radians(10.0))) < 0.01)
    hit = frame.points_world(noisy=False)
    np.testing.assert_allclose(hit[:, 1], 3.0, atol=2e-4)
    assert np.median(hit[:, 2]) == pytest.approx(1.0 - 3.0 * math.tan(math.radians(10.0)), abs=0.02)


def test_moving_objects_are_placed_at_the_frame_time():
    # a box driving toward the camera at 1 m/s along -x: 3.0 m away at t = 0, 2.0 m at t = 1
    box = MeshInstance(0, *box_mesh([0.0, -0.5, -0.5], [0.5, 0.5, 0.5]), motion=constant_velocity([3.0, 0, 0], [-1.0, 0, 0]))
    engine = make_engine("open3d", [box])
    spec = tof_spec(noise=False)
    for time_s, expected in ((0.0, 3.0), (1.0, 2.0)):
        frame = simulate(spec, engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.9]),
                         request=FrameRequest(start_time_s=time_s, rng=None))
        assert frame.start_time_s == time_s
        assert frame.range_m[71:73, 87:89] == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize("world", ["one scene", "kept static scene", "moving box"])
def test_the_mitsuba_frame_made_in_dr_jit_is_the_numpy_path_byte_for_byte(world, monkeypatch):
    # issue 15: on the Mitsuba engine the pixel rays, the cast, amplitude, validity, noise and back-folding are
    # one Dr.Jit kernel; every array of the frame is the numpy path's (fused=False), bit for bit, misses,
    # dark pixels, pixels beyond the scanning distance and pixels folded up to five times included
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    # in the camera's frame: walls of 512 triangles at 7 m (folds once at 30 MHz) and 26 m (five times: 5 R is not
    # a float32), a dark box and a bright one in front of them, sky above; all turned (no normal along an axis)
    wall_v, wall_f = grid_mesh(16, 16, 12.0, 3.0)  # z = 0, normal +z: turned to face the camera
    facing = wall_v @ rotation_rpy(0.0, -math.pi / 2, 0.0).T
    scene_pose = pose_matrix(rotation_rpy(0.3, -0.2, 0.5), [1.0, -2.0, 0.5])
    key = {"geometry_key": "test/walls"} if world == "kept static scene" else {}
    meshes = [MeshInstance(0, transform_points(scene_pose, facing + [7.0, 2.0, 0.5]), wall_f, **key),
              MeshInstance(4, transform_points(scene_pose, 3.0 * facing + [26.0, -6.0, 1.5]), wall_f, **key),
              MeshInstance(1, transform_points(scene_pose, box_mesh([2.0, -1.2, -0.6], [2.4, -0.4, 0.2])[0]),
                           box_mesh([0.0] * 3, [1.0] * 3)[1]),
              MeshInstance(2, transform_points(scene_pose, box_mesh([3.0, 0.3, -0.4], [3.3, 0.9, 0.4])[0]),
                           box_mesh([0.0] * 3, [1.0] * 3)[1])]
    if world == "moving box":
        meshes.append(MeshInstance(3, *box_mesh([-0.2] * 3, [0.2] * 3), motion=lambda times: scene_pose @ pose_matrix(
            rotation_rpy(0.4, 0.3, 0.2), np.stack([1.5 + 0 * times, 0.5 * times - 0.2, 0 * times], axis=-1))))
    reflectivity = [0.9, 0.02, 0.7, 0.5, 0.95]
    fused, general = make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)
    if world == "kept static scene":
        assert len(fused._groups) == 2
    pose = scene_pose @ pose_matrix(rotation_rpy(0.02, 0.05, -0.04), [0.1, 0.2, 0.3])
    cases = ((pose, {}), (np.eye(4), dict(noise_model="constant", backfolding="eq6.3")),
             (pose, dict(amplitude_threshold=0.0, max_distance_m=30.0)),
             (pose, dict(backfolding="none", max_distance_m=6.0)),
             (pose, dict(noise=False, modulation_frequency_hz=15e6)))
    most_wraps = []
    for pose_now, options in cases:
        spec = tof_spec(**options)
        expected, got = numpy_and_fused_frames(lambda engine: simulate(
            spec, engine, static(pose_now), scene=SceneOptics(reflectivity_by_object=reflectivity),
            request=FrameRequest(start_time_s=0.4, rng=np.random.default_rng(5))), general, fused, monkeypatch)
        assert_same_frame(got, expected)
        assert sorted(got.extras) == ["sigma_m", "wraps"]
        if pose_now is pose:
            seen = set(np.unique(expected.object_id).tolist())
            assert {-1, 0, 1, 2, 4} <= seen and (world != "moving box" or 3 in seen)
        if not options:  # dark or far pixels, and shown ones
            assert (~expected.valid & (expected.object_id >= 0)).any() and expected.valid.any()
        most_wraps.append(int(expected.extras["wraps"].max()))
    assert most_wraps == [1, 1, 5, 0, 0]
    mitsuba_engine.clear_shared_scenes()


def test_replayed_frames_read_the_current_frame_and_engine(monkeypatch):
    # on a static scene the kernel runs under dr.freeze: each replay must trace the engine it is given (two
    # cases' engines: the same kept walls, their own box at two places) and read the frame's own pose, noise
    # key, spec constants and scene table; with a moving box the kernel is traced, neither recorded nor replayed
    import drjit as dr  # heavy: only this test looks at the recordings

    from railcert.sensors.depth import tof
    from railcert.sensors.engines import mitsuba_engine

    mitsuba_engine.clear_shared_scenes()
    wall_v, wall_f = grid_mesh(32, 32, 12.0, 6.0)
    wall = MeshInstance(0, wall_v @ rotation_rpy(0.0, -math.pi / 2, 0.0).T + [7.0, 0.0, 1.0], wall_f,
                        geometry_key="test/tof-wall")
    boxes = {"box at 3 m": MeshInstance(1, *box_mesh([3.0, -1.0, 0.0], [3.4, -0.2, 1.2])),
             "box at 4 m": MeshInstance(1, *box_mesh([4.0, 0.2, 0.4], [4.4, 1.0, 1.6]))}
    engines = {name: make_engine("mitsuba", [wall, box]) for name, box in boxes.items()}
    general = {name: make_engine("mitsuba", [wall, box], fused=False) for name, box in boxes.items()}
    assert all(len(engine._groups) == 2 for engine in engines.values())
    replayed = tof._replayed(dr)
    recorded = []
    for round_ in range(3):
        scene = SceneOptics(reflectivity_by_object=[0.8, 0.3 + 0.2 * round_])  # the scene's table is an input too
        for k, name in enumerate(engines):
            spec = tof_spec(sigma_m=0.01 * (round_ + 1 + k), max_distance_m=9.0 - 0.5 * round_)
            pose = pose_matrix(rotation_rpy(0.01 * round_, 0.02 * k, -0.03 * round_), [0.1 * round_, 0.0, 0.8])
            expected, got = numpy_and_fused_frames(lambda engine: simulate(
                spec, engine, static(pose), scene=scene,
                request=FrameRequest(start_time_s=0.1 * round_, rng=np.random.default_rng(10 * round_ + k))),
                general[name], engines[name], monkeypatch)
            assert_same_frame(got, expected)
            assert {0, 1} <= set(np.unique(expected.object_id[expected.valid]).tolist())
            recorded.append(replayed.n_recordings)
    assert recorded[0] >= 1, "the frames ran under dr.freeze"
    assert recorded[-1] == recorded[-3], "the last round replayed both engines' recordings"
    moving = [wall, MeshInstance(2, *box_mesh([-0.2] * 3, [0.2] * 3), motion=constant_velocity([3.0, 0.0, 0.8],
                                                                                               [0.0, 1.0, 0.0]))]
    before = replayed.n_recordings
    expected, got = numpy_and_fused_frames(lambda engine: simulate(
        tof_spec(), engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.8, 0.3, 0.5]),
        request=FrameRequest(start_time_s=0.2, rng=np.random.default_rng(1))),
        make_engine("mitsuba", moving, fused=False), make_engine("mitsuba", moving), monkeypatch)
    assert_same_frame(got, expected)
    assert 2 in expected.object_id and replayed.n_recordings == before
    mitsuba_engine.clear_shared_scenes()


# ---------------------------------------------------------------------------------------------
# Back-folding: the general phase wrap and eq. 6.3
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frequency_hz, folds", [(30e6, True), (15e6, False)])
def test_wall_at_7_m_folds_at_30_mhz_not_at_15(frequency_hz, folds):
    spec = tof_spec(modulation_frequency_hz=frequency_hz, noise=False)
    frame = run(spec, [MeshInstance(0, *wall_x(7.0, 20.0, -20.0, 20.0))], reflectivity=[0.9])
    u = world_rays(spec, np.eye(4))
    true = 7.0 / u[..., 0]  # 7.0 .. 7.85 m
    assert frame.valid.all()
    np.testing.assert_allclose(frame.range_clean_m, true, atol=2e-4)
    centre = frame.range_m[71:73, 87:89]
    if folds:
        # "7 mod 5": 7 - c / (2 * 30 MHz) = 2.0035 m
        np.testing.assert_allclose(frame.range_m, true - R30, atol=2e-4)
        assert np.all(np.abs(centre - 2.0) < 5e-3)
        np.testing.assert_allclose(centre, 7.0 - R30, atol=1e-4)
        np.testing.assert_array_equal(frame.extras["wraps"], 1)
    else:
        np.testing.assert_allclose(frame.range_m, true, atol=2e-4)
        np.testing.assert_allclose(centre, 7.0, atol=1e-4)
        np.testing.assert_array_equal(frame.extras["wraps"], 0)
    # depth along the optical axis follows the reported (folded) range
    np.testing.assert_allclose(frame.depth_m, frame.range_m * pixel_rays(spec)[..., 0], rtol=1e-6)
    # no folding at all: an ideal camera reads the truth
    ideal = run(spec.replace(backfolding="none"), [MeshInstance(0, *wall_x(7.0, 20.0, -20.0, 20.0))],
                reflectivity=[0.9])
    np.testing.assert_allclose(ideal.range_m, true, atol=2e-4)


def test_phase_wrap_is_d_mod_the_non_ambiguity_range():
    d = np.array([0.0, 1.0, 4.99, R30, 7.0, 12.0, 17.5, 100.0])
    np.testing.assert_allclose(phase_wrap(d, 30e6), np.mod(d, R30), atol=1e-9)
    assert phase_wrap(7.0, 30e6) == pytest.approx(2.003459, abs=1e-6)
    assert phase_wrap(7.0, 15e6) == pytest.approx(7.0)
    folded32 = phase_wrap(np.linspace(0, 60, 100_001, dtype=np.float32), 30e6)
    assert folded32.dtype == np.float32 and folded32.min() >= 0 and folded32.max() < np.float32(R30)
    # the phase a camera measures and the ranges it is consistent with
    phase = phase_of_range(7.0, 30e6)
    assert range_from_phase(phase, 30e6) == pytest.approx(7.0 - R30)
    assert range_from_phase(phase, 30e6, n_wraps=1) == pytest.approx(7.0)


def test_eq_6_3_as_printed():
    # dist_backfolding = dist_real if dist_real < maxdistance / 2, else dist_real - maxdistance / 2
    d = np.array([0.0, 3.0, 9.999, 10.0, 15.0, 19.99, 25.0])
    np.testing.assert_allclose(backfold_eq63(d, 20.0), [0.0, 3.0, 9.999, 0.0, 5.0, 9.99, 15.0])
    # the thesis's example: tuned to 10 m (maxdistance 20 m), 15 m appears as 5 m
    assert backfold_eq63(15.0, 20.0) == pytest.approx(5.0)
    # eq. 6.3 is the phase wrap with non-ambiguity range maxdistance / 2, for d < maxdistance ...
    f_10m = C / (2 * 10.0)
    inside = np.linspace(0.0, 19.999, 2001)
    np.testing.assert_allclose(backfold_eq63(inside, 20.0), phase_wrap(inside, f_10m), atol=1e-9)
    # ... and not beyond, where the printed form folds only once
    assert backfold_eq63(25.0, 20.0) == pytest.approx(15.0)
    assert phase_wrap(25.0, f_10m) == pytest.approx(5.0)
    # the thesis's 20 MHz example frequency is a 7.49 m camera, its "tuned to 10 m" one 15 MHz
    assert non_ambiguity_range_m(20e6) == pytest.approx(7.4948, abs=1e-4)
    assert non_ambiguity_range_m(15e6) == pytest.approx(10.0, rel=1e-3)


def test_eq_6_3_mode_and_phase_mode_agree_inside_the_scanning_distance():
    wall = [MeshInstance(0, *wall_x(7.0, 20.0, -20.0, 20.0))]
    phase = run(tof_spec(noise=False), wall, reflectivity=[0.9])
    eq63 = run(tof_spec(noise=False, backfolding="eq6.3"), wall, reflectivity=[0.9])  # maxdistance = 2 R
    np.testing.assert_allclose(eq63.range_m, phase.range_m, atol=2e-6)
    np.testing.assert_array_equal(eq63.extras["wraps"], 1)
    # BlenSor's own numbers: scan distance 10 m folds a 7 m wall to exactly 2 m
    blensor = run(tof_spec(noise=False, backfolding="eq6.3", max_distance_m=10.0), wall, reflectivity=[0.9])
    np.testing.assert_allclose(blensor.range_m[71:73, 87:89], 2.0, atol=1e-4)
    # the same noise, folded after it is added (noise is in the phase), in both modes
    noisy_phase = run(tof_spec(), wall, reflectivity=[0.9], rng=5)
    noisy_eq63 = run(tof_spec(backfolding="eq6.3"), wall, reflectivity=[0.9], rng=5)
    np.testing.assert_allclose(noisy_eq63.range_m, noisy_phase.range_m, atol=2e-6)
    # beyond the scanning distance nothing returns
    far = run(tof_spec(noise=False, max_distance_m=6.0), wall, reflectivity=[0.9])
    assert not far.valid.any() and np.isnan(far.range_m).all()
    assert np.isfinite(far.range_clean_m).all() and np.all(far.object_id == 0)


# ---------------------------------------------------------------------------------------------
# Amplitude and validity
# ---------------------------------------------------------------------------------------------


def test_amplitude_is_lambertian_inverse_square():
    assert amplitude(1.0, 1.0) == pytest.approx(1.0)
    assert amplitude(2.0, 0.5, math.cos(math.radians(60))) == pytest.approx(0.5 * 0.5 / 4)
    assert amplitude(2.0, 0.5, -0.2) == 0.0
    assert amplitude(np.float32([2.0]), np.float32([0.5])).dtype == np.float32


def test_dark_far_target_is_invalid_bright_near_one_valid():
    spec = tof_spec()
    # 10 % at 4.5 m: at most 0.1 / 4.5^2 = 4.9e-3 < 6.25e-3 everywhere
    dark = run(spec, [MeshInstance(0, *wall_x(4.5, 20.0, -20.0, 20.0))], reflectivity=[0.1])
    assert not dark.valid.any() and np.isnan(dark.range_m).all()
    assert np.all(dark.object_id == 0) and np.isfinite(dark.range_clean_m).all()  # ground truth stays
    assert 0 < dark.intensity.max() < spec.amplitude_threshold
    np.testing.assert_array_equal(dark.depth16(), 0)
    # 90 % at 2 m: at least 0.9 cos^3 / 4 >> threshold
    bright = run(spec, [MeshInstance(0, *wall_x(2.0, 20.0, -20.0, 20.0))], reflectivity=[0.9])
    assert bright.valid.all() and np.isfinite(bright.range_m).all()


def test_validity_boundary_follows_the_amplitude():
    # 10 % at 3.9 m: valid where 0.1 cos^3(theta) / 3.9^2 >= 6.25e-3, i.e. near the centre only
    spec = tof_spec(noise=False)
    frame = run(spec, [MeshInstance(0, *wall_x(3.9, 20.0, -20.0, 20.0))], reflectivity=[0.1])
    cos = world_rays(spec, np.eye(4))[..., 0]
    amp = 0.1 * cos**3 / 3.9**2
    np.testing.assert_allclose(frame.intensity, amp, rtol=2e-4)
    clear = np.abs(amp / spec.amplitude_threshold - 1) > 1e-3
    expected = amp >= spec.amplitude_threshold
    np.testing.assert_array_equal(frame.valid[clear], expected[clear])
    assert 100 < expected.sum() < expected.size - 100
    assert frame.valid[72, 88] and not frame.valid[0, 0]


# ---------------------------------------------------------------------------------------------
# Outputs (thesis §6.3.7): the 16-bit depth image and point clouds
# ---------------------------------------------------------------------------------------------


def test_depth16_of_a_wall_at_3_m():
    spec = tof_spec(noise=False)
    frame = run(spec, [MeshInstance(0, *wall_x(3.0, 20.0, -20.0, 20.0))], reflectivity=[0.9])
    np.testing.assert_allclose(frame.depth_m, 3.0, atol=2e-5)
    expected = round(65535 * 3.0 / (2 * R30))  # value = 65535 d / max_distance
    assert expected == 19674
    np.testing.assert_array_equal(frame.depth16(), expected)
    np.testing.assert_array_equal(frame.depth16(noisy=False), expected)
    assert frame.depth16().dtype == np.uint16


def test_points_write_and_read_back_as_pcd(tmp_path):
    wall = MeshInstance(0, *wall_x(4.0, 10.0, -10.0, 10.0))
    box = MeshInstance(1, *box_mesh([2.0, -0.3, -0.3], [2.5, 0.3, 0.3]))
    # the wall is 12 % reflective: its outer pixels fall below the threshold
    frame = run(tof_spec(), [wall, box], reflectivity=[0.12, 0.5], rng=3)
    assert 0 < frame.valid.sum() < frame.valid.size
    points = frame.points()
    assert len(points) == frame.valid.sum()
    clean = write_pcd(tmp_path / "tof_clean.pcd", points)
    noisy = write_pcd(tmp_path / "tof_noisy.pcd", points, noisy=True, data="ascii")
    back_clean, back_noisy = read_pcd(clean), read_pcd(noisy)
    assert len(back_clean) == len(back_noisy) == frame.valid.sum()
    rays = frame.rays_sensor[frame.valid].astype(np.float64)
    np.testing.assert_allclose(back_clean.xyz(), frame.range_clean_m[frame.valid][:, None] * rays, atol=1e-5)
    np.testing.assert_allclose(back_noisy.xyz(), frame.range_m[frame.valid][:, None] * rays, atol=1e-5)
    assert set(np.unique(points["object_id"])) == {0, 1}


# ---------------------------------------------------------------------------------------------
# Random streams and input checks
# ---------------------------------------------------------------------------------------------


def test_noise_uses_only_the_given_generator():
    engine = make_engine("open3d", [MeshInstance(0, *wall_x(3.0, 20.0, -20.0, 20.0))])
    spec = tof_spec()
    np.random.seed(1234)
    before = np.random.get_state()[1].copy()
    rng = np.random.default_rng(11)
    frame = simulate(spec, engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.9]),
                     request=FrameRequest(start_time_s=0.0, rng=rng))
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    # exactly one draw, the frame's noise key; pixel p's noise is the counter-based normal of (key, p)
    twin = np.random.default_rng(11)
    key = streams.draw_key(twin)
    assert rng.random() == twin.random()
    pixels = np.flatnonzero(frame.valid.ravel())
    assert len(pixels) > 20000  # the wall at 3 m fills most of the image, nothing folds (5 m non-ambiguity)
    expected = streams.normals(key, pixels) * frame.extras["sigma_m"].ravel()[pixels] + frame.range_clean_m.ravel()[
        pixels]
    assert frame.range_m.ravel()[pixels].tobytes() == expected.tobytes()
    # no noise: no generator needed
    simulate(spec.replace(noise=False), engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.9]),
             request=FrameRequest(start_time_s=0.0, rng=None))
    with pytest.raises(TofSpecError, match="rng"):
        simulate(spec, engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.9]),
                 request=FrameRequest(start_time_s=0.0, rng=None))


def test_bad_inputs_are_refused():
    engine = make_engine("open3d", [MeshInstance(4, *wall_x(3.0, 20.0, -20.0, 20.0))])
    spec = tof_spec(noise=False)
    with pytest.raises(TofSpecError, match="object id 4"):
        simulate(spec, engine, static(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.9]),
                 request=FrameRequest(start_time_s=0.0, rng=None))
    with pytest.raises(TofSpecError, match="shape"):
        simulate(spec, engine, lambda t: np.eye(3), scene=SceneOptics(reflectivity_by_object=np.ones(5)),
                 request=FrameRequest(start_time_s=0.0, rng=None))
    with pytest.raises(SceneError, match="reflectivity_by_object"):
        SceneOptics(reflectivity_by_object=np.ones((5, 2)))  # the scene's own check, before any sensor
    with pytest.raises(TofSpecError, match="TofSpec"):
        simulate({"model": "tof-sr4000"}, engine, static(np.eye(4)),
                 scene=SceneOptics(reflectivity_by_object=np.ones(5)),
                 request=FrameRequest(start_time_s=0.0, rng=None))
