"""The structured-light camera's spec (Kinect v1, thesis §6.3.4): options, disparity (eq. 6.4), pixel rays.

The measurement model these values describe is in the module docstring of
:mod:`railcert.sensors.depth.kinect`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.frames import OPTICAL_FROM_BODY
from railcert.sensors.range import RangeSensorError
from railcert.sensors.range.spec import RangeSpec, as_floats, check_flags, check_integer, check_number

__all__ = ["MODEL", "OPTION_NAMES", "MAX_RATE_HZ", "DepthSpecError", "KinectSpec", "kinect_spec",
           "KHOSHELHAM_SIGMA_DEPTH_AT_5M_M", "KHOSHELHAM_SIGMA_DISPARITY_PX", "khoshelham_sigma_depth_m",
           "quantize_disparity", "disparity_from_depth", "depth_from_disparity", "depth_step_m", "pixel_rays",
           "projector_position_sensor"]

#: The model name (scenario ``model:`` value).
MODEL = "kinect-v1"


#: Largest frame rate of the Kinect v1 depth stream (30 frames per second).
MAX_RATE_HZ = 30.0

#: Slack of the "more than a fraction" comparison of the window rule (counts are
#: integers; this only absorbs the rounding of ``fraction * count``).
_FRACTION_EPS = 1e-9


#: Random depth error of the Kinect v1 at 5 m, 0.04 m: Khoshelham, K., Oude Elberink, S. (2012), "Accuracy and
#: Resolution of Kinect Depth Data for Indoor Mapping Applications", Sensors 12(2), 1437-1454,
#: doi:10.3390/s120201437, abstract: the random error "ranges from a few millimeters up to about 4 cm at the
#: maximum range of the sensor", that range being 5 m in their experiments as railcert's issue 20 states it.
#: Their calibrated m, f, b and their measured sigma(Z) table could not be read here (only the abstract was
#: reachable), so only this one value anchors the law of :func:`khoshelham_sigma_depth_m`.
KHOSHELHAM_SIGMA_DEPTH_AT_5M_M = 0.04


def khoshelham_sigma_depth_m(depth_m: float | np.ndarray) -> np.ndarray:
    """Random depth error (1 sigma, m) of the Kinect v1 at depth ``z``: ``0.04 m (z / 5 m)^2``.

    Khoshelham and Oude Elberink (2012, Sensors 12(2), 1437-1454) propagate a
    constant disparity error through ``z = f b / d``:
    ``sigma_z = (z^2 / (f b)) sigma_d``, quadratic in depth (in their
    normalised-disparity units ``sigma_z = (m / (f b)) z^2 sigma_d'``; the
    equation number was not read).  Their calibrated ``m``, ``f``, ``b`` and
    measured curve were not read here either; the law is
    anchored at the one value their abstract states, about 4 cm at the maximum
    range, 5 m (:data:`KHOSHELHAM_SIGMA_DEPTH_AT_5M_M`): 1.6 mm at 1 m, 6.4 mm
    at 2 m, 25.6 mm at 4 m.

    Parameters
    ----------
    depth_m : float or ndarray of shape (N,)

    Returns
    -------
    ndarray, the shape of ``depth_m``
    """
    z = np.asarray(depth_m, dtype=np.float64)
    return KHOSHELHAM_SIGMA_DEPTH_AT_5M_M * (z / 5.0) ** 2


def _khoshelham_sigma_disparity_px() -> float:
    """The disparity sigma of ``sigma_z = z^2 sigma_d / (f_x b)`` at the default geometry: 0.0686 px.

    ``f_x`` = 571.40 px (640 px over 58.5 degrees) and ``b`` = 0.075 m, the
    :class:`KinectSpec` defaults (a test checks the two agree).

    Measured through the whole pipeline (noise, eq. 6.4, the 9x9 window's
    weighted average and re-quantisation, eq. 6.5) on a wall square to the
    sensor, seed 1, speckle map seed 7: 1.645 mm at 1 m, 6.46 mm at 2 m,
    26.0 mm at 4 m, within 3 % of :func:`khoshelham_sigma_depth_m` (the window's
    averaging and the 1/8 px re-quantisation nearly cancel at this sigma).
    """
    fx_px = 0.5 * 640 / math.tan(math.radians(58.5) / 2.0)
    z = 5.0
    return float(khoshelham_sigma_depth_m(z)) * (fx_px * 0.075) / (z * z)


#: Default ``sigma_disparity_px``, 0.0686 px (:func:`_khoshelham_sigma_disparity_px`).
KHOSHELHAM_SIGMA_DISPARITY_PX = _khoshelham_sigma_disparity_px()


class DepthSpecError(RangeSensorError):
    """An invalid depth-camera specification or simulation input; the message names the field and the allowed range."""


def _number(name: str, value: Any, **bounds: Any) -> float:
    """:func:`railcert.sensors.range.spec.check_number` raising :class:`DepthSpecError`."""
    return check_number(name, value, error=DepthSpecError, **bounds)


def _integer(name: str, value: Any, *, low: int, allowed: str = "") -> int:
    """:func:`railcert.sensors.range.spec.check_integer` raising :class:`DepthSpecError`."""
    return check_integer(name, value, low=low, allowed=allowed, error=DepthSpecError)


@dataclass(frozen=True)
class KinectSpec(RangeSpec, models=(MODEL,), default_model=MODEL, error=DepthSpecError):
    """A structured-light depth camera of the Kinect v1 kind.

    Build one with :meth:`from_options` (or :func:`kinect_spec`); every field
    has a documented default; :meth:`replace` validates again.

    Attributes
    ----------
    model : str
        ``"kinect-v1"``.
    width_px, height_px : int
        Depth image size, 640 x 480 (thesis §6.3.4.3: "a pseudo-random
        speckle-map of size 640x480"; BlenSor ``kinect.py`` ``xres``/``yres``).
    fov_h_deg, fov_v_deg : float
        Fields of view of the IR camera, 58.5 x 45.6 degrees: Kinect for
        Windows SDK 1.x ``NuiImageCamera.h``, ``NUI_CAMERA_DEPTH_NOMINAL_
        HORIZONTAL_FOV`` / ``..._VERTICAL_FOV``.  They give ``fx = 571.40`` and
        ``fy = 570.94`` px (:attr:`fx_px`, :attr:`fy_px`), within 0.03 % of the
        same header's ``NUI_CAMERA_DEPTH_NOMINAL_FOCAL_LENGTH_IN_PIXELS`` =
        285.63 px at 320x240, i.e. 571.26 px at 640x480; that focal length in
        turn implies 58.51 x 45.58 degrees, so the pair is consistent.
        BlenSor is not: its ``kinect.py`` states "Focal length in pixels: 580
        (4.73mm)" and "pixel width/height: 7.8um" (citing ROS
        ``kinect_calibration/technical`` and an ISPRS paper), but 4.73 mm /
        7.8 um = 606.4 px, not 580; its later versions derive the pixel size
        from ``horiz_fov`` 55.6408 / ``vert_fov`` 43.1845 degrees with 4.73 mm,
        which is 606.4 px again, while 580 px would mean 57.8 x 45.0 degrees.
        railcert uses the SDK's field of view and the focal length it implies.
    baseline_m : float
        Projector-camera distance, 0.075 m (BlenSor ``kinect.py``: "Kinect has
        a baseline of 7.5 centimeters").
    disparity_step_px : float
        Disparity quantisation step, 1/8 px (thesis §6.3.4.2, eq. 6.4:
        "accurate to 1/8th of a pixel").
    min_distance_m, max_distance_m : float
        Depth range (along the optical axis) in which the sensor reports;
        ``max_distance_m`` also scales the 16-bit image (§6.3.7: "scaled in
        such a way that they cover the maximum scanning distance configured in
        the sensor panel").  Defaults 0.7 m and 6.0 m, BlenSor ``kinect.py``'s
        ``min_dist`` / ``max_dist`` ("Range according to wikipedia 700 mm to
        6000 mm"); the thesis gives no number.
    speckle_density : float
        Fraction of projector pixels carrying a speckle, default 1/9.
        Measured here on BlenSor's capture of the real pattern
        (``kinect_dots.py``: a 495 x 633 boolean mask, the pattern's 3 x 3
        tiles of 211 x 165 spots mapped by Reichinger, "Kinect Pattern
        Uncovered", 2011): its first 47 rows hold 1102 bright spots among
        the 9917 distinct positions (the tiles repeat every 211 columns),
        0.1111; the thesis asks for "the same speckle density as projected
        by a real Kinect sensor" (§6.3.4.3).  The other 448 rows were not read.
    window : bool
        Apply the matching-window rule (§6.3.4.3).  Default True (BlenSor has
        the same switch, "Enable 9x9").
    window_px : int
        Side of the matching window, 9 (§6.3.4.3, "a 9x9 window"); odd, at most 15.
    window_threshold_px : float
        "A certain threshold" (§6.3.4.3) on the disparity difference between a
        speckle and the window's centre for the two to agree.  Default 0.5 px:
        a speckle displaced by less than half a pixel from where the centre's
        disparity puts it still falls on the pixel the block predicts.  Not
        from a source: the thesis gives no value, and BlenSor's code compares
        weighted deviations from the window mean (``inlier_distance`` 0.05),
        a different rule.
    window_min_fraction : float
        "A certain amount of speckles" (§6.3.4.3): a pixel is valid when
        *more than* this fraction of the speckles the matcher expects in the
        window agree.  Default 2/3, BlenSor ``kinect.py`` ``fast_9x9_window``:
        ``numpy.sum(valids) > numpy.sum(dot_window)/1.5``.
    fill_radius_px : float
        ``t`` of eq. 6.5, "a threshold distance that is determined
        empirically": holes take the value of the nearest stored pixel closer
        than this.  Default 3.1 px, the radius of BlenSor's fill weights
        (``math.sqrt(x**2+y**2)<3.1``).  0 disables hole filling.
    occlusion_tolerance_m : float
        How much shorter than the distance to the point a projector ray may be
        and still count as reaching it.  Default 0.01 m (BlenSor ``kinect.py``:
        ``thresh = 0.01``, "threshold for comparing projector and camera rays").
    noise : bool
        Add Gaussian disparity noise of ``sigma_disparity_px`` before
        quantisation (as BlenSor adds ``random.gauss(noise_mu, noise_sigma)``
        to the camera column).  Default True.
    sigma_disparity_px : float
        Standard deviation of that noise, default
        :data:`KHOSHELHAM_SIGMA_DISPARITY_PX` = 0.0686 px, so that the
        reported depth of a wall square to the sensor scatters as Khoshelham
        and Oude Elberink measured (:func:`khoshelham_sigma_depth_m`).  0
        (BlenSor's ``noise_sigma`` default; the thesis gives no value) draws
        no random numbers for noise and gives a scatter-free wall.
    rate_hz : float
        Frame rate, at most 30 Hz (the Kinect v1 depth stream runs at 30
        frames per second).  Default 30.  Spaces the frames of a scan
        interval (:func:`railcert.sensors.depth.frame.simulate_frames`).
    """

    model: str = MODEL
    width_px: int = 640
    height_px: int = 480
    fov_h_deg: float = 58.5
    fov_v_deg: float = 45.6
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    min_distance_m: float = 0.7
    max_distance_m: float = 6.0
    speckle_density: float = 1.0 / 9.0
    window: bool = True
    window_px: int = 9
    window_threshold_px: float = 0.5
    window_min_fraction: float = 2.0 / 3.0
    fill_radius_px: float = 3.1
    occlusion_tolerance_m: float = 0.01
    noise: bool = True
    sigma_disparity_px: float = KHOSHELHAM_SIGMA_DISPARITY_PX
    rate_hz: float = 30.0

    def __post_init__(self):
        self._check_model()
        _integer("width_px", self.width_px, low=1, allowed=" >= 1")
        _integer("height_px", self.height_px, low=1, allowed=" >= 1")
        for name in ("fov_h_deg", "fov_v_deg"):
            _number(name, getattr(self, name), low=0.0, high=180.0, low_open=True, high_open=True,
                    allowed=" in (0, 180) degrees")
        _number("baseline_m", self.baseline_m, low=0.0, low_open=True, allowed=" > 0")
        _number("disparity_step_px", self.disparity_step_px, low=0.0, low_open=True, allowed=" > 0")
        low = _number("min_distance_m", self.min_distance_m, low=0.0, low_open=True, allowed=" > 0")
        _number("max_distance_m", self.max_distance_m, low=low, low_open=True,
                allowed=f" > min_distance_m = {low:g}")
        _number("speckle_density", self.speckle_density, low=0.0, high=1.0, low_open=True, allowed=" in (0, 1]")
        window_px = _integer("window_px", self.window_px, low=1, allowed=" odd in [1, 15]")
        if window_px % 2 == 0 or window_px > 15:
            raise DepthSpecError(f"option 'window_px' = {window_px!r} must be odd and in [1, 15]")
        _number("window_threshold_px", self.window_threshold_px, low=0.0, allowed=" >= 0")
        _number("window_min_fraction", self.window_min_fraction, low=0.0, high=1.0, high_open=True,
                allowed=" in [0, 1)")
        _number("fill_radius_px", self.fill_radius_px, low=0.0, allowed=" >= 0")
        _number("occlusion_tolerance_m", self.occlusion_tolerance_m, low=0.0, allowed=" >= 0")
        _number("sigma_disparity_px", self.sigma_disparity_px, low=0.0, allowed=" >= 0")
        _number("rate_hz", self.rate_hz, low=0.0, high=MAX_RATE_HZ, low_open=True,
                allowed=f" in (0, {MAX_RATE_HZ:g}] Hz")
        check_flags(self, ("window", "noise"), error=DepthSpecError)
        for name in ("width_px", "height_px", "window_px"):
            object.__setattr__(self, name, int(getattr(self, name)))
        as_floats(self, ("fov_h_deg", "fov_v_deg", "baseline_m", "disparity_step_px", "min_distance_m",
                         "max_distance_m", "speckle_density", "window_threshold_px", "window_min_fraction",
                         "fill_radius_px", "occlusion_tolerance_m", "sigma_disparity_px", "rate_hz"))

    # -- derived quantities -------------------------------------------------------

    @property
    def fx_px(self) -> float:
        """Horizontal focal length, ``(W / 2) / tan(fov_h / 2)`` px (571.40 by default)."""
        return 0.5 * self.width_px / math.tan(math.radians(self.fov_h_deg) / 2.0)

    @property
    def fy_px(self) -> float:
        """Vertical focal length, ``(H / 2) / tan(fov_v / 2)`` px (570.94 by default)."""
        return 0.5 * self.height_px / math.tan(math.radians(self.fov_v_deg) / 2.0)

    @property
    def cx_px(self) -> float:
        """Principal point column, ``W / 2`` (pixel centres at ``u + 0.5``)."""
        return 0.5 * self.width_px

    @property
    def cy_px(self) -> float:
        """Principal point row, ``H / 2``."""
        return 0.5 * self.height_px

    @property
    def focal_baseline_px_m(self) -> float:
        """``f_x b`` in px m: ``z = f_x b / d``."""
        return self.fx_px * self.baseline_m

    @property
    def frame_period_s(self) -> float:
        return 1.0 / self.rate_hz


#: Options accepted by :meth:`KinectSpec.from_options` (its fields).
OPTION_NAMES: tuple[str, ...] = KinectSpec.option_names()


def kinect_spec(**options: Any) -> KinectSpec:
    """Shorthand for ``KinectSpec.from_options(options)``."""
    return KinectSpec.from_options(options)


# ---------------------------------------------------------------------------------------------
# Disparity and depth
# ---------------------------------------------------------------------------------------------


def quantize_disparity(disparity_px: float | np.ndarray, step_px: float = 0.125) -> np.ndarray:
    """Eq. 6.4: ``d_Q = sgn(d) floor(|d| / step + 0.5) step`` (``step`` = 1/8 px for the Kinect).

    Halves round away from zero.  NaN stays NaN.  float32 input stays float32.
    """
    d = np.asarray(disparity_px)
    dtype = np.float32 if d.dtype == np.float32 else np.float64
    d = d.astype(dtype, copy=False)
    step = dtype(step_px)
    return (np.sign(d) * np.floor(np.abs(d) / step + dtype(0.5)) * step).astype(dtype, copy=False)


def disparity_from_depth(depth_m: float | np.ndarray, spec: KinectSpec) -> np.ndarray:
    """Disparity ``d = f_x b / z`` in px of a point at depth ``z`` (m, along the optical axis)."""
    return spec.focal_baseline_px_m / np.asarray(depth_m, dtype=np.float64)


def depth_from_disparity(disparity_px: float | np.ndarray, spec: KinectSpec) -> np.ndarray:
    """Depth ``z = f_x b / d`` in m along the optical axis."""
    return spec.focal_baseline_px_m / np.asarray(disparity_px, dtype=np.float64)


def depth_step_m(depth_m: float | np.ndarray, spec: KinectSpec) -> np.ndarray:
    """Depth quantisation step at depth ``z``: ``dz ~ z^2 dd / (f_x b)`` with ``dd`` = ``disparity_step_px``.

    First-order (``|dz/dd| = f b / d^2 = z^2 / (f b)``); the exact spacing of the
    two levels around ``z`` differs from it by a relative ``~ dd / d`` (0.9 % at 3 m).
    """
    z = np.asarray(depth_m, dtype=np.float64)
    return z * z * spec.disparity_step_px / spec.focal_baseline_px_m


# ---------------------------------------------------------------------------------------------
# Geometry (cached per image geometry)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Geometry:
    rays_image: np.ndarray  # (H, W, 3) float32 unit rays, sensor frame, read-only
    rays: np.ndarray  # (N, 3) view of rays_image
    ray_x: np.ndarray  # (N,) float32 components of the rays (contiguous copies)
    ray_y: np.ndarray
    ray_z: np.ndarray
    column: np.ndarray  # (N,) int32 u


@functools.lru_cache(maxsize=16)
def _geometry_cached(width: int, height: int, fx: float, fy: float) -> _Geometry:
    u = (np.arange(width, dtype=np.float64) + 0.5 - 0.5 * width) / fx
    v = (np.arange(height, dtype=np.float64) + 0.5 - 0.5 * height) / fy
    optical = np.empty((height, width, 3))
    optical[..., 0] = u[None, :]
    optical[..., 1] = v[:, None]
    optical[..., 2] = 1.0
    optical /= np.linalg.norm(optical, axis=-1, keepdims=True)
    # OPTICAL_FROM_BODY maps body (sensor) vectors to optical ones; its transpose maps back
    # (row vectors: body = optical @ OPTICAL_FROM_BODY).
    rays_image = np.ascontiguousarray((optical @ OPTICAL_FROM_BODY).astype(np.float32))
    rays = rays_image.reshape(-1, 3)
    ray_x, ray_y, ray_z = (np.ascontiguousarray(rays[:, i]) for i in range(3))
    column = np.tile(np.arange(width, dtype=np.int32), height)
    for a in (rays_image, ray_x, ray_y, ray_z, column):
        a.setflags(write=False)
    return _Geometry(rays_image, rays, ray_x, ray_y, ray_z, column)


def _geometry(spec: KinectSpec) -> _Geometry:
    return _geometry_cached(spec.width_px, spec.height_px, spec.fx_px, spec.fy_px)


def pixel_rays(spec: KinectSpec) -> np.ndarray:
    """Unit ray of every pixel in the sensor frame, ndarray of shape (H, W, 3), float32 (read-only, cached)."""
    return _geometry(spec).rays_image


def projector_position_sensor(spec: KinectSpec) -> np.ndarray:
    """Projector centre in the sensor frame: optical ``(b, 0, 0)``, i.e. ``(0, -b, 0)`` (REP 103)."""
    return np.array([spec.baseline_m, 0.0, 0.0]) @ OPTICAL_FROM_BODY


# ---------------------------------------------------------------------------------------------
# Speckle map
# ---------------------------------------------------------------------------------------------
