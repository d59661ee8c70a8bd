"""LiDAR frames in a closed-loop recording: the point-cloud layout and the frame record, both ways.

A :class:`~railcert.sensors.lidar.LidarFrame` is recorded as a Foxglove point
cloud (``/lidar/<name>/points``: the :data:`~railcert.sensors.lidar.POINT_DTYPE`
record of every point and its block index) and a JSON frame record
(``/lidar/<name>/frame``: everything else); :func:`lidar_frame_from_record`
rebuilds the frame bit for bit.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from railcert.sensors.lidar.frame import POINT_DTYPE, LidarFrame, ObjectEntry

from .recording_format import RecordingError, array_from_json, array_json

__all__ = ["numeric_types", "point_cloud_layout", "point_cloud_record", "frame_info_json", "lidar_frame_from_record"]


def numeric_types() -> dict[str, int]:
    """Foxglove ``PackedElementField`` numeric type by numpy dtype string."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField  # optional: recording only

    t = PackedElementField.NumericType
    return {"u1": t.UINT8, "i1": t.INT8, "<u2": t.UINT16, "<i2": t.INT16, "<u4": t.UINT32, "<i4": t.INT32,
            "<f4": t.FLOAT32, "<f8": t.FLOAT64}


def point_cloud_layout(with_mirror: bool = False) -> list[tuple[str, str, int, str]]:
    """Fields of a recorded point cloud: ``(foxglove name, source field, byte offset, dtype)``.

    The first 64 bytes of a point are the :data:`railcert.sensors.lidar.POINT_DTYPE`
    record as it is; the noisy coordinates are named ``x, y, z`` (what Foxglove
    draws), every other field keeps its railcert name.  ``block_index``
    (int32) follows at byte 64, ``mirror_object_id`` (int32) at 68 when the
    frame has one.
    """
    rename = {"x_noisy_m": "x", "y_noisy_m": "y", "z_noisy_m": "z"}
    fields = []
    for name in POINT_DTYPE.names:
        dtype, offset = POINT_DTYPE.fields[name][:2]
        fields.append((rename.get(name, name), name, int(offset), dtype.str if dtype.itemsize > 1 else dtype.str[1:]))
    fields.sort(key=lambda f: f[2])
    fields.append(("block_index", "block_index", 64, "<i4"))
    if with_mirror:
        fields.append(("mirror_object_id", "mirror_object_id", 68, "<i4"))
    return fields


def point_cloud_record(frame: LidarFrame) -> tuple[bytes, int]:
    """A frame's points as the bytes of a recorded point cloud (:func:`point_cloud_layout`).

    Returns
    -------
    data : bytes
    stride : int
        68, or 72 with ``mirror_object_id``.
    """
    points = np.ascontiguousarray(frame.points)
    if points.dtype != POINT_DTYPE:
        raise RecordingError(f"frame points of dtype {points.dtype}: expected railcert.sensors.lidar.POINT_DTYPE")
    mirror = getattr(frame, "mirror_object_id", None)
    stride = 72 if mirror is not None else 68
    n = len(points)
    out = np.zeros((n, stride), dtype=np.uint8)
    out[:, :64] = points.view(np.uint8).reshape(n, 64)
    out[:, 64:68] = np.ascontiguousarray(frame.block_index, dtype="<i4").view(np.uint8).reshape(n, 4)
    if mirror is not None:
        out[:, 68:72] = np.ascontiguousarray(mirror, dtype="<i4").view(np.uint8).reshape(n, 4)
    return out.tobytes(), stride


def frame_info_json(frame: LidarFrame, *, sensor: str, time_s: float, index: int) -> dict:
    """Everything of a :class:`~railcert.sensors.lidar.LidarFrame` but its per-point arrays (``/lidar/<name>/frame``)."""
    return {
        "sensor": sensor, "time_s": float(time_s), "frame_index": int(index), "n_points": int(len(frame.points)),
        "sensor_model": frame.sensor_model, "start_time_s": float(frame.start_time_s),
        "rotation_period_s": float(frame.rotation_period_s), "n_rays": int(frame.n_rays),
        "n_no_hit": int(frame.n_no_hit), "n_below_threshold": int(frame.n_below_threshold),
        "laser_bias_m": array_json(frame.laser_bias_m), "block_pose_world": array_json(frame.block_pose_world),
        "block_start_time_s": array_json(frame.block_start_time_s),
        "block_pose_time_s": array_json(frame.block_pose_time_s),
        "object_table": [entry.to_json() for entry in frame.object_table],
        "has_mirror_object_id": frame.mirror_object_id is not None,
        "sequence_range": None if frame.sequence_range is None else [int(v) for v in frame.sequence_range],
    }


def lidar_frame_from_record(data: bytes, stride: int, fields: Sequence[tuple[str, int]],
                            info: Mapping[str, Any]) -> LidarFrame:
    """Rebuild the :class:`~railcert.sensors.lidar.LidarFrame` of a recorded point cloud and its frame record.

    Parameters
    ----------
    data : bytes
        The point cloud's ``data``.
    stride : int
        Its ``point_stride``.
    fields : sequence of (str, int)
        Its fields as ``(name, offset)``; checked against :func:`point_cloud_layout`.
    info : mapping
        The frame record (:func:`frame_info_json`).

    Returns
    -------
    railcert.sensors.lidar.LidarFrame
        Bit for bit the recorded frame.

    Raises
    ------
    RecordingError
        A layout other than this module writes.
    """
    with_mirror = bool(info["has_mirror_object_id"])
    expected = [(name, offset) for name, _, offset, _ in point_cloud_layout(with_mirror)]
    if [tuple(f) for f in fields] != expected or stride != (72 if with_mirror else 68):
        raise RecordingError(f"point cloud of {info.get('sensor')!r} at t = {info.get('time_s')} s: layout "
                             f"{list(fields)} (stride {stride}) is not railcert's {expected} "
                             f"(stride {72 if with_mirror else 68})")
    n = int(info["n_points"])
    if len(data) != n * stride:
        raise RecordingError(f"point cloud of {info.get('sensor')!r} at t = {info.get('time_s')} s: {len(data)} "
                             f"bytes, expected {n} points x {stride}")
    raw = np.frombuffer(data, dtype=np.uint8).reshape(n, stride)
    points = np.ascontiguousarray(raw[:, :64]).view(POINT_DTYPE).reshape(n)
    block_index = np.ascontiguousarray(raw[:, 64:68]).view("<i4").reshape(n).astype(np.int32)
    mirror = np.ascontiguousarray(raw[:, 68:72]).view("<i4").reshape(n).astype(np.int32) if with_mirror else None
    sequence = info.get("sequence_range")
    return LidarFrame(
        points=points, block_index=block_index, block_pose_world=array_from_json(info["block_pose_world"]),
        block_start_time_s=array_from_json(info["block_start_time_s"]),
        block_pose_time_s=array_from_json(info["block_pose_time_s"]), start_time_s=float(info["start_time_s"]),
        rotation_period_s=float(info["rotation_period_s"]), sensor_model=info["sensor_model"],
        n_rays=int(info["n_rays"]), n_no_hit=int(info["n_no_hit"]), n_below_threshold=int(info["n_below_threshold"]),
        laser_bias_m=array_from_json(info["laser_bias_m"]),
        object_table=tuple(ObjectEntry(**entry) for entry in info["object_table"]), mirror_object_id=mirror,
        sequence_range=None if sequence is None else tuple(int(v) for v in sequence))


