"""What the Dr.Jit kernels fused around a ray engine's trace share: aligned inputs, rotation, reflectivity.

Dr.Jit maps numpy memory without copying it and compiles its loads as aligned or
unaligned from the address it is given, so numpy's addresses would make a kernel's
code (and so its cache key) change from frame to frame, each new variant costing a
compilation (~0.1 s; measured on the Kinect's matching window, benchmarks/README.md).
Every per-frame input of a fused kernel (the Velodyne's, the depth cameras') goes
through :func:`device_array`.  This module does not import Dr.Jit: the array types
are passed in.
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.memo import BoundedMemo

__all__ = ["ALIGN_BYTES", "MAX_RECORDINGS", "aligned_empty", "frozen_kernel", "device_array", "device_copies",
           "device_array_by_content", "kept_by_key", "opaque_constant", "opaque_index", "own_device_array",
           "pose_rows_dr", "ReflectivityTable", "reflectivity_at_dr", "reflectivity_table", "rotate_by_rows_dr",
           "rotate_components_dr", "rotation_rows_dr"]

#: Byte alignment of every numpy array handed to the kernels (a whole AVX-512 register).
ALIGN_BYTES = 64


def aligned_empty(shape: int | tuple[int, ...], dtype: Any) -> np.ndarray:
    """An uninitialised numpy array whose data start on a 64-byte boundary (for :func:`device_array`)."""
    dtype = np.dtype(dtype)
    n_bytes = math.prod((shape,) if isinstance(shape, int) else shape) * dtype.itemsize
    buffer = np.empty(n_bytes + ALIGN_BYTES, dtype=np.uint8)
    start = -buffer.ctypes.data % ALIGN_BYTES
    return buffer[start:start + n_bytes].view(dtype).reshape(shape)


def device_array(array_type: Any, values: np.ndarray) -> Any:
    """``values`` as a Dr.Jit array of ``array_type`` (``m.Float`` ...), from memory on a 64-byte boundary.

    ``values`` is copied unless it is contiguous and aligned already.
    """
    values = np.ascontiguousarray(values)
    if values.ctypes.data % ALIGN_BYTES:
        aligned = aligned_empty(values.shape, values.dtype)
        aligned[...] = values
        values = aligned
    return array_type(values.ravel())  # Dr.Jit keeps a reference to the memory's owner


def rotate_components_dr(dr: Any, m: Any, rotation: np.ndarray, x: Any, y: Any, z: Any) -> Any:
    """:func:`railcert.harness.frames.rotate_components_f32` inside a kernel: the same float32 operations in order.

    Row ``i`` of the rotation (float32, opaque: one kernel whatever the pose) gives ``(x r_i0 + y r_i1) + z
    r_i2``, rounded as numpy rounds it (Dr.Jit's portable target has fast math off: no FMA contraction).
    Returns an ``m.Vector3f``.
    """
    return rotate_by_rows_dr(m, rotation_rows_dr(dr, m, rotation), x, y, z)


def rotation_rows_dr(dr: Any, m: Any, rotation: np.ndarray) -> tuple:
    """The rotation (3, 3) rounded to float32 as 3 rows of 3 opaque ``m.Float`` scalars (a frame's input to a
    kernel: each a scalar the kernel loads once, where a gather from one array would load it per lane)."""
    r = np.asarray(rotation, dtype=np.float32)
    return tuple(tuple(dr.opaque(m.Float, float(r[i, k])) for k in range(3)) for i in range(3))


def rotate_by_rows_dr(m: Any, rows: tuple, x: Any, y: Any, z: Any) -> Any:
    """:func:`rotate_components_dr` by :func:`rotation_rows_dr`'s rows: ``(x R_i0 + y R_i1) + z R_i2``."""
    return m.Vector3f(*((x * rows[i][0] + y * rows[i][1]) + z * rows[i][2] for i in range(3)))


@dataclass(frozen=True, eq=False)
class ReflectivityTable:
    """The scene's (K,) float32 reflectivities and a 0 after them (``values``, (K + 1,) ``m.Float``), and K as an
    opaque ``m.UInt32`` (``n_objects``): a kernel input, not a constant of its code, so a frozen kernel
    replayed with another scene's table reads that table's K (:func:`reflectivity_at_dr`)."""

    values: Any
    n_objects: Any


def reflectivity_table(dr: Any, m: Any, reflectivity_by_object: np.ndarray) -> ReflectivityTable:
    """The :class:`ReflectivityTable` of a scene's reflectivities, made once per content."""
    values = np.append(np.asarray(reflectivity_by_object, dtype=np.float32), np.float32(0.0))
    return kept_by_key((m.Float, "reflectivity_table", values.tobytes()), lambda: ReflectivityTable(
        values=own_device_array(m.Float, values), n_objects=dr.opaque(m.UInt32, len(values) - 1)))


def reflectivity_at_dr(dr: Any, m: Any, table: ReflectivityTable, object_id: Any) -> Any:
    """Each lane's reflectivity by its hit's object id (``m.Int32``) inside a kernel; 0 on a miss (-1).

    The misses and any id outside ``[0, K)`` read the table's last entry, 0 (the sensors check the ids
    against the table after the kernel, :func:`railcert.sensors.range.steps.check_object_ids`).  Returns an
    ``m.Float``.
    """
    inside = (object_id >= 0) & (m.UInt32(object_id) < table.n_objects)
    return dr.gather(m.Float, table.values, dr.select(inside, m.UInt32(object_id), table.n_objects))


#: :func:`device_copies`' arrays: per owner (weakly: they go with it), per array module.
_COPIES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def device_copies(owner: Any, m: Any, build: Callable[[], Any]) -> Any:
    """The Dr.Jit arrays made by ``build()`` from what ``owner`` holds, made once per ``owner`` and module ``m``.

    For the per-instance constants of a fused kernel (a camera's ray tables, a speckle pattern and its window
    pairs): kept beside ``owner`` for as long as it lives, never inside it, so ``owner`` stays a plain
    (picklable) value.  ``owner`` is hashed by identity (a frozen dataclass with ``eq=False``).
    """
    by_module = _COPIES.setdefault(owner, {})
    arrays = by_module.get(m)
    if arrays is None:
        arrays = by_module[m] = build()
    return arrays


def opaque_constant(dr: Any, m: Any, value: float, role: str) -> Any:
    """``value`` rounded to float32 (numpy's ``np.float32(value)``) as an opaque Dr.Jit scalar, made once.

    Opaque, not a literal: a spec's constants do not enter the kernels' code, so a campaign that varies
    them (a search over ``max_range_m``) reuses the compiled kernels.  Kept by ``role`` (which constant of
    a sensor's model it is, e.g. eq. 6.1's ``max_range_m``: two roles never share a variable, so the
    kernels' inputs are the same whatever values coincide), the exact value (``float.hex``: ``-0.0`` and
    ``0.0`` are two constants) and the variant: every frame's kernels read the same opaque variable
    instead of each frame making its own (a kernel only reads it), and a frame rounds no constant.
    """
    # bounded: a search over many constants keeps the most recent
    return _CONSTANTS.get_or_build((m.Float, role, float(value).hex()),
                                   lambda: dr.opaque(m.Float, float(np.float32(value))))


def opaque_index(dr: Any, m: Any, value: int, role: str) -> Any:
    """``value`` as an opaque ``m.UInt32`` scalar, made once per role and value (:func:`opaque_constant`'s
    twin for the counts and offsets a kernel reads, such as a LiDAR slice's first sequence)."""
    return _CONSTANTS.get_or_build((m.UInt32, role, int(value)), lambda: dr.opaque(m.UInt32, int(value)))


#: Recordings a frozen sensor kernel keeps per process (``dr.freeze``'s ``limit``, least recently used out): one
#: per case's engine (its scene groups are inputs whose identity keys a recording) and kernel shape.
MAX_RECORDINGS = 4


def frozen_kernel(dr: Any, frame: Callable) -> Any:
    """``frame`` under ``dr.freeze`` as every fused sensor kernel is replayed (the LiDARs', the ToF camera's, the
    Kinect's): at most :data:`MAX_RECORDINGS` recordings, ``warn_after`` off (every new case's engine records
    anew by design).  ``frame`` must read only its arguments (a PyTree of the frame's Dr.Jit values)."""
    return dr.freeze(frame, limit=MAX_RECORDINGS, warn_after=1 << 30)


#: Entries of each per-process cache below (least recently used out); a campaign uses a handful.
_CACHE_ENTRIES = 256
#: :func:`opaque_constant`'s opaque scalars by (variant's Float type, role, ``float.hex`` of the value), and
#: :func:`opaque_index`'s by (UInt32 type, role, value).
_CONSTANTS = BoundedMemo(_CACHE_ENTRIES)
#: :func:`device_array_by_content`'s arrays by (array type, dtype, shape, bytes), and other tables by their bytes
#: (``velodyne_fast._object_words``).
_BY_CONTENT = BoundedMemo(_CACHE_ENTRIES)


def device_array_by_content(array_type: Any, values: np.ndarray) -> Any:
    """:func:`device_array` of a copy of ``values``, made once per content (a scene's tables, an instance's bias).

    Keyed by the bytes themselves, not by the object that holds them, so an array changed in place or a
    new scene with other values gets its own Dr.Jit array; the copy is read-only and never the caller's
    memory (which :func:`device_array` would map without copying).  For the small per-scene and per-instance
    tables (K objects, L lasers) the key costs a ``tobytes`` of a few hundred bytes instead of the
    numpy work and the aligned copy of every frame.
    """
    values = np.ascontiguousarray(values)
    return _BY_CONTENT.get_or_build((array_type, values.dtype.str, values.shape, values.tobytes()),
                                    lambda: own_device_array(array_type, values))


def own_device_array(array_type: Any, values: np.ndarray) -> Any:
    """:func:`device_array` of a read-only aligned copy of ``values`` (never the caller's memory)."""
    own = aligned_empty(values.shape, values.dtype)
    own[...] = values
    own.setflags(write=False)
    return device_array(array_type, own)


def kept_by_key(key: tuple, build: Callable[[], Any]) -> Any:
    """``build()``, made once per ``key`` (tables derived from other tables, keyed by those tables' bytes; the
    same bounded store as :func:`device_array_by_content`)."""
    return _BY_CONTENT.get_or_build(key, build)


def pose_rows_dr(dr: Any, m: Any, poses: np.ndarray) -> Any:
    """Poses (B, 4, 4) float64 (a LiDAR's block poses) as one Dr.Jit Float array of B rows of 16 (each pose
    row-major), for a kernel to gather per lane (one pose for all lanes: :func:`rotation_rows_dr`).

    Rounded to float32 as the sensors' numpy paths round them (``velodyne._world_rays``; ``R_rc`` at
    ``4 r + c``, ``t_r`` at ``4 r + 3``), in one numpy cast straight into
    a fresh Dr.Jit buffer (``dr.empty``: Dr.Jit's own 64-byte aligned memory, written through its numpy
    view), so no aligned copy and no address check per frame (:func:`device_array`, whose first ``ctypes``
    call of a frame costs more than the rest of this).  Where a numpy view would not write through
    (:func:`numpy_view_writes_through`, checked once), the poses take :func:`device_array`.
    """
    if not numpy_view_writes_through(dr, m):
        out = aligned_empty((len(poses), 16), np.float32)
        out[...] = poses.reshape(len(poses), 16)
        return device_array(m.Float, out)
    out = dr.empty(m.Float, 16 * len(poses))
    out.numpy()[...] = poses.reshape(-1)
    return out


@functools.lru_cache(maxsize=4)
def numpy_view_writes_through(dr: Any, m: Any) -> bool:
    """Whether numpy's view of a fresh ``dr.empty(m.Float, n)`` is Dr.Jit's memory (a write reaches a gather)."""
    probe = dr.empty(m.Float, 16)
    view = probe.numpy()
    if not view.flags.writeable:
        return False
    view[...] = np.arange(16, dtype=np.float32)
    return [probe[i] for i in (0, 7, 15)] == [0.0, 7.0, 15.0]  # read by Dr.Jit from its own memory (no kernel)
