"""Inverse perspective mapping (thesis §5.2, eq. 5.1-5.3): the bird's-eye image of the track ahead.

Frames and axes
---------------
The train frame is REP 103 (x forward, y left, z up; origin on top of rail
between the rails, the thesis's ``P_zero`` lowered to rail height).  The
thesis writes eq. 5.1 for a ground plane with a lateral axis positive to the
*right*, a forward axis and height 0 (its train frame is X right, Y up,
Z forward, §3); we convert at this boundary: thesis lateral ``X = -y``,
forward ``Z = x``.

The IPM image (rows ``i``, columns ``j``; OpenCV pixel-centre convention, the
centre of pixel ``(i, j)`` is at ``(j, i)``) covers the region of interest
``y in [-roi_right_m, roi_left_m]``, ``x in [near_m, far_m]`` at ``z = 0``
(flat ground at rail height, as the thesis assumes):

* column ``j`` grows to the right (thesis ``x_ipm`` from ``ROI_left``),
  ``y(j) = roi_left_m - (j + 0.5) * lateral_resolution_m``;
* row ``i`` grows towards the train, *far at the top* (the thesis's
  ``y_ipm`` runs from ``ROI_near`` upwards, so ``i = H - 1 - y_ipm``),
  ``x(i) = far_m - (i + 0.5) * longitudinal_resolution_m``.

The ``+ 0.5`` is the pixel-centre convention (eq. 5.1 scales pixel corners);
the pixel *centres* sample the ROI, its edges are the image edges.

Pixels may be anisotropic (default 2 cm across the track, 10 cm along it):
the camera resolves ~2 cm laterally at 45 m but only ~40 cm along the track
there (``d^2 / (f h)``), and a small IPM image keeps the detector above the
camera's 32 fps.  Geometric stages (segments, angles, distances, polynomials)
therefore work in *isotropic IPM coordinates* ``(u, v) = (j, i * aspect)``,
``aspect = longitudinal / lateral resolution``: one unit is one lateral pixel
(:meth:`IpmMap.to_iso`, :meth:`IpmMap.from_iso`).

Mapping (eq. 5.1-5.3)
---------------------
For every IPM pixel the ground point ``(x(i), y(j), 0)`` (eq. 5.1) is moved
into the camera body frame with ``T_camera_train = T_train_camera^-1``
(eq. 5.2, ``R_ext``, ``T_ext``) and projected with
:func:`railcert.sensors.camera.model.project_points` (eq. 5.3 plus the OpenCV lens
distortion).  The result is a pair of remap grids for :func:`cv2.remap`,
computed once per camera/mount/ROI (the thesis recomputes it when the pose
changes; so can a caller).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from railcert.harness.frames import invert_pose, transform_points
from railcert.sensors.camera.model import CameraSpec, project_points

__all__ = ["IpmMap", "ipm_map", "inverse_perspective_mapping", "ipm_pixel_to_train", "train_to_ipm_pixel"]


def _frozen(array) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class IpmMap:
    """Remap grids from the bird's-eye (IPM) image to a camera image, and the IPM geometry.

    Attributes
    ----------
    map_u, map_v : ndarray of shape (H, W), float32
        Camera-image pixel coordinates (OpenCV pixel-centre convention) of
        every IPM pixel centre: ``ipm[i, j] = image(map_u[i, j], map_v[i, j])``.
    valid : ndarray of shape (H, W), bool
        The IPM pixel's ground point is in front of the camera and inside the
        camera image.
    roi_left_m, roi_right_m : float
        Lateral extent to the left (``+y``) and right (``-y``) of the train
        axis, metres (both positive).
    near_m, far_m : float
        Distance range ahead of the train origin, metres.
    lateral_resolution_m, longitudinal_resolution_m : float
        Size of one IPM pixel across (column) and along (row) the track.
    """

    map_u: np.ndarray
    map_v: np.ndarray
    valid: np.ndarray
    roi_left_m: float
    roi_right_m: float
    near_m: float
    far_m: float
    lateral_resolution_m: float
    longitudinal_resolution_m: float
    _fixed: tuple = ()

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the IPM image."""
        return self.map_u.shape

    @property
    def aspect(self) -> float:
        """``longitudinal / lateral`` resolution: one row is ``aspect`` isotropic units."""
        return self.longitudinal_resolution_m / self.lateral_resolution_m

    # --- IPM pixel <-> train frame -------------------------------------------------

    def to_train(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Train-frame ground coordinates ``(x ahead, y left)`` in metres of (fractional) IPM pixels.

        Parameters
        ----------
        rows, cols : array_like, same shape
            IPM pixel coordinates (pixel-centre convention).

        Returns
        -------
        x_m, y_m : ndarray, same shape
        """
        rows = np.asarray(rows, dtype=np.float64)
        cols = np.asarray(cols, dtype=np.float64)
        x = self.far_m - (rows + 0.5) * self.longitudinal_resolution_m
        y = self.roi_left_m - (cols + 0.5) * self.lateral_resolution_m
        return x, y

    def from_train(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Fractional IPM pixel ``(rows, cols)`` of train-frame ground points (inverse of :meth:`to_train`)."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        rows = (self.far_m - x) / self.longitudinal_resolution_m - 0.5
        cols = (self.roi_left_m - y) / self.lateral_resolution_m - 0.5
        return rows, cols

    # --- isotropic IPM coordinates --------------------------------------------------

    def to_iso(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> np.ndarray:
        """Isotropic IPM coordinates ``(u, v) = (col, row * aspect)``, ndarray of shape (..., 2)."""
        rows = np.asarray(rows, dtype=np.float64)
        cols = np.asarray(cols, dtype=np.float64)
        return np.stack([cols, rows * self.aspect], axis=-1)

    def iso_to_train(self, uv: npt.ArrayLike) -> np.ndarray:
        """Train-frame ``(x, y)`` metres, shape (..., 2), of isotropic IPM coordinates ``uv (..., 2)``."""
        uv = np.asarray(uv, dtype=np.float64)
        x, y = self.to_train(uv[..., 1] / self.aspect, uv[..., 0])
        return np.stack([x, y], axis=-1)

    def train_to_iso(self, xy: npt.ArrayLike) -> np.ndarray:
        """Isotropic IPM coordinates, shape (..., 2), of train-frame ground points ``xy (..., 2)`` (metres)."""
        xy = np.asarray(xy, dtype=np.float64)
        rows, cols = self.from_train(xy[..., 0], xy[..., 1])
        return self.to_iso(rows, cols)

    @property
    def iso_rectangle(self) -> tuple[float, float, float, float]:
        """The IPM image in isotropic coordinates ``(u_min, v_min, u_max, v_max)`` (pixel edges)."""
        h, w = self.shape
        return (-0.5, -0.5 * self.aspect, w - 0.5, (h - 0.5) * self.aspect)

    def metres_to_iso(self, distance_m: float) -> float:
        """A ground distance in isotropic IPM units (lateral pixels)."""
        return float(distance_m) / self.lateral_resolution_m


def _resolution(resolution_m) -> tuple[float, float]:
    values = np.atleast_1d(np.asarray(resolution_m, dtype=np.float64))
    if values.shape not in ((1,), (2,)) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ValueError(f"resolution_m={resolution_m!r}: need a positive size in metres or "
                         "(lateral, longitudinal) sizes")
    return (float(values[0]), float(values[-1]))


def ipm_map(spec: CameraSpec, T_train_camera: npt.ArrayLike, *, roi_left_m: float = 4.0, roi_right_m: float = 4.0,
            near_m: float = 5.0, far_m: float = 45.0,
            resolution_m: float | tuple[float, float] = (0.02, 0.10)) -> IpmMap:
    """Remap grids from the bird's-eye image of the ROI to the camera image (eq. 5.1-5.3).

    Parameters
    ----------
    spec : CameraSpec
        The camera (intrinsics and OpenCV distortion).
    T_train_camera : array_like of shape (4, 4)
        Camera mount pose (camera body frame, REP 103, in the train frame).
    roi_left_m, roi_right_m : float
        How far the ROI reaches to the left and to the right of the train axis
        (thesis §5.11: 4 m each).
    near_m, far_m : float
        ROI distance range ahead of the train origin (thesis: 5 m to 45 m).
    resolution_m : float or (float, float)
        IPM pixel size: one value (square pixels) or ``(lateral, longitudinal)``.
        The ROI extents must be whole multiples of it (to 1e-6).

    Returns
    -------
    IpmMap
        ``H = (far - near) / longitudinal`` rows, ``W = (left + right) / lateral`` columns.

    Notes
    -----
    Eq. 5.1 (ROI scaling, here with pixel centres and far at the top),
    eq. 5.2 (extrinsics: ``p_cam = T_camera_train p_train``), eq. 5.3
    (pinhole, via :func:`~railcert.sensors.camera.model.project_points`, which adds the
    Brown-Conrady distortion).  Ground height ``z = 0`` (flat track bed at
    rail height, as in the thesis).
    """
    lat, lon = _resolution(resolution_m)
    for name, value in (("roi_left_m", roi_left_m), ("roi_right_m", roi_right_m)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}={value!r}: must be a positive distance in metres")
    if not (np.isfinite(near_m) and np.isfinite(far_m) and 0 <= near_m < far_m):
        raise ValueError(f"near_m={near_m!r}, far_m={far_m!r}: need 0 <= near_m < far_m")
    width_f = (roi_left_m + roi_right_m) / lat
    height_f = (far_m - near_m) / lon
    w, h = int(round(width_f)), int(round(height_f))
    if abs(width_f - w) > 1e-6 or abs(height_f - h) > 1e-6:
        raise ValueError(f"resolution_m={resolution_m!r} does not divide the ROI "
                         f"({roi_left_m + roi_right_m} m x {far_m - near_m} m) into whole pixels")
    base = IpmMap(np.zeros((h, w), np.float32), np.zeros((h, w), np.float32), np.zeros((h, w), bool),
                  float(roi_left_m), float(roi_right_m), float(near_m), float(far_m), lat, lon)
    rows, cols = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij")
    x, y = base.to_train(rows, cols)                                        # eq. 5.1
    ground = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    body = transform_points(invert_pose(np.asarray(T_train_camera, dtype=np.float64)), ground)   # eq. 5.2
    uv, _, inside = project_points(spec, body)                             # eq. 5.3 (+ distortion)
    # Points behind the camera (NaN) and far outside the image are parked at -1e4 px (int16-safe for
    # the fixed-point maps); ``valid`` marks them anyway.
    uv = np.clip(np.where(np.isfinite(uv), uv, -1e4), -1e4, 1e4)
    map_u = uv[:, 0].reshape(h, w).astype(np.float32)
    map_v = uv[:, 1].reshape(h, w).astype(np.float32)
    fixed = cv2.convertMaps(map_u, map_v, cv2.CV_16SC2)
    return IpmMap(_frozen(map_u), _frozen(map_v), _frozen(inside.reshape(h, w)), float(roi_left_m),
                  float(roi_right_m), float(near_m), float(far_m), lat, lon, tuple(fixed))


def inverse_perspective_mapping(image: np.ndarray, ipm: IpmMap, *, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """The bird's-eye (IPM) image of a camera image.

    Parameters
    ----------
    image : ndarray of shape (height_px, width_px)
        Grey-scale camera image (uint8, uint16 or float32) of the camera the
        map was built for.
    ipm : IpmMap
    interpolation : int
        ``cv2.INTER_LINEAR`` (default) or ``cv2.INTER_NEAREST``.

    Returns
    -------
    ndarray of shape ipm.shape, image's dtype
        IPM pixels outside the camera image replicate the nearest border pixel
        (``cv2.BORDER_REPLICATE``, so no artificial step edge appears where the
        view ends); :attr:`IpmMap.valid` says which pixels are real.
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"image must be one grey-scale channel (H, W), got shape {image.shape}")
    if image.dtype == np.float64:
        image = image.astype(np.float32)
    if ipm._fixed and interpolation == cv2.INTER_LINEAR:
        return cv2.remap(image, ipm._fixed[0], ipm._fixed[1], interpolation, borderMode=cv2.BORDER_REPLICATE)
    return cv2.remap(image, ipm.map_u, ipm.map_v, interpolation, borderMode=cv2.BORDER_REPLICATE)


def ipm_pixel_to_train(ipm: IpmMap, rows: npt.ArrayLike, cols: npt.ArrayLike) -> np.ndarray:
    """Train-frame ground points ``(x ahead, y left)`` in metres of IPM pixels: ndarray of shape (..., 2).

    Parameters
    ----------
    ipm : IpmMap
    rows, cols : array_like, same shape
        (Fractional) IPM pixel coordinates, pixel-centre convention.
    """
    x, y = ipm.to_train(rows, cols)
    return np.stack([x, y], axis=-1)


def train_to_ipm_pixel(ipm: IpmMap, xy_m: npt.ArrayLike) -> np.ndarray:
    """Fractional IPM pixel ``(row, col)`` of train-frame ground points ``xy_m (..., 2)``: ndarray of shape (..., 2)."""
    xy = np.asarray(xy_m, dtype=np.float64)
    rows, cols = ipm.from_train(xy[..., 0], xy[..., 1])
    return np.stack([rows, cols], axis=-1)
