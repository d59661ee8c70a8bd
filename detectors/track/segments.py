"""Blobs (thesis §5.6), line segments (§5.7) and segment-pair filtering (§5.8, eq. 5.8-5.9).

Coordinates: *isotropic IPM coordinates* ``(u, v) = (column, row * aspect)``
(:class:`~railcert.detectors.track.ipm.IpmMap`), one unit = one lateral IPM pixel, so
lengths, distances and angles are true ground geometry.  A segment is an
array ``(2, 2)`` of its two end points ``[[u0, v0], [u1, v1]]``, ordered with
the *far* end first (smaller ``v``).

Per slice (the bands of rows of §5.5): the contours of the connected
components of the filtered maxima image (``cv2.findContours``, Suzuki-Abe
border following [50]; outer contours, every border pixel) shorter than
``min_contour_points`` are dropped; each remaining contour is approximated by
one straight segment (§5.7): the least-squares line through its points
(``cv2.fitLine``, L2, as the thesis uses for §5.9.2) cut at the extreme
projections of the points; segments shorter than ``min_length_px`` are
dropped.  The thesis gives no values for either length threshold; the
defaults (20 contour points, 50 px = 1 m at 2 cm) keep rail pieces of a
4 m slice and drop isolated maxima after the ``VV`` dilation.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from .maxima import slice_bounds

__all__ = ["THESIS_T_ALPHA_DEG", "THESIS_T_D_PX", "slice_contours", "fit_line_segments", "slice_segments",
           "segment_distance", "segment_angle_deg", "filter_segment_pairs", "centre_segment",
           "rail_centre_distance_m", "DEFAULT_HEAD_WIDTH_M"]

#: Angle threshold of eq. 5.9 (thesis §5.8: 11 degrees).
THESIS_T_ALPHA_DEG = 11.0
#: Distance tolerance of eq. 5.9 (thesis §5.8: ten pixels).
THESIS_T_D_PX = 10.0


#: Rail-head width of 60E1, m (EN 13674-1; 54E1: 0.070, 49E1: 0.067): the detector's default.
DEFAULT_HEAD_WIDTH_M = 0.072


def rail_centre_distance_m(gauge_m: float = 1.435, head_width_m: float = DEFAULT_HEAD_WIDTH_M) -> float:
    """Distance between the two rail-head axes, ``gauge + head_width`` (metres).

    The gauge is measured between the running edges (inner faces of the heads,
    14 mm below the running surface, EN 13848-1); the bright crowns the
    detector finds are centred half a head width outside them.  Defaults:
    standard gauge 1.435 m and the 72 mm head of 60E1 (EN 13674-1; 54E1: 70 mm,
    49E1: 67 mm), 1.507 m.
    """
    return float(gauge_m) + float(head_width_m)


def slice_contours(binary: np.ndarray, *, n_slices: int = 10, min_contour_points: int = 20) -> list[list[np.ndarray]]:
    """Contours of the connected components of each slice (§5.6).

    Parameters
    ----------
    binary : ndarray of shape (H, W), uint8 or bool
        Filtered local-maxima image.
    n_slices : int
        Bands of rows (:func:`~railcert.detectors.track.maxima.slice_bounds`); slice 0 is the top (far) band.
    min_contour_points : int
        Contours with fewer points are removed (§5.6, Fig. 35b).

    Returns
    -------
    list (one per slice, far to near) of lists of ndarray of shape (K, 2), int
        Contour points ``(column, row)`` in full-image pixel coordinates.
    """
    img = (np.asarray(binary) != 0).astype(np.uint8)
    bounds = slice_bounds(img.shape[0], n_slices)
    out = []
    for r0, r1 in zip(bounds[:-1], bounds[1:]):
        contours, _ = cv2.findContours(np.ascontiguousarray(img[r0:r1]), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_NONE)
        kept = []
        for c in contours:
            if len(c) >= min_contour_points:
                pts = c.reshape(-1, 2).astype(np.int64)
                pts[:, 1] += r0
                kept.append(pts)
        out.append(kept)
    return out


def fit_line_segments(contours: Sequence[np.ndarray], *, aspect: float = 1.0,
                      min_length_px: float = 50.0) -> np.ndarray:
    """One straight segment per contour (§5.7), in isotropic coordinates.

    Parameters
    ----------
    contours : sequence of ndarray of shape (K, 2)
        Points ``(column, row)`` (image pixels).
    aspect : float
        Row-to-isotropic scale (:attr:`IpmMap.aspect`).
    min_length_px : float
        Shorter segments are removed (isotropic units).

    Returns
    -------
    ndarray of shape (S, 2, 2), float64
        End points ``(u, v)``, far end (smaller ``v``) first.
    """
    segments = []
    for contour in contours:
        pts = np.asarray(contour, dtype=np.float64).reshape(-1, 2) * (1.0, aspect)
        if len(pts) < 2:
            continue
        vx, vy, x0, y0 = cv2.fitLine(pts.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        d = np.array([vx, vy], dtype=np.float64)
        p0 = np.array([x0, y0], dtype=np.float64)
        t = (pts - p0) @ d
        a, b = p0 + t.min() * d, p0 + t.max() * d
        if np.hypot(*(b - a)) < min_length_px:
            continue
        segments.append([a, b] if a[1] <= b[1] else [b, a])
    return np.array(segments, dtype=np.float64).reshape(-1, 2, 2)


def slice_segments(binary: np.ndarray, *, aspect: float, n_slices: int = 10, min_contour_points: int = 20,
                   min_length_px: float = 50.0) -> list[np.ndarray]:
    """:func:`slice_contours` then :func:`fit_line_segments` per slice: list of (S_k, 2, 2), far to near."""
    return [fit_line_segments(c, aspect=aspect, min_length_px=min_length_px)
            for c in slice_contours(binary, n_slices=n_slices, min_contour_points=min_contour_points)]


def _point_segment_distance(p, a, b):
    ab = b - a
    denom = np.einsum("...i,...i->...", ab, ab)
    t = np.clip(np.einsum("...i,...i->...", p - a, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _segments_cross(a, b, c, d):
    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
    d1, d2 = orient(a, b, c), orient(a, b, d)
    d3, d4 = orient(c, d, a), orient(c, d, b)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def segment_distance(s1: npt.ArrayLike, s2: npt.ArrayLike) -> np.ndarray:
    """Infimum distance between segments (eq. 5.8), broadcasting over leading axes.

    Parameters
    ----------
    s1, s2 : array_like of shape (..., 2, 2)

    Returns
    -------
    ndarray of shape (...)
        ``inf { ||p1 - p2|| : p1 in S1, p2 in S2 }``: 0 if they cross, else the
        smallest end-point-to-segment distance.
    """
    s1 = np.asarray(s1, dtype=np.float64)
    s2 = np.asarray(s2, dtype=np.float64)
    a, b, c, d = s1[..., 0, :], s1[..., 1, :], s2[..., 0, :], s2[..., 1, :]
    dist = np.minimum(np.minimum(_point_segment_distance(a, c, d), _point_segment_distance(b, c, d)),
                      np.minimum(_point_segment_distance(c, a, b), _point_segment_distance(d, a, b)))
    return np.where(_segments_cross(a, b, c, d), 0.0, dist)


def segment_angle_deg(s1: npt.ArrayLike, s2: npt.ArrayLike) -> np.ndarray:
    """Angle between the lines of two segments, degrees in ``[0, 90]`` (Fig. 37), broadcasting."""
    s1 = np.asarray(s1, dtype=np.float64)
    s2 = np.asarray(s2, dtype=np.float64)
    d1 = s1[..., 1, :] - s1[..., 0, :]
    d2 = s2[..., 1, :] - s2[..., 0, :]
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    dot = np.einsum("...i,...i->...", d1, d2)
    return np.degrees(np.arctan2(np.abs(cross), np.abs(dot)))


def filter_segment_pairs(segments: npt.ArrayLike, *, distance_px: float, t_d_px: float = THESIS_T_D_PX,
                         t_alpha_deg: float = THESIS_T_ALPHA_DEG) -> np.ndarray:
    """Pairs of segments of one slice that can be the two rails (eq. 5.9).

    Parameters
    ----------
    segments : array_like of shape (S, 2, 2)
        Segments of one slice (isotropic coordinates).
    distance_px : float
        Target distance ``w`` between the rails (rail-head axes,
        :func:`rail_centre_distance_m`) in isotropic units.
    t_d_px, t_alpha_deg : float
        ``|d(S_i, S_j) - w| < t_d`` and ``angle(S_i, S_j) < t_alpha`` (strict,
        as in eq. 5.9; thesis values 10 px and 11 degrees).

    Returns
    -------
    ndarray of shape (M, 2), int
        Index pairs ``(left, right)``: the first segment lies left of the
        second (smaller mean ``u``).  Ordered by ``left``, then ``right``.
    """
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    n = len(seg)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    i, j = np.triu_indices(n, k=1)
    d = segment_distance(seg[i], seg[j])
    angle = segment_angle_deg(seg[i], seg[j])
    keep = (np.abs(d - distance_px) < t_d_px) & (angle < t_alpha_deg)
    i, j = i[keep], j[keep]
    mean_u = seg[:, :, 0].mean(axis=1)
    swap = mean_u[i] > mean_u[j]
    pairs = np.column_stack([np.where(swap, j, i), np.where(swap, i, j)])
    if len(pairs):
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return pairs.astype(np.int64)


def centre_segment(left: npt.ArrayLike, right: npt.ArrayLike) -> np.ndarray:
    """The centreline segment of a pair (§5.9.3): the averaged far and near end points, shape (2, 2)."""
    return 0.5 * (np.asarray(left, dtype=np.float64) + np.asarray(right, dtype=np.float64))
