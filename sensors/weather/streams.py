"""Order-independent per-ray random numbers for the weather models (counter-based streams).

The LiDAR simulations keep a ray's randomness independent of which other
rays are simulated, so time slices merge byte for byte into the single pass
(thesis §6.5.2): eq. 6.2's per-ray normals are one draw over the **full**
rotation, indexed by firing position (:func:`railcert.sensors.lidar.velodyne.simulate`).
Weather needs a *variable* number of draws per ray (how many drops lie in a
beam, then a range and a diameter for each), which a fixed-size draw cannot
index.  So the weather draws exactly one 64-bit key from the frame's
generator and derives every other number from it by position:

.. math::

    u(k, p, j) = \\mathrm{mix}\\big(k + \\gamma\\,(p\\,2^{20} + j + 1)\\big) / 2^{64},

the ``(p 2^20 + j)``-th output of the SplitMix64 generator seeded with ``k``
(Steele, Lea and Flood, "Fast splittable pseudorandom number generators",
OOPSLA 2014: ``gamma = 0x9E3779B97F4A7C15`` and the MurmurHash3-style
finaliser ``mix``; SplitMix64 passes TestU01's BigCrush).  SplitMix64 is a
counter-based generator -- its i-th output is a pure function of the seed
and i -- so ray ``p``'s draw ``j`` can be computed for any subset of rays, in
any order (the idea of Salmon et al., "Parallel random numbers: as easy as 1,
2, 3", SC 2011).  ``p`` is the ray's firing position in the full scan,
``j < 2**20`` its draw counter.

Nothing here touches a global random state.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["MAX_DRAWS_PER_RAY", "draw_key", "uniforms"]

#: Draw counters per ray (``j`` in ``[0, 2**20)``).
MAX_DRAWS_PER_RAY = 1 << 20
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_SHIFT = np.uint64(20)


def draw_key(rng: np.random.Generator) -> np.uint64:
    """The frame's weather key: exactly one ``rng.integers(0, 2**64, dtype=uint64)`` draw.

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    numpy.uint64
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"weather needs a numpy.random.Generator, got {type(rng).__name__}")
    return np.uint64(rng.integers(0, 2**64, dtype=np.uint64))


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's output function (in place on a uint64 array; wraps modulo 2**64)."""
    z ^= z >> _S30
    z *= _M1
    z ^= z >> _S27
    z *= _M2
    z ^= z >> _S31
    return z


def uniforms(key: np.uint64, ray_ids: npt.ArrayLike, counter: npt.ArrayLike) -> np.ndarray:
    """Uniform numbers in the open interval (0, 1), one per ``(ray_ids[i], counter[i])``.

    Parameters
    ----------
    key : numpy.uint64 or int
        From :func:`draw_key`.
    ray_ids : array_like of int, shape (N,)
        Firing positions in the full scan (>= 0).
    counter : int or array_like of int, shape (N,)
        Draw number of each ray, ``0 <= counter < MAX_DRAWS_PER_RAY``.

    Returns
    -------
    ndarray of shape (N,), float64
        ``((mix(...) >> 11) + 0.5) / 2**53``: 53 random bits, never 0 or 1 (safe under ``log``).
    """
    ray = np.asarray(ray_ids, dtype=np.int64)
    j = np.broadcast_to(np.asarray(counter, dtype=np.int64), ray.shape)
    if ray.size and (ray.min() < 0 or j.min() < 0 or j.max() >= MAX_DRAWS_PER_RAY):
        raise ValueError(f"ray ids must be >= 0 and draw counters in [0, {MAX_DRAWS_PER_RAY})")
    index = (ray.astype(np.uint64) << _SHIFT) + j.astype(np.uint64) + np.uint64(1)
    z = np.uint64(key) + index * _GAMMA
    _mix(z)
    return ((z >> _S11).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)
