"""Write a :class:`~railcert.harness.world.world.World` as PLY with object ids in the vertex colours, plus a JSON table.

This backs ``railcert world FILE --case ID --out scene.ply``: open the PLY in
any mesh viewer (MeshLab, CloudCompare, Open3D, Blender) and every object has
its own colour; the colour *is* the object id, so a picked colour, or a PLY
read back by a tool, gives the id, and ``scene.objects.json`` gives its name,
kind, semantic class and material.

Id <-> colour mapping (invertible on ``[0, 2**24)``)
--------------------------------------------------
``c = (A * id + B) mod 2**24`` with ``A`` = :data:`COLOUR_MULTIPLIER` (odd, so
invertible modulo ``2**24``) and ``B`` = :data:`COLOUR_OFFSET``; then
``red = c >> 16``, ``green = (c >> 8) & 255``, ``blue = c & 255``.  The inverse
is ``id = A^-1 * (c - B) mod 2**24``.  The multiplier spreads consecutive ids
over visibly different colours.

PLY layout
----------
``binary_little_endian 1.0``; ``element vertex`` with ``double x, y, z`` and
``uchar red, green, blue``; ``element face`` with ``list uchar int
vertex_indices``.  Moving objects are written at ``time_s``.  Files are
written atomically (temporary file, then rename).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from railcert.harness.fileio import atomic_write_bytes

if TYPE_CHECKING:  # annotations only: world.py builds on this package's modules
    from railcert.harness.world.world import World

__all__ = ["COLOUR_MULTIPLIER", "COLOUR_OFFSET", "object_id_to_rgb", "rgb_to_object_id", "write_ply",
           "write_object_table", "write_world", "read_ply", "table_path_for"]

COLOUR_MULTIPLIER = 0x9E3779  # odd: a bijection modulo 2**24
COLOUR_OFFSET = 0x3C6EF3
_MODULUS = 1 << 24
_INVERSE = pow(COLOUR_MULTIPLIER, -1, _MODULUS)


def object_id_to_rgb(object_ids: npt.ArrayLike) -> np.ndarray:
    """Colours of object ids, ndarray of shape (N, 3) uint8.

    Raises
    ------
    ValueError
        An id outside ``[0, 2**24)``.
    """
    ids = np.asarray(object_ids, dtype=np.int64).ravel()
    if ids.size and (ids.min() < 0 or ids.max() >= _MODULUS):
        raise ValueError(f"object ids must lie in [0, {_MODULUS}), got [{ids.min()}, {ids.max()}]")
    code = (ids * COLOUR_MULTIPLIER + COLOUR_OFFSET) % _MODULUS
    return np.column_stack([code >> 16, (code >> 8) & 255, code & 255]).astype(np.uint8)


def rgb_to_object_id(rgb: npt.ArrayLike) -> np.ndarray:
    """Object ids of colours ``(N, 3)``: uint8, or floats in [0, 1] as Open3D returns them.

    Returns
    -------
    ndarray of shape (N,) int64
    """
    rgb = np.asarray(rgb)
    if np.issubdtype(rgb.dtype, np.floating):
        rgb = np.round(rgb * 255.0)
    rgb = rgb.astype(np.int64).reshape(-1, 3)
    code = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return ((code - COLOUR_OFFSET) % _MODULUS) * _INVERSE % _MODULUS


def table_path_for(ply_path: str | os.PathLike) -> Path:
    """Default JSON path next to a PLY: ``scene.ply`` -> ``scene.objects.json``."""
    path = Path(ply_path)
    return path.with_name(path.stem + ".objects.json")


def _ply_bytes(vertices: np.ndarray, rgb: np.ndarray, faces: np.ndarray, comments=()) -> bytes:
    vertex = np.empty(len(vertices), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                                            ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = vertices.T
    vertex["red"], vertex["green"], vertex["blue"] = rgb.T
    face = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face["n"] = 3
    face["v"] = faces
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(vertices)}", "property double x", "property double y", "property double z",
              "property uchar red", "property uchar green", "property uchar blue",
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.tobytes() + face.tobytes()


def write_ply(world: World, path: str | os.PathLike, *, time_s: float = 0.0) -> Path:
    """Write every object of ``world`` (moving ones at ``time_s``) into one PLY; returns the path."""
    path = Path(path)
    vertices, colours, faces = [], [], []
    offset = 0
    for obj in world.objects:
        v = obj.vertices_at(time_s)
        vertices.append(v)
        colours.append(np.repeat(object_id_to_rgb([obj.object_id]), len(v), axis=0))
        faces.append(np.asarray(obj.faces, dtype=np.int64) + offset)
        offset += len(v)
    all_faces = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
    if offset >= 2**31:
        raise ValueError(f"world has {offset} vertices; PLY int indices hold at most 2**31 - 1")
    payload = _ply_bytes(np.concatenate(vertices) if vertices else np.zeros((0, 3)),
                         np.concatenate(colours) if colours else np.zeros((0, 3), np.uint8),
                         all_faces.astype(np.int32),
                         comments=("railcert world: vertex colour encodes the object id (see the .objects.json)",
                                   f"time_s {float(time_s)!r}"))
    atomic_write_bytes(path, payload)
    return path


def write_object_table(world: World, path: str | os.PathLike, *, time_s: float = 0.0, ply_name: str | None = None
                      ) -> Path:
    """Write the object table of ``world`` as JSON (with each object's colour); returns the path."""
    path = Path(path)
    rows = world.object_table()
    colours = object_id_to_rgb([row["object_id"] for row in rows])
    for row, colour in zip(rows, colours):
        row["rgb"] = [int(c) for c in colour]
    document = {
        "format": "railcert-world-objects",
        "version": 1,
        "ply": ply_name,
        "time_s": float(time_s),
        "section_s_m": [float(v) for v in world.section_s_m],
        "colour_mapping": {"rule": "c = (multiplier * id + offset) mod 2**24; rgb = (c >> 16, (c >> 8) & 255, c & 255)",
                           "multiplier": COLOUR_MULTIPLIER, "offset": COLOUR_OFFSET,
                           "inverse_multiplier": _INVERSE},
        "objects": rows,
    }
    atomic_write_bytes(path, (json.dumps(document, indent=1, sort_keys=False) + "\n").encode("utf-8"))
    return path


def write_world(world: World, ply_path: str | os.PathLike, *, time_s: float = 0.0,
                table_path: str | os.PathLike | None = None) -> tuple[Path, Path]:
    """Write ``scene.ply`` and its ``scene.objects.json``; returns both paths."""
    ply = write_ply(world, ply_path, time_s=time_s)
    table = write_object_table(world, table_path or table_path_for(ply), time_s=time_s, ply_name=ply.name)
    return ply, table


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
              "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
              "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a binary little-endian triangle PLY as written by :func:`write_ply`.

    Returns
    -------
    vertices : ndarray of shape (V, 3) float64
    faces : ndarray of shape (F, 3) int64
    rgb : ndarray of shape (V, 3) uint8
    """
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    if lines[0] != "ply" or lines[1] != "format binary_little_endian 1.0":
        raise ValueError(f"{path}: not a binary little-endian PLY")
    elements: list[tuple[str, int, list]] = []
    for line in lines[2:]:
        words = line.split()
        if words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            elements[-1][2].append(words[1:])
    offset = end
    arrays = {}
    for name, count, props in elements:
        if props and props[0][0] == "list":
            count_t, index_t = _PLY_TYPES[props[0][1]], _PLY_TYPES[props[0][2]]
            dtype = np.dtype([("n", count_t), ("v", index_t, (3,))])
            block = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
            if count and np.any(block["n"] != 3):
                raise ValueError(f"{path}: only triangle faces are supported")
            arrays[name] = block["v"].astype(np.int64)
        else:
            dtype = np.dtype([(p[1], _PLY_TYPES[p[0]]) for p in props])
            arrays[name] = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        offset += dtype.itemsize * count
    vertex = arrays["vertex"]
    vertices = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    rgb = np.column_stack([vertex["red"], vertex["green"], vertex["blue"]]).astype(np.uint8)
    return vertices, arrays.get("face", np.zeros((0, 3), np.int64)), rgb
