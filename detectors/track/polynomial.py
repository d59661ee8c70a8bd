"""Rotated second-order polynomials (thesis §5.9.1-5.9.2) and track candidates (§5.9.3, Algorithm A.2).

All coordinates are isotropic IPM coordinates ``(u, v)`` (one unit = one
lateral IPM pixel, :class:`~railcert.detectors.track.ipm.IpmMap`).

Rotated polynomial (§5.9.2)
---------------------------
A curve is the tuple ``(a0, a1, a2, theta, u0, v0)``: in the local frame

.. math::

    x' = (u - u_0)\\cos\\theta + (v - v_0)\\sin\\theta, \\qquad
    y' = -(u - u_0)\\sin\\theta + (v - v_0)\\cos\\theta

it is ``y' = a_2 x'^2 + a_1 x' + a_0`` (eq. 5.10).  Fitting: ``theta`` is the
direction of the least-squares line through the points (``cv2.fitLine``,
``theta = atan(dy / dx)``), ``(u0, v0)`` the "leftmost" point, i.e. the one
with the smallest ``x'``; the coefficients are the least-squares solution of
eq. 5.11 that the pseudo-inverse gives (eq. 5.13; computed from the normal
equations on a rescaled ``x'``, and batched over candidates for speed).

Evaluation interval (eq. 5.14-5.17): the rectangle (the IPM image) is taken
into the local frame; its corners bound ``x'`` (5.14, 5.15); the parabola's
intersections with the four edges that lie on the edges are the valid ones
and their extreme ``x'`` give the interval (5.16, 5.17).  Fewer than two
valid intersections: the curve is not evaluated.  Samples that fall outside
the rectangle (a parabola that leaves and re-enters it) are dropped, so the
curve is only evaluated "within the rotated rectangle".

Matching score (eq. 5.18)
-------------------------
Eq. 5.18 itself is missing from our copy of the thesis (the text between
Fig. 40 and Fig. 41 is lost); what survives says that the score is zero for
a perfect match, grows with the mismatch, and uses the two "strongest
properties": the rails lie half a track width either side of the centreline,
and the centreline passes through ``P_zero``.  We therefore define it as the
mean absolute deviation, in isotropic pixels,

.. math::

    m = \\frac{1}{N + 1}\\Big(\\sum_{q \\in \\text{rail end points}}
        \\big|\\, r(q) \\mp \\tfrac{w}{2} \\big| + |r(I_{zero})|\\Big)

where ``r`` is the signed normal distance of a point from the fitted
centreline (``(y' - f(x')) / sqrt(1 + f'(x')^2)``, positive to the right in
the image), ``-w/2`` for left-rail and ``+w/2`` for right-rail end points,
``w`` the rail-head axis distance.  The threshold ``t_c`` (not given in the
thesis) defaults to 4 px (8 cm at 2 cm per pixel).

Algorithm A.2 (candidates, near slice first)
--------------------------------------------
Each candidate holds ``I_zero`` (eq. 5.19) and at most one centreline segment
per slice.  For every pair of a slice, its centreline ``m`` is fitted
together with every candidate of the previous slices; if the score is below
``t_c`` a candidate of more than two "segments" (``I_zero`` counts as one) is
*updated* with ``m``, a younger one is copied into a *new* candidate with
``m``.  Then ``m`` with ``I_zero`` alone becomes a new candidate if it
scores below ``t_c``.  Choices where A.2 is silent: candidates are matched
against their state at the start of the slice (so a slice adds at most one
segment to a candidate); if several pairs of a slice fit a mature candidate,
the best-scoring one updates it; at most ``max_candidates`` are kept (most
segments, then lowest score).  Selection (§5.9.3.1): most segments, ties by
the lowest score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .ipm import IpmMap
from .segments import centre_segment

__all__ = ["RotatedPolynomial", "fit_rotated_polynomial", "evaluation_interval", "sample_rotated_polynomial",
           "image_zero_point", "matching_score", "TrackCandidate", "build_track_candidates",
           "select_best_candidate", "DEFAULT_T_C_PX"]

#: Default ``t_c`` (matching-score threshold), isotropic pixels.
DEFAULT_T_C_PX = 4.0


@dataclass(frozen=True)
class RotatedPolynomial:
    """``(a0, a1, a2, theta, u0, v0)`` of §5.9.2 (module docstring)."""

    a0: float
    a1: float
    a2: float
    theta: float
    u0: float
    v0: float

    def to_local(self, points: npt.ArrayLike) -> np.ndarray:
        """``(x', y')`` of points ``(u, v)``: ndarray of shape (N, 2)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2) - (self.u0, self.v0)
        c, s = np.cos(self.theta), np.sin(self.theta)
        return np.column_stack([p[:, 0] * c + p[:, 1] * s, -p[:, 0] * s + p[:, 1] * c])

    def from_local(self, local: npt.ArrayLike) -> np.ndarray:
        """``(u, v)`` of local points ``(x', y')``: ndarray of shape (N, 2)."""
        q = np.asarray(local, dtype=np.float64).reshape(-1, 2)
        c, s = np.cos(self.theta), np.sin(self.theta)
        return np.column_stack([self.u0 + q[:, 0] * c - q[:, 1] * s, self.v0 + q[:, 0] * s + q[:, 1] * c])

    def __call__(self, x_local: npt.ArrayLike) -> np.ndarray:
        """``f(x') = a2 x'^2 + a1 x' + a0`` (eq. 5.10)."""
        x = np.asarray(x_local, dtype=np.float64)
        return (self.a2 * x + self.a1) * x + self.a0

    def derivative(self, x_local: npt.ArrayLike) -> np.ndarray:
        """``f'(x') = 2 a2 x' + a1``, the slope of the curve in its local frame."""
        return 2.0 * self.a2 * np.asarray(x_local, dtype=np.float64) + self.a1

    def signed_distance(self, points: npt.ArrayLike) -> np.ndarray:
        """Normal distance of points from the curve, positive towards ``+u`` (image right), shape (N,).

        First-order: ``(y' - f(x')) / sqrt(1 + f'(x')^2)`` with the sign of the
        local ``y'`` axis's ``u`` component.
        """
        local = self.to_local(points)
        r = (local[:, 1] - self(local[:, 0])) / np.sqrt(1.0 + self.derivative(local[:, 0]) ** 2)
        side = -np.sin(self.theta)
        return r * (1.0 if side >= 0 else -1.0)

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.a0, self.a1, self.a2, self.theta, self.u0, self.v0)


def _fit_batch(points, mask) -> np.ndarray:
    """Rotated-polynomial fits of ``C`` point sets at once: ``points (C, N, 2)``, ``mask (C, N)`` -> ``(C, 6)``.

    The line direction is the principal axis of the points (the L2 line of
    ``cv2.fitLine``, in closed form for a 2 x 2 covariance); ``x'`` is scaled to
    at most 1 and the normal equations of eq. 5.11 are solved (directly when
    regular, else with the pseudo-inverse), which is eq. 5.13's minimum-norm
    least-squares solution; the coefficients are then unscaled.
    """
    pts = np.asarray(points, dtype=np.float64)
    m = np.asarray(mask, dtype=np.float64)
    count = m.sum(axis=1)
    mean = np.einsum("cn,cnk->ck", m, pts) / count[:, None]
    d = (pts - mean[:, None, :]) * m[:, :, None]
    sxx = np.einsum("cn,cn->c", d[..., 0], d[..., 0])
    sxy = np.einsum("cn,cn->c", d[..., 0], d[..., 1])
    syy = np.einsum("cn,cn->c", d[..., 1], d[..., 1])
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)           # in (-pi/2, pi/2]: atan(dy/dx) of the line
    c, s = np.cos(theta), np.sin(theta)
    x_raw = pts[..., 0] * c[:, None] + pts[..., 1] * s[:, None]
    first = np.argmin(np.where(m > 0, x_raw, np.inf), axis=1)  # the "leftmost" point becomes the origin
    origin = pts[np.arange(len(pts)), first]
    rel = pts - origin[:, None, :]
    xl = rel[..., 0] * c[:, None] + rel[..., 1] * s[:, None]
    yl = -rel[..., 0] * s[:, None] + rel[..., 1] * c[:, None]
    scale = np.maximum(np.max(np.abs(xl) * m, axis=1), 1e-9)
    xs = xl / scale[:, None]
    design = np.stack([np.ones_like(xs), xs, xs * xs], axis=-1) * m[:, :, None]   # eq. 5.11, masked rows
    normal = np.einsum("cni,cnj->cij", design, design)
    rhs = np.einsum("cni,cn->ci", design, yl * m)
    # Regular normal equations (>= 3 distinct x') are solved directly; the rank-deficient ones (two
    # points, coincident x') with the pseudo-inverse, which gives eq. 5.13's minimum-norm solution.
    scale_n = np.maximum(np.einsum("cii->c", normal), 1e-300)
    regular = np.abs(np.linalg.det(normal)) > 1e-10 * scale_n ** 3
    coef = np.empty((len(pts), 3))
    if regular.any():
        coef[regular] = np.linalg.solve(normal[regular], rhs[regular][..., None])[..., 0]
    if not regular.all():
        coef[~regular] = np.einsum("cij,cj->ci", np.linalg.pinv(normal[~regular], rcond=1e-12), rhs[~regular])
    return np.column_stack([coef[:, 0], coef[:, 1] / scale, coef[:, 2] / scale ** 2, theta, origin])


def _signed_distance_batch(params, points) -> np.ndarray:
    """:meth:`RotatedPolynomial.signed_distance` for ``params (C, 6)`` and ``points (C, N, 2)`` -> ``(C, N)``."""
    a0, a1, a2, theta, u0, v0 = (params[:, k][:, None] for k in range(6))
    c, s = np.cos(theta), np.sin(theta)
    du, dv = points[..., 0] - u0, points[..., 1] - v0
    xl = du * c + dv * s
    yl = -du * s + dv * c
    r = (yl - ((a2 * xl + a1) * xl + a0)) / np.sqrt(1.0 + (2.0 * a2 * xl + a1) ** 2)
    return r * np.where(-s >= 0, 1.0, -1.0)


def fit_rotated_polynomial(points: npt.ArrayLike) -> RotatedPolynomial:
    """Fit a rotated second-order polynomial (§5.9.2, eq. 5.10-5.13).

    Parameters
    ----------
    points : array_like of shape (N, 2), N >= 2
        ``(u, v)`` points.

    Returns
    -------
    RotatedPolynomial
        ``theta`` is the direction of the least-squares (L2) line through the
        points, as ``cv2.fitLine`` gives it; the coefficients are the
        minimum-norm least-squares solution (with two distinct points the fit
        is the line, ``a2 = 0``).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        raise ValueError(f"fit_rotated_polynomial: need at least 2 points, got {len(pts)}")
    return RotatedPolynomial(*(float(v) for v in _fit_batch(pts[None], np.ones((1, len(pts)), bool))[0]))


def evaluation_interval(poly: RotatedPolynomial, rectangle: tuple[float, float, float, float]
                        ) -> tuple[float, float] | None:
    """The ``x'`` interval in which the curve lies inside a rectangle (eq. 5.14-5.17).

    Parameters
    ----------
    poly : RotatedPolynomial
    rectangle : (u_min, v_min, u_max, v_max)

    Returns
    -------
    (u_l, u_u) or None
        None when fewer than two valid edge intersections exist.
    """
    u_min, v_min, u_max, v_max = (float(r) for r in rectangle)
    corners = poly.to_local([(u_min, v_min), (u_max, v_min), (u_max, v_max), (u_min, v_max)])
    lower, upper = corners[:, 0].min(), corners[:, 0].max()                        # eq. 5.14, 5.15
    xs = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        d = b - a
        c2 = poly.a2 * d[0] ** 2
        c1 = 2.0 * poly.a2 * a[0] * d[0] + poly.a1 * d[0] - d[1]
        c0 = poly.a2 * a[0] ** 2 + poly.a1 * a[0] + poly.a0 - a[1]
        if abs(c2) > 1e-15:
            disc = c1 * c1 - 4.0 * c2 * c0
            if disc < 0:
                continue
            root = np.sqrt(disc)
            ss = ((-c1 - root) / (2 * c2), (-c1 + root) / (2 * c2))
        elif abs(c1) > 1e-15:
            ss = (-c0 / c1,)
        else:
            continue
        xs.extend(a[0] + s * d[0] for s in ss if -1e-12 <= s <= 1.0 + 1e-12)    # valid: on the edge
    if len(xs) < 2:
        return None
    lo, hi = max(lower, min(xs)), min(upper, max(xs))                              # eq. 5.16, 5.17
    return (float(lo), float(hi)) if hi > lo else None


def sample_rotated_polynomial(poly: RotatedPolynomial, rectangle: tuple[float, float, float, float], *,
                              step: float = 1.0) -> np.ndarray:
    """Points of the curve inside the rectangle, every ``step`` along ``x'``: ndarray of shape (N, 2) ``(u, v)``."""
    interval = evaluation_interval(poly, rectangle)
    if interval is None:
        return np.zeros((0, 2))
    lo, hi = interval
    x = np.append(np.arange(lo, hi, step), hi)
    pts = poly.from_local(np.column_stack([x, poly(x)]))
    u_min, v_min, u_max, v_max = rectangle
    tol = 1e-6 * max(1.0, abs(u_max - u_min), abs(v_max - v_min))   # the interval ends lie on the edges
    inside = (pts[:, 0] >= u_min - tol) & (pts[:, 0] <= u_max + tol) & (pts[:, 1] >= v_min - tol) & \
        (pts[:, 1] <= v_max + tol)
    pts = pts[inside]
    pts[:, 0] = np.clip(pts[:, 0], u_min, u_max)
    pts[:, 1] = np.clip(pts[:, 1], v_min, v_max)
    return pts


def image_zero_point(ipm: IpmMap, *, p_zero_m: npt.ArrayLike = (0.0, 0.0)) -> np.ndarray:
    """``I_zero`` (eq. 5.19): ``P_zero`` in isotropic IPM coordinates, shape (2,).

    Eq. 5.19 places ``P_zero`` on the image's centre axis at
    ``(d_zero + ROI_near) / ROI_length * IPM_height`` rows behind the near
    edge.  Our train frame has its origin at ``P_zero`` (rail height) and the
    ROI distances are measured from it, so ``I_zero`` is simply the IPM
    coordinate of ``p_zero_m = (0, 0)``: ``near_m / longitudinal_resolution``
    rows below the bottom row, in the column of ``y = 0``.
    """
    return ipm.train_to_iso(np.asarray(p_zero_m, dtype=np.float64))


def matching_score(poly: RotatedPolynomial, left_points: npt.ArrayLike, right_points: npt.ArrayLike,
                   i_zero: npt.ArrayLike, *, rail_distance_px: float) -> float:
    """The matching score of a fitted centreline (our reconstruction of eq. 5.18; module docstring).

    Parameters
    ----------
    poly : RotatedPolynomial
        The fitted centreline.
    left_points, right_points : array_like of shape (N, 2)
        End points of the left and right rail segments.
    i_zero : array_like of shape (2,)
    rail_distance_px : float
        ``w``, the distance between the rail-head axes (isotropic pixels).

    Returns
    -------
    float
        Mean absolute deviation, pixels; 0 for a perfect track.
    """
    half = 0.5 * rail_distance_px
    left = np.abs(poly.signed_distance(left_points) + half)
    right = np.abs(poly.signed_distance(right_points) - half)
    zero = np.abs(poly.signed_distance(np.asarray(i_zero).reshape(1, 2)))
    return float((left.sum() + right.sum() + zero.sum()) / (left.size + right.size + 1))


@dataclass(frozen=True, eq=False)
class TrackCandidate:
    """A track candidate of Algorithm A.2.

    Attributes
    ----------
    slices : tuple of int
        Slice index of each supporting segment (0 = nearest).
    centre, left, right : ndarray of shape (K, 2, 2)
        Centreline segments and the rail segments they were averaged from.
    polynomial : RotatedPolynomial
        Centreline fitted to ``I_zero`` and the centre segments' end points.
    score : float
        :func:`matching_score` (pixels).
    """

    slices: tuple
    centre: np.ndarray
    left: np.ndarray
    right: np.ndarray
    polynomial: RotatedPolynomial
    score: float

    @property
    def size(self) -> int:
        """Segments including ``I_zero`` (A.2's "candidate size")."""
        return len(self.slices) + 1


class _Candidates:
    """Candidates as arrays: per slice one (centre, left, right) segment or none."""

    def __init__(self, n_slices: int) -> None:
        self.n = n_slices
        self.centre = np.zeros((0, n_slices, 2, 2))
        self.left = np.zeros((0, n_slices, 2, 2))
        self.right = np.zeros((0, n_slices, 2, 2))
        self.has = np.zeros((0, n_slices), dtype=bool)
        self.params = np.zeros((0, 6))
        self.score = np.zeros(0)

    def __len__(self) -> int:
        return len(self.score)

    def append(self, centre: np.ndarray, left: np.ndarray, right: np.ndarray, has: np.ndarray, params: np.ndarray,
               score: np.ndarray) -> None:
        """Add C candidates: ``centre``, ``left``, ``right`` (C, n, 2, 2) segments in isotropic pixels,
        ``has`` (C, n) bool, ``params`` (C, 6) of :class:`RotatedPolynomial`, ``score`` (C,)."""
        self.centre = np.concatenate([self.centre, centre])
        self.left = np.concatenate([self.left, left])
        self.right = np.concatenate([self.right, right])
        self.has = np.concatenate([self.has, has])
        self.params = np.concatenate([self.params, params])
        self.score = np.concatenate([self.score, score])

    def keep(self, index: np.ndarray) -> None:
        """Keep only the candidates ``index`` selects (indices or a mask), in its order."""
        for name in ("centre", "left", "right", "has", "params", "score"):
            setattr(self, name, getattr(self, name)[index])


def _fit_and_score(centre, left, right, has, i_zero, rail_distance_px):
    """Fit the centreline of ``I_zero`` + the set segments and score it, for a stack of candidates."""
    c = len(has)
    n = has.shape[1]
    pts = np.concatenate([np.broadcast_to(i_zero, (c, 1, 2)), centre.reshape(c, 2 * n, 2)], axis=1)
    point_mask = np.concatenate([np.ones((c, 1), bool), np.repeat(has, 2, axis=1)], axis=1)
    params = _fit_batch(pts, point_mask)
    half = 0.5 * rail_distance_px
    rail_mask = np.repeat(has, 2, axis=1)
    probe = np.concatenate([left.reshape(c, 2 * n, 2), right.reshape(c, 2 * n, 2), pts[:, :1]], axis=1)
    r = _signed_distance_batch(params, probe)
    expected = np.concatenate([np.full(2 * n, -half), np.full(2 * n, half), [0.0]])
    weight = np.concatenate([rail_mask, rail_mask, np.ones((c, 1), bool)], axis=1)
    deviation = np.abs(r - expected) * weight
    return params, deviation.sum(axis=1) / weight.sum(axis=1)


def build_track_candidates(slice_pairs: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]], *, i_zero: npt.ArrayLike,
                           rail_distance_px: float, t_c_px: float = DEFAULT_T_C_PX,
                           max_candidates: int = 256) -> list[TrackCandidate]:
    """Build track candidates from the segment pairs of every slice (Algorithm A.2).

    Parameters
    ----------
    slice_pairs : sequence (nearest slice first) of sequences of (left, right)
        Each pair is two segments, arrays of shape (2, 2) (isotropic coordinates).
    i_zero : array_like of shape (2,)
        :func:`image_zero_point`.
    rail_distance_px : float
        Rail-head axis distance in isotropic pixels.
    t_c_px : float
        Candidates must score below it.
    max_candidates : int
        Cap on the list (most segments, then lowest score, are kept).

    Returns
    -------
    list of TrackCandidate
        Every candidate at the end (the fits of a slice -- every pair with
        every candidate, and every pair with ``I_zero`` -- are one batch).
    """
    i_zero = np.asarray(i_zero, dtype=np.float64).reshape(2)
    n = len(slice_pairs)
    cands = _Candidates(n)
    for s, pairs in enumerate(slice_pairs):
        if len(pairs) == 0:
            continue
        c0, npairs = len(cands), len(pairs)
        lefts = np.asarray([p[0] for p in pairs], dtype=np.float64).reshape(npairs, 2, 2)
        rights = np.asarray([p[1] for p in pairs], dtype=np.float64).reshape(npairs, 2, 2)
        mids = centre_segment(lefts, rights)
        # One batch per slice: every (pair, candidate) extension, then every pair with I_zero alone.
        total = npairs * c0 + npairs
        centre = np.zeros((total, n, 2, 2))
        lft, rgt = np.zeros_like(centre), np.zeros_like(centre)
        has = np.zeros((total, n), dtype=bool)
        if c0:
            centre[:npairs * c0] = np.tile(cands.centre, (npairs, 1, 1, 1))
            lft[:npairs * c0] = np.tile(cands.left, (npairs, 1, 1, 1))
            rgt[:npairs * c0] = np.tile(cands.right, (npairs, 1, 1, 1))
            has[:npairs * c0] = np.tile(cands.has, (npairs, 1))
        pair_of = np.concatenate([np.repeat(np.arange(npairs), c0), np.arange(npairs)])
        centre[:, s], lft[:, s], rgt[:, s], has[:, s] = mids[pair_of], lefts[pair_of], rights[pair_of], True
        params, score = _fit_and_score(centre, lft, rgt, has, i_zero, rail_distance_px)
        ok = score < t_c_px
        ext_ok = ok[:npairs * c0].reshape(npairs, c0)
        ext_score = np.where(ext_ok, score[:npairs * c0].reshape(npairs, c0), np.inf)
        mature = cands.has.sum(axis=1) >= 2                 # "size > 2" with I_zero counted
        # Mature candidates: updated in place by their best-fitting pair of this slice.
        if c0:
            best_pair = np.argmin(ext_score, axis=0)
            update = mature & np.isfinite(ext_score[best_pair, np.arange(c0)])
            rows = best_pair[update] * c0 + np.flatnonzero(update)
            cands.centre[update], cands.left[update], cands.right[update] = centre[rows], lft[rows], rgt[rows]
            cands.has[update], cands.params[update], cands.score[update] = has[rows], params[rows], score[rows]
        # Young candidates (I_zero + one segment) are copied into new ones; then each pair with I_zero.
        young_rows = np.flatnonzero((ext_ok & ~mature[None, :]).ravel())
        new_rows = np.concatenate([young_rows, npairs * c0 + np.flatnonzero(ok[npairs * c0:])])
        if new_rows.size:
            cands.append(centre[new_rows], lft[new_rows], rgt[new_rows], has[new_rows], params[new_rows],
                         score[new_rows])
        if len(cands) > max_candidates:
            order = np.lexsort((cands.score, -cands.has.sum(axis=1)))
            cands.keep(order[:max_candidates])
    out = []
    for k in range(len(cands)):
        sl = np.flatnonzero(cands.has[k])
        out.append(TrackCandidate(tuple(int(v) for v in sl), cands.centre[k, sl], cands.left[k, sl],
                                  cands.right[k, sl], RotatedPolynomial(*(float(v) for v in cands.params[k])),
                                  float(cands.score[k])))
    return out


def select_best_candidate(candidates: Sequence[TrackCandidate]) -> TrackCandidate | None:
    """§5.9.3.1: the candidate with the most segments; ties go to the lowest matching score."""
    if not candidates:
        return None
    return min(candidates, key=lambda c: (-len(c.slices), c.score))
