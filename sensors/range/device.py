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

import math
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np

from railcert.harness.memo import BoundedMemo

__all__ = ["ALIGN_BYTES", "aligned_empty", "device_array", "device_copies", "device_array_by_content",
           "kept_by_key", "opaque_constant", "own_device_array", "reflectivity_at_dr", "rotate_components_dr"]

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
    r = np.asarray(rotation, dtype=np.float32)
    rows = [[dr.opaque(m.Float, float(r[i, k])) for k in range(3)] for i in range(3)]
    return m.Vector3f(*((x * rows[i][0] + y * rows[i][1]) + z * rows[i][2] for i in range(3)))


def reflectivity_at_dr(dr: Any, m: Any, reflectivity_by_object: np.ndarray, object_id: Any) -> Any:
    """Each lane's reflectivity by its hit's object id (``m.Int32``) inside a kernel; 0 on a miss (-1).

    The gather of the scene's (K,) float32 table (``SceneOptics.reflectivity_by_object``), extended by a 0 that
    the misses and any id outside ``[0, K)`` read (the sensors check the ids against the table after the
    kernel, :func:`railcert.sensors.range.steps.check_object_ids`).  Returns an ``m.Float``.
    """
    k = len(reflectivity_by_object)
    table = device_array(m.Float, np.append(np.asarray(reflectivity_by_object, dtype=np.float32), np.float32(0.0)))
    return dr.gather(m.Float, table, m.UInt32(dr.select((object_id >= 0) & (object_id < k), object_id, k)))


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
    kernels' inputs are the same whatever values coincide), the exact value (``float.hex``: ``-0.0`` and ``0.0`` are two constants) and the
    variant: every frame's kernels read the same opaque variable instead of each frame making its own
    (a kernel only reads it), and a frame rounds no constant.
    """
    # bounded: a search over many constants keeps the most recent
    return _CONSTANTS.get_or_build((m.Float, role, float(value).hex()),
                                   lambda: dr.opaque(m.Float, float(np.float32(value))))


#: Entries of each per-process cache below (least recently used out); a campaign uses a handful.
_CACHE_ENTRIES = 256
#: :func:`opaque_constant`'s opaque scalars by (variant's Float type, role, ``float.hex`` of the value).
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
