"""Local maxima search (thesis §5.5, Algorithm A.1), slice and block thresholds (§5.5.1), morphology.

Axes: the IPM image has the rails along its columns (rows = distance), so
"lines" are image rows and the "horizontal gradient" is across columns.

Thresholds (§5.5, §5.5.1)
-------------------------
* *Slice thresholds*: the image is cut into ``n_slices`` (10) equal bands of
  rows; each band's threshold ``t_slice`` is the ``quantile`` (99 %) of the
  pre-processed values on ``n_lines`` (10) equidistant rows of the band.
* *Block thresholds*: the same quantile over every ``block_px x block_px``
  (50 x 50) block of the whole image.

"Horizontal gradients" in the thesis are the values of the edge-enhanced
(DoG) image, which A.1 compares with ``v(p) - t_slice``; we take the quantile
of those values (NaN pixels, outside the camera view, are ignored).

Algorithm A.1 (per pixel ``p`` of a row, window of 31 = 2 * 15 + 1 pixels)
-----------------------------------------------------------------------------
Walk from ``p`` outwards to the left, at most 15 pixels: the first value
``> v(p)`` decides *no maximum*; the first value ``< v(p) - t`` decides
*left side ok*; if neither occurs within 15 pixels (or the row ends) the side
fails.  Same to the right.  ``p`` is a local maximum iff both sides are ok.
Choices: a value *equal* to ``v(p)`` neither stops nor decides (A.1 tests
``value > v(p)``), so every pixel of a flat-topped ridge is marked; NaN
values neither stop nor decide; the pseudo-code's "if no local maxima then
break" is read as "go on with the next point" (a ``break`` out of the row
would end the row at its first non-maximum).

Morphology command language (§5.5)
----------------------------------
A string of letters applied left to right on the binary maxima image:

=====  ==========================================  ===========================
``v``  erosion with the vertical 3 x 1 element      eq. 5.5
``V``  dilation with the vertical 3 x 1 element     eq. 5.5
``h``  erosion with the horizontal 1 x 3 element    eq. 5.6 (the thesis calls it
                                                    "vertical"; the matrix is the
                                                    horizontal row)
``H``  dilation with the horizontal 1 x 3 element   eq. 5.6
``s``  erosion with the 3 x 3 square                eq. 5.7
``S``  dilation with the 3 x 3 square               eq. 5.7
=====  ==========================================  ===========================

The thesis's best filter is ``VV`` (the default).  Pixels outside the image
are neutral (OpenCV's default border: they neither erode nor dilate).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["slice_bounds", "slice_thresholds", "block_thresholds", "local_maxima", "apply_morphology",
           "MORPHOLOGY_ELEMENTS", "DEFAULT_MORPHOLOGY"]

#: The structuring elements of eq. 5.5-5.7 by letter (lower case: erosion, upper case: dilation).
MORPHOLOGY_ELEMENTS = {
    "v": np.array([[0, 1, 0], [0, 1, 0], [0, 1, 0]], dtype=np.uint8),
    "h": np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0]], dtype=np.uint8),
    "s": np.ones((3, 3), dtype=np.uint8),
}
#: The thesis's most successful filter: two vertical dilations.
DEFAULT_MORPHOLOGY = "VV"


def slice_bounds(height: int, n_slices: int = 10) -> np.ndarray:
    """Row boundaries of ``n_slices`` equal bands: ndarray of shape (n_slices + 1,), int, from 0 to ``height``."""
    if not (isinstance(n_slices, (int, np.integer)) and 1 <= n_slices <= height):
        raise ValueError(f"n_slices={n_slices!r}: must be an integer in [1, {height}]")
    return np.round(np.linspace(0, height, n_slices + 1)).astype(np.int64)


def slice_thresholds(image: np.ndarray, *, n_slices: int = 10, n_lines: int = 10, quantile: float = 0.99) -> np.ndarray:
    """Per-row thresholds ``t_slice`` (§5.5): the quantile of ``n_lines`` equidistant rows of each slice.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Pre-processed (DoG) IPM image; NaN pixels are ignored.
    n_slices, n_lines : int
    quantile : float in (0, 1]

    Returns
    -------
    ndarray of shape (H, 1), float32
        The threshold of the slice each row belongs to (NaN if a slice has no
        finite value), broadcastable to the image.
    """
    img = np.asarray(image, dtype=np.float32)
    h = img.shape[0]
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile={quantile!r}: must be in (0, 1]")
    bounds = slice_bounds(h, n_slices)
    out = np.empty((h, 1), dtype=np.float32)
    for r0, r1 in zip(bounds[:-1], bounds[1:]):
        lines = np.unique(np.round(np.linspace(r0, r1 - 1, min(n_lines, r1 - r0))).astype(np.int64))
        values = img[lines].ravel()
        values = values[np.isfinite(values)]
        out[r0:r1] = np.quantile(values, quantile) if values.size else np.nan
    return out


def block_thresholds(image: np.ndarray, *, block_px: int = 50, quantile: float = 0.99) -> np.ndarray:
    """Per-pixel thresholds from ``block_px x block_px`` blocks (§5.5.1).

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Pre-processed (DoG) IPM image; NaN pixels are ignored.
    block_px : int
        Block edge (thesis: 50).  Blocks start at the top-left corner; the last
        row/column of blocks may be smaller.
    quantile : float in (0, 1]

    Returns
    -------
    ndarray of shape (H, W), float32
        Each pixel's block quantile (NaN for blocks without finite values).
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile={quantile!r}: must be in (0, 1]")
    nb_r, nb_c = -(-h // block_px), -(-w // block_px)
    padded = np.full((nb_r * block_px, nb_c * block_px), np.nan, dtype=np.float32)
    padded[:h, :w] = img
    blocks = padded.reshape(nb_r, block_px, nb_c, block_px).transpose(0, 2, 1, 3).reshape(nb_r * nb_c, -1)
    finite = np.isfinite(blocks)
    q = np.full(nb_r * nb_c, np.nan, dtype=np.float32)
    full = finite.all(axis=1)
    if full.any():
        q[full] = np.quantile(blocks[full], quantile, axis=1)
    for k in np.flatnonzero(~full & finite.any(axis=1)):   # partial blocks (image edge, view boundary)
        q[k] = np.quantile(blocks[k][finite[k]], quantile)
    grid = q.reshape(nb_r, nb_c)
    return np.repeat(np.repeat(grid, block_px, axis=0), block_px, axis=1)[:h, :w]


def local_maxima(image: np.ndarray, thresholds: npt.ArrayLike, *, window_px: int = 31) -> np.ndarray:
    """Algorithm A.1: row-wise local maxima with a drop of at least ``t`` on both sides within the window.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Pre-processed (DoG) IPM image; NaN pixels are never maxima.
    thresholds : array_like broadcastable to (H, W)
        ``t_slice`` per pixel (:func:`slice_thresholds` or :func:`block_thresholds`).
    window_px : int
        Odd window length (thesis: 31, i.e. 15 pixels each side).

    Returns
    -------
    ndarray of shape (H, W), bool

    Notes
    -----
    Vectorised: a pixel lower than a direct neighbour fails A.1 at its first
    step, so only pixels ``>=`` both neighbours are walked, all at once, one
    window offset at a time (15 steps per side).  See the module docstring
    for the exact rule.
    """
    v = np.asarray(image, dtype=np.float32)
    if v.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {v.shape}")
    if window_px < 3 or window_px % 2 == 0:
        raise ValueError(f"window_px={window_px!r}: must be an odd integer >= 3")
    h, w = v.shape
    half = window_px // 2
    t = np.broadcast_to(np.asarray(thresholds, dtype=np.float32), (h, w))
    padded = np.full((h, w + 2 * half), np.nan, dtype=np.float32)
    padded[:, half:half + w] = v
    left, right = padded[:, half - 1:half - 1 + w], padded[:, half + 1:half + 1 + w]
    with np.errstate(invalid="ignore"):
        candidate = np.isfinite(v) & np.isfinite(t) & ~(left > v) & ~(right > v)
    rows, cols = np.nonzero(candidate)
    out = np.zeros((h, w), dtype=bool)
    if rows.size == 0:
        return out
    flat = padded.ravel()
    base = rows * (w + 2 * half) + cols + half
    v0 = v[rows, cols]
    low = v0 - t[rows, cols]
    ok = np.ones(rows.size, dtype=bool)
    for side in (-1, 1):
        decided = np.zeros(rows.size, dtype=bool)
        side_ok = np.zeros(rows.size, dtype=bool)
        for k in range(1, half + 1):
            value = flat[base + side * k]
            higher = value > v0
            drop = value < low
            side_ok |= ~decided & drop & ~higher
            decided |= higher | drop
            if decided.all():
                break
        ok &= side_ok
    out[rows[ok], cols[ok]] = True
    return out


def apply_morphology(binary: np.ndarray, command: str = DEFAULT_MORPHOLOGY) -> np.ndarray:
    """Apply a morphology command string (§5.5, eq. 5.5-5.7) to a binary image.

    Parameters
    ----------
    binary : ndarray of shape (H, W), bool or integer (non-zero = set)
    command : str
        Letters from ``vVhHsS`` applied left to right (module docstring);
        ``""`` returns the image unchanged.

    Returns
    -------
    ndarray of shape (H, W), uint8
        0 or 1.

    Raises
    ------
    ValueError
        A letter outside ``vVhHsS``.
    """
    bad = sorted(set(command) - set("vVhHsS"))
    if bad:
        raise ValueError(f"morphology command {command!r}: unknown letters {bad}; allowed: v V h H s S "
                         "(lower case erodes, upper case dilates)")
    img = (np.asarray(binary) != 0).astype(np.uint8)
    for letter in command:
        kernel = MORPHOLOGY_ELEMENTS[letter.lower()]
        img = cv2.erode(img, kernel) if letter.islower() else cv2.dilate(img, kernel)
    return img
