"""Motion data export (thesis §6.4.3): poses of scene objects, the train and its sensors over time.

"To facilitate quantitative analysis of algorithms, it is necessary to know
the exact position and orientation of all (or at least the important) objects
in the simulation."  :func:`object_motion_table` samples the poses of a built
:class:`~railcert.harness.world.world.World` at given times into one Arrow table, one
row per (entry, time), and :func:`write_motion_parquet` writes it atomically.

Columns
-------
``time_s`` (float64), ``object_id`` (int32; -1 for the train and sensors),
``name`` (string), ``kind`` (string), ``x_m, y_m, z_m`` (float64, world
frame), ``qw, qx, qy, qz`` (float64): the pose ``T_world_entry`` at
``time_s`` as a translation and a unit quaternion
(:func:`railcert.harness.frames.quaternion_from_rotation`, Hamilton ``[w, x, y, z]``,
``w >= 0``).  Rows are grouped by entry (in selection order), each entry's
rows in the order of ``times``.

What each pose means
--------------------
* Moving scenario object: ``SceneObject.pose_at(t)``, the object frame its
  mesh is modelled in (origin at the footprint centre at ground level, x along
  its facing, z up; :mod:`railcert.harness.world.objects`).
* Static object (scenario object without motion, or any static part named in
  ``names``): its vertices are stored already placed in the world frame, so
  the pose is the identity rotation at the *footprint centre*: the centre of
  the vertices' x-y bounding box, at their lowest z (where the object stands).
  It is the same at every time.  A static object's facing is baked into its
  vertices and is not reported.
* ``"train"``: ``World.train_pose_at(t)``, P_zero (thesis §3) on the
  centreline at top-of-rail height, x along the track.
* ``"sensor:<name>"``: ``World.sensor_pose_at(name, t)``, the REP 103 body
  frame of the sensor (x forward).

The default selection (``names=None``) is every scenario object of the
world's spec (not the track, terrain and trackside parts), then the train,
then every sensor; ``names`` selects any of these or any world object by name
(the thesis's "export all or only a selection").
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from railcert.harness.fileio import atomic_write_bytes
from railcert.harness.frames import quaternion_from_rotation

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.harness.world.world import World
    import pyarrow as pa

__all__ = ["MOTION_COLUMNS", "TRAIN_NAME", "SENSOR_PREFIX", "object_motion_table", "write_motion_parquet",
           "static_object_pose"]

#: Column names of :func:`object_motion_table`, in order.
MOTION_COLUMNS = ("time_s", "object_id", "name", "kind", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz")
#: Entry name of the train's pose.
TRAIN_NAME = "train"
#: Prefix of a sensor's entry name (``"sensor:roof_lidar"``).
SENSOR_PREFIX = "sensor:"


def static_object_pose(vertices_world: npt.ArrayLike) -> np.ndarray:
    """Pose (4, 4) of a static object: identity rotation at its footprint centre (module docstring)."""
    v = np.asarray(vertices_world, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (V >= 1, 3), got {v.shape}")
    lo, hi = v.min(axis=0), v.max(axis=0)
    pose = np.eye(4)
    pose[:3, 3] = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]]
    return pose


def _times(times) -> np.ndarray:
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"times must be a float or have shape (T,), got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times must be finite (seconds)")
    return t


def _default_names(world) -> list[str]:
    names = [obj.name for obj in world.spec.objects]
    names.append(TRAIN_NAME)
    names.extend(SENSOR_PREFIX + sensor.name for sensor in world.spec.sensors)
    return names


def _entry_poses(world, name: str, times: np.ndarray) -> tuple[int, str, np.ndarray]:
    """``(object_id, kind, poses (T, 4, 4))`` of one selected entry."""
    if name == TRAIN_NAME:
        return -1, "train", np.asarray(world.train_pose_at(times), dtype=np.float64)
    if name.startswith(SENSOR_PREFIX):
        sensor = name[len(SENSOR_PREFIX):]
        return -1, "sensor", np.asarray(world.sensor_pose_at(sensor, times), dtype=np.float64)
    obj = world.object(name)  # KeyError lists the objects
    if obj.is_moving:
        poses = np.asarray(obj.pose_at(times), dtype=np.float64)
    else:
        poses = np.broadcast_to(static_object_pose(obj.vertices), (len(times), 4, 4))
    return obj.object_id, obj.kind, poses


def object_motion_table(world: World, times: npt.ArrayLike, *, names: Iterable[str] | None = None) -> pa.Table:
    """Poses of scenario objects, the train and the sensors at ``times`` (thesis §6.4.3).

    Parameters
    ----------
    world : World
        A built case (:func:`railcert.harness.scan.build_case_world`).
    times : float or array_like of shape (T,)
        Times in seconds.
    names : iterable of str or None, keyword-only
        Entries to export, in this order: world object names, ``"train"``,
        ``"sensor:<name>"``.  None: every scenario object, the train and every
        sensor.

    Returns
    -------
    pyarrow.Table
        Columns :data:`MOTION_COLUMNS` (module docstring), ``len(names) * T`` rows.

    Raises
    ------
    KeyError
        An unknown object or sensor name (the message lists the known ones).
    ValueError
        Non-finite times, or a name given twice.
    """
    import pyarrow as pa

    t = _times(times)
    selected = _default_names(world) if names is None else [str(name) for name in names]
    if len(set(selected)) != len(selected):
        duplicate = next(name for name in selected if selected.count(name) > 1)
        raise ValueError(f"names: {duplicate!r} is given twice")
    ids, kinds, poses = [], [], []
    for name in selected:
        object_id, kind, pose = _entry_poses(world, name, t)
        if pose.shape != (len(t), 4, 4):
            raise ValueError(f"{name}: pose has shape {pose.shape}, expected ({len(t)}, 4, 4)")
        ids.append(object_id)
        kinds.append(kind)
        poses.append(pose)
    n = len(selected)
    stacked = np.concatenate(poses, axis=0) if n else np.zeros((0, 4, 4))
    quaternions = quaternion_from_rotation(stacked[:, :3, :3])
    columns = {
        "time_s": pa.array(np.tile(t, n), pa.float64()),
        "object_id": pa.array(np.repeat(np.asarray(ids, dtype=np.int32), len(t)), pa.int32()),
        "name": pa.array(np.repeat(np.asarray(selected, dtype=object), len(t)).tolist(), pa.string()),
        "kind": pa.array(np.repeat(np.asarray(kinds, dtype=object), len(t)).tolist(), pa.string()),
        "x_m": pa.array(stacked[:, 0, 3], pa.float64()),
        "y_m": pa.array(stacked[:, 1, 3], pa.float64()),
        "z_m": pa.array(stacked[:, 2, 3], pa.float64()),
        "qw": pa.array(quaternions[:, 0], pa.float64()),
        "qx": pa.array(quaternions[:, 1], pa.float64()),
        "qy": pa.array(quaternions[:, 2], pa.float64()),
        "qz": pa.array(quaternions[:, 3], pa.float64()),
    }
    metadata = {
        b"railcert.motion": b"thesis 6.4.3 motion data; poses T_world_entry",
        b"frame": b"world, REP 103 (x forward, y left, z up), metres",
        b"quaternion": b"Hamilton [w, x, y, z], w >= 0, rotation of T_world_entry",
        b"static_pose": b"identity rotation at the footprint centre (x-y box centre, lowest z)",
    }
    return pa.table(columns).replace_schema_metadata(metadata)


def write_motion_parquet(table: pa.Table, path: str | os.PathLike) -> Path:
    """Write a motion table to Parquet atomically (temporary file in the same folder, then rename)."""
    import pyarrow.parquet as pq

    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    return atomic_write_bytes(path, buffer.getvalue())
