"""The slicing vocabulary of every range sensor: scan units, simulation blocks (thesis §6.4.1, §6.5.2).

A scan interval is cut into *scan units* in time order -- a Velodyne's firing
sequences, an Ibeo's mirror steps, a depth camera's frames.  ``(first, last)``
names the units ``first <= j < last`` (``FrameRequest.part``, the depth
cameras' ``frames=``); :func:`even_slices` cuts ``[0, n)`` into contiguous
slices whose lengths differ by at most one; :func:`check_slice` is the one check.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import RangeSensorError

__all__ = ["POSE_SAMPLES", "check_slice", "even_slices", "simulation_blocks"]

#: Where in its simulation interval a block's sensor pose is evaluated (:func:`simulation_blocks`).
POSE_SAMPLES = ("midpoint", "start")


def check_slice(value: Any, n: int, *, name: str = "part", total: str = "n_units",
                error: type[Exception] = RangeSensorError) -> tuple[int, int]:
    """A time slice ``(first, last)`` of ``n`` scan units, checked: ``0 <= first < last <= n``; None is all of them.

    The one check behind every sensor's slicing argument (Velodyne firing
    sequences, Ibeo mirror steps, depth cameras' ``frames``); the message names
    ``name`` and ``total``.

    Returns
    -------
    (int, int)
        ``(first, last)``; ``(0, n)`` for None.

    Raises
    ------
    error
        Not a pair of ints, or outside ``[0, n]``, or empty.
    """
    if value is None:
        return 0, n
    try:
        first, last = value
    except (TypeError, ValueError):
        raise error(f"{name} must be a pair (first, last) of ints, got {value!r}") from None
    for v in (first, last):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise error(f"{name} must be a pair (first, last) of ints, got {value!r}")
    first, last = int(first), int(last)
    if not 0 <= first < last <= n:
        raise error(f"{name} = {value!r} must satisfy 0 <= first < last <= {total} = {n}")
    return first, last


def even_slices(n: int, n_slices: Any, *, what: str = "firing sequences",
                error: type[Exception] = RangeSensorError) -> list[tuple[int, int]]:
    """``[0, n)`` cut into ``n_slices`` contiguous, non-empty ranges whose lengths differ by at most one.

    The one splitting rule behind every sensor's ``slice_bounds``; ``what`` names the units in the message.
    """
    if isinstance(n_slices, bool) or not isinstance(n_slices, (int, np.integer)) or not 1 <= n_slices <= n:
        raise error(f"n_slices must be an int in [1, {n}] (the {what}), got {n_slices!r}")
    edges = [(k * n) // int(n_slices) for k in range(int(n_slices) + 1)]
    return list(zip(edges[:-1], edges[1:]))


def simulation_blocks(start_offsets_s: np.ndarray, *, period_s: float, interval_s: float,
                      pose_sample: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group firings into simulation intervals with one sensor pose each (thesis §6.4.1).

    Parameters
    ----------
    start_offsets_s : ndarray of shape (S,)
        Start time of each firing group (sequence, mirror step) after the scan start, ascending, s.
    period_s : float
        Scan period, s.
    interval_s : float
        Simulation interval, s; 0 gives every group its own interval.
    pose_sample : {"midpoint", "start"}
        Where in its interval a block's pose is evaluated.

    Returns
    -------
    block_of_group : ndarray of shape (S,), int32
        A group belongs to the interval holding its start.
    block_start_s, block_pose_s : ndarray of shape (B,)
        Start of each used interval and the time its pose is evaluated at, s after the scan start.
    """
    if interval_s <= 0.0:
        group_interval = np.arange(len(start_offsets_s))
        starts = start_offsets_s
        ends = np.append(start_offsets_s[1:], period_s)
    else:
        group_interval = np.floor(start_offsets_s / interval_s + 1e-9).astype(np.int64)
        starts = np.arange(int(group_interval.max()) + 1) * interval_s
        ends = np.minimum(starts + interval_s, period_s)
    used, block_of_group = np.unique(group_interval, return_inverse=True)
    block_start, block_end = starts[used], ends[used]
    block_pose = 0.5 * (block_start + block_end) if pose_sample == "midpoint" else block_start.copy()
    return block_of_group.astype(np.int32), block_start, block_pose
