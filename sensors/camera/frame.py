"""What the camera renderer returns (:class:`CameraFrame`) and how it refuses a bad option (:class:`RenderError`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from railcert.harness.errors import RailcertError

from .groundtruth import GroundTruth
from .model import CameraSpec
from .sky import SunSky

__all__ = ["RenderError", "CameraFrame", "check_int", "check_bool"]


class RenderError(RailcertError, ValueError):
    """A render option has a wrong value, or Mitsuba cannot run here."""


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One rendered camera frame.

    Attributes
    ----------
    image : ndarray of shape (H, W) or (H, W, 3), uint16
        Digital values (DN), ``0 .. 2^bit_depth - 1``.
    radiance : ndarray of shape (H, W) or (H, W, 3), float32
        Linear band radiance at the lens (W m^-2 sr^-1): 400-700 nm for
        grey/RGB, 8-14 µm for thermal; averaged over the exposure.  With a
        sun in the lens hood it includes the lens's veiling glare (the
        image-plane equivalent radiance, :mod:`railcert.sensors.camera.glare`).
    time_s : float
        Start of the exposure.
    exposure_s : float
        Integration time actually used (fixed, automatic, or the bolometer's).
    spec : CameraSpec
    pose : ndarray of shape (4, 4)
        ``T_world_camera`` (body frame, REP 103) at mid-exposure.
    ground_truth : GroundTruth or None
        At mid-exposure (:mod:`railcert.sensors.camera.groundtruth`).
    sun : SunSky
    samples_per_pixel : int
    auto_exposure : bool
    electrons : ndarray or None
        Mean photo-electrons per pixel (visible cameras), float32.
    notes : tuple of str
        What the renderer changed from the spec and why (e.g. the thermal
        integration time).
    """

    image: np.ndarray
    radiance: np.ndarray
    time_s: float
    exposure_s: float
    spec: CameraSpec
    pose: np.ndarray
    ground_truth: GroundTruth | None
    sun: SunSky
    samples_per_pixel: int
    auto_exposure: bool = False
    electrons: np.ndarray | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def mid_exposure_s(self) -> float:
        """Middle of the exposure, s (the time the ground truth is posed at)."""
        return self.time_s + 0.5 * self.exposure_s

    @property
    def object_id(self) -> np.ndarray:
        """Shortcut to ``ground_truth.object_id``."""
        return self.ground_truth.object_id


def check_int(name: str, value: object, low: int, high: int) -> int:
    """``value`` as an int when it is an integer in ``[low, high]``, else a RenderError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
        raise RenderError(f"{name}={value!r} must be an integer in [{low}, {high}]")
    return int(value)


def check_bool(name: str, value: object) -> bool:
    """``value`` as a bool when it is one, else a RenderError naming it."""
    if not isinstance(value, (bool, np.bool_)):
        raise RenderError(f"{name}={value!r} must be true or false")
    return bool(value)

