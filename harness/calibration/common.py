"""What every calibration method shares: its error, the reprojection-error gate, pose errors and the
OSDaR23/raillabel calibration file.

Every method states its reprojection error (thesis §2.1.1, eq. 2.4-2.5) and refuses a result above a
threshold unless the caller accepts it (issue 19: "never a silent wrong calibration").

The calibration file a rig can name is the OpenLABEL file of the OSDaR23 data set, as read by
:func:`railcert.sensors.camera.model.osdar23_camera` (``raillabel``): a ``base`` coordinate system, one
``sensor`` coordinate system per stream with ``pose_wrt_parent`` (translation, quaternion ``x, y, z, w``)
and, for cameras, ``intrinsics_pinhole`` (3 x 4 camera matrix, OpenCV ``k1, k2, p1, p2, k3``). The
sensor's own frame is the OSDaR23 camera frame: x forward, y left, z up (REP 103 body frame; see
``fixtures/railway/osdar23/SOURCES.md``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.fileio import atomic_write_bytes
from railcert.harness.frames import quaternion_from_rotation
from railcert.harness.outcomes import EXIT_INVALID

__all__ = [
    "CalibrationError",
    "DEFAULT_MAX_RMS_PX",
    "check_reprojection",
    "rotation_error_deg",
    "translation_error_m",
    "raillabel_document",
    "write_raillabel",
]

#: Default refusal threshold of the RMS reprojection error, pixels. The thesis reports reprojection errors
#: of its calibrations of about 0.3 px and calls them acceptable as "well below one pixel" (§3.1.4.1,
#: Table 1); a result at or above one pixel is therefore refused unless accepted explicitly.
DEFAULT_MAX_RMS_PX = 1.0


class CalibrationError(RailcertError, ValueError):
    """Calibration input is unusable (no board, too few views, degenerate poses, no plane) or the result
    is worse than the threshold; the message names the file(s), what is missing and how to fix it."""

    exit_code = EXIT_INVALID


def check_reprojection(rms_px: float, *, max_rms_px: float = DEFAULT_MAX_RMS_PX, accept_error: bool = False,
                       what: str = "calibration") -> None:
    """Refuse a calibration whose RMS reprojection error is not below ``max_rms_px``.

    Parameters
    ----------
    rms_px : float
        RMS reprojection error of the result, pixels: ``sqrt(eq. 2.5)`` of thesis §2.1.1 (the square
        root of the mean squared distance between measured and reprojected points).
    max_rms_px : float, keyword-only
        Threshold, pixels (> 0; default :data:`DEFAULT_MAX_RMS_PX`).
    accept_error : bool, keyword-only
        Accept the result whatever its error (``--accept-error``).
    what : str, keyword-only
        What was calibrated, for the message (e.g. the file names).

    Raises
    ------
    CalibrationError
        ``rms_px`` is not finite, or ``rms_px >= max_rms_px`` and ``accept_error`` is false.
    """
    if not max_rms_px > 0:
        raise CalibrationError(f"max_rms_px={max_rms_px!r}: the threshold must be > 0 px")
    if not np.isfinite(rms_px):
        raise CalibrationError(f"{what}: rms_px={rms_px!r}: the optimisation did not converge; check the input")
    if rms_px >= max_rms_px and not accept_error:
        raise CalibrationError(
            f"{what}: rms_px={rms_px:.4f} >= max_rms_px={max_rms_px:g}: the reprojection error is above the "
            "threshold, so the calibration is refused; remove the views with the largest per-view error, or "
            "raise --max-rms-px, or pass --accept-error to keep it anyway")


def rotation_error_deg(rotation_estimated: np.ndarray, rotation_true: np.ndarray) -> float:
    """Angle of the rotation between two rotations, degrees.

    Parameters
    ----------
    rotation_estimated, rotation_true : ndarray of shape (3, 3)
        Rotation matrices (the ``[:3, :3]`` block of two poses in the same frames).

    Returns
    -------
    float
        ``acos((trace(R_est^T R_true) - 1) / 2)`` in degrees, in [0, 180].
    """
    delta = np.asarray(rotation_estimated, dtype=np.float64).T @ np.asarray(rotation_true, dtype=np.float64)
    cosine = np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosine)))


def translation_error_m(translation_estimated: np.ndarray, translation_true: np.ndarray) -> float:
    """Euclidean distance between two translations (shape (3,), metres), metres."""
    return float(np.linalg.norm(np.asarray(translation_estimated, float) - np.asarray(translation_true, float)))


def _stream(name: str, camera_matrix, distortion, image_size) -> dict:
    k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
    projection = np.hstack([k, np.zeros((3, 1))]).ravel()
    dist = np.zeros(5)
    values = np.asarray(distortion, dtype=np.float64).ravel()[:5]
    dist[:len(values)] = values
    width, height = (int(v) for v in image_size)
    return {"type": "camera", "uri": name, "stream_properties": {"intrinsics_pinhole": {
        "camera_matrix": [float(v) for v in projection], "distortion_coeffs": [float(v) for v in dist],
        "width_px": width, "height_px": height}}}


def raillabel_document(sensors: dict[str, dict], *, comment: str) -> dict:
    """OpenLABEL (OSDaR23/raillabel) document of calibrated sensors.

    Parameters
    ----------
    sensors : dict of str to dict
        Per stream name: ``pose`` (ndarray of shape (4, 4), ``T_base_sensor`` with the sensor's own frame
        x forward, y left, z up; metres) and, for cameras, ``camera_matrix`` (3, 3) px, ``distortion``
        (5,) OpenCV ``k1, k2, p1, p2, k3`` and ``image_size`` ``(width_px, height_px)``; a sensor without
        ``camera_matrix`` is written as a ``lidar`` stream.
    comment : str, keyword-only
        Written to ``metadata.comment``: how the calibration was obtained and its error.

    Returns
    -------
    dict
        The JSON document.
    """
    systems = {"base": {"type": "local", "parent": "", "children": sorted(sensors)}}
    streams = {}
    for name, sensor in sorted(sensors.items()):
        pose = np.asarray(sensor["pose"], dtype=np.float64).reshape(4, 4)
        w, x, y, z = quaternion_from_rotation(pose[:3, :3])
        systems[name] = {"type": "sensor", "parent": "base", "pose_wrt_parent": {
            "translation": [float(v) for v in pose[:3, 3]], "quaternion": [float(x), float(y), float(z), float(w)]}}
        if "camera_matrix" in sensor:
            streams[name] = _stream(name, sensor["camera_matrix"], sensor["distortion"], sensor["image_size"])
        else:
            streams[name] = {"type": "lidar", "uri": name}
    return {"openlabel": {"metadata": {"schema_version": "1.0.0", "name": "railcert calibration",
                                       "exporter_version": "railcert", "comment": comment},
                          "coordinate_systems": systems, "streams": streams}}


def write_raillabel(path: str | Path, sensors: dict[str, dict], *, comment: str) -> Path:
    """Write :func:`raillabel_document` to ``path`` (JSON, atomically); returns the path."""
    text = json.dumps(raillabel_document(sensors, comment=comment), indent=1) + "\n"
    return atomic_write_bytes(path, text.encode())
