"""Contours (§5.6), line segments (§5.7) and pair filtering (§5.8, eq. 5.8-5.9)."""

import math

import numpy as np
import pytest

from railcert.detectors.track.segments import (THESIS_T_ALPHA_DEG, THESIS_T_D_PX, centre_segment, filter_segment_pairs,
                                      fit_line_segments, rail_centre_distance_m, segment_angle_deg,
                                      segment_distance, slice_contours, slice_segments)

W = 75.35     # 1.507 m rail-axis distance at 2 cm per pixel


def test_thesis_thresholds_and_rail_distance():
    assert THESIS_T_ALPHA_DEG == 11.0 and THESIS_T_D_PX == 10.0
    assert rail_centre_distance_m() == pytest.approx(1.507)
    assert rail_centre_distance_m(1.0, 0.067) == pytest.approx(1.067)


def test_two_bars_give_one_segment_each_per_slice():
    img = np.zeros((400, 400), np.uint8)
    img[:, 100:102] = 1
    img[:, 175:177] = 1
    img[100:103, 300] = 1                       # a speck: too few contour points
    img[250:258, 330] = 1                       # 8 rows = 35 units long: too short a segment
    per_slice = slice_segments(img, aspect=5.0, n_slices=10, min_contour_points=10, min_length_px=50.0)
    assert len(per_slice) == 10
    for k, seg in enumerate(per_slice):
        assert seg.shape == (2, 2, 2)
        seg = seg[np.argsort(seg[:, 0, 0])]
        np.testing.assert_allclose(seg[:, :, 0], [[100.5, 100.5], [175.5, 175.5]], atol=1e-3)
        np.testing.assert_allclose(seg[0, :, 1], [5.0 * 40 * k, 5.0 * (40 * k + 39)], atol=1e-3)  # far end first
    contours = slice_contours(img, n_slices=10, min_contour_points=1)
    assert sum(len(c) for c in contours) == 2 * 10 + 1 + 1      # bars in every slice, the speck, the short bar
    assert all(c[:, 1].min() >= 40 * k and c[:, 1].max() < 40 * (k + 1) for k, cs in enumerate(contours) for c in cs)


def test_line_fit_of_a_slanted_blob():
    v = np.arange(0, 40)
    u = 50 + 0.5 * v
    contour = np.column_stack([np.round(u), v])
    seg = fit_line_segments([contour], aspect=1.0, min_length_px=10)[0]
    direction = seg[1] - seg[0]
    assert math.degrees(math.atan2(direction[0], direction[1])) == pytest.approx(math.degrees(math.atan(0.5)),
                                                                                   abs=0.5)
    assert seg[0, 1] < seg[1, 1]


def test_infimum_distance_eq_5_8():
    a = np.array([[0.0, 0.0], [0.0, 10.0]])
    assert segment_distance(a, a + (3.0, 0.0)) == pytest.approx(3.0)
    assert segment_distance(a, [[3.0, 14.0], [3.0, 20.0]]) == pytest.approx(5.0)       # end to end
    assert segment_distance(a, [[-5.0, 5.0], [5.0, 5.0]]) == 0.0                      # crossing
    assert segment_distance(a, [[2.0, 5.0], [8.0, 5.0]]) == pytest.approx(2.0)        # end to interior
    rng = np.random.default_rng(5)
    s1, s2 = rng.uniform(-10, 10, (50, 2, 2)), rng.uniform(-10, 10, (50, 2, 2))
    t = np.linspace(0, 1, 401)
    p1 = s1[:, None, 0] + t[None, :, None] * (s1[:, 1] - s1[:, 0])[:, None]
    p2 = s2[:, None, 0] + t[None, :, None] * (s2[:, 1] - s2[:, 0])[:, None]
    brute = np.linalg.norm(p1[:, :, None] - p2[:, None, :], axis=-1).min(axis=(1, 2))
    got = segment_distance(s1, s2)
    assert np.all(got <= brute + 1e-9) and np.all(brute - got < 0.08)   # sampling step <= 28 / 400


def test_angle_between_segments():
    a = np.array([[0.0, 0.0], [0.0, 10.0]])
    assert segment_angle_deg(a, a[::-1]) == pytest.approx(0.0)
    assert segment_angle_deg(a, [[0.0, 0.0], [10.0, 0.0]]) == pytest.approx(90.0)
    assert segment_angle_deg(a, [[0.0, 0.0], [1.0, 1.0]]) == pytest.approx(45.0)
    assert segment_angle_deg(a, [[0.0, 0.0], [1.0, -1.0]]) == pytest.approx(45.0)


LEFT = np.array([[100.0, 0.0], [100.0, 200.0]])


@pytest.mark.parametrize("delta, accepted", [(0.0, True), (9.99, True), (-9.99, True), (10.0, False),
                                             (-10.0, False), (10.01, False), (-10.5, False)])
def test_pair_distance_threshold(delta, accepted):
    right = LEFT + (W + delta, 0.0)
    pairs = filter_segment_pairs([LEFT, right], distance_px=W)
    assert (len(pairs) == 1) is accepted


@pytest.mark.parametrize("angle, accepted", [(0.0, True), (5.0, True), (10.9, True), (11.1, False), (30.0, False)])
def test_pair_angle_threshold(angle, accepted):
    """The right segment starts exactly w away and leans outwards, so the distance stays w."""
    top = np.array([100.0 + W, 0.0])
    right = np.array([top, top + 200.0 * np.array([math.sin(math.radians(angle)), math.cos(math.radians(angle))])])
    assert segment_distance(LEFT, right) == pytest.approx(W)
    assert (len(filter_segment_pairs([LEFT, right], distance_px=W)) == 1) is accepted


def test_pairs_are_ordered_left_right_and_only_matching_ones():
    right = LEFT + (W, 0.0)
    far = LEFT + (2 * W + 30.0, 0.0)
    tilted = np.array([[100.0 + W, 0.0], [100.0 + W + 80.0, 200.0]])
    segs = np.array([right, far, LEFT, tilted])
    pairs = filter_segment_pairs(segs, distance_px=W)
    assert pairs.tolist() == [[2, 0]]
    assert filter_segment_pairs(segs[:1], distance_px=W).shape == (0, 2)
    np.testing.assert_allclose(centre_segment(LEFT, right), LEFT + (W / 2, 0.0))
    # Custom thresholds
    assert len(filter_segment_pairs([LEFT, LEFT + (W + 15, 0.0)], distance_px=W, t_d_px=20)) == 1


def test_default_head_width_is_the_60e1_profile_of_the_world_builder():
    # the detector keeps its own copy (detectors never import the world builder): it must stay the catalogue's
    from railcert.detectors.track.segments import DEFAULT_HEAD_WIDTH_M
    from railcert.harness.world.rails import rail_profile

    assert DEFAULT_HEAD_WIDTH_M == rail_profile("60E1").head_width_m
