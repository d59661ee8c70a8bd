"""Ibeo LUX line LiDAR (thesis §6.3.2, Figure 54): mirror geometry, scan pattern, eq. 6.1, eq. 6.2, echoes, writers."""

import math

import numpy as np
import pytest
from scipy import stats

from railcert.sensors.engines import MeshInstance, available_engines, make_engine
from railcert.sensors.engines.testing import box_mesh
from railcert.sensors.lidar import velodyne
from railcert.sensors.lidar.frame import POINT_DTYPE, LidarFrame
from railcert.sensors.lidar.ibeo import (
    ECHOES,
    MODELS,
    OPTION_NAMES,
    IbeoSpec,
    beam_direction,
    detected,
    draw_laser_bias,
    fire,
    ibeo_spec,
    reflect,
    required_reflectivity,
    simulate,
)
from railcert.sensors.lidar.io import read_evd, read_parquet, read_pcd, read_ply, write_evd, write_parquet, write_pcd, write_pcd_pair, write_ply
from railcert.sensors.lidar.testing import linear_pose_fn, static_pose_fn, wall_x
from railcert.sensors.lidar.velodyne import LidarSpecError
from railcert.sensors.range import FrameRequest, SceneOptics

DEG = math.pi / 180.0
#: The four layers' pitch at the mirror's initial position: 0.8 deg apart over 3.2 deg.
LAYER_PITCH = np.array([-1.2, -0.4, 0.4, 1.2]) * DEG


def _scan(spec, engine, reflectivity, *, pose_fn=None, seed=7, bias=None, start_time_s=0.0, **tables):
    """One scan; ``tables``: the other SceneOptics tables (object_table, semantic_class_by_object ...)."""
    if spec.noise and bias is None:
        bias = draw_laser_bias(spec, np.random.default_rng(3))
    return simulate(spec, engine, pose_fn or static_pose_fn(np.eye(4)),
                    scene=SceneOptics(reflectivity_by_object=np.asarray(reflectivity, dtype=float), **tables),
                    request=FrameRequest(start_time_s=start_time_s, rng=np.random.default_rng(seed),
                                         laser_bias_m=bias if spec.noise else None))


# ---------------------------------------------------------------------------------------------
# Spec
# ---------------------------------------------------------------------------------------------


def test_defaults_come_from_the_data_sheet():
    spec = ibeo_spec()
    assert spec.model == "ibeo-lux" and list(MODELS) == ["ibeo-lux"]
    assert (spec.rate_hz, spec.layers, spec.angular_resolution) == (12.5, 4, 0.125)
    assert spec.field_deg == (-50.0, 35.0) and ibeo_spec(layers=2).field_deg == (-60.0, 50.0)
    assert (spec.max_range_m, spec.d_lower_m, spec.r_lower, spec.r_upper) == (200.0, 50.0, 0.10, 0.90)
    assert (spec.sigma_ray_m, spec.sigma_bias_m) == (0.10, 0.04)
    assert spec.beam_divergence_deg == (0.08, 0.8) and spec.range_resolution_m == 0.04
    assert spec.echo == "first" and spec.subray_grid == (1, 1)
    assert ibeo_spec(echo="last").subray_grid == (3, 5)
    np.testing.assert_allclose(spec.layer_pitch_rad, LAYER_PITCH, atol=1e-15)
    assert spec.layer_ids == (0, 1, 2, 3) and ibeo_spec(layers=2).layer_ids == (1, 2)
    # the finest resolution follows the scan frequency
    assert [ibeo_spec(rate_hz=r).angular_resolution for r in (12.5, 25, 50)] == [0.125, 0.25, 0.5]
    assert IbeoSpec(rate_hz=50).angular_resolution == spec.replace(rate_hz=50).angular_resolution == 0.5
    with pytest.raises(LidarSpecError, match="allowed in \\[0.5, 0.5\\] degrees at 50 Hz"):
        ibeo_spec(angular_resolution_deg=0.25).replace(rate_hz=50)  # an explicit resolution stays
    assert IbeoSpec.from_options({"rate_hz": 25}, echo="strongest") == ibeo_spec(rate_hz=25, echo="strongest")
    # same spec as options the scenario schema forwards (model and noise, as railcert.sensors.rig does for Velodynes)
    assert IbeoSpec.from_options({}, model="ibeo-lux", noise=False).noise is False


@pytest.mark.parametrize("options, message", [
    ({"rate": 12.5, "colour": 1}, r"unknown option\(s\) \['colour', 'rate'\]"),
    ({"model": "ibeo-scala"}, "'model' = 'ibeo-scala' is unknown"),
    ({"rate_hz": 30}, "'rate_hz' = 30 is not a scan frequency of ibeo-lux; allowed: 12.5, 25, 50 Hz"),
    ({"layers": 3}, "'layers' = 3; allowed: \\[2, 4\\]"),
    ({"rate_hz": 25, "angular_resolution_deg": 0.125}, r"'angular_resolution_deg' = 0.125 is out of range; allowed in \[0.25, 0.5\] degrees at 25 Hz"),
    ({"angular_resolution_deg": 1.0}, "out of range"),
    ({"angular_resolution_deg": [[-40, 0.25]]}, "first sector starts at -40 deg, after the field's start -50"),
    ({"angular_resolution_deg": [[-50, 0.25], [-60, 0.125]]}, "must increase"),
    ({"echo": "second"}, "'echo' = 'second'; allowed: \\['first', 'last', 'strongest'\\]"),
    ({"subrays": [0, 3]}, "need two integers >= 1"),
    ({"max_range_m": 40}, "'max_range_m' = 40.0 is out of range"),
    ({"noise": "yes"}, "'noise' must be true or false"),
    ({"pose_sample": "end"}, "'pose_sample' = 'end'"),
])
def test_bad_options_are_rejected_with_their_names(options, message):
    with pytest.raises(LidarSpecError, match=message):
        IbeoSpec.from_options(options)


def test_option_names_are_all_accepted():
    values = {"model": "ibeo-lux", "rate_hz": 25.0, "layers": 2, "angular_resolution_deg": 0.5, "noise": False,
              "sigma_ray_m": 0.05, "sigma_bias_m": 0.0, "max_range_m": 150.0, "d_lower_m": 40.0, "r_lower": 0.2,
              "r_upper": 0.8, "incidence_cosine": True, "echo": "last", "subrays": [2, 3],
              "beam_divergence_deg": [0.1, 0.9], "range_resolution_m": 0.05, "quantize_range": True,
              "simulation_interval_s": 0.0, "pose_sample": "start", "overlap_model": "linear"}
    assert set(values) == set(OPTION_NAMES)
    spec = IbeoSpec.from_options(values)
    assert spec.subrays == (2, 3) and spec.beam_divergence_deg == (0.1, 0.9) and spec.layers == 2
    hash(spec)  # frozen and hashable (cached geometry)


# ---------------------------------------------------------------------------------------------
# Mirror geometry (Figure 54)
# ---------------------------------------------------------------------------------------------


def _hand_reflection(p, alpha):
    """Beam of the layer with pitch ``p`` at mirror angle ``alpha``, derived by hand.

    Emitter (fires down at the mirror): e = (-sin p, 0, -cos p).  Mirror normal
    n = (cos a, sin a, 1) / sqrt 2.  e . n = -(sin p cos a + cos p) / sqrt 2, so
    d = e - 2 (e . n) n = e + (sin p cos a + cos p) (cos a, sin a, 1):
      x = -sin p + sin p cos^2 a + cos p cos a = cos a cos p - sin^2 a sin p
      y = sin p cos a sin a + cos p sin a
      z = -cos p + sin p cos a + cos p = cos a sin p
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.stack([ca * np.cos(p) - sa * sa * np.sin(p), sa * np.cos(p) + sa * ca * np.sin(p), ca * np.sin(p)], axis=-1)


def test_reflection_at_0_45_90_degrees_matches_figure_54():
    p = LAYER_PITCH
    # 0 deg (Figure 54a): same yaw (0) and the emitters' pitches: (cos p, 0, sin p)
    expected_0 = np.stack([np.cos(p), np.zeros(4), np.sin(p)], axis=1)
    # 45 deg (Figure 54b): (cos p / sqrt2 - sin p / 2, cos p / sqrt2 + sin p / 2, sin p / sqrt2)
    r2 = math.sqrt(2.0)
    expected_45 = np.stack([np.cos(p) / r2 - np.sin(p) / 2, np.cos(p) / r2 + np.sin(p) / 2, np.sin(p) / r2], axis=1)
    # 90 deg (Figure 54c): (-sin p, cos p, 0): all pitches 0, the former pitch spread is now yaw
    expected_90 = np.stack([-np.sin(p), np.cos(p), np.zeros(4)], axis=1)
    for alpha_deg, expected in ((0, expected_0), (45, expected_45), (90, expected_90)):
        got = beam_direction(p, alpha_deg * DEG)
        np.testing.assert_allclose(got, expected, atol=1e-14, err_msg=f"{alpha_deg} deg")
        np.testing.assert_allclose(got, _hand_reflection(p, alpha_deg * DEG), atol=1e-14)
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-14)
    yaw = lambda d: np.arctan2(d[:, 1], d[:, 0])  # noqa: E731
    pitch = lambda d: np.arcsin(d[:, 2])  # noqa: E731
    np.testing.assert_allclose(yaw(expected_0), 0.0, atol=1e-15)  # fan vertical
    np.testing.assert_allclose(pitch(expected_0), p, atol=1e-15)
    np.testing.assert_allclose(pitch(expected_45), np.arcsin(np.sin(p) / r2), atol=1e-15)  # pitch spread shrinks ...
    assert np.all(np.diff(yaw(expected_45)) > 0.5 * DEG)  # ... and turns into a yaw spread
    np.testing.assert_allclose(pitch(expected_90), 0.0, atol=1e-15)  # all pitches the same
    np.testing.assert_allclose(yaw(expected_90), 90 * DEG + p, atol=1e-15)  # 0.8 deg apart in yaw


def test_fired_rays_follow_the_hand_derived_reflection():
    """Rays of fire() at mirror angles 0 and -45 deg (4 layers) and +45 deg (2 layers, wider field)."""
    for options, alpha_deg in (({}, 0.0), ({}, -45.0), ({"layers": 2}, 45.0), ({"layers": 2}, -60.0)):
        spec = ibeo_spec(**options)
        table = fire(spec)
        at = np.flatnonzero(np.abs(table.mirror_angle_rad - alpha_deg * DEG) < 1e-12)
        layers = table.layer_id[at]
        assert list(layers) == list(spec.layer_ids), (options, alpha_deg)
        expected = _hand_reflection(LAYER_PITCH[layers], alpha_deg * DEG)
        np.testing.assert_allclose(table.direction_sensor[at], expected, atol=1e-13)
        np.testing.assert_allclose(table.yaw_rad[at], np.arctan2(expected[:, 1], expected[:, 0]), atol=1e-13)
        np.testing.assert_allclose(table.pitch_rad[at], np.arcsin(expected[:, 2]), atol=1e-13)
        np.testing.assert_array_equal(table.origin_sensor[at], 0.0)


def test_beam_turns_with_the_mirror_but_twice_a_tilt():
    """The scanning turn alpha turns the fan centre by alpha; a tilt delta of the 45 deg mirror turns the beam by 2 delta."""
    for alpha in (-50 * DEG, 10 * DEG, 35 * DEG):
        centre = beam_direction(0.0, alpha)
        np.testing.assert_allclose(centre, [math.cos(alpha), math.sin(alpha), 0.0], atol=1e-15)
    down = np.array([0.0, 0.0, -1.0])
    for delta in (0.3 * DEG, 1.0 * DEG):
        tilted = np.array([math.sin(45 * DEG + delta), 0.0, math.cos(45 * DEG + delta)])
        out = reflect(down, tilted)
        assert math.degrees(math.asin(out[2])) == pytest.approx(-2 * math.degrees(delta), abs=1e-12)


def test_sub_rays_cover_the_beam_footprint():
    spec = ibeo_spec(echo="last", subrays=(3, 5))
    table = fire(spec)
    at0 = np.flatnonzero(np.abs(table.mirror_angle_rad) < 1e-12)
    sub = table.subray_direction_sensor[at0]  # (4, 15, 3), mirror at 0: yaw/pitch offsets unchanged
    yaw = np.degrees(np.arctan2(sub[..., 1], sub[..., 0]))
    pitch = np.degrees(np.arcsin(sub[..., 2]))
    np.testing.assert_allclose(np.unique(np.round(yaw, 9)), [-0.08 / 3, 0.0, 0.08 / 3], atol=1e-6)
    for k, layer in enumerate(table.layer_id[at0]):
        offsets = np.unique(np.round(pitch[k] - np.degrees(LAYER_PITCH[layer]), 9))
        np.testing.assert_allclose(offsets, [-0.32, -0.16, 0.0, 0.16, 0.32], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(table.subray_direction_sensor, axis=-1), 1.0, atol=1e-14)


# ---------------------------------------------------------------------------------------------
# Scan pattern and timing
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rate", [12.5, 25.0, 50.0])
@pytest.mark.parametrize("layers, field", [(4, 85.0), (2, 110.0)])
def test_rays_per_scan_from_field_resolution_and_rate(rate, layers, field):
    spec = ibeo_spec(rate_hz=rate, layers=layers)
    resolution = {12.5: 0.125, 25.0: 0.25, 50.0: 0.5}[rate]
    steps = round(field / resolution)  # 680 / 340 / 170 with 4 layers, 880 / 440 / 220 with 2
    assert spec.steps_per_scan == steps and spec.rays_per_scan == steps * layers
    table = fire(spec, start_time_s=2.0)
    assert len(table) == steps * layers
    # one step of the mirror every resolution / (360 deg * rate); the sweep fits in field / 360 of the period
    step_s = resolution / 360.0 / rate
    times = np.unique(table.time_offset_s)
    assert len(times) == steps
    np.testing.assert_allclose(np.diff(times), step_s, rtol=1e-9)
    assert times[0] == 0.0 and times[-1] < field / 360.0 / rate <= spec.rotation_period_s
    np.testing.assert_allclose(np.unique(table.mirror_angle_rad),
                               (spec.field_deg[0] + resolution * np.arange(steps)) * DEG, atol=1e-12)
    # the active layers fire together at each step; firing order is chronological, then by layer
    ordered = table.time_s[table.firing_order]
    assert np.all(np.diff(ordered) >= 0)
    assert ordered[0] == 2.0
    assert list(table.layer_id[table.firing_order][:layers]) == list(spec.layer_ids)
    np.testing.assert_array_equal(table.scanline_position[table.firing_order], np.arange(len(table)))


def test_sector_resolution_table():
    spec = ibeo_spec(angular_resolution_deg=[[-50, 0.5], [-10, 0.125], [10, 0.25]])
    assert spec.steps_per_scan == 40 / 0.5 + 20 / 0.125 + 25 / 0.25
    angles = np.degrees(np.unique(fire(spec).mirror_angle_rad))
    np.testing.assert_allclose(np.diff(angles[(angles >= -50) & (angles < -10)]), 0.5)
    np.testing.assert_allclose(np.diff(angles[(angles >= -10) & (angles < 10)]), 0.125)
    assert angles[-1] == pytest.approx(34.75)


# ---------------------------------------------------------------------------------------------
# A wall: geometry and eq. 6.2
# ---------------------------------------------------------------------------------------------

WALL_M = 20.0


@pytest.fixture(scope="module")
def wall_engine():
    return make_engine("open3d", [MeshInstance(0, *wall_x(WALL_M, 40.0, -5.0, 5.0))])


def test_clean_points_lie_on_the_wall(wall_engine):
    spec = ibeo_spec()
    frame = _scan(spec, wall_engine, [0.5])
    p = frame.points
    assert isinstance(frame, LidarFrame) and p.dtype == POINT_DTYPE and frame.sensor_model == "ibeo-lux"
    assert len(frame) == frame.n_rays == 2720 and frame.n_no_hit == 0 and frame.n_below_threshold == 0
    xyz = frame.xyz()
    np.testing.assert_allclose(xyz[:, 0], WALL_M, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(xyz, axis=1), p["distance_m"], rtol=1e-6)
    # reported angles are those of the actual (coupled) beam through the point
    np.testing.assert_allclose(np.arctan2(xyz[:, 1], xyz[:, 0]), p["yaw_rad"], atol=1e-6)
    np.testing.assert_allclose(np.arcsin(xyz[:, 2] / p["distance_m"]), p["pitch_rad"], atol=1e-6)
    # noisy points lie on the same beam at the noisy range
    noisy = frame.xyz(noisy=True)
    np.testing.assert_allclose(noisy, xyz / p["distance_m"][:, None] * p["distance_noisy_m"][:, None], atol=1e-4)
    assert np.all(np.diff(p["timestamp_s"]) >= 0)
    assert sorted(np.unique(p["laser_id"])) == [0, 1, 2, 3]
    # at the right edge (mirror -50 deg) the fan is turned: yaw ~ alpha + p sin(alpha), so the layers'
    # yaws step by ~0.8 deg x sin(-50 deg)
    first = p[:4]
    np.testing.assert_allclose(np.degrees(np.diff(first["yaw_rad"])), 0.8 * math.sin(-50 * DEG), atol=0.002)


def test_distance_errors_have_the_configured_mean_and_spread(wall_engine):
    spec = ibeo_spec()
    bias = draw_laser_bias(spec, np.random.default_rng(21))
    frames = [_scan(spec, wall_engine, [0.5], seed=seed, bias=bias) for seed in (1, 2, 3)]
    error = np.concatenate([f.points["distance_noisy_m"].astype(float) - f.points["distance_m"] for f in frames])
    layer = np.concatenate([f.points["laser_id"].astype(int) for f in frames])
    residual = error - bias[layer]
    n = len(residual)
    assert n == 3 * 2720
    # epsilon_ray ~ N(0, 0.10 m): KS, mean and a two-sided chi-square variance test
    assert stats.kstest(residual / spec.sigma_ray_m, "norm").pvalue > 0.01
    assert abs(residual.mean()) < 4 * spec.sigma_ray_m / math.sqrt(n)
    chi2 = float(np.sum(residual**2) / spec.sigma_ray_m**2)
    assert stats.chi2.sf(chi2, n) > 0.005 and stats.chi2.cdf(chi2, n) > 0.005
    # per-layer bias: each layer's mean error is its drawn bias; the layers differ (ANOVA)
    for k in range(4):
        e = error[layer == k]
        assert abs(e.mean() - bias[k]) < 5 * spec.sigma_ray_m / math.sqrt(len(e)), k
    assert stats.f_oneway(*(error[layer == k] for k in range(4))).pvalue < 1e-6
    # the same seeds reproduce the same bytes; no noise gives the clean range
    again = _scan(spec, wall_engine, [0.5], seed=1, bias=bias)
    np.testing.assert_array_equal(again.points, frames[0].points)
    quiet = simulate(spec.replace(noise=False), wall_engine, static_pose_fn(np.eye(4)),
                     scene=SceneOptics(reflectivity_by_object=[0.5]),
                     request=FrameRequest(start_time_s=0.0, rng=None))
    np.testing.assert_array_equal(quiet.points["distance_noisy_m"], quiet.points["distance_m"])


def test_bias_is_n_0_sigma_bias_per_layer_and_reuses_the_velodyne_draw():
    spec = ibeo_spec()
    biases = np.concatenate([draw_laser_bias(spec, np.random.default_rng(s)) for s in range(400)])
    assert len(biases) == 1600
    assert stats.kstest(biases / 0.04, "norm").pvalue > 0.01
    chi2 = float(np.sum(biases**2) / 0.04**2)
    assert stats.chi2.sf(chi2, 1600) > 0.005 and stats.chi2.cdf(chi2, 1600) > 0.005
    # railcert.harness.scan draws the bias with the Velodyne function: same four values
    np.testing.assert_array_equal(velodyne.draw_laser_bias(spec, np.random.default_rng(5)),
                                  draw_laser_bias(spec, np.random.default_rng(5)))
    with pytest.raises(LidarSpecError, match="laser_bias_m must have shape \\(4,\\)"):
        simulate(spec, None, static_pose_fn(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.5]),
                 request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(0), laser_bias_m=np.zeros(2)))


def test_quantized_range(wall_engine):
    spec = ibeo_spec(quantize_range=True)
    nd = _scan(spec, wall_engine, [0.5]).points["distance_noisy_m"].astype(float)
    np.testing.assert_allclose(nd / 0.04, np.round(nd / 0.04), atol=1e-3)


# ---------------------------------------------------------------------------------------------
# Eq. 6.1 with the Ibeo's figures
# ---------------------------------------------------------------------------------------------


def test_detection_rule_function_at_40_60_150_210_m():
    spec = ibeo_spec()
    # r_min(d) = 0.10 + 0.80 (d - 50) / 150 between 50 and 200 m
    r60 = 0.10 + 0.80 * 10 / 150
    r150 = 0.10 + 0.80 * 100 / 150
    np.testing.assert_allclose(required_reflectivity([40.0, 60.0, 150.0, 200.0, 210.0], spec),
                               [0.0, r60, r150, 0.90, np.inf])
    d = np.array([40.0, 40.0, 60.0, 60.0, 150.0, 150.0, 210.0])
    r = np.array([0.001, 0.0, r60 + 1e-4, r60 - 1e-4, r150 + 1e-4, r150 - 1e-4, 1.0])
    np.testing.assert_array_equal(detected(d, r, spec), [True, False, True, False, True, False, False])
    np.testing.assert_array_equal(detected(d, r, spec), velodyne.detected(d, r, spec))


@pytest.mark.parametrize("distance, reflectivity, seen", [
    (40.0, 0.001, True), (60.0, 0.16, True), (60.0, 0.15, False),
    (150.0, 0.64, True), (150.0, 0.63, False), (210.0, 1.0, False),
])
def test_detection_of_a_wall_patch(distance, reflectivity, seen):
    """A 1 m wide patch straight ahead: hit by a few beams whose ranges lie within 0.03 % of ``distance``."""
    engine = make_engine("open3d", [MeshInstance(0, *wall_x(distance, 0.5, -0.05 * distance, 0.05 * distance))])
    frame = _scan(ibeo_spec(noise=False), engine, [reflectivity])
    hits = frame.n_rays - frame.n_no_hit
    assert hits >= 8
    assert len(frame) == (hits if seen else 0)
    assert frame.n_below_threshold == (0 if seen else hits)
    if seen:
        np.testing.assert_allclose(frame.points["distance_m"], distance, rtol=4e-4)
        np.testing.assert_allclose(frame.points["intensity"], reflectivity, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Echoes: a thin pole in front of a wall
# ---------------------------------------------------------------------------------------------

POLE_M, WALL_BEHIND_M = 20.0, 30.0


def _pole_engine(name):
    # 1.6 cm pole at 20 m straight ahead (the beam is 0.08 deg = 2.8 cm wide there), a wall at 30 m
    return make_engine(name, [MeshInstance(0, *box_mesh([POLE_M, -0.008, -1.0], [POLE_M + 0.016, 0.008, 1.0])),
                              MeshInstance(1, *wall_x(WALL_BEHIND_M, 60.0, -5.0, 5.0))])


@pytest.mark.parametrize("engine_name", [name for name in ("open3d", "mitsuba") if name in available_engines()])
def test_first_last_and_strongest_echo_of_a_pole_in_front_of_a_wall(engine_name):
    engine = _pole_engine(engine_name)

    def ahead(spec, reflectivity):
        frame = _scan(spec, engine, reflectivity)
        assert len(frame) == frame.n_rays == 2720
        p = frame.points
        straight = np.abs(np.degrees(p["yaw_rad"])) < 0.06  # the four beams at mirror angle 0
        assert straight.sum() == 4
        return frame, p[straight], p[~straight]

    # 5 x 5 sub-rays: 3 of the 5 columns (1.1 cm and 0.56 cm off the axis at 20 m) hit the pole
    bright = [0.5, 0.5]
    _, first, others = ahead(ibeo_spec(echo="first", subrays=(5, 5), noise=False), bright)
    assert np.all(first["object_id"] == 0)
    np.testing.assert_allclose(first["distance_m"], POLE_M, atol=0.01)
    np.testing.assert_allclose(first["intensity"], 0.5 * 15 / 25, rtol=1e-5)  # 60 % of the footprint
    assert np.all(others["object_id"] == 1)  # no other beam touches the pole
    _, last, _ = ahead(ibeo_spec(echo="last", subrays=(5, 5), noise=False), bright)
    assert np.all(last["object_id"] == 1)
    np.testing.assert_allclose(last["distance_m"], WALL_BEHIND_M, atol=0.01)
    np.testing.assert_allclose(last["intensity"], 0.5 * 10 / 25, rtol=1e-5)
    np.testing.assert_allclose(last["x_m"], WALL_BEHIND_M * np.cos(last["pitch_rad"]), atol=0.01)  # on the beam axis
    # strongest = max of reflectivity x cos / r^2 summed over an echo's sub-rays
    _, strong, _ = ahead(ibeo_spec(echo="strongest", subrays=(5, 5), noise=False), [0.3, 0.5])
    assert np.all(strong["object_id"] == 0)  # pole: 15 x 0.3 / 20^2 > wall: 10 x 0.5 / 30^2 (without 1/r^2: 4.5 < 5)
    _, strong, _ = ahead(ibeo_spec(echo="strongest", subrays=(5, 5), noise=False), [0.05, 0.9])
    assert np.all(strong["object_id"] == 1)  # dark pole 15 x 0.05 / 20^2 < bright wall 10 x 0.9 / 30^2
    # the default single ray along the axis (BlenSor) only ever sees the pole
    _, single, _ = ahead(ibeo_spec(echo="last", subrays=(1, 1), noise=False), bright)
    assert np.all(single["object_id"] == 0)
    # an echo below eq. 6.1 is skipped: a pole at 20 m is always seen, so make the wall too dark beyond 50 m
    far = make_engine(engine_name, [MeshInstance(0, *box_mesh([POLE_M, -0.008, -1.0], [POLE_M + 0.016, 0.008, 1.0])),
                                    MeshInstance(1, *wall_x(120.0, 200.0, -10.0, 10.0))])
    frame = _scan(ibeo_spec(echo="last", subrays=(5, 5), noise=False), far, [0.5, 0.3])
    assert len(frame) == 4 and np.all(frame.points["object_id"] == 0)  # 0.3 x 10/25 = 0.12 < r_min(120 m) = 0.47
    assert frame.n_below_threshold == frame.n_rays - frame.n_no_hit - 4


# ---------------------------------------------------------------------------------------------
# Motion, per-ray times and writers
# ---------------------------------------------------------------------------------------------


class _Recorder:
    """Engine wrapper that keeps the rays and times it was given."""

    def __init__(self, engine):
        self.engine, self.calls = engine, []

    def cast(self, origins, directions, time=0.0, **kw):
        self.calls.append((np.array(origins), np.array(directions), np.array(time)))
        return self.engine.cast(origins, directions, time, **kw)


def test_moving_sensor_one_pose_per_interval_and_the_objects_at_its_time(wall_engine):
    spec = ibeo_spec(echo="last")  # 15 sub-rays per beam
    velocity = np.array([20.0, 0.0, 0.0])
    start_pose = np.eye(4)
    start_pose[0, 3] = -20.0  # at x = 0 at t = 1 s, then approaching the wall at 20 m/s
    pose_fn = linear_pose_fn(start_pose, velocity)
    recorder = _Recorder(wall_engine)
    frame = _scan(spec, recorder, [0.5], pose_fn=pose_fn, start_time_s=1.0)
    # the 18.9 ms sweep in 1 ms intervals: 19 blocks, poses at the interval midpoints
    assert len(frame.header.pose_time_s) == 19
    np.testing.assert_allclose(frame.header.pose_time_s[:3], [1.0005, 1.0015, 1.0025])
    np.testing.assert_allclose(frame.header.pose_world[:, 0, 3], 20.0 * frame.header.pose_time_s - 20.0)
    # every point is on the wall in the world through its block's pose
    # (the echo's distance is the mean over its sub-rays: within 1 mm of the axis's range here)
    np.testing.assert_allclose(frame.xyz_world()[:, 0], WALL_M, atol=1e-3)
    # the wall hit obliquely (up to 60 deg) is one echo: all 15 sub-rays, the whole reflectivity
    np.testing.assert_allclose(frame.points["intensity"], 0.5, rtol=1e-5)
    # the engine got one time per sub-ray, in scan-line order: its beam's block pose time (moving objects are
    # placed where they are when the sensor is at that block's pose), the very times the pose function got
    (origins, directions, times), = recorder.calls
    table = fire(spec, start_time_s=1.0)
    block = np.repeat(table.block_index, 15)
    np.testing.assert_array_equal(times, frame.header.pose_time_s[block])
    assert len(directions) == 15 * spec.rays_per_scan
    np.testing.assert_allclose(origins[:, 0], 20.0 * frame.header.pose_time_s[block] - 20.0, atol=1e-5)
    np.testing.assert_allclose(frame.points["timestamp_s"], table.time_s[table.firing_order], rtol=0, atol=1e-12)


def test_frame_writes_with_the_existing_writers(wall_engine, tmp_path):
    frame = _scan(ibeo_spec(), wall_engine, [0.5], object_table={0: ("wall", "wall", 3)},
                  semantic_class_by_object=[3], rgb_by_object=[[10, 20, 30]])
    write_pcd(tmp_path / "a.pcd", frame)
    write_pcd_pair(tmp_path / "clean.pcd", tmp_path / "noisy.pcd", frame)
    assert len(read_pcd(tmp_path / "a.pcd")) == len(frame) == len(read_pcd(tmp_path / "noisy.pcd"))
    write_ply(tmp_path / "a.ply", frame)
    assert len(read_ply(tmp_path / "a.ply")) == len(frame)
    write_parquet(tmp_path / "a.parquet", frame)
    back = read_parquet(tmp_path / "a.parquet")
    np.testing.assert_array_equal(back.points, frame.points)
    assert back.sensor_model == "ibeo-lux" and back.rotation_period_s == 0.08
    write_evd(tmp_path / "a.evd", [frame, frame])
    scans = read_evd(tmp_path / "a.evd")
    assert [len(s) for s in scans] == [len(frame)] * 2
    assert set(frame.points["semantic_class"]) == {3} and tuple(frame.points[["r", "g", "b"]][0]) == (10, 20, 30)


def test_two_layer_mode_fires_the_middle_layers_over_110_degrees(wall_engine):
    frame = _scan(ibeo_spec(layers=2), wall_engine, [0.5])
    assert len(frame) == 1760 and sorted(np.unique(frame.points["laser_id"])) == [1, 2]
    yaw = np.degrees(frame.points["yaw_rad"])
    assert yaw.min() < -59.5 and yaw.max() > 49.5
    np.testing.assert_allclose(frame.xyz()[:, 0], WALL_M, atol=1e-4)


def test_echo_names():
    assert ECHOES == ("first", "last", "strongest")
