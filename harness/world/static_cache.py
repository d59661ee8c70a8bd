"""The parts of a world that no random stream touches, built once per process and shared by the cases that need them.

Of a campaign's cases most share their track, terrain and trackside: the
ground, sleepers, rails, masts, signals and platforms of one case are byte for
byte those of the next (the issue-15 measurement: 71 % of the triangles of the
person-on-track campaign).  :func:`static_parts` builds them once per worker
process and hands the same read-only arrays to every later case whose inputs
hash the same.  The ballast joins them when its roughness comes from the
campaign's stream (``build_world(..., ballast_rng=...)``, as campaigns build
worlds): its key holds the stream's state.  The parts that draw from the case's
``world`` stream -- the trees, the scenario objects -- and the terrain's draws
stay per case: the key hashes the drawn terrain itself, so a heightfield case
only hits the cache when its terrain is the same.  What a part is made of (its
material under the case's weather) is applied by the caller, per case.

Nothing here changes a result: a hit returns arrays equal to what building
them would return (the key holds every input the builders read), and the cache
is a bounded memo of a pure function (at most :data:`MAX_ENTRIES` entries per
process, least recently used first out), not state a case can see.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence

import numpy as np

from railcert.harness.memo import BoundedMemo
from railcert.harness.world.primitives import Part

__all__ = ["static_parts", "static_key", "clear_static_parts", "MAX_ENTRIES"]

#: Entries a process keeps: a static world is one (its fixed parts), or two with a shared ballast (a campaign
#: has one world or a few: one per track, terrain and section), so 8 keep four such worlds.
MAX_ENTRIES = 8

_PARTS = BoundedMemo(MAX_ENTRIES)  # key -> tuple of Part


def static_key(*inputs: object) -> str:
    """SHA-256 over ``inputs``: arrays by dtype, shape and bytes, everything else by ``repr``.

    The specs are frozen dataclasses of numbers, strings and tuples, whose
    ``repr`` is exact (floats round-trip); two inputs with the same key are the
    same input.  An ``int`` and an equal ``float`` hash apart: a miss, never a
    wrong hit.
    """
    digest = hashlib.sha256()
    for value in inputs:
        if isinstance(value, np.ndarray):
            array = np.ascontiguousarray(value)
            digest.update(f"ndarray {array.dtype.str} {array.shape}|".encode())
            digest.update(array.tobytes())
        else:
            digest.update(f"{type(value).__qualname__} {value!r}|".encode())
    return digest.hexdigest()


def _frozen(part: Part) -> Part:
    """The part with read-only arrays, so that no case can change what the next one gets."""
    vertices, faces = np.array(part.vertices), np.array(part.faces)
    vertices.flags.writeable = False
    faces.flags.writeable = False
    return part._replace(vertices=vertices, faces=faces)


def static_parts(key: str, build: Callable[[], Sequence[Part]]) -> tuple[Part, ...]:
    """The parts ``build()`` returns for ``key``, built on this process's first call with that key.

    Parameters
    ----------
    key : str
        :func:`static_key` of every input ``build`` reads.
    build : callable
        Builds the parts; called only on a miss.

    Returns
    -------
    tuple of Part
        With read-only vertex and face arrays, the same objects on every hit.
    """
    return _PARTS.get_or_build(key, lambda: tuple(_frozen(part) for part in build()))


def clear_static_parts() -> None:
    """Forget every cached static world (tests; a process that builds worlds of many campaigns)."""
    _PARTS.clear()
