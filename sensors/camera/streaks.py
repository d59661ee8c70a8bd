"""Rain and snow streaks in a camera frame: the particles' time-averaged pixel coverage, and its compositing.

Particles come from :func:`railcert.sensors.camera.precipitation.sample_particles`, their radiance from
:mod:`railcert.sensors.camera.particle_light`.

Streaks
-------
Each streak is sampled at ``n = ceil(length) + 1`` instants (a point per pixel of length, which bilinear
splats reconstruct without ripple)
at the midpoints of ``n`` equal parts of the exposure; at each, the particle's disc (diameter
``w = D f / z`` px) deposits its area ``(pi / 4) w^2 / n`` (px^2, i.e. a time-averaged covered share of
a pixel) bilinearly at the projected position (Brown-Conrady distortion as the camera model),
discs wider than 1.5 px split into a sunflower pattern of points (streaks shorter than the disc) or
into a line of chord-weighted points across the streak (the disc swept along it, end caps left
out).  The camera-frame position is exact at the start, middle and end of the exposure and
quadratic in between.  Above :data:`~railcert.sensors.camera.precipitation.MAX_STREAK_POINTS` points the least-covering particles are
dropped (a higher threshold, reported).  A pixel's total covered
share ``C`` and the coverage-weighted particle radiance ``S`` composite with the rendered radiance
``L_b`` (Garg & Nayar, "Vision and rain", *IJCV* 75 (2007) 3-27, §4: a drop changes a pixel in
proportion to the time ``tau`` it covers it, ``I = (1 - tau/T) I_b + (tau/T) I_drop``):

.. math::

    L = L_b (1 - \\min(C, 1)) + S \\min(C, 1) / C.

A particle hidden from the camera at mid-exposure (a ray test against the scene, by the renderer)
is dropped entirely (a streak passing behind an edge is not cut; stated).

Radiance of a drop
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .model import CameraSpec, project_points
from .precipitation import MAX_STREAK_POINTS, Particles, peak_coverage

__all__ = ["accumulate_streaks", "composite"]

_SPLAT_CHUNK = 1 << 16  # points per pass: small arrays stay in cache (4-6x faster than 1 << 20)
_SPLAT_FLUSH = 1 << 22  # splat entries held before one bincount over the image


def _fibonacci_disc(m: int) -> np.ndarray:
    """``m`` points of a unit disc, equal-area (sunflower pattern), shape (m, 2)."""
    j = np.arange(m) + 0.5
    r = np.sqrt(j / m)
    phi = j * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def accumulate_streaks(particles: Particles, radiance: ArrayLike, spec: CameraSpec,
                       sensor_pose_at: Callable[[np.ndarray], np.ndarray], *, time_s: float, exposure_s: float,
                       max_points: int = 2048,
                       point_budget: int | None = MAX_STREAK_POINTS) -> tuple[np.ndarray, np.ndarray, float]:
    """Coverage ``C`` (H, W) and coverage-weighted particle radiance ``S`` (H, W, c) of the particles' streaks.

    A particle's camera-frame position is evaluated exactly at the start, middle and end of the
    exposure (the camera's pose at each) and interpolated quadratically in between: exact for a
    camera moving at constant rotation, and to second order in the rotation over the exposure.

    Parameters
    ----------
    particles : Particles
    radiance : ndarray of shape (N, c)
        Band radiance of each particle as the camera sees it (channels: 1 grey, 3 RGB).
    spec : CameraSpec
    sensor_pose_at : callable
        ``T_world_camera`` at times (N,) -> (N, 4, 4).
    time_s, exposure_s : float, keyword-only
        The exposure ``[time_s, time_s + exposure_s]``.
    max_points : int, keyword-only
        Most instants one streak is sampled at.
    point_budget : int or None, keyword-only
        Most points of all streaks: beyond it, the particles of least peak coverage
        (:func:`~railcert.sensors.camera.precipitation.peak_coverage`) are dropped until the rest fit -- the
        thinning of :func:`~railcert.sensors.camera.precipitation.sample_particles` at a higher threshold,
        which is returned.  None: no budget.

    Returns
    -------
    coverage : ndarray of shape (H, W), float64
        Time-averaged covered share of each pixel (may exceed 1 where particles overlap).
    weighted : ndarray of shape (H, W, c), float64
        ``sum_i c_i L_i``.
    min_coverage : float
        The thinning threshold the drawn particles satisfy (``particles.min_coverage`` unless the budget raised it).
    """
    h, w = spec.height_px, spec.width_px
    radiance = np.asarray(radiance, dtype=np.float64).reshape(len(particles), -1)
    splat = _Splat(h, w, radiance)
    if len(particles) == 0:
        return (*splat.images(), particles.min_coverage)
    geo = _streak_geometry(particles, spec, sensor_pose_at, time_s=time_s, exposure_s=exposure_s,
                           max_points=max_points)
    threshold = particles.min_coverage
    if point_budget is not None and geo.per.sum() > point_budget:
        threshold = _apply_point_budget(geo, particles, exposure_s, point_budget, threshold)
    starts = np.concatenate([[0], np.cumsum(geo.per)])
    # chunks of whole particles, about _SPLAT_CHUNK points each
    cut = np.searchsorted(starts, np.arange(_SPLAT_CHUNK, starts[-1] + _SPLAT_CHUNK, _SPLAT_CHUNK))
    bounds = sorted(set([0, len(particles)] + [int(min(max(c, 1), len(particles))) for c in cut]))
    discs: dict[int, np.ndarray] = {}
    for a, b in zip(bounds[:-1], bounds[1:]):
        idx = np.arange(a, b)
        reps = geo.per[idx]
        if reps.sum() == 0:
            continue
        pid = np.repeat(idx, reps)
        local = np.arange(reps.sum()) - np.repeat(starts[idx] - starts[a], reps)
        uv, depth, weight = _streak_points(geo, particles, spec, pid, local, discs)
        splat.add(uv, depth, weight, pid)
    return (*splat.images(), threshold)


@dataclass
class _StreakGeometry:
    """Per particle: camera-frame positions at the exposure's start, middle and end, and its sampling."""

    b0: np.ndarray         # (N, 3) body frame at the start
    bm: np.ndarray         # (N, 3) at mid-exposure
    b1: np.ndarray         # (N, 3) at the end
    n_t: np.ndarray        # (N,) instants along the streak (0: not drawn)
    n_d: np.ndarray        # (N,) points per instant across the disc
    across: np.ndarray     # (N,) bool: a line of points across the streak (else a sunflower disc)
    perp: np.ndarray       # (N, 2) unit image direction across the streak
    per: np.ndarray        # (N,) points in all: n_t n_d
    focal_px: float


def _streak_geometry(particles: Particles, spec: CameraSpec, sensor_pose_at: Callable[[np.ndarray], np.ndarray], *,
                     time_s: float, exposure_s: float, max_points: int) -> _StreakGeometry:
    f = math.sqrt(spec.fx_px * spec.fy_px)
    t0 = float(time_s)
    t1 = t0 + float(exposure_s)
    knots = np.array([t0, 0.5 * (t0 + t1), t1])
    poses = np.asarray(sensor_pose_at(knots), dtype=np.float64)
    body = [(particles.at(t) - poses[j, :3, 3]) @ poses[j, :3, :3] for j, t in enumerate(knots)]  # R^T (p - o)
    b0, bm, b1 = body
    uv0, _, _ = project_points(spec, b0)
    uv1, _, _ = project_points(spec, b1)
    length = np.linalg.norm(uv1 - uv0, axis=1)
    good = np.isfinite(length)
    n_t = np.where(good, np.clip(np.ceil(np.nan_to_num(length)) + 1, 1, max_points), 0).astype(np.int64)
    w_ref = np.where(bm[:, 0] > 0, particles.diameter_mm * 1e-3 * f / np.maximum(bm[:, 0], 1e-9), 0.0)
    wide = w_ref > 1.5
    # a wide disc on a short streak: the whole disc (sunflower points); on a long one: a line of points across
    # the streak, weighted by the disc's chord (the disc swept along the streak), without the end caps
    across = wide & (np.nan_to_num(length) > w_ref)
    n_d = np.where(wide, np.where(across, np.clip(np.ceil(w_ref) + 1, 2, 256),
                                  np.clip(np.ceil(w_ref * w_ref), 1, 1024)), 1).astype(np.int64)
    direction = np.where(good[:, None], (uv1 - uv0) / np.maximum(np.nan_to_num(length), 1e-12)[:, None], 0.0)
    perp = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    return _StreakGeometry(b0, bm, b1, n_t, n_d, across, perp, n_t * n_d, f)


def _apply_point_budget(geo: _StreakGeometry, particles: Particles, exposure_s: float, point_budget: int,
                        threshold: float) -> float:
    """Drop the least-covering particles until the rest fit ``point_budget``; returns the raised threshold."""
    c = peak_coverage(particles.diameter_mm, np.maximum(geo.bm[:, 0], 1e-9),
                      -particles.velocity_m_s[:, 2], exposure_s, geo.focal_px)
    order = np.argsort(-c, kind="stable")
    fits = np.cumsum(geo.per[order]) <= point_budget
    cut = int(np.count_nonzero(fits))
    threshold = max(threshold, float(c[order[cut]]) * (1.0 + 1e-12)) if cut < len(order) else threshold
    keep = c >= threshold
    geo.per = np.where(keep, geo.per, 0)
    geo.n_t = np.where(keep, geo.n_t, 0)
    return threshold


def _streak_points(geo: _StreakGeometry, particles: Particles, spec: CameraSpec, pid: np.ndarray, local: np.ndarray,
                   discs: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image positions (P, 2), depths (P,) and covered areas (P,) px^2 of points ``local`` of particles ``pid``."""
    f = geo.focal_px
    nt, nd = geo.n_t[pid], geo.n_d[pid]
    j_t = local // nd
    j_d = local % nd
    tau = ((j_t + 0.5) / nt)[:, None]
    points = geo.b0[pid] * ((1.0 - tau) * (1.0 - 2.0 * tau)) + geo.bm[pid] * (4.0 * tau * (1.0 - tau)) + \
        geo.b1[pid] * (tau * (2.0 * tau - 1.0))
    uv, depth, _ = project_points(spec, points)
    wpx = particles.diameter_mm[pid] * 1e-3 * f / np.maximum(depth, 1e-9)
    weight = (math.pi / 4.0) * wpx * wpx / nt
    multi = nd > 1
    if multi.any():
        offs = np.zeros((len(pid), 2))
        line = multi & geo.across[pid]
        disc = multi & ~geo.across[pid]
        for m_count in np.unique(nd[disc]):
            if m_count not in discs:
                discs[m_count] = _fibonacci_disc(int(m_count))
            sel = disc & (nd == m_count)
            offs[sel] = discs[m_count][j_d[sel]] * (0.5 * wpx[sel])[:, None]
            weight[sel] /= m_count
        if line.any():
            x = 2.0 * (j_d[line] + 0.5) / nd[line] - 1.0
            chord = np.sqrt(np.maximum(0.0, 1.0 - x * x))
            # normalise the chord weights over each particle's nd points: sum_j sqrt(1 - x_j^2)
            norms = np.ones(int(nd[line].max()) + 1)
            for m_count in np.unique(nd[line]):
                xx = 2.0 * (np.arange(m_count) + 0.5) / m_count - 1.0
                norms[m_count] = float(np.sqrt(1.0 - xx * xx).sum())
            weight[line] *= chord / norms[nd[line]]
            offs[line] = geo.perp[pid[line]] * (x * 0.5 * wpx[line])[:, None]
        uv = uv + offs
    return uv, depth, weight


class _Splat:
    """Bilinear splats of streak points into the coverage and weighted-radiance images.

    Entries are held and summed with one bincount per image for many chunks: the sums keep the
    points' order, so the images are deterministic.
    """

    def __init__(self, h: int, w: int, radiance: np.ndarray) -> None:
        self.h, self.w, self.radiance = h, w, radiance
        self.channels = radiance.shape[1]
        self.coverage = np.zeros(h * w)
        self.weighted = np.zeros((h * w, self.channels))
        self.pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.held = 0

    def add(self, uv: np.ndarray, depth: np.ndarray, weight: np.ndarray, pid: np.ndarray) -> None:
        h, w = self.h, self.w
        ok = (depth > 0) & (uv[:, 0] > -1.0) & (uv[:, 0] < w) & (uv[:, 1] > -1.0) & (uv[:, 1] < h)
        u, v, weight, pid = uv[ok, 0], uv[ok, 1], weight[ok], pid[ok]
        fu, fv = np.floor(u), np.floor(v)
        au, av = u - fu, v - fv
        iu, iv = fu.astype(np.int64), fv.astype(np.int64)
        cu = np.concatenate([iu, iu + 1, iu, iu + 1])
        cv = np.concatenate([iv, iv, iv + 1, iv + 1])
        ww = np.concatenate([(1 - au) * (1 - av), au * (1 - av), (1 - au) * av, au * av]) * np.tile(weight, 4)
        inside = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
        ww = ww[inside]
        self.pending.append((cv[inside] * w + cu[inside], ww, ww[:, None] * self.radiance[np.tile(pid, 4)[inside]]))
        self.held += len(ww)
        if self.held > _SPLAT_FLUSH:
            self._flush()

    def _flush(self) -> None:
        if self.pending:
            size = self.h * self.w
            flat = np.concatenate([p[0] for p in self.pending])
            self.coverage[:] += np.bincount(flat, weights=np.concatenate([p[1] for p in self.pending]), minlength=size)
            lw = np.concatenate([p[2] for p in self.pending])
            for c in range(self.channels):
                self.weighted[:, c] += np.bincount(flat, weights=lw[:, c], minlength=size)
        self.pending, self.held = [], 0

    def images(self) -> tuple[np.ndarray, np.ndarray]:
        """``(coverage (H, W), weighted (H, W, c))`` with every held entry added."""
        self._flush()
        return self.coverage.reshape(self.h, self.w), self.weighted.reshape(self.h, self.w, self.channels)


def composite(background: ArrayLike, coverage: ArrayLike, weighted: ArrayLike) -> np.ndarray:
    """``L_b (1 - min(C, 1)) + S min(C, 1) / C`` (module docstring); shapes (H, W) or (H, W, 3)."""
    bg = np.asarray(background, dtype=np.float64)
    c = np.asarray(coverage, dtype=np.float64)
    s = np.asarray(weighted, dtype=np.float64)
    clipped = np.minimum(c, 1.0)
    scale = np.where(c > 0.0, clipped / np.where(c > 0.0, c, 1.0), 0.0)
    if bg.ndim == 2:
        return bg * (1.0 - clipped) + s[..., 0] * scale
    return bg * (1.0 - clipped)[..., None] + s * scale[..., None]

