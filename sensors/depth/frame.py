"""The image frame of a depth camera, with exact ground truth per pixel.

Pixel ``(v, u)`` looks along the unit ray ``rays_sensor[v, u]`` (REP 103
sensor frame: x forward, y left, z up; the camera's optical axis is +x).  A
camera measures either the radial range along that ray (time-of-flight) or the
depth along the optical axis (structured light); both are kept, clean and
noisy, so an algorithm can be scored against either.

This module is shared by every depth-camera model; the per-point records use
the LiDAR point dtype (:data:`railcert.sensors.lidar.POINT_DTYPE`) so every range
sensor writes the same PCD/PLY/Parquet files.

Frame sequences and time slicing (thesis §6.5.2)
------------------------------------------------
A depth camera "scans the whole scene at once" (§6.4.1), so its scan interval
is a sequence of frames at ``rate_hz``: frame ``k`` at ``t_k = start_time_s +
k / rate_hz`` (:func:`frame_times_s`, the one formula).  :func:`simulate_frames`
simulates frames ``first <= k < last`` of such a sequence, each with its own
random stream ``rng_for_frame(k, t_k)``; when that stream is a pure function of
the frame (railcert's ``sensor/<name>/noise@<t_k>``, :mod:`railcert.harness.scan`),
every frame is a pure function of the case and ``k``, so slices computed
anywhere (:func:`frame_slice_bounds`) merge with :func:`merge_sequences` into
exactly the single pass's sequence, byte for byte.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.frames import transform_points
from railcert.harness.scene import SceneOptics
from railcert.sensors.engines.base import Engine
from railcert.sensors.lidar.frame import POINT_DTYPE, ReturnKind
from railcert.sensors.range import FrameHeader, FrameRequest, RangeFrame, check_slice, even_slices
from railcert.sensors.range.frame_header import same_array

if TYPE_CHECKING:  # the casting step (engines, weather) is not loaded for reading frames
    from railcert.sensors.range.steps import Cast

__all__ = ["DepthFrame", "DepthSequence", "DepthSequenceError", "frame_times_s", "frame_slice_bounds",
           "simulate_frames", "merge_sequences", "same_frame"]


class DepthSequenceError(RailcertError, ValueError):
    """Invalid frame ranges, or slices that are not parts of one sequence; the message names the value."""


@dataclass(frozen=True, eq=False)
class DepthFrame(RangeFrame):
    """One depth image.

    Attributes
    ----------
    header : FrameHeader
        The one range-frame header (:mod:`railcert.sensors.range.frame_header`):
        ``sensor_model``, ``start_time_s`` -- the exposure instant (the model
        documents whether it is the start or the middle) --, ``pose_world`` of
        shape (1, 4, 4), the ``T_world_sensor`` during the exposure, evaluated at
        ``pose_time_s = [start_time_s]`` (:meth:`FrameHeader.single_pose`), and
        ``object_table``.  ``sensor_model``, ``start_time_s`` and
        ``object_table`` read through (:class:`~railcert.sensors.range.RangeFrame`).
    rays_sensor : ndarray of shape (H, W, 3), float32
        Unit ray of every pixel in the sensor frame.
    range_clean_m : ndarray of shape (H, W), float32
        True distance along the pixel's ray to the first surface; ``inf`` where nothing is hit.
    range_m : ndarray of shape (H, W), float32
        What the camera reports as radial distance (noise, back-folding, quantisation);
        NaN where the pixel is invalid.
    valid : ndarray of shape (H, W), bool
        The camera reports a measurement at this pixel.
    object_id : ndarray of shape (H, W), int32
        Ground-truth object of the surface the pixel's ray hits; -1 for none.
    intensity : ndarray of shape (H, W), float32
        Amplitude / reflected signal the model computes (0 where nothing is hit).
    max_distance_m : float
        Scale of the 16-bit depth image (§6.3.7: ``value = 65535 d / max_distance``).
    extras : dict of str to ndarray
        Model-specific per-pixel images (e.g. disparity), documented by the model.
    """

    header: FrameHeader
    rays_sensor: np.ndarray
    range_clean_m: np.ndarray
    range_m: np.ndarray
    valid: np.ndarray
    object_id: np.ndarray
    intensity: np.ndarray
    max_distance_m: float
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        shape = self.range_m.shape
        if len(shape) != 2:
            raise ValueError(f"DepthFrame.range_m must have shape (H, W), got {shape}")
        for name in ("range_clean_m", "valid", "object_id", "intensity"):
            if getattr(self, name).shape != shape:
                raise ValueError(f"DepthFrame.{name} must have shape {shape} like range_m, got "
                                 f"{getattr(self, name).shape}")
        if self.rays_sensor.shape != shape + (3,):
            raise ValueError(f"DepthFrame.rays_sensor must have shape {shape + (3,)}, got {self.rays_sensor.shape}")
        if self.header.pose_world.shape != (1, 4, 4):
            raise ValueError(f"DepthFrame.header.pose_world must have shape (1, 4, 4), one pose for the one "
                             f"exposure, got {self.header.pose_world.shape}")

    @classmethod
    def of_cast(cls, spec: Any, cast: Cast, *, start_time_s: float, pose: np.ndarray, rays_sensor: np.ndarray,
                range_m: np.ndarray, valid: np.ndarray, intensity: np.ndarray, max_distance_m: float,
                scene: SceneOptics, extras: dict) -> DepthFrame:
        """A camera's image from its pixel cast (N = H W rays, scan-line order) and its measurement (N,).

        The ground truth is the cast's: ``range_clean_m`` its path (the ghost's
        range behind a mirror), ``object_id`` the surface finally hit and, with
        mirrors on the path, ``extras["mirror_object_id"]`` the first mirror
        (-1 for none), after the camera's own ``extras`` (images (H, W)).
        """
        if cast.trace is not None:
            extras = {**extras, "mirror_object_id": cast.trace.first_mirror_id.reshape(spec.height_px, spec.width_px)}
        return cls.of_pixels(spec, range_clean_m=cast.path_m, object_id=cast.hits.object_id, start_time_s=start_time_s,
                             pose=pose, rays_sensor=rays_sensor, range_m=range_m, valid=valid, intensity=intensity,
                             max_distance_m=max_distance_m, scene=scene, extras=extras)

    @classmethod
    def of_pixels(cls, spec: Any, *, range_clean_m: np.ndarray, object_id: np.ndarray, start_time_s: float,
                  pose: np.ndarray, rays_sensor: np.ndarray, range_m: np.ndarray, valid: np.ndarray,
                  intensity: np.ndarray, max_distance_m: float, scene: SceneOptics, extras: dict) -> DepthFrame:
        """A camera's image from per-pixel arrays (N = H W, scan-line order): :meth:`of_cast` without mirrors."""
        image = (spec.height_px, spec.width_px)
        return cls(header=FrameHeader.single_pose(spec.model, start_time_s, pose, scene.object_table),
                   rays_sensor=rays_sensor, range_clean_m=range_clean_m.reshape(image), range_m=range_m.reshape(image),
                   valid=valid.reshape(image), object_id=object_id.reshape(image),
                   intensity=intensity.reshape(image), max_distance_m=max_distance_m, extras=extras)

    @property
    def shape(self) -> tuple[int, int]:
        return self.range_m.shape

    @property
    def depth_m(self) -> np.ndarray:
        """Measured depth along the optical axis (x), NaN where invalid, ndarray of shape (H, W)."""
        return np.where(self.valid, self.range_m * self.rays_sensor[..., 0], np.nan).astype(np.float32)

    @property
    def depth_clean_m(self) -> np.ndarray:
        """True depth along the optical axis, ``inf`` where nothing is hit."""
        return (self.range_clean_m * self.rays_sensor[..., 0]).astype(np.float32)

    def depth16(self, *, noisy: bool = True) -> np.ndarray:
        """16-bit depth image of thesis §6.3.7: ``round(65535 d / max_distance)``, 0 for invalid or beyond range."""
        depth = self.depth_m if noisy else np.where(np.isfinite(self.range_clean_m), self.depth_clean_m, np.nan)
        ok = np.isfinite(depth) & (depth >= 0) & (depth <= self.max_distance_m)
        scaled = np.zeros(depth.shape, dtype=np.uint16)
        scaled[ok] = np.round(65535.0 * depth[ok] / self.max_distance_m).astype(np.uint16)
        return scaled

    def points(self) -> np.ndarray:
        """Valid pixels as LiDAR point records (sensor frame), row-major pixel order.

        ``laser_id`` is the pixel row, ``yaw_rad`` / ``pitch_rad`` the ray's
        angles, ``timestamp_s`` the frame time, ``return_kind`` hard.
        """
        index = np.flatnonzero(self.valid.ravel())
        rays = self.rays_sensor.reshape(-1, 3)[index].astype(np.float64)
        clean = self.range_clean_m.ravel()[index].astype(np.float64)
        noisy = self.range_m.ravel()[index].astype(np.float64)
        records = np.zeros(len(index), dtype=POINT_DTYPE)
        records["timestamp_s"] = self.start_time_s
        records["yaw_rad"] = np.arctan2(rays[:, 1], rays[:, 0])
        records["pitch_rad"] = np.arcsin(np.clip(rays[:, 2], -1.0, 1.0))
        records["distance_m"] = clean
        records["distance_noisy_m"] = noisy
        for axis, name in enumerate("xyz"):
            records[f"{name}_m"] = clean * rays[:, axis]
            records[f"{name}_noisy_m"] = noisy * rays[:, axis]
        records["object_id"] = self.object_id.ravel()[index]
        records["laser_id"] = index // self.shape[1]
        records["intensity"] = self.intensity.ravel()[index]
        records["return_kind"] = int(ReturnKind.HARD)
        return records

    def points_world(self, *, noisy: bool = True) -> np.ndarray:
        """World coordinates of the valid pixels, ndarray of shape (N, 3)."""
        p = self.points()
        names = ("x_noisy_m", "y_noisy_m", "z_noisy_m") if noisy else ("x_m", "y_m", "z_m")
        return transform_points(self.header.pose_world[0], np.stack([p[n].astype(np.float64) for n in names], axis=1))


# ---------------------------------------------------------------------------------------------
# Frame sequences and time slicing
# ---------------------------------------------------------------------------------------------


def frame_times_s(start_time_s: float, rate_hz: float, indices: int | np.ndarray) -> np.ndarray:
    """Times of frames ``indices`` of a sequence: ``start_time_s + k / rate_hz`` (float64, s)."""
    rate = float(rate_hz)
    if not (np.isfinite(rate) and rate > 0.0):
        raise DepthSequenceError(f"rate_hz must be a positive frame rate, got {rate_hz!r}")
    return float(start_time_s) + np.asarray(indices, dtype=np.float64) / rate


@dataclass(frozen=True, eq=False)
class DepthSequence:
    """Frames ``first <= k < last`` of a sequence of ``n_frames`` frames at ``rate_hz`` from ``start_time_s``.

    Attributes
    ----------
    frames : tuple of DepthFrame
        Frame ``first + i`` at ``frames[i]``, its ``start_time_s`` from :func:`frame_times_s`.
    start_time_s, rate_hz : float
    frame_range : (int, int, int)
        ``(first, last, n_frames)``.
    """

    frames: tuple
    start_time_s: float
    rate_hz: float
    frame_range: tuple[int, int, int]

    def __post_init__(self):
        first, last, n = self.frame_range
        if not 0 <= first < last <= n:
            raise DepthSequenceError(f"frame_range = {self.frame_range!r} must satisfy 0 <= first < last <= n_frames")
        if len(self.frames) != last - first:
            raise DepthSequenceError(f"frame_range {self.frame_range!r} holds {last - first} frames, "
                                     f"got {len(self.frames)}")

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    @property
    def frame_indices(self) -> range:
        return range(self.frame_range[0], self.frame_range[1])


def frame_slice_bounds(n_frames: int, n_slices: int) -> list[tuple[int, int]]:
    """Split ``n_frames`` frames into ``n_slices`` contiguous, non-empty ranges (lengths differ by at most one)."""
    return even_slices(n_frames, n_slices, what="frames", error=DepthSequenceError)


def simulate_frames(simulate: Callable[..., DepthFrame], spec: Any, engine: Engine,
                    sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *, scene: SceneOptics, request: FrameRequest,
                    n_frames: int, rng_for_frame: Callable[[int, float], np.random.Generator | None],
                    frames: tuple[int, int] | None = None) -> DepthSequence:
    """Frames ``first <= k < last`` of a sequence of ``n_frames`` depth-camera frames at ``spec.rate_hz``.

    Parameters
    ----------
    simulate : callable
        The model's one-frame function, :func:`railcert.sensors.depth.tof.simulate` or
        :func:`railcert.sensors.depth.kinect.simulate` (``simulate(spec, engine,
        sensor_pose_fn, scene=..., request=...)``).
    spec : TofSpec or KinectSpec
        Its ``rate_hz`` spaces the frames.
    engine, sensor_pose_fn
        As for ``simulate``.
    scene : SceneOptics
        The scene of every frame.
    request : FrameRequest
        ``start_time_s`` is the time of frame 0; frame ``k`` gets a copy at its
        own time with its own ``rng``.  The other fields (a structured-light
        camera's ``speckle_map`` -- the pattern belongs to the sensor instance,
        so pass it rather than let each frame draw one --, mirror bounces) are
        the same for every frame.
    n_frames : int
        Frames in the whole sequence (the scan interval), >= 1.
    rng_for_frame : callable
        ``rng_for_frame(k, t_k)`` -> the random stream of frame ``k`` (None when
        the model draws nothing).  For slices to merge into the single pass it
        must depend on ``k`` (or ``t_k``) only, never on the order of the calls.
    frames : (int, int), optional
        The slice ``(first, last)``; None: all ``n_frames``.

    Returns
    -------
    DepthSequence
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise DepthSequenceError(f"n_frames must be an int >= 1, got {n_frames!r}")
    first, last = check_slice(frames, int(n_frames), name="frames", total="n_frames", error=DepthSequenceError)
    start = float(request.start_time_s)
    times = frame_times_s(start, spec.rate_hz, np.arange(first, last))
    out = tuple(simulate(spec, engine, sensor_pose_fn, scene=scene,
                         request=replace(request, start_time_s=float(t), rng=rng_for_frame(k, float(t))))
                for k, t in zip(range(first, last), times))
    return DepthSequence(out, start, float(spec.rate_hz), (first, last, int(n_frames)))


def same_frame(a: DepthFrame, b: DepthFrame) -> bool:
    """Whether two depth frames are equal field by field and byte by byte (extras included)."""
    if a.header != b.header or a.max_distance_m != b.max_distance_m:
        return False
    for name in ("rays_sensor", "range_clean_m", "range_m", "valid", "object_id", "intensity"):
        if not same_array(getattr(a, name), getattr(b, name)):
            return False
    return set(a.extras) == set(b.extras) and all(same_array(a.extras[k], b.extras[k]) for k in a.extras)


def merge_sequences(parts: Sequence[DepthSequence], *, allow_partial: bool = False) -> DepthSequence:
    """Merge time slices of one frame sequence (:func:`simulate_frames` with ``frames=``) into it (thesis §6.5.2).

    The slices may come in any order; the result holds their frames in frame
    order and equals the single pass over the union of the slices.

    Raises
    ------
    DepthSequenceError
        No slices; slices of sequences with different start times, rates or
        lengths; overlapping slices, a gap between them, or (without
        ``allow_partial``) frames of the sequence no slice covers.
    """
    parts = list(parts)
    if not parts:
        raise DepthSequenceError("merge_sequences needs at least one slice")
    for i, part in enumerate(parts):
        if not isinstance(part, DepthSequence):
            raise DepthSequenceError(f"merge_sequences: parts[{i}] is a {type(part).__name__}, not a DepthSequence")
    ref = parts[0]
    for i, part in enumerate(parts):
        for name in ("start_time_s", "rate_hz"):
            if getattr(part, name) != getattr(ref, name):
                raise DepthSequenceError(f"merge_sequences: parts[{i}].{name} = {getattr(part, name)!r} differs from "
                                         f"{getattr(ref, name)!r} of parts[0] (not slices of one sequence)")
        if part.frame_range[2] != ref.frame_range[2]:
            raise DepthSequenceError(f"merge_sequences: parts[{i}] is a slice of {part.frame_range[2]} frames, "
                                     f"parts[0] of {ref.frame_range[2]}")
    order = sorted(range(len(parts)), key=lambda i: parts[i].frame_range[0])
    for a, b in zip(order, order[1:]):
        (f0, l0, _), (f1, l1, _) = parts[a].frame_range, parts[b].frame_range
        if f1 < l0:
            raise DepthSequenceError(f"merge_sequences: slices overlap: parts[{a}] has frames [{f0}, {l0}), "
                                     f"parts[{b}] [{f1}, {l1})")
        if f1 > l0:
            raise DepthSequenceError(f"merge_sequences: gap between slices: frames [{l0}, {f1}) are in no slice")
    first, last, n = parts[order[0]].frame_range[0], parts[order[-1]].frame_range[1], ref.frame_range[2]
    if not allow_partial and (first, last) != (0, n):
        raise DepthSequenceError(f"merge_sequences: the slices cover frames [{first}, {last}) of the sequence's "
                                 f"[0, {n}); pass allow_partial=True to merge a part")
    frames = tuple(frame for i in order for frame in parts[i].frames)
    return DepthSequence(frames, ref.start_time_s, ref.rate_hz, (first, last, n))
