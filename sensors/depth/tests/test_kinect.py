"""Kinect-v1 structured-light model (thesis §6.3.4, §6.3.7): geometry, eq. 6.4, the window rule, eq. 6.5."""

import math

import numpy as np
import pytest

from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.sensors.depth.frame import DepthFrame
from railcert.sensors.depth.kinect import (
    OPTION_NAMES,
    DepthSpecError,
    KinectSpec,
    SpeckleMap,
    depth_from_disparity,
    depth_step_m,
    disparity_from_depth,
    draw_speckle_map,
    fill_holes,
    kinect_spec,
    khoshelham_sigma_depth_m,
    matching_window,
    pixel_rays,
    projector_position_sensor,
    quantize_disparity,
    simulate,
    window_weights,
)
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh
from railcert.sensors.lidar.testing import quad_mesh, static_pose_fn, wall_x
from railcert.sensors.depth.testing import assert_same_frame, numpy_and_fused_frames
from railcert.sensors.range import FrameRequest, SceneOptics, streams

#: Engine for every test: None is railcert's default (Mitsuba, else Open3D); the tests pass with both.
ENGINE = None
# Hand values: the SDK field of view 58.5 deg over 640 px, the 7.5 cm baseline.
F_PX = 320.0 / math.tan(math.radians(58.5 / 2))  # 571.40 px
FB = F_PX * 0.075  # f b in px m


def _quantize(d):
    """Eq. 6.4 written out for d > 0: nearest multiple of 1/8 px, halves up."""
    return math.floor(8.0 * d + 0.5) / 8.0


@pytest.fixture(scope="module")
def speckles():
    return draw_speckle_map(kinect_spec(), np.random.default_rng(2012))


def _frame(meshes, *, spec=None, pose=None, reflectivity=None, speckle_map=None, rng=None, time_s=0.0):
    spec = spec or kinect_spec(sigma_disparity_px=0.0)  # the geometric tests: the noiseless camera
    engine = make_engine(ENGINE, meshes)
    if speckle_map is None:
        speckle_map = draw_speckle_map(spec, np.random.default_rng(7))
    if reflectivity is None:
        reflectivity = np.full(max(m.object_id for m in meshes) + 1, 0.5)
    return simulate(spec, engine, static_pose_fn(np.eye(4) if pose is None else pose),
                    scene=SceneOptics(reflectivity_by_object=reflectivity),
                    request=FrameRequest(start_time_s=time_s, rng=rng, speckle_map=speckle_map))


def _wall(x_m, object_id=0):
    v, f = wall_x(x_m, 20.0, -20.0, 20.0)
    return MeshInstance(object_id, v, f)


# ---------------------------------------------------------------------------------------------
# Spec
# ---------------------------------------------------------------------------------------------


def test_defaults_and_focal_length_consistent_with_field_of_view():
    spec = kinect_spec()
    assert (spec.model, spec.width_px, spec.height_px) == ("kinect-v1", 640, 480)
    assert (spec.baseline_m, spec.disparity_step_px, spec.window_px) == (0.075, 0.125, 9)
    assert (spec.min_distance_m, spec.max_distance_m, spec.rate_hz) == (0.7, 6.0, 30.0)
    assert spec.speckle_density == pytest.approx(1 / 9)
    assert spec.fx_px == pytest.approx(F_PX, rel=1e-12)
    # the focal length gives back the field of view it came from, and the SDK's 285.63 px at 320x240
    assert 2 * math.degrees(math.atan(spec.cx_px / spec.fx_px)) == pytest.approx(58.5, abs=1e-9)
    assert 2 * math.degrees(math.atan(spec.cy_px / spec.fy_px)) == pytest.approx(45.6, abs=1e-9)
    assert spec.fx_px == pytest.approx(2 * 285.63, rel=5e-4)
    assert spec.fy_px == pytest.approx(spec.fx_px, rel=1e-3)  # square pixels to 0.1 %
    np.testing.assert_allclose(projector_position_sensor(spec), [0.0, -0.075, 0.0], atol=1e-15)


def test_from_options_rejects_unknown_names_and_names_them():
    with pytest.raises(DepthSpecError, match=r"\['bogus', 'focal_mm'\]"):
        KinectSpec.from_options({"bogus": 1, "rate_hz": 30}, focal_mm=4.73)
    assert set(OPTION_NAMES) >= {"width_px", "fov_h_deg", "baseline_m", "disparity_step_px", "max_distance_m",
                                 "speckle_density", "window_px", "sigma_disparity_px", "rate_hz"}
    assert kinect_spec(max_distance_m=10.0).max_distance_m == 10.0


@pytest.mark.parametrize("options, field", [
    ({"rate_hz": 31.0}, "rate_hz"),
    ({"window_px": 8}, "window_px"),
    ({"min_distance_m": 2.0, "max_distance_m": 1.0}, "max_distance_m"),
    ({"fov_h_deg": 0.0}, "fov_h_deg"),
    ({"speckle_density": 0.0}, "speckle_density"),
    ({"noise": "yes"}, "noise"),
    ({"width_px": 640.5}, "width_px"),
    ({"model": "kinect-v2"}, "model"),
])
def test_out_of_range_options_are_rejected(options, field):
    with pytest.raises(DepthSpecError, match=field):
        kinect_spec(**options)


# ---------------------------------------------------------------------------------------------
# Disparity quantisation (eq. 6.4) and depth
# ---------------------------------------------------------------------------------------------


def test_quantize_disparity_is_eq_6_4():
    d = np.array([1.06, 1.0625, -1.0625, 0.05, -0.05, 14.2871, 0.0, np.nan])
    expected = [1.0, 1.125, -1.125, 0.0, 0.0, 14.25, 0.0, np.nan]  # sgn(d) floor(|8 d| + 0.5) / 8
    np.testing.assert_array_equal(quantize_disparity(d), expected)
    assert quantize_disparity(np.float32([3.3])).dtype == np.float32
    np.testing.assert_array_equal(quantize_disparity([0.74, 0.76], 0.5), [0.5, 1.0])


def test_depth_step_formula_matches_the_spacing_of_disparity_levels():
    spec = kinect_spec()
    for z in (1.0, 3.0, 5.0):
        d = _quantize(FB / z)
        exact = FB / (d - 0.0625) - FB / (d + 0.0625)  # spacing of the levels around z, centred
        approx = float(depth_step_m(z, spec))
        assert approx == pytest.approx(z * z * 0.125 / FB)
        assert abs(approx - exact) / exact < 2 * 0.125 / d
    assert float(depth_from_disparity(disparity_from_depth(2.5, spec), spec)) == pytest.approx(2.5)


# ---------------------------------------------------------------------------------------------
# Matching window (§6.3.4.3) on a hand-built map
# ---------------------------------------------------------------------------------------------


def test_window_weights_are_blensors():
    w = window_weights(9)
    assert w.shape == (9, 9) and w[4, 4] == 1.0
    assert w[4, 5] == pytest.approx(1 / 1.44) and w[3, 3] == pytest.approx(1 / 2.88)
    assert w[0, 0] == pytest.approx(1 / (2 * 4.8 ** 2))


def test_matching_window_rule_on_a_hand_built_map():
    nan = np.nan
    # checkerboard speckle map: a 3x3 window holds its centre and up to 4 diagonal speckles
    speckle = (np.add.outer(np.arange(5), np.arange(7)) % 2 == 0)
    d = np.array([
        [10.0, 99.0, 10.0, 99.0, 20.0, 99.0, 20.0],
        [99.0, 10.0, 99.0, 10.25, 99.0, 20.0, 99.0],
        [10.0, 99.0, 10.0, 99.0, 20.0, 99.0, nan],
        [99.0, 10.0, 99.0, 20.0, 99.0, 20.0, 99.0],
        [10.0, 99.0, nan, 99.0, 20.0, 99.0, 20.0],
    ])  # 99 off the speckles: ignored
    out, valid = matching_window(d, speckle, window_px=3, threshold_px=0.5, min_fraction=2 / 3)
    # Valid when more than 2/3 of the window's speckles are measured and within 0.5 px of the centre:
    # (0,4): 2 of 3 (10.25 disagrees) -> not more than 2 -> invalid; (1,3): 3 of 5 -> invalid;
    # (3,3): 3 of 5 (10 disagrees, NaN unmeasured) -> invalid; (2,6), (4,2): not measured.
    expected_valid = np.array([
        [1, 0, 1, 0, 0, 0, 1],
        [0, 1, 0, 0, 0, 1, 0],
        [1, 0, 1, 0, 1, 0, 0],
        [0, 1, 0, 0, 0, 1, 0],
        [1, 0, 0, 0, 1, 0, 1],
    ], dtype=bool)
    np.testing.assert_array_equal(valid, expected_valid)
    w = 1 / 2.88  # diagonal weight 1 / (1.2^2 + 1.2^2), centre 1
    expected = np.where(expected_valid, np.where(np.arange(7) < 4, 10.0, 20.0), nan)
    expected[0, 2] = (10 + w * (10 + 10.25)) / (1 + 2 * w)  # (1,1) and (1,3) agree with 10
    expected[2, 2] = (10 + w * (10 + 10.25 + 10)) / (1 + 3 * w)  # (3,3) = 20 does not
    np.testing.assert_allclose(out, expected, rtol=1e-6)


def test_matching_window_9x9_needs_more_than_two_thirds_of_the_speckles():
    speckle = np.ones((9, 9), dtype=bool)
    d = np.full((9, 9), 12.0)
    d[:, :3] = 30.0  # 27 of the centre's 81 window speckles disagree: 54 > 54 is false
    _, valid = matching_window(d, speckle)
    assert not valid[4, 4]
    d[:, 0] = np.nan  # ... and now 9 fewer agree
    d[:, 1:3] = 12.2  # 18 within 0.5 px: 72 of 81 agree
    out, valid = matching_window(d, speckle)
    assert valid[4, 4]
    w = window_weights(9)
    agree = ~np.isnan(d)
    expected = np.sum(w * np.where(agree, d, 0)) / np.sum(w * agree)
    assert out[4, 4] == pytest.approx(expected, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Hole filling (eq. 6.5)
# ---------------------------------------------------------------------------------------------


def test_fill_holes_takes_the_nearest_stored_value_within_t():
    nan = np.nan
    d = np.full((3, 12), nan)
    stored = np.zeros((3, 12), dtype=bool)
    d[1, 1], d[1, 6] = 5.0, 7.0
    stored[1, 1] = stored[1, 6] = True
    out, filled = fill_holes(d, stored, radius_px=3.1)
    # nearest stored pixel closer than 3.1 px; e.g. (1,3): 2 px to (1,1), 3 to (1,6) -> 5;
    # (1,4): 3 vs 2 -> 7; (0,4): sqrt(10) = 3.16 to (1,1) is too far, sqrt(5) to (1,6) -> 7;
    # (1,10): 4 px from (1,6) -> none; (0,9): sqrt(10) -> none
    expected = np.array([
        [5, 5, 5, 5, 7, 7, 7, 7, 7, nan, nan, nan],
        [5, 5, 5, 5, 7, 7, 7, 7, 7, 7, nan, nan],
        [5, 5, 5, 5, 7, 7, 7, 7, 7, nan, nan, nan],
    ])
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(filled, ~np.isnan(expected) & ~stored)
    # a tie (eq. 6.5 leaves it open) goes to the stored pixel with the larger p - p_i: here the left one
    tie, _ = fill_holes(np.array([[1.0, nan, 3.0]]), np.array([[True, False, True]]), radius_px=1.5)
    np.testing.assert_array_equal(tie, [[1.0, 1.0, 3.0]])
    out0, filled0 = fill_holes(d, stored, radius_px=0.0)
    np.testing.assert_array_equal(np.isfinite(out0), stored)
    assert not filled0.any()


# ---------------------------------------------------------------------------------------------
# Speckle map
# ---------------------------------------------------------------------------------------------


def test_speckle_map_is_seeded_with_the_density_of_the_real_pattern():
    spec = kinect_spec()
    a = draw_speckle_map(spec, np.random.default_rng(5))
    b = draw_speckle_map(spec, np.random.default_rng(5))
    c = draw_speckle_map(spec, np.random.default_rng(6))
    assert isinstance(a, SpeckleMap) and a.mask.shape == (480, 640)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert (a.mask != c.mask).mean() > 0.1
    # one speckle in every whole 3x3 cell: density 1/9
    cells = a.mask[:480, :639].reshape(160, 3, 213, 3).sum(axis=(1, 3))
    assert (cells == 1).all()
    assert a.density == pytest.approx(1 / 9, rel=2e-3)
    half = draw_speckle_map(kinect_spec(speckle_density=0.5), np.random.default_rng(5))
    assert half.density == pytest.approx(0.5, abs=0.01)


# ---------------------------------------------------------------------------------------------
# Simulation with a real engine
# ---------------------------------------------------------------------------------------------


def test_plane_at_a_known_distance_gives_the_quantised_depth(speckles):
    frame = _frame([_wall(3.0)], speckle_map=speckles)
    assert isinstance(frame, DepthFrame) and frame.shape == (480, 640) and frame.sensor_model == "kinect-v1"
    d = FB / 3.0  # 14.2851 px
    z_q = FB / _quantize(d)  # 14.25 px -> 3.00737 m
    assert abs(z_q - 3.0) <= depth_step_m(3.0, kinect_spec()) / 2
    depth = frame.depth_m[frame.valid]
    np.testing.assert_allclose(depth, z_q, rtol=2e-6)
    rays = pixel_rays(kinect_spec())
    np.testing.assert_allclose(frame.range_m[frame.valid], (z_q / rays[..., 0])[frame.valid], rtol=2e-6)
    np.testing.assert_allclose(frame.range_clean_m * rays[..., 0], 3.0, rtol=1e-5)
    np.testing.assert_allclose(frame.extras["disparity_px"][frame.valid], _quantize(d))
    np.testing.assert_allclose(frame.extras["disparity_measured_px"], _quantize(d))
    # the projector pattern starts d px to the right: columns u + 0.5 < d see no speckle, and
    # those more than t = 3.1 px from the first speckled column (u = 14) stay empty
    assert not frame.extras["speckle"][:, :14].any()
    assert not frame.valid[:, :11].any()
    assert frame.valid[:, 20:].mean() > 0.999
    assert frame.extras["visible_both"].all()


def test_depth16_at_a_known_depth(speckles):
    frame = _frame([_wall(2.0)], speckle_map=speckles)
    z_q = FB / _quantize(FB / 2.0)  # 21.4275 px -> 21.375 px -> 2.004918 m
    value = round(65535 * z_q / 6.0)  # thesis §6.3.7: 65535 d / max_distance -> 21899
    assert value == 21899
    image = frame.depth16()
    assert image.dtype == np.uint16
    assert set(np.unique(image[frame.valid])) == {value}
    assert (image[~frame.valid] == 0).all()


def test_depth_quantisation_step_grows_with_the_square_of_the_distance(speckles):
    # a wall slanted 60 deg about z: depth runs from ~2.3 m to ~4.3 m across the image
    v, f = wall_x(0.0, 6.0, -6.0, 6.0)
    pose = pose_matrix(rotation_rpy(0.0, 0.0, math.radians(60.0)), [3.0, 0.0, 0.0])
    v = v @ pose[:3, :3].T + pose[:3, 3]
    frame = _frame([MeshInstance(0, v, f)], speckle_map=speckles)
    depth = frame.depth_m[frame.valid].astype(np.float64)
    levels = np.unique(np.round(FB / depth / 0.125))  # every reported depth is f b / (k / 8) ...
    np.testing.assert_allclose(FB / depth / 0.125, np.round(FB / depth / 0.125), atol=2e-3)  # ... k whole
    assert len(levels) > 40 and np.all(np.diff(levels) == 1)  # consecutive levels all present
    z = np.sort(FB / (levels * 0.125))
    step = np.diff(z)
    z_mid = (z[1:] + z[:-1]) / 2
    predicted = z_mid ** 2 * 0.125 / FB  # dz ~ z^2 dd / (f b)
    np.testing.assert_allclose(step, predicted, rtol=0.01)
    assert step[-1] / step[0] > 2.5  # ~ (4.3 / 2.3)^2


def test_occlusion_shadow_band_has_the_width_of_similar_triangles(speckles):
    # a box whose front face is at z1 = 1.5 m, 0.4 m wide, in front of a wall at z2 = 3 m
    bv, bf = box_mesh([1.5, -0.2, -0.2], [1.7, 0.2, 0.2])
    frame = _frame([_wall(3.0), MeshInstance(1, bv, bf)], speckle_map=speckles)
    # The projector sits at y = -b.  The camera (origin) sees the wall beside the box's +y edge
    # (y = 0.2 at z1) from y = 0.2 z2 / z1 = 0.4; the projector ray past that edge reaches the
    # wall at y = -b + (0.2 + b) z2 / z1 = 0.475: the band [0.4, 0.475] is lit for neither,
    # b (z2 - z1) / z1 = 0.075 m wide, f b (z2 - z1) / (z1 z2) = 14.28 px at the wall.  On the -y side
    # the projector's shadow lies behind the box as seen from the camera: no band.
    y_near, y_far = 0.2 * 3.0 / 1.5, -0.075 + (0.2 + 0.075) * 3.0 / 1.5
    assert y_far - y_near == pytest.approx(0.075 * (3.0 - 1.5) / 1.5)
    width_px = F_PX * 0.075 * (3.0 - 1.5) / (1.5 * 3.0)
    assert width_px == pytest.approx(14.28, abs=0.01)
    rays = pixel_rays(kinect_spec())
    y_hit = frame.range_clean_m * rays[..., 1]
    seen = frame.extras["visible_both"]
    for v in range(190, 291, 10):  # rows crossing the box, away from its top and bottom edges
        wall = frame.object_id[v] == 0
        y = y_hit[v]
        inside = wall & (y > y_near + 2e-3) & (y < y_far - 2e-3)
        outside = wall & ((y < y_near - 2e-3) | (y > y_far + 2e-3))
        assert not seen[v][inside].any() and seen[v][outside].all(), v
        band = wall & ~seen[v]
        assert abs(int(band.sum()) - width_px) <= 1.0, (v, int(band.sum()))
        assert (y[band] > 0).all()  # only on the +y side of the box
    assert seen[frame.object_id == 1].all()  # the box's front face faces both
    # the middle of the band stays a hole after the 9x9 window and the 3.1 px hole filling
    middle = (frame.object_id == 0) & (np.abs(y_hit - (y_near + y_far) / 2) < 0.015)
    middle[:190] = middle[291:] = False
    assert middle.sum() > 100 and not frame.valid[middle].any()


def test_range_limits_and_black_surfaces_give_no_depth(speckles):
    for x in (0.5, 7.0):  # nearer than 0.7 m, farther than 6 m
        frame = _frame([_wall(x)], speckle_map=speckles)
        assert not frame.valid.any() and not frame.extras["visible_both"].any()
        assert np.isfinite(frame.range_clean_m).all()
        assert (frame.depth16() == 0).all()
    frame = _frame([_wall(3.0)], speckle_map=speckles, reflectivity=[0.0])
    assert frame.extras["visible_both"].all() and not frame.extras["speckle"].any() and not frame.valid.any()
    assert (frame.intensity == 0).all()


def test_sensor_pose_moves_the_camera_and_projector(speckles):
    # sensor 1 m forward, yawed 180 deg: it looks back at a wall at x = -2 m, 3 m away
    pose = pose_matrix(rotation_rpy(0.0, 0.0, math.pi), [1.0, 0.0, 0.0])
    frame = _frame([_wall(-2.0)], speckle_map=speckles, pose=pose, time_s=4.5)
    assert frame.start_time_s == 4.5 and frame.header.pose_time_s.tolist() == [4.5]
    np.testing.assert_array_equal(frame.header.pose_world, pose[None])
    np.testing.assert_allclose(frame.depth_m[frame.valid], FB / _quantize(FB / 3.0), rtol=2e-6)
    assert frame.valid.mean() > 0.95


def test_random_streams(speckles):
    spec = kinect_spec(sigma_disparity_px=0.3)
    meshes = [_wall(3.0)]
    with pytest.raises(DepthSpecError, match="rng"):
        _frame(meshes, spec=spec, speckle_map=speckles, rng=None)
    rng = np.random.default_rng(3)
    a = _frame(meshes, spec=spec, speckle_map=speckles, rng=rng)
    b = _frame(meshes, spec=spec, speckle_map=speckles, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a.range_m, b.range_m)
    # with the pattern given: one draw, the noise key; pixel p's disparity noise is the counter-based normal (key, p)
    twin = np.random.default_rng(3)
    key = streams.draw_key(twin)
    assert rng.random() == twin.random()
    lit = np.flatnonzero(a.extras["visible_both"].ravel())
    assert len(lit) > 100000
    depth = a.range_clean_m.ravel()[lit] * a.rays_sensor[..., 0].ravel()[lit]
    d_true = np.float32(spec.focal_baseline_px_m) / depth
    expected = quantize_disparity(d_true + streams.normals(key, lit) * np.float32(0.3), spec.disparity_step_px)
    assert a.extras["disparity_measured_px"].ravel()[lit].tobytes() == expected.tobytes()
    measured = a.extras["disparity_measured_px"]
    assert 0.2 < np.std(measured) < 0.4  # the noise, on the 1/8 px grid
    np.testing.assert_array_equal(measured * 8, np.round(measured * 8))
    # without a speckle map the pattern is drawn from rng first: same seed, same frame
    engine = make_engine(ENGINE, meshes)
    quiet = kinect_spec(sigma_disparity_px=0.0)  # no noise: rng=None is enough once the pattern is given
    scene = SceneOptics(reflectivity_by_object=[0.5])
    c = simulate(quiet, engine, static_pose_fn(np.eye(4)), scene=scene,
                 request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(9)))
    d = simulate(quiet, engine, static_pose_fn(np.eye(4)), scene=scene,
                 request=FrameRequest(start_time_s=0.0, rng=None,
                                      speckle_map=draw_speckle_map(quiet, np.random.default_rng(9))))
    np.testing.assert_array_equal(c.extras["speckle"], d.extras["speckle"])
    with pytest.raises(DepthSpecError, match="speckle_map"):
        simulate(quiet, engine, static_pose_fn(np.eye(4)), scene=scene,
                 request=FrameRequest(start_time_s=0.0, rng=None))


def test_bad_inputs_are_rejected(speckles):
    engine = make_engine(ENGINE, [_wall(3.0, object_id=4)])
    spec = kinect_spec(sigma_disparity_px=0.0)  # no noise, so rng=None reaches the checks below
    with pytest.raises(DepthSpecError, match="object id 4"):
        simulate(spec, engine, static_pose_fn(np.eye(4)), scene=SceneOptics(reflectivity_by_object=[0.5, 0.5]),
                 request=FrameRequest(start_time_s=0.0, rng=None, speckle_map=speckles))
    with pytest.raises(DepthSpecError, match=r"\(1, 4, 4\)"):
        simulate(spec, engine, lambda t: np.eye(4), scene=SceneOptics(reflectivity_by_object=np.full(5, 0.5)),
                 request=FrameRequest(start_time_s=0.0, rng=None, speckle_map=speckles))
    with pytest.raises(DepthSpecError, match="shape"):
        simulate(spec, engine, static_pose_fn(np.eye(4)), scene=SceneOptics(reflectivity_by_object=np.full(5, 0.5)),
                 request=FrameRequest(start_time_s=0.0, rng=None, speckle_map=np.zeros((10, 10), bool)))


def test_floor_seen_at_a_pitch_is_measured_through_the_window():
    # a ground plane 1 m below a sensor pitched 30 deg down: slanted disparity across rows
    v, f = quad_mesh([[-1, -10, -1.0], [20, -10, -1.0], [20, 10, -1.0], [-1, 10, -1.0]])
    pose = pose_matrix(rotation_rpy(0.0, math.radians(30.0), 0.0), [0.0, 0.0, 0.0])
    frame = _frame([MeshInstance(0, v, f)], pose=pose)
    in_range = frame.extras["visible_both"]
    assert in_range.mean() > 0.5
    # the window keeps nearly every speckle on a smooth slanted surface and filling closes the gaps,
    # away from the pattern's left edge (up to 37 px of disparity here) and from the 6 m range limit
    assert frame.extras["window_valid"][frame.extras["speckle"]].mean() > 0.98
    inner = in_range.copy()
    inner[:, :45] = False
    inner[:np.flatnonzero(in_range.any(axis=1))[0] + 10] = False
    assert inner.sum() > 200_000 and frame.valid[inner].mean() > 0.999
    error = np.abs(frame.depth_m - frame.depth_clean_m)[frame.valid & in_range]
    z = frame.depth_clean_m[frame.valid & in_range]
    assert np.all(error <= 3 * depth_step_m(z, kinect_spec()) + 1e-3)


def test_default_random_error_follows_khoshelham_at_1_2_4_m():
    # Khoshelham & Oude Elberink 2012: sigma_z = z^2 sigma_d / (f b), about 4 cm at 5 m: 1.6 / 6.4 / 25.6 mm.
    spec = kinect_spec()
    assert spec.sigma_disparity_px == pytest.approx(0.04 * spec.fx_px * spec.baseline_m / 25.0, rel=1e-12)
    assert khoshelham_sigma_depth_m(np.array([1.0, 5.0])) == pytest.approx([0.0016, 0.04], rel=1e-12)
    pattern = draw_speckle_map(spec, np.random.default_rng(7))
    for z in (1.0, 2.0, 4.0):
        frame = _frame([_wall(z)], spec=spec, speckle_map=pattern, rng=np.random.default_rng(1))
        depth = frame.depth_m[frame.valid]
        assert depth.size > 250_000
        assert abs(depth.mean() - z) < 1e-3 * z
        assert np.std(depth) == pytest.approx(float(khoshelham_sigma_depth_m(z)), rel=0.30), z
    # the noiseless camera: a wall square to the sensor has no scatter at all
    quiet = _frame([_wall(4.0)], speckle_map=pattern)
    assert np.std(quiet.depth_m[quiet.valid]) < 1e-6 * 4.0  # float32 rounding of z = range * ray_x only


@pytest.mark.parametrize("world", ["one scene", "kept static scene", "moving box"])
def test_the_mitsuba_frame_made_in_dr_jit_is_the_numpy_path_byte_for_byte(world, monkeypatch, speckles):
    # issue 15: on the Mitsuba engine the camera rays, their trace, the projector rays towards the in-range
    # hits, their trace and the (noisy) quantised disparities are one Dr.Jit kernel; every array of the frame
    # is the numpy path's (fused=False), bit for bit: misses, pixels out of range, projector shadows included
    from railcert.harness.frames import transform_points
    from railcert.sensors.engines import mitsuba_engine
    from railcert.sensors.engines.testing import grid_mesh

    mitsuba_engine.clear_shared_scenes()
    # in the camera's frame: a wall of 512 triangles at 3.5 m and boxes before it that shadow the projector's
    # light, all turned (no normal along an axis); sky and far ground beside them
    wall_v, wall_f = grid_mesh(16, 16, 5.0, 3.0)
    wall_v = wall_v @ rotation_rpy(0.0, -math.pi / 2, 0.0).T + [3.5, 0.5, 0.0]
    scene_pose = pose_matrix(rotation_rpy(0.2, -0.1, 0.4), [1.0, -2.0, 0.5])
    box_v, box_f = box_mesh([1.5, -0.3, -0.4], [1.8, 0.1, 0.3])
    key = {"geometry_key": "test/kinect-wall"} if world == "kept static scene" else {}
    meshes = [MeshInstance(0, transform_points(scene_pose, wall_v), wall_f, **key),
              MeshInstance(1, transform_points(scene_pose, box_v), box_f),
              MeshInstance(2, transform_points(scene_pose, box_v + [0.9, 0.8, 0.2]), box_f)]
    if world == "moving box":
        meshes.append(MeshInstance(3, *box_mesh([-0.15] * 3, [0.15] * 3), motion=lambda times: scene_pose @ pose_matrix(
            rotation_rpy(0.4, 0.3, 0.2), np.stack([1.2 + 0 * times, 0.5 * times - 0.6, 0 * times], axis=-1))))
    reflectivity = [0.6, 0.5, 0.0, 0.7]  # box 2 black: no speckle
    fused, general = make_engine("mitsuba", meshes), make_engine("mitsuba", meshes, fused=False)
    if world == "kept static scene":
        assert len(fused._groups) == 2
    pose = scene_pose @ pose_matrix(rotation_rpy(0.02, 0.05, -0.04), [0.1, 0.2, 0.3])
    beyond = []
    for pose_now, spec in ((pose, kinect_spec()), (np.eye(4), kinect_spec(sigma_disparity_px=0.0)),
                           (pose, kinect_spec(window=False, fill_radius_px=0.0, max_distance_m=3.0))):
        expected, got = numpy_and_fused_frames(lambda engine: simulate(
            spec, engine, static_pose_fn(pose_now), scene=SceneOptics(reflectivity_by_object=reflectivity),
            request=FrameRequest(start_time_s=0.4, rng=np.random.default_rng(5), speckle_map=speckles)),
            general, fused, monkeypatch)
        assert_same_frame(got, expected)
        if pose_now is pose:
            seen = set(np.unique(expected.object_id).tolist())
            assert {-1, 0, 1, 2} <= seen and (world != "moving box" or 3 in seen)
            depth = expected.range_clean_m * expected.rays_sensor[..., 0]
            in_range = (depth >= spec.min_distance_m) & (depth <= spec.max_distance_m)
            shadow = in_range & ~expected.extras["visible_both"]  # the projector's light does not reach them
            assert expected.valid.sum() > 2000 and (shadow.sum() > 1000 or spec.max_distance_m < 3.5)
            beyond.append(int((~in_range & (expected.object_id >= 0)).sum()))
    assert beyond[0] == 0 and beyond[1] > 100000  # the wall at 3.5 m lies beyond max_distance_m=3
    mitsuba_engine.clear_shared_scenes()


def test_replayed_kinect_frames_read_the_current_frame_and_engine(monkeypatch, speckles):
    # on a static scene the kernel runs under dr.freeze: each replay must trace the engine it is given (two
    # cases' engines: the same kept wall, their own box at two places) and read the frame's own pose, noise key,
    # spec constants and scene table (the numpy path's frame each time)
    import drjit as dr  # heavy: only this test looks at the recordings

    from railcert.sensors.depth import kinect
    from railcert.sensors.engines import mitsuba_engine
    from railcert.sensors.engines.testing import grid_mesh

    mitsuba_engine.clear_shared_scenes()
    wall_v, wall_f = grid_mesh(32, 32, 5.0, 3.0)
    wall = MeshInstance(0, wall_v @ rotation_rpy(0.0, -math.pi / 2, 0.0).T + [3.5, 0.0, 0.0], wall_f,
                        geometry_key="test/kinect-replay-wall")
    box_v, box_f = box_mesh([1.5, -0.3, -0.4], [1.8, 0.1, 0.3])
    boxes = {"box left": MeshInstance(1, box_v, box_f), "box right": MeshInstance(1, box_v + [0.2, 0.6, 0.1], box_f)}
    engines = {name: make_engine("mitsuba", [wall, box]) for name, box in boxes.items()}
    general = {name: make_engine("mitsuba", [wall, box], fused=False) for name, box in boxes.items()}
    assert all(len(engine._groups) == 2 for engine in engines.values())
    replayed = kinect._replayed(dr)
    recorded = []
    for round_ in range(3):
        scene = SceneOptics(reflectivity_by_object=[0.6, 0.3 + 0.2 * round_])
        for k, name in enumerate(engines):
            spec = kinect_spec(sigma_disparity_px=0.05 * (round_ + 1 + k), max_distance_m=4.0 - 0.1 * round_)
            pose = pose_matrix(rotation_rpy(0.01 * round_, 0.02 * k, -0.03 * round_), [0.05 * round_, 0.0, 0.1])
            expected, got = numpy_and_fused_frames(lambda engine: simulate(
                spec, engine, static_pose_fn(pose), scene=scene,
                request=FrameRequest(start_time_s=0.1 * round_, rng=np.random.default_rng(10 * round_ + k),
                                     speckle_map=speckles)), general[name], engines[name], monkeypatch)
            assert_same_frame(got, expected)
            assert {0, 1} <= set(np.unique(expected.object_id[expected.valid]).tolist())
            recorded.append(replayed.n_recordings)
    assert recorded[0] >= 1, "the frames ran under dr.freeze"
    assert recorded[-1] == recorded[-3], "the last round replayed both engines' recordings"
    mitsuba_engine.clear_shared_scenes()


@pytest.mark.parametrize("density, window_px", [(0.12, 9), (0.5, 9), (0.9, 11), (0.7, 15)])
def test_the_window_rule_in_dr_jit_is_the_numpy_function_bit_for_bit(density, window_px):
    # issue 15: speckle._window_on_pairs_dr sums each speckle's window as numpy.add.reduceat does (the first
    # term, then numpy's pairwise summation of the rest: one by one below 8 terms, else eight running sums);
    # windows from 1 to 121 speckles, measured and unmeasured ones, disparities of any size; beyond 129 terms
    # (a 15 x 15 window at 70 %) it declines and the numpy function runs
    from railcert.sensors.depth.speckle import _window_on_pairs, _window_on_pairs_dr

    fused = make_engine("mitsuba", [_wall(3.0)]).fused_trace()  # the kernel's Dr.Jit and variant, as a frame's
    dr, m = fused.dr, fused.m
    rng = np.random.default_rng(int(density * 100) + window_px)
    pattern = SpeckleMap(rng.random((60, 80)) < density)
    pairs = pattern.window_pairs(window_px)
    counts = pairs.expected.astype(int)
    for unmeasured, zeros in ((0.3, 0.05), (0.8, 0.3), (0.0, 0.0)):  # -0.0 sums keep their sign only in order
        value = (rng.uniform(5.0, 80.0, len(pairs.pixel)) * 10.0 ** rng.uniform(-3, 1, len(pairs.pixel))).astype(
            np.float32)
        value[rng.random(len(value)) < unmeasured] = np.nan
        value[rng.random(len(value)) < zeros] = -0.0
        for threshold, fraction in ((0.5, 2 / 3), (1e9, 0.1)):
            expected = _window_on_pairs(pairs, value, threshold_px=threshold, min_fraction=fraction)
            got = _window_on_pairs_dr(dr, m, pairs, value, threshold_px=threshold, min_fraction=fraction)
            if counts.max() - 1 > 128:
                assert got is None
                continue
            assert got[0].dtype == expected[0].dtype and got[1].dtype == expected[1].dtype
            assert got[0].tobytes() == expected[0].tobytes()
            assert got[1].tobytes() == expected[1].tobytes()
    # rests summed one by one (the sparse pattern's windows) and in one or several blocks of 8
    assert counts.max() >= 10 and (density > 0.2 or counts.min() <= 8) and (density < 0.5 or counts.max() >= 26)
