"""The thesis's *detection error* (§5.11): lateral centreline error over the distance ahead."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["centreline_error_m", "lateral_at_m"]


def lateral_at_m(centreline_m: npt.ArrayLike, distances_m: npt.ArrayLike) -> np.ndarray:
    """Lateral position ``y`` of a centreline at distances ``x`` (linear interpolation).

    Parameters
    ----------
    centreline_m : array_like of shape (N, 2)
        ``(x ahead, y left)`` in the train frame, metres (any order; sorted by ``x`` here).
    distances_m : array_like of shape (K,)

    Returns
    -------
    ndarray of shape (K,)
        NaN outside ``[min x, max x]`` (where the line does not reach) and for fewer than 2 points.
    """
    line = np.asarray(centreline_m, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(distances_m, dtype=np.float64).ravel()
    line = line[np.all(np.isfinite(line), axis=1)]
    if len(line) < 2:
        return np.full(d.shape, np.nan)
    line = line[np.argsort(line[:, 0], kind="stable")]
    y = np.interp(d, line[:, 0], line[:, 1])
    tol = 1e-6                                                   # ends reached up to rounding (1 um)
    return np.where((d >= line[0, 0] - tol) & (d <= line[-1, 0] + tol), y, np.nan)


def centreline_error_m(detected: npt.ArrayLike, truth: npt.ArrayLike, *,
                       distances_m: npt.ArrayLike = np.arange(5, 46, 5), signed: bool = False) -> np.ndarray:
    """Horizontal (lateral, train frame) distance between two centrelines at given distances ahead.

    Parameters
    ----------
    detected, truth : array_like of shape (N, 2), (M, 2)
        Centrelines ``(x ahead, y left)`` in metres, train frame.
    distances_m : array_like of shape (K,)
        Distances ahead at which to compare (default 5, 10, ..., 45 m).
    signed : bool
        Return ``y_detected - y_truth`` instead of its absolute value.

    Returns
    -------
    ndarray of shape (K,)
        The *detection error* of §5.11 ("the horizontal difference (w.r.t. the
        train coordinate system) between the detected centerline and the ground
        truth centerline"), NaN where either line does not reach.
    """
    diff = lateral_at_m(detected, distances_m) - lateral_at_m(truth, distances_m)
    return diff if signed else np.abs(diff)
