"""Pre-processing of the IPM image (thesis §5.3): optional inversion and Difference-of-Gaussians.

The thesis inverts the grey values "if the environment is white due to snow"
(a start-up setting, never switched during operation) so that the rails are
bright on a dark background, then enhances them with a Difference of
Gaussians, "best results" with ``sigma_1 = 7`` and ``sigma_2 = 3``.

Choices made here (the thesis does not state them):

* **Unit and axes of the sigmas**: IPM pixels, the same sigma along both image
  axes (``cv2.GaussianBlur(sigmaX=sigma, sigmaY=sigma)``).  With the default
  IPM of 2 cm x 10 cm pixels that is 14 cm / 6 cm across the track (the
  60E1 rail head is 7.2 cm wide, ~3.6 px) and 70 cm / 30 cm along it, where
  smoothing along the rail only averages noise.
* **Sign**: ``DoG = G(sigma_2) * I - G(sigma_1) * I`` (narrow minus wide), so a
  bright rail on a darker background is a *positive* ridge, the maxima the
  local-maxima search (§5.5) looks for.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["THESIS_DOG_SIGMAS_PX", "invert_image", "difference_of_gaussians", "preprocess"]

#: ``(sigma_1, sigma_2)`` of the thesis (§5.3), in IPM pixels.
THESIS_DOG_SIGMAS_PX = (7.0, 3.0)


def invert_image(image: npt.ArrayLike, *, max_value: float | None = None) -> np.ndarray:
    """Grey-value inversion ``max_value - image`` (snow scenes, §5.3).

    Parameters
    ----------
    image : ndarray of shape (H, W)
    max_value : float, optional
        White level; default the dtype's maximum for integer images and 1.0
        for float images.

    Returns
    -------
    ndarray of shape (H, W)
        Same dtype as ``image``.
    """
    image = np.asarray(image)
    if max_value is None:
        max_value = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else 1.0
    if np.issubdtype(image.dtype, np.integer):
        return (np.asarray(max_value, dtype=np.int64) - image.astype(np.int64)).clip(
            np.iinfo(image.dtype).min, np.iinfo(image.dtype).max).astype(image.dtype)
    return (max_value - image).astype(image.dtype)


def difference_of_gaussians(image: npt.ArrayLike, *, sigma_1_px: float = THESIS_DOG_SIGMAS_PX[0],
                            sigma_2_px: float = THESIS_DOG_SIGMAS_PX[1]) -> np.ndarray:
    """Difference-of-Gaussians edge enhancement (§5.3).

    Parameters
    ----------
    image : ndarray of shape (H, W)
        IPM image (any numeric dtype).
    sigma_1_px, sigma_2_px : float
        Wide and narrow Gaussian sigmas in IPM pixels, applied along both axes
        (thesis: 7 and 3).

    Returns
    -------
    ndarray of shape (H, W), float32
        ``G(sigma_2) * I - G(sigma_1) * I``; bright thin structures are positive.

    Notes
    -----
    Borders are reflected (``cv2.BORDER_REFLECT_101``); kernels span
    ``+-4 sigma`` (OpenCV's default size for float images).
    """
    if not (sigma_1_px > 0 and sigma_2_px > 0):
        raise ValueError(f"sigmas must be positive, got sigma_1_px={sigma_1_px}, sigma_2_px={sigma_2_px}")
    img = np.asarray(image, dtype=np.float32)
    wide = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma_1_px, sigmaY=sigma_1_px)
    narrow = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma_2_px, sigmaY=sigma_2_px)
    return narrow - wide


def preprocess(ipm_image: npt.ArrayLike, *, invert: bool = False, sigma_1_px: float = THESIS_DOG_SIGMAS_PX[0],
               sigma_2_px: float = THESIS_DOG_SIGMAS_PX[1], valid: np.ndarray | None = None) -> np.ndarray:
    """§5.3 as one step: optional inversion, then DoG; invalid IPM pixels become NaN.

    Parameters
    ----------
    ipm_image : ndarray of shape (H, W)
    invert : bool
        Invert before filtering (snow).
    sigma_1_px, sigma_2_px : float
    valid : ndarray of shape (H, W), bool, optional
        :attr:`IpmMap.valid`; pixels outside the camera view are set to NaN
        in the output, so that no later stage takes them for track.

    Returns
    -------
    ndarray of shape (H, W), float32
    """
    img = invert_image(ipm_image) if invert else np.asarray(ipm_image)
    dog = difference_of_gaussians(img, sigma_1_px=sigma_1_px, sigma_2_px=sigma_2_px)
    if valid is not None:
        dog[~np.asarray(valid, dtype=bool)] = np.nan
    return dog
