"""The structured-light camera's projected pattern and its image processing (thesis §6.3.4.2-§6.3.4.4).

:class:`SpeckleMap` and :func:`draw_speckle_map` (the projector's pattern, one
per sensor instance), :func:`matching_window` (the 9 x 9 correlation window of
§6.3.4.3) and :func:`fill_holes` (eq. 6.5), as :mod:`railcert.sensors.depth.kinect`
uses them.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from railcert.sensors.range.device import device_array, device_copies

from .kinect_model import _FRACTION_EPS, DepthSpecError, KinectSpec

__all__ = ["SpeckleMap", "SPECKLE_CELL_PX", "draw_speckle_map", "window_weights", "matching_window", "fill_holes"]

@dataclass(frozen=True, eq=False)
class _WindowPairs:
    """Every pair (speckle p, speckle q in p's window, p included) of one speckle mask.

    Speckles are numbered in row-major order; pairs are sorted by ``p`` (each
    ``p`` owns the segment ``start[p]:start[p + 1]``, which is never empty).
    """

    pixel: np.ndarray  # (S,) intp, flat pixel index of speckle s
    speckle_of_pixel: np.ndarray  # (H * W,) int32, speckle index of a pixel, -1 for none
    start: np.ndarray  # (S,) intp, first pair of speckle p
    p: np.ndarray  # (P,) int32
    q: np.ndarray  # (P,) int32
    weight: np.ndarray  # (P,) float32, window_weights at q - p
    expected: np.ndarray  # (S,) float64, speckles in p's window (= its pair count)


def _window_pairs(mask: np.ndarray, window_px: int) -> _WindowPairs:
    h, w = mask.shape
    r = window_px // 2
    pixel = np.flatnonzero(mask.ravel())
    n_s = len(pixel)
    speckle_of_pixel = np.full(h * w, -1, dtype=np.int32)
    speckle_of_pixel[pixel] = np.arange(n_s, dtype=np.int32)
    pw = w + 2 * r
    padded = np.full((h + 2 * r, pw), -1, dtype=np.int32)
    padded[r:r + h, r:r + w] = speckle_of_pixel.reshape(h, w)
    padded = padded.ravel()
    rows, cols = np.divmod(pixel, w)
    centre = (rows + r) * pw + cols + r
    offsets, weights = _window_offsets(window_px)
    ps, qs, ws = [], [], []
    ids = np.arange(n_s, dtype=np.int32)
    for (dy, dx), weight in zip(offsets, weights):
        q = padded[centre + (dy * pw + dx)]
        hit = q >= 0
        ps.append(ids[hit])
        qs.append(q[hit])
        ws.append(np.full(int(hit.sum()), weight, dtype=np.float32))
    p_all = np.concatenate(ps) if ps else np.zeros(0, np.int32)
    order = np.argsort(p_all, kind="stable")
    p_all = p_all[order]
    q_all = np.concatenate(qs)[order] if qs else np.zeros(0, np.int32)
    w_all = np.concatenate(ws)[order] if ws else np.zeros(0, np.float32)
    expected = np.bincount(p_all, minlength=n_s).astype(np.float64)
    start = np.concatenate([[0], np.cumsum(expected[:-1])]).astype(np.intp) if n_s else np.zeros(0, np.intp)
    for a in (pixel, speckle_of_pixel, start, p_all, q_all, w_all, expected):
        a.setflags(write=False)
    return _WindowPairs(pixel, speckle_of_pixel, start, p_all, q_all, w_all, expected)


#: Stand-in for "no measurement" in the window rule: far from any disparity, so it never agrees
#: with a measured one, and finite, so that ``weight * value`` is 0 where the weight is 0.
_UNMEASURED = np.float32(-1.0e6)


def _window_on_pairs(pairs: _WindowPairs, value: np.ndarray, *, threshold_px, min_fraction):
    """The window rule for every speckle, given its disparity ``value`` (S,) float32, NaN if unmeasured.

    Returns the weighted average of the agreeing disparities and the validity of every speckle.
    """
    n_s = len(pairs.pixel)
    if n_s == 0:
        return np.zeros(0, np.float32), np.zeros(0, bool)
    measured = np.isfinite(value)
    value = np.where(measured, value, _UNMEASURED)
    vq = np.take(value, pairs.q)
    diff = np.take(value, pairs.p)
    diff -= vq
    np.abs(diff, out=diff)
    agree = diff <= np.float32(threshold_px)  # an unmeasured q never agrees with a measured p
    weight = pairs.weight * agree
    count = np.add.reduceat(agree.view(np.uint8), pairs.start)  # at most window_px**2 <= 255 for 15x15
    wsum = np.add.reduceat(weight, pairs.start)
    weight *= vq
    wdsum = np.add.reduceat(weight, pairs.start)
    valid = measured & ((count - min_fraction * pairs.expected) > _FRACTION_EPS)
    with np.errstate(invalid="ignore", divide="ignore"):
        average = (wdsum / wsum).astype(np.float32)
    return average, valid


#: The longest run numpy's pairwise summation adds without splitting it (numpy's ``PW_BLOCKSIZE``).
_PAIRWISE_BLOCK = 128


def _window_on_pairs_dr(dr, m, pairs: _WindowPairs, value: np.ndarray, *, threshold_px, min_fraction):
    """:func:`_window_on_pairs` in one Dr.Jit kernel over the speckles, the same bits; None where it cannot be.

    One lane per speckle ``p`` walks its segment of pairs and forms the three sums as
    ``numpy.add.reduceat`` does, operation for operation: the segment's first term, plus the rest summed
    by numpy's pairwise summation (below 8 terms one after the other from ``-0.0``; from 8 up to 128
    terms eight running sums over whole blocks of 8, combined as ``((r0 + r1) + (r2 + r3)) + ((r4 + r5)
    + (r6 + r7))``, then the remaining terms one by one), every step a float32 addition, so no
    reordering and the same rounding.  The lanes' different segment lengths are selects.  ``dr`` and
    ``m`` are Dr.Jit and Mitsuba's variant module (passed in: this module does not import Dr.Jit).
    None when a segment is longer than numpy's block of 128 (its sum would be split again): then the
    numpy function.
    """
    n_s = len(pairs.pixel)
    longest = int(pairs.expected.max()) if n_s else 0
    if n_s == 0 or longest - 1 > _PAIRWISE_BLOCK:
        return None
    q_by_e, weight_by_e, count_n, expected = device_copies(pairs, m, lambda: _pairs_by_place(m, pairs, longest))
    raw = device_array(m.Float, value)  # aligned: the kernel compiles once
    unmeasured = float(_UNMEASURED)

    def substituted(v):
        return dr.select(dr.isfinite(v), v, unmeasured)

    v_p = substituted(raw)
    threshold = float(np.float32(threshold_px))
    rest = count_n - 1  # the terms after the first, m
    blocks_end = (rest >> 3) << 3  # terms in whole blocks of 8 (numpy: n - n % 8 when n >= 8, else none)
    count = dr.zeros(m.UInt32, n_s)
    first = [None, None]
    r = [[None] * 8, [None] * 8]
    res = [dr.full(m.Float, -0.0, n_s), dr.full(m.Float, -0.0, n_s)]

    def combined(r):
        return ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))

    for e in range(longest):
        here = e < count_n
        vq = substituted(dr.gather(m.Float, raw, q_by_e[e], here))
        agree = dr.abs(v_p - vq) <= threshold
        weight = weight_by_e[e] * dr.select(agree, 1.0, 0.0)
        terms = (weight, weight * vq)
        count += dr.select(agree & here, 1, 0)
        if e == 0:
            first = list(terms)
            continue
        i = e - 1  # the term's place among the rest
        in_block = i < blocks_end
        ended = (blocks_end >= 8) & (i == blocks_end)  # the first term after the blocks: combine them first
        for k, term in enumerate(terms):
            if i < 8:
                r[k][i] = dr.select(in_block, term, 0.0)
            else:
                r[k][i % 8] = dr.select(in_block, r[k][i % 8] + term, r[k][i % 8])
            if i >= 8:
                res[k] = dr.select(ended, combined(r[k]), res[k])
            res[k] = dr.select(~in_block & (i < rest), res[k] + term, res[k])
    if longest > 8:  # segments that end on a whole block: their blocks combined at the end
        no_tail = (blocks_end >= 8) & (rest == blocks_end)
        for k in range(2):
            res[k] = dr.select(no_tail, combined(r[k]), res[k])
    wsum, wdsum = (first[k] + res[k] for k in range(2))
    valid = dr.isfinite(raw) & ((m.Float64(count) - min_fraction * expected) > _FRACTION_EPS)
    average = wdsum / wsum
    dr.eval(average, valid)
    return average.numpy(), valid.numpy()


def _pairs_by_place(m, pairs: _WindowPairs, longest: int) -> tuple:
    """The e-th pair of every speckle as one (S,) array per e, read lane by lane by the window's kernel (a
    gather per pair and lane cost 3x the kernel); past a segment's end q = 0, weight 0 (masked there)."""
    n_pairs = pairs.expected.astype(np.intp)
    q_by_e, weight_by_e = [], []
    for e in range(longest):
        j = np.minimum(pairs.start + e, len(pairs.q) - 1)
        here = e < n_pairs
        q_by_e.append(device_array(m.UInt32, np.where(here, pairs.q[j], 0).astype(np.uint32)))
        weight_by_e.append(device_array(m.Float, np.where(here, pairs.weight[j], np.float32(0.0))))
    return q_by_e, weight_by_e, device_array(m.UInt32, n_pairs.astype(np.uint32)), device_array(m.Float64,
                                                                                                  pairs.expected)


@dataclass(frozen=True, eq=False)
class SpeckleMap:
    """The projector's speckle pattern: ``mask[v, u]`` is True where projector pixel ``(v, u)`` carries a speckle.

    Attributes
    ----------
    mask : ndarray of shape (H, W), bool (read-only)
    """

    mask: np.ndarray
    _pairs: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.dtype != np.bool_:
            raise DepthSpecError(f"a speckle map must be a 2-D bool array, got {mask.dtype} {mask.shape}")
        mask = np.array(mask, dtype=bool, copy=True)
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)

    @property
    def density(self) -> float:
        return float(self.mask.mean())

    def window_pairs(self, window_px: int) -> _WindowPairs:
        """The speckle pairs of the matching window (built once per pattern and window size, then cached).

        The cache is shared by equal patterns (keyed by the mask's bytes): a
        sensor instance's pattern redrawn from its seeded stream for every frame
        (:func:`railcert.harness.scan.scan_case`) costs the build once.
        """
        pairs = self._pairs.get(window_px)
        if pairs is None:
            pairs = self._pairs[window_px] = _window_pairs_cached(
                hashlib.sha256(self.mask.tobytes()).digest(), self.mask.shape, window_px, self.mask)
        return pairs


_PAIRS_CACHE: dict = {}
_PAIRS_CACHE_SIZE = 4


def _window_pairs_cached(digest: bytes, shape: tuple, window_px: int, mask: np.ndarray) -> _WindowPairs:
    key = (digest, shape, window_px)
    pairs = _PAIRS_CACHE.pop(key, None)
    if pairs is None:
        pairs = _window_pairs(mask, window_px)
    _PAIRS_CACHE[key] = pairs  # most recently used last
    while len(_PAIRS_CACHE) > _PAIRS_CACHE_SIZE:
        _PAIRS_CACHE.pop(next(iter(_PAIRS_CACHE)))
    return pairs


#: Side of the cells of the stratified speckle map (see :func:`draw_speckle_map`).
SPECKLE_CELL_PX = 3


def draw_speckle_map(spec: KinectSpec, rng: np.random.Generator) -> SpeckleMap:
    """A seeded pseudo-random speckle map with the spec's density (thesis §6.3.4.3).

    The real pattern is far more even than independent random pixels: in
    BlenSor's capture (``kinect_dots.py``, the 47 rows read, see
    :class:`KinectSpec` ``speckle_density``) 79 % of the 3 x 3 cells hold exactly
    one bright spot and only 0.19 % of the positions lie 3.1 px (the
    hole-filling radius) or farther from a spot, where independent pixels of
    the same density leave 3.6 %, which would punch holes into every surface
    after eq. 6.5.  So the map is *stratified*: the image is cut into
    ``SPECKLE_CELL_PX`` x ``SPECKLE_CELL_PX`` cells (3 x 3, from the
    capture), and each cell holds ``floor(m)`` or ``floor(m) + 1`` speckles with
    mean ``m = density * 9`` (one for the default 1/9), at distinct uniformly
    random positions of the cell.  Its density is ``speckle_density`` (up to
    the cells cut by the image border), and 0.005 % of its positions are
    3.1 px or farther from a speckle.

    Draws, in order: ``rng.random((cells_y, cells_x, 9))`` (float64, the
    positions) and ``rng.random((cells_y, cells_x))`` (the cells holding the extra
    speckle), so the same generator state gives the same pattern.

    Returns
    -------
    SpeckleMap
        ``mask`` of shape (H, W): projector pixel ``(v, u)`` carries a speckle.
    """
    if not isinstance(rng, np.random.Generator):
        raise DepthSpecError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    c = SPECKLE_CELL_PX
    h, w = spec.height_px, spec.width_px
    cells_y, cells_x = -(-h // c), -(-w // c)
    mean = spec.speckle_density * c * c
    base = math.floor(mean)
    keys = rng.random((cells_y, cells_x, c * c))
    extra = rng.random((cells_y, cells_x)) < (mean - base)
    count = np.minimum(base + extra.astype(np.intp), c * c)
    # a cell's speckles are its `count` positions with the smallest keys
    kth = np.take_along_axis(np.sort(keys, axis=2), np.maximum(count - 1, 0)[..., None], axis=2)
    chosen = (keys <= kth) & (count[..., None] > 0)
    mask = chosen.reshape(cells_y, cells_x, c, c).transpose(0, 2, 1, 3).reshape(cells_y * c, cells_x * c)
    return SpeckleMap(np.ascontiguousarray(mask[:h, :w]))


# ---------------------------------------------------------------------------------------------
# Matching window (§6.3.4.3) and hole filling (eq. 6.5)
# ---------------------------------------------------------------------------------------------


def window_weights(window_px: int = 9) -> np.ndarray:
    """Weight of a speckle at offset ``(dy, dx)`` from the window centre, ndarray (window_px, window_px).

    The thesis: "the weight depends on the (x, y) distance of the speckles to
    the center speckle" (§6.3.4.3), without the function; this is BlenSor's
    (``kinect.py``): ``1 / ((1.2 dx)^2 + (1.2 dy)^2)``, and 1 at the centre.
    """
    r = window_px // 2
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64)
    with np.errstate(divide="ignore"):
        w = 1.0 / ((1.2 * dx) ** 2 + (1.2 * dy) ** 2)
    w[r, r] = 1.0
    return w


@functools.lru_cache(maxsize=8)
def _window_offsets(window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(dy, dx) of every window offset in row-major order, and its weight (float32)."""
    r = window_px // 2
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    weights = window_weights(window_px).astype(np.float32).ravel()
    weights.setflags(write=False)
    return np.stack([dy.ravel(), dx.ravel()], axis=1), weights


def matching_window(disparity_px: np.ndarray, speckle: np.ndarray, *, window_px: int = 9, threshold_px: float = 0.5,
                    min_fraction: float = 2.0 / 3.0) -> tuple[np.ndarray, np.ndarray]:
    """The matching-window rule of thesis §6.3.4.3 on a disparity map indexed like the speckle map.

    "Only values in the disparity-map that have a corresponding speckle in the
    speckle-map are considered as a valid measurement.  For every potential
    valid measurement a certain amount of speckles within a 9x9 window around
    the point must have disparity values that are within a certain threshold
    to the disparity of the center pixel.  If enough speckles with valid
    values are available the disparity of the current speckle is calculated
    as a weighted average of the valid disparities.  The weight depends on
    the (x, y) distance of the speckles to the center speckle."

    Implemented as in BlenSor (``kinect.py``, ``fast_9x9_window``), whose
    disparity map is indexed by the projector pixel, like the speckle map: a
    speckle ``p`` with a finite disparity is valid when its *agreeing
    speckles* -- the speckles ``q`` of the window around ``p`` (``p`` included)
    with a finite disparity and ``|d(q) - d(p)| <= threshold_px`` -- are more
    than ``min_fraction`` of all the speckles in that window (BlenSor:
    ``numpy.sum(valids) > numpy.sum(dot_window)/1.5``); its new disparity is
    the average of the agreeing disparities weighted with
    :func:`window_weights`.  Windows are cut at the map's border (no speckles
    outside).

    Parameters
    ----------
    disparity_px : array_like of shape (H, W)
        Disparity in px at the speckles, NaN where a speckle has no measurement
        (values off the speckles are ignored).
    speckle : array_like of shape (H, W), bool
        The speckle map.
    window_px, threshold_px, min_fraction
        See :class:`KinectSpec` (``window_px``, ``window_threshold_px``,
        ``window_min_fraction``).

    Returns
    -------
    disparity : ndarray of shape (H, W), float32
        Weighted average (not re-quantised) at valid speckles, NaN elsewhere.
    valid : ndarray of shape (H, W), bool
    """
    d = np.asarray(disparity_px, dtype=np.float32)
    s = np.asarray(speckle, dtype=bool)
    if d.ndim != 2 or s.shape != d.shape:
        raise DepthSpecError(f"disparity_px and speckle must be 2-D of one shape, got {d.shape} and {s.shape}")
    if not 1 <= window_px <= 15 or window_px % 2 == 0:
        raise DepthSpecError(f"window_px must be odd and in [1, 15], got {window_px!r}")
    pairs = _window_pairs(s, window_px)
    value = d.ravel()[pairs.pixel]
    average, ok = _window_on_pairs(pairs, value, threshold_px=threshold_px, min_fraction=min_fraction)
    out = np.full(d.size, np.nan, dtype=np.float32)
    out[pairs.pixel[ok]] = average[ok]
    valid = np.zeros(d.size, dtype=bool)
    valid[pairs.pixel[ok]] = True
    return out.reshape(d.shape), valid.reshape(d.shape)


@functools.lru_cache(maxsize=8)
def _fill_offsets(radius_px: float) -> tuple[tuple[int, int], ...]:
    """Offsets ``(dy, dx) != 0`` with ``|offset| < radius``, farthest first (ties in a fixed order)."""
    r = int(math.ceil(radius_px))
    offsets = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1)
               if (dy or dx) and dy * dy + dx * dx < radius_px * radius_px]
    offsets.sort(key=lambda o: (-(o[0] ** 2 + o[1] ** 2), o[0], o[1]))
    return tuple(offsets)


def _fill_sparse(stored, values, shape, radius_px):
    """Eq. 6.5 by painting: every stored pixel writes its value onto the offsets within the radius,
    farthest offsets first, its own pixel last, so the nearest stored value is the one that stays."""
    h, w = shape
    r = int(math.ceil(radius_px))
    pw = w + 2 * r
    padded = np.full((h + 2 * r) * pw, np.nan, dtype=np.float32)
    rows, cols = np.divmod(stored, w)
    centre = (rows + r) * pw + cols + r
    index = np.empty(len(centre), dtype=np.intp)
    for dy, dx in _fill_offsets(float(radius_px)):
        np.add(centre, dy * pw + dx, out=index)
        padded[index] = values
    padded[centre] = values
    return np.ascontiguousarray(padded.reshape(h + 2 * r, pw)[r:r + h, r:r + w])


def fill_holes(disparity_px: np.ndarray, stored: np.ndarray, radius_px: float = 3.1) -> tuple[np.ndarray, np.ndarray]:
    """Hole filling of thesis eq. 6.5.

    .. math::

        d(p) = \\begin{cases} \\text{stored value} & p \\text{ valid} \\\\
               d(p_i) : \\|p_i - p\\| < \\|p_j - p\\|,\\ \\|p_i - p\\| < t,\\ p_i, p_j \\in \\text{stored values}
               & p \\text{ invalid} \\end{cases}

    Every pixel that is not stored takes the disparity of the nearest stored
    pixel closer than ``t = radius_px`` (Euclidean distance in pixels); pixels
    with no stored pixel that close stay NaN.  Equidistant stored pixels are
    resolved in a fixed order (eq. 6.5 leaves ties open): of the stored
    pixels ``p_i`` at the same distance, the one with the lexicographically
    largest ``p - p_i = (dy, dx)`` wins.

    Parameters
    ----------
    disparity_px : array_like of shape (H, W)
    stored : array_like of shape (H, W), bool
        The valid pixels (their disparities must be finite).
    radius_px : float
        ``t``; 0 fills nothing.

    Returns
    -------
    disparity : ndarray of shape (H, W), float32
        NaN where neither stored nor filled.
    filled : ndarray of shape (H, W), bool
        Pixels that received a value by filling.
    """
    d = np.asarray(disparity_px, dtype=np.float32)
    s = np.asarray(stored, dtype=bool)
    if d.ndim != 2 or s.shape != d.shape:
        raise DepthSpecError(f"disparity_px and stored must be 2-D of one shape, got {d.shape} and {s.shape}")
    if radius_px < 0:
        raise DepthSpecError(f"radius_px must be >= 0, got {radius_px!r}")
    index = np.flatnonzero(s.ravel())
    values = d.ravel()[index]
    if not np.all(np.isfinite(values)):
        raise DepthSpecError("stored pixels must have finite disparities")
    out = _fill_sparse(index, values, d.shape, radius_px)
    return out, np.isfinite(out) & ~s


# ---------------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------------
