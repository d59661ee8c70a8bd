"""The dynamic track mask (thesis §5.4, eq. 5.4).

Consecutive frames see nearly the same track, so pixels far from the previous
detection ``C_{t-1}`` are masked.  The mask is the band between the two curves
parallel to ``C_{t-1}`` at ``+- w_mask / 2``,

.. math::

    w_{mask} = w_{track} + \\frac{\\lambda}{1 - \\Delta t}          \\qquad (5.4)

with ``Delta t`` the age of ``C_{t-1}`` in seconds and ``lambda`` the growth
factor (metres).  Tracks older than ``max_age_s`` (thesis: one second) are no
longer used: the mask then covers the whole image.

Choices made here
-----------------
* ``w_track``: the thesis's "track width" is its (metre-gauge) track, 1 m.  For a
  mask that must contain both rail heads we default to the distance between
  the *outer* edges of the rail heads, ``gauge + 2 * head_width``
  (1.435 + 2 * 0.072 = 1.579 m for standard gauge and 60E1, EN 13674-1), so at
  ``Delta t = 0`` the band just contains both heads and ``lambda`` is the margin.
* Parallel curves are offset along the normal of ``C_{t-1}``; in the IPM this is
  the lateral half-width ``(w_mask / 2) / cos(heading)`` per row.
* Rows ahead of or behind the range ``C_{t-1}`` covers are not masked (the
  previous track says nothing there).
* The mask is applied to the local-maxima image (§5.11: "local maxima
  detection ... after applying the track mask"), so it does not change the
  slice/block thresholds.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .ipm import IpmMap

__all__ = ["DEFAULT_MASK_GROWTH_M", "DEFAULT_MAX_AGE_S", "mask_width_m", "dynamic_mask"]

#: Default ``lambda`` of eq. 5.4 (metres): about 0.5 m extra width at one frame (32 fps), 1 m at 0.5 s.
DEFAULT_MASK_GROWTH_M = 0.5
#: Age after which the previous track is not used (thesis: one second).
DEFAULT_MAX_AGE_S = 1.0


def mask_width_m(age_s: float, *, track_width_m: float, growth_m: float = DEFAULT_MASK_GROWTH_M,
                 max_age_s: float = DEFAULT_MAX_AGE_S) -> float:
    """Mask width of eq. 5.4; ``inf`` when the previous track is ``max_age_s`` old or older.

    Parameters
    ----------
    age_s : float
        ``Delta t``, the age of the previous detection, seconds (>= 0).
    track_width_m, growth_m : float
        ``w_track`` and ``lambda`` (metres).
    max_age_s : float
        Reset age (thesis: 1 s).  Eq. 5.4 has its pole at ``Delta t = 1 s``,
        so values above 1 are capped at 1.

    Returns
    -------
    float
        ``w_track + lambda / (1 - Delta t)`` metres, or ``math.inf``.
    """
    if not (math.isfinite(age_s) and age_s >= 0):
        raise ValueError(f"age_s={age_s!r}: the previous detection's age must be >= 0 s")
    if age_s >= min(max_age_s, 1.0):
        return math.inf
    return float(track_width_m) + float(growth_m) / (1.0 - age_s)


def dynamic_mask(ipm: IpmMap, previous_centreline_m: npt.ArrayLike | None, age_s: float, *, track_width_m: float,
                 growth_m: float = DEFAULT_MASK_GROWTH_M, max_age_s: float = DEFAULT_MAX_AGE_S) -> np.ndarray:
    """The track mask of §5.4 in the IPM image.

    Parameters
    ----------
    ipm : IpmMap
    previous_centreline_m : array_like of shape (N, 2) or None
        ``C_{t-1}``: centreline ``(x ahead, y left)`` in the train frame, metres,
        ordered by ``x``.  None (no previous detection) masks nothing.
    age_s : float
        Age of ``C_{t-1}`` (seconds).
    track_width_m, growth_m, max_age_s : float
        See :func:`mask_width_m`.

    Returns
    -------
    ndarray of shape ipm.shape, bool
        True where pixels are kept.
    """
    h, w = ipm.shape
    if previous_centreline_m is None:
        return np.ones((h, w), dtype=bool)
    width = mask_width_m(age_s, track_width_m=track_width_m, growth_m=growth_m, max_age_s=max_age_s)
    centre = np.asarray(previous_centreline_m, dtype=np.float64).reshape(-1, 2)
    if not math.isfinite(width) or len(centre) < 2:
        return np.ones((h, w), dtype=bool)
    order = np.argsort(centre[:, 0])
    cx, cy = centre[order, 0], centre[order, 1]
    heading = np.arctan2(np.gradient(cy), np.gradient(cx))
    x_rows, _ = ipm.to_train(np.arange(h), np.zeros(h))
    covered = (x_rows >= cx[0]) & (x_rows <= cx[-1])
    y_centre = np.interp(x_rows, cx, cy)
    half = 0.5 * width / np.maximum(np.cos(np.interp(x_rows, cx, heading)), 1e-3)
    _, y_cols = ipm.to_train(np.zeros(w), np.arange(w))
    keep = np.abs(y_cols[None, :] - y_centre[:, None]) <= half[:, None]
    keep[~covered] = True
    return keep
