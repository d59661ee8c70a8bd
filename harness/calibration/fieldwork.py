"""The field procedures of thesis §3.1.1-3.1.2 simulated on a railcert case, and their score against the true mount.

Because railcert knows the true mount of every simulated camera, each extrinsic method is scored by its
rotation error (degrees) and translation error (metres) against it (issue 19).

- §3.1.1 (:func:`rail_point_correspondences`): markers on both rails at measured distances; the measured
  distance carries the laser range meter's error, the marker's pixel the operator's click error. The
  pixel is where the camera model (intrinsics, distortion, mount) images the marker: no marker object is
  rendered.
- §3.1.2 (:func:`rendered_rail_and_pole_pixels`): the rails and a mast in a frame rendered by railcert's
  camera (Mitsuba, :func:`railcert.harness.track_eval.render_case_camera`); the frame's object-id image
  stands in for the operator who selects the rail and pole points, every rendered row of each is used.
"""

from __future__ import annotations

import numpy as np

from railcert.harness.calibration.common import CalibrationError, rotation_error_deg, translation_error_m
from railcert.harness.calibration.extrinsics import _optical_from_train

__all__ = [
    "CLICK_NOISE_PX",
    "RANGE_NOISE_M",
    "MARKER_DISTANCES_M",
    "rail_point_correspondences",
    "rendered_rail_and_pole_pixels",
    "render_with_mount",
    "pose_errors",
]

#: Operator's click error, pixels (1-sigma per axis): a choice of railcert, the thesis gives none (§3.1.1 step 6
#: marks the points "greatly simplified by placing some kind of marker").
CLICK_NOISE_PX = 0.5
#: Laser range meter error, metres (1-sigma): a choice of railcert (hand-held laser distance meters are
#: specified at +-1.5 to 3 mm; 10 mm covers placing the marker by hand); the thesis gives none.
RANGE_NOISE_M = 0.01
#: Marker distances ahead of P_zero along each rail, metres: 8 per rail (the thesis measures ~10-20 points
#: in all, §3.1.1 step 5), from where the cab camera of scenarios/common/cab_camera.yaml first sees the track.
MARKER_DISTANCES_M = (8.0, 10.0, 12.0, 15.0, 18.0, 22.0, 26.0, 30.0)


def rail_point_correspondences(mount: np.ndarray, *, camera_matrix: np.ndarray, distortion: np.ndarray,
                               gauge_m: float, image_size: tuple[int, int], rng: np.random.Generator,
                               distances_m=MARKER_DISTANCES_M, click_noise_px: float = CLICK_NOISE_PX,
                               range_noise_m: float = RANGE_NOISE_M) -> tuple[np.ndarray, np.ndarray]:
    """Measured rail points and their clicked pixels (thesis §3.1.1 steps 1-6) for a camera on ``mount``.

    Parameters
    ----------
    mount : ndarray of shape (4, 4)
        True ``T_train_camera`` (body frame), metres.
    camera_matrix, distortion, image_size : keyword-only
        The camera (``K`` px, OpenCV distortion, ``(width_px, height_px)``).
    gauge_m : float, keyword-only
        Rail centre distance, metres.
    rng : numpy.random.Generator, keyword-only
        The noise stream.
    distances_m, click_noise_px, range_noise_m : keyword-only
        Marker distances (m), click error (px, 1-sigma), distance error (m, 1-sigma).

    Returns
    -------
    points_train_m : ndarray of shape (N, 3)
        The measured points (train frame, metres): measured distance, ``y = ±gauge/2``, ``z = 0``.
    image_points_px : ndarray of shape (N, 2)
        The clicked pixels of the markers in the image (markers outside the image are left out).
    """
    import cv2  # heavy: OpenCV (the package's modules import it anyway; kept local to the projection)

    s = np.asarray(distances_m, dtype=np.float64)
    true = np.vstack([np.c_[s, np.full(len(s), side * gauge_m / 2), np.zeros(len(s))] for side in (1.0, -1.0)])
    rotation, t = _optical_from_train(np.asarray(mount, dtype=np.float64))
    pixels, _ = cv2.projectPoints(true, cv2.Rodrigues(rotation)[0], t, np.asarray(camera_matrix, float),
                                  np.asarray(distortion, float))
    pixels = pixels.reshape(-1, 2) + rng.normal(0.0, click_noise_px, (len(true), 2))
    in_front = (true @ rotation.T + t)[:, 2] > 0
    inside = in_front & (pixels[:, 0] >= 0) & (pixels[:, 1] >= 0) & (pixels[:, 0] <= image_size[0] - 1) & \
        (pixels[:, 1] <= image_size[1] - 1)
    measured = true.copy()
    measured[:, 0] += rng.normal(0.0, range_noise_m, len(true))
    return measured[inside], pixels[inside]


def _row_centroids(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return np.zeros((0, 2))
    unique, inverse, counts = np.unique(rows, return_inverse=True, return_counts=True)
    return np.c_[np.bincount(inverse, weights=cols) / counts, unique.astype(np.float64)]


def rendered_rail_and_pole_pixels(frame, object_names: list[str], *, max_depth_m: float = 40.0,
                                  what: str = "frame") -> dict[str, np.ndarray]:
    """Pixels on the left rail, the right rail and the best-seen mast of a rendered frame (thesis §3.1.2).

    Parameters
    ----------
    frame : railcert.sensors.camera.frame.CameraFrame
        Rendered with ``ground_truth=True``.
    object_names : list of str
        Name of each object id of the frame's world (``[o.name for o in world.objects]``).
    max_depth_m : float, keyword-only
        Rail pixels farther than this are left out (the thesis's operator selects points on the near,
        straight part of the track).
    what : str, keyword-only
        Names the frame in errors.

    Returns
    -------
    dict
        ``rail_left``, ``rail_right``, ``pole``: ndarray of shape (N, 2), the centroid pixel ``(u, v)`` of
        each image row of the rail head or the mast.

    Raises
    ------
    CalibrationError
        A rail head or every mast is not in view.
    """
    truth = frame.ground_truth
    if truth is None:
        raise CalibrationError(f"{what}: rendered without ground truth; render with ground_truth=True")
    ids, near = truth.object_id, truth.depth_m < max_depth_m
    found = {}
    for key, name in (("rail_left", "rail_left_head"), ("rail_right", "rail_right_head")):
        found[key] = _row_centroids((ids == object_names.index(name)) & near) if name in object_names else \
            np.zeros((0, 2))
    masts = [i for i, n in enumerate(object_names) if n.startswith("mast_")]
    counts = [int(np.count_nonzero(ids == i)) for i in masts]
    found["pole"] = _row_centroids(ids == masts[int(np.argmax(counts))]) if masts and max(counts) > 0 else \
        np.zeros((0, 2))
    missing = [key for key, pixels in found.items() if len(pixels) < 10]
    if missing:
        raise CalibrationError(f"{what}: {', '.join(missing)} not in view (fewer than 10 image rows); §3.1.2 needs "
                               "both rails of a straight track and a pole: choose a case with masts in view")
    return found


def render_with_mount(world, case, camera_name: str, mount: np.ndarray, *, time_s: float = 0.0,
                      samples_per_pixel: int = 1):
    """The case's frame of ``camera_name`` as if mounted at ``mount`` (``T_train_camera``), with ground truth."""
    from railcert.harness.track_eval import render_case_camera  # heavy: Mitsuba (the camera renderer)

    mount = np.asarray(mount, dtype=np.float64)

    def wrap(_pose_fn):
        return lambda t: world.train_pose_at(np.atleast_1d(t)) @ mount

    return render_case_camera(world, case, camera_name, time_s, samples_per_pixel=samples_per_pixel,
                              ground_truth=True, pose_wrapper=wrap)


def pose_errors(estimated: np.ndarray, true: np.ndarray, *, ignore_x: bool = False) -> tuple[float, float]:
    """``(rotation error deg, translation error m)`` of an estimated mount against the true one; with
    ``ignore_x`` the translation error leaves out x (taken as measured by §3.1.2)."""
    estimated, true = np.asarray(estimated, float), np.asarray(true, float)
    axes = slice(1, 3) if ignore_x else slice(0, 3)
    return rotation_error_deg(estimated[:3, :3], true[:3, :3]), \
        translation_error_m(estimated[axes, 3], true[axes, 3])
