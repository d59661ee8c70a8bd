"""Tool-validation check of the camera projection (pinhole + Brown-Conrady) against OpenCV's ``projectPoints``."""

from __future__ import annotations

import cv2
from collections.abc import Callable
from typing import Any
import numpy as np

from railcert.harness.frames import OPTICAL_FROM_BODY
from railcert.sensors.camera.model import camera_spec, osdar23_camera, project_points

from .core import Check, make_check, register

__all__ = ["check_projection_opencv"]

_THESIS = "M. Gschwandtner, Support Framework for Obstacle Detection on Autonomous Trains, PhD thesis, " \
          "University of Salzburg, 2012"
#: A strong synthetic lens (every coefficient non-zero, barrel distortion of a wide lens) on the thesis's
#: Basler scout: exercises each term of the polynomial, which the real OSDaR23 lenses barely do.
_SYNTHETIC_DISTORTION = (-0.28, 0.09, 1.2e-3, -8e-4, -0.015)
_N_POINTS = 500


def _cameras():
    return (("osdar23:rgb_center", osdar23_camera("rgb_center")),
            ("osdar23:ir_center", osdar23_camera("ir_center")),
            ("basler-sca1300, synthetic distortion", camera_spec("basler-sca1300", distortion=_SYNTHETIC_DISTORTION)))


@register("camera.projection.opencv", "Camera projection against cv2.projectPoints")
def check_projection_opencv(*, project: Callable[..., Any] = project_points, seed: int = 7) -> Check:
    """Pixels of :func:`railcert.sensors.camera.model.project_points` against ``cv2.projectPoints``.

    Parameters
    ----------
    project : callable
        ``project(spec, points_body) -> (uv, depth, in_image)``; default the
        model's :func:`~railcert.sensors.camera.model.project_points`.
    seed : int
        Seed of the random points (5-80 m ahead, +-8 m lateral, +-3 m vertical).

    Returns
    -------
    Check

    Notes
    -----
    Per camera the largest pixel difference over 500 points, expected 0.
    OpenCV evaluates the same plumb-bob polynomial (Brown 1966; OpenCV
    ``calib3d`` documentation) in double precision with another operation
    order: differences are ~1e-12 px.  Tolerance 1e-6 px, six orders of
    magnitude above that and far below any effect of a wrong term (a flipped
    tangential sign moves points by whole pixels).
    """
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(5.0, 80.0, _N_POINTS), rng.uniform(-8.0, 8.0, _N_POINTS),
                              rng.uniform(-3.0, 3.0, _N_POINTS)])
    measured, labels, inside = [], [], []
    for label, spec in _cameras():
        ours, _, in_image = project(spec, points)
        theirs, _ = cv2.projectPoints(points @ OPTICAL_FROM_BODY.T, np.zeros(3), np.zeros(3), spec.camera_matrix,
                                      np.asarray(spec.distortion, dtype=np.float64))
        measured.append(float(np.max(np.abs(np.asarray(ours) - theirs.reshape(-1, 2)))))
        labels.append(label)
        inside.append(int(np.count_nonzero(in_image)))
    return make_check(
        id="camera.projection.opencv", title="Camera projection with lens distortion against cv2.projectPoints",
        quantity="largest |pixel difference| over 500 points", unit="px",
        reference=(f"{_THESIS}, eq. 5.3 (pinhole) with the Brown-Conrady distortion as OpenCV defines it "
                   f"(D. C. Brown, 'Decentering distortion of lenses', Photogrammetric Engineering 32(3), 1966; "
                   f"OpenCV {cv2.__version__} cv2.projectPoints); OSDaR23 calibration (fixtures/railway/osdar23)"),
        expected=[0.0] * len(measured), measured=measured, tolerance=1e-6, labels=labels,
        method=(f"{_N_POINTS} body-frame points (seed {seed}) projected by project_points() and by "
                "cv2.projectPoints(points in the optical frame, rvec 0, tvec 0, K, (k1, k2, p1, p2, k3))"),
        tolerance_basis="1e-6 px: both evaluate the same polynomial in float64 (differences ~1e-12 px)",
        detail="points inside each image: " + ", ".join(f"{label} {n}" for label, n in zip(labels, inside)),
    )
