"""The bird's-eye figure of a case: track, clearance, train, objects, points and detections from above.

:func:`check_birdseye` validates a case's ``birdseye.json`` (written by the runner), :func:`load_birdseye`
reads one, :func:`plot_birdseye` draws it (:mod:`railcert.reports.figures`: same data, same bytes).
:func:`case_figures` draws a case's pictures in the worker that ran it, right after the case: they travel
with the case's other artefacts (``artefacts/<case_id>/birdseye.png`` next to ``birdseye.json``), so the
report embeds them instead of drawing every failing case one after another at the end of the run.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from railcert.reports.errors import ReportError
from railcert.reports.figures import (_BIRDSEYE_FIGSIZE, _DETECTION_IN, _DETECTION_OUT, _IN, _OBSTACLE_POINT,
                                      _OUT, _POINT, _render)

__all__ = ["check_birdseye", "load_birdseye", "plot_birdseye", "case_figures", "BIRDSEYE_JSON", "BIRDSEYE_PNG"]

#: A case's bird's-eye record (the runner's artefact) and the picture drawn from it, in ``artefacts/<case_id>/``.
BIRDSEYE_JSON, BIRDSEYE_PNG = "birdseye.json", "birdseye.png"

_BIRDSEYE_KEYS = ("centreline_xy", "clearance_left_xy", "clearance_right_xy", "train_xy", "objects",
                  "points_xy", "point_is_obstacle", "detections")


def _xy(source, key, value, *, allow_empty: bool = True) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ReportError(f"{source}: {key} must be a list of [x, y] pairs", path=source, column=key) from None
    if array.size == 0 and allow_empty:
        return np.zeros((0, 2))
    if array.ndim != 2 or array.shape[1] != 2 or not np.all(np.isfinite(array)):
        raise ReportError(f"{source}: {key} must be a list of finite [x, y] pairs (got shape {array.shape})",
                          path=source, column=key)
    return array


def _vector(source, key, value, length) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ReportError(f"{source}: {key} must be {length} numbers", path=source, column=key) from None
    if array.size < length or not np.all(np.isfinite(array)):
        raise ReportError(f"{source}: {key} must be {length} finite numbers (got {value!r})", path=source,
                          column=key)
    return array


def check_birdseye(data: Mapping, *, source: str = "birdseye") -> dict:
    """Check a bird's-eye record and return it with numpy arrays.

    Parameters
    ----------
    data : mapping
        The contents of ``birdseye.json`` (see :func:`plot_birdseye`).
    source : str
        Where it came from, for error messages.

    Returns
    -------
    dict
        ``case_id`` (str or None), ``frame_time_s`` (float or None), the three
        polylines ``(N, 2)``, ``train_xy (2,)``, ``points_xy (P, 2)``,
        ``point_is_obstacle (P,)`` bool, ``objects`` and ``detections`` as lists
        of dicts with arrays.

    Raises
    ------
    ReportError
        Naming the missing or malformed key (``objects[2].footprint_xy`` ...).
    """
    if not isinstance(data, Mapping):
        raise ReportError(f"{source}: must be a JSON object", path=source)
    for key in _BIRDSEYE_KEYS:
        if key not in data:
            raise ReportError(f"{source}: key {key!r} is missing", path=source, column=key)
    out = {
        "case_id": None if data.get("case_id") is None else str(data["case_id"]),
        "frame_time_s": None,
        "centreline_xy": _xy(source, "centreline_xy", data["centreline_xy"]),
        "clearance_left_xy": _xy(source, "clearance_left_xy", data["clearance_left_xy"]),
        "clearance_right_xy": _xy(source, "clearance_right_xy", data["clearance_right_xy"]),
        "train_xy": _vector(source, "train_xy", data["train_xy"], 2)[:2],
        "points_xy": _xy(source, "points_xy", data["points_xy"]),
    }
    if data.get("frame_time_s") is not None:
        out["frame_time_s"] = float(_vector(source, "frame_time_s", data["frame_time_s"], 1)[0])
    flags = data["point_is_obstacle"]
    if isinstance(flags, np.ndarray):
        flags = flags.tolist()
    if not isinstance(flags, Sequence) or not all(isinstance(f, (bool, np.bool_)) for f in flags):
        raise ReportError(f"{source}: point_is_obstacle must be a list of true/false", path=source,
                          column="point_is_obstacle")
    if len(flags) != len(out["points_xy"]):
        raise ReportError(f"{source}: point_is_obstacle has {len(flags)} entries but points_xy has "
                          f"{len(out['points_xy'])}", path=source, column="point_is_obstacle")
    out["point_is_obstacle"] = np.asarray(flags, dtype=bool).reshape(-1)
    objects = []
    if not isinstance(data["objects"], Sequence):
        raise ReportError(f"{source}: objects must be a list", path=source, column="objects")
    for i, obj in enumerate(data["objects"]):
        where = f"objects[{i}]"
        if not isinstance(obj, Mapping) or "footprint_xy" not in obj:
            raise ReportError(f"{source}: {where}.footprint_xy is missing", path=source, column=where)
        objects.append({"name": str(obj.get("name", f"object {i}")), "kind": str(obj.get("kind", "")),
                        "footprint_xy": _xy(source, f"{where}.footprint_xy", obj["footprint_xy"]),
                        "in_clearance": bool(obj.get("in_clearance", False))})
    out["objects"] = objects
    detections = []
    if not isinstance(data["detections"], Sequence):
        raise ReportError(f"{source}: detections must be a list", path=source, column="detections")
    for i, det in enumerate(data["detections"]):
        where = f"detections[{i}]"
        if not isinstance(det, Mapping):
            raise ReportError(f"{source}: {where} must be an object", path=source, column=where)
        for key in ("centre_xy", "size_m"):
            if key not in det:
                raise ReportError(f"{source}: {where}.{key} is missing", path=source, column=f"{where}.{key}")
        detections.append({"centre_xy": _vector(source, f"{where}.centre_xy", det["centre_xy"], 2)[:2],
                           "size_m": _vector(source, f"{where}.size_m", det["size_m"], 2),
                           "yaw_rad": float(_vector(source, f"{where}.yaw_rad", det.get("yaw_rad", 0.0), 1)[0]),
                           "in_clearance": bool(det.get("in_clearance", False)),
                           "label": str(det.get("label", ""))})
    out["detections"] = detections
    return out


def load_birdseye(path: str | os.PathLike) -> dict:
    """Read and check ``birdseye.json`` (:func:`check_birdseye`).

    Raises
    ------
    ReportError
        Naming the file, and the key where the content is malformed.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReportError(f"{path}: file not found", path=path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: not valid JSON: {exc}", path=path) from exc
    return check_birdseye(data, source=str(path))


def _box_corners(centre, size, yaw) -> np.ndarray:
    """Corners of a ``size[0]`` (along ``yaw``) by ``size[1]`` rectangle about ``centre``."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) * (np.asarray(size[:2]) / 2.0)
    c, s = math.cos(yaw), math.sin(yaw)
    return half @ np.array([[c, s], [-s, c]]) + centre


def _bounds(arrays, pad, minimum):
    stacked = np.vstack([a for a in arrays if len(a)])
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    centre = (low + high) / 2.0
    half = np.maximum((high - low) / 2.0 + pad, minimum / 2.0)
    return centre - half, centre + half


def _fit_ratio(low, high, ratio):
    """Grow the box ``low``-``high`` about its centre until height / width is ``ratio``."""
    centre = (low + high) / 2.0
    width, height = high - low
    width, height = max(width, height / ratio), max(height, width * ratio)
    half = np.array([width, height]) / 2.0
    return centre - half, centre + half


def _draw_birdseye(ax, bird, *, labels: bool) -> None:
    left, right = bird["clearance_left_xy"], bird["clearance_right_xy"]
    if len(left) and len(right):
        ax.add_patch(Polygon(np.vstack([left, right[::-1]]), closed=True, facecolor="#f2d16b", alpha=0.35,
                             edgecolor="#b8860b", linewidth=0.8, zorder=1))
    if len(bird["centreline_xy"]):
        ax.plot(*bird["centreline_xy"].T, color="0.35", linestyle="-.", linewidth=0.8, zorder=2)
    for obj in bird["objects"]:
        colour = _IN if obj["in_clearance"] else _OUT
        if len(obj["footprint_xy"]) >= 2:
            ax.add_patch(Polygon(obj["footprint_xy"], closed=True, facecolor=colour, alpha=0.45, edgecolor=colour,
                                 linewidth=1.0, zorder=3))
            if labels:
                x, y = obj["footprint_xy"].mean(axis=0)
                ax.annotate(obj["name"], (x, y), textcoords="offset points", xytext=(0, 8), ha="center",
                            fontsize=7, color=colour, zorder=7)
    points, flags = bird["points_xy"], bird["point_is_obstacle"]
    if len(points):
        ax.scatter(*points[~flags].T, s=1.0, color=_POINT, linewidths=0, zorder=4)
        ax.scatter(*points[flags].T, s=5.0, color=_OBSTACLE_POINT, linewidths=0, zorder=5)
    for det in bird["detections"]:
        colour = _DETECTION_IN if det["in_clearance"] else _DETECTION_OUT
        ax.add_patch(Polygon(_box_corners(det["centre_xy"], det["size_m"], det["yaw_rad"]), closed=True,
                             fill=False, edgecolor=colour, linewidth=1.4,
                             linestyle="-" if det["in_clearance"] else "--", zorder=6))
        if labels and det["label"]:
            ax.annotate(det["label"], tuple(det["centre_xy"]), textcoords="offset points", xytext=(0, -12),
                        ha="center", fontsize=7, color=colour, zorder=7)
    ax.plot(*bird["train_xy"], marker="D", color="black", markersize=6, linestyle="none", zorder=8)
    if labels:
        ax.annotate("train", tuple(bird["train_xy"]), textcoords="offset points", xytext=(6, 6), fontsize=7)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_birdseye(birdseye: Mapping, *, fmt: str = "png") -> bytes:
    """A bird's-eye picture of one frame of a case: track, clearance, objects, points, detections, train.

    Parameters
    ----------
    birdseye : mapping
        A ``birdseye.json`` record (raw, or as returned by :func:`check_birdseye`):
        ``centreline_xy``, ``clearance_left_xy``, ``clearance_right_xy`` (polylines
        ``[[x, y], ...]``, world frame, metres), ``train_xy``, ``objects``
        (``name``, ``kind``, ``footprint_xy``, ``in_clearance``), ``points_xy`` and
        ``point_is_obstacle`` (one LiDAR frame, subsampled), ``detections``
        (``centre_xy``, ``size_m`` = length, width, height, ``yaw_rad``,
        ``in_clearance``, ``label``), optional ``case_id`` and ``frame_time_s``.
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Raises
    ------
    ReportError
        Naming the malformed key.

    Notes
    -----
    Two panels with equal axis scaling (metres, world frame, REP 103: x
    forward, y left): an overview from the train to everything of interest, and
    a close-up of the objects in the clearance and the detections (else the
    points marked as obstacle, else all objects).  The clearance polygon is the left outline followed by
    the right one reversed.  Objects are red inside the clearance and blue
    outside; points the detector marked as obstacle are orange, others grey;
    detections are their rotated boxes (length along ``yaw_rad``), solid when
    in the clearance and dashed outside.
    """
    bird = check_birdseye(birdseye)
    footprints = [o["footprint_xy"] for o in bird["objects"]]
    boxes = [_box_corners(d["centre_xy"], d["size_m"], d["yaw_rad"]) for d in bird["detections"]]
    marked = bird["points_xy"][bird["point_is_obstacle"]]
    focus = [o["footprint_xy"] for o in bird["objects"] if o["in_clearance"]] + boxes
    for fallback in ([marked], footprints, [bird["train_xy"][None, :]]):
        if any(len(a) for a in focus):
            break
        focus = fallback
    overview = _bounds([bird["train_xy"][None, :]] + footprints + boxes + [marked], pad=10.0, minimum=30.0)
    close = _bounds(focus + [np.zeros((0, 2))], pad=4.0, minimum=12.0)

    def draw(fig) -> None:
        wide, zoom = fig.subplots(1, 2, width_ratios=[2, 1])
        for ax, (low, high), ratio, labels in ((wide, overview, 0.5, False), (zoom, close, 1.0, True)):
            _draw_birdseye(ax, bird, labels=labels)
            low, high = _fit_ratio(low, high, ratio)
            ax.set_box_aspect(ratio)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlim(low[0], high[0])
            ax.set_ylim(low[1], high[1])
        wide.set_title("overview")
        zoom.set_title("close-up")
        title = "Bird's-eye view"
        if bird["case_id"]:
            title += f" of case {bird['case_id']}"
        if bird["frame_time_s"] is not None:
            title += f", frame at t = {bird['frame_time_s']:.3f} s"
        fig.suptitle(title, fontsize=10)
        handles = [
            Line2D([], [], color="0.35", linestyle="-.", label="track centreline"),
            Patch(facecolor="#f2d16b", alpha=0.35, edgecolor="#b8860b", label="clearance"),
            Patch(facecolor=_IN, alpha=0.45, label="object in clearance"),
            Patch(facecolor=_OUT, alpha=0.45, label="object outside clearance"),
            Line2D([], [], color=_POINT, marker="o", markersize=3, linestyle="none", label="LiDAR point"),
            Line2D([], [], color=_OBSTACLE_POINT, marker="o", markersize=4, linestyle="none",
                   label="point marked obstacle"),
            Patch(fill=False, edgecolor=_DETECTION_IN, label="detection in clearance"),
            Patch(fill=False, edgecolor=_DETECTION_OUT, linestyle="--", label="detection outside"),
            Line2D([], [], color="black", marker="D", linestyle="none", label="train"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncols=5, fontsize=7, frameon=False)

    return _render(_BIRDSEYE_FIGSIZE, fmt, draw)


def case_figures(artefacts: Mapping[str, bytes]) -> dict[str, bytes]:
    """The pictures of a case's artefact files, drawn where the case ran (the report embeds them as they are).

    Parameters
    ----------
    artefacts : mapping of str to bytes
        Run-directory-relative path -> content, as a worker returns them
        (:class:`railcert.harness.caserun.CaseResult`).

    Returns
    -------
    dict of str to bytes
        ``<folder>/birdseye.png`` for every ``<folder>/birdseye.json``: the
        PNG :func:`plot_birdseye` draws from the record as the report reads it
        back (the same decoded JSON, so the same bytes as one drawn at report
        time).  A record that does not check is left without a picture: the
        report then shows the error where the picture would be.
    """
    figures = {}
    for name, content in artefacts.items():
        folder, _, base = name.rpartition("/")
        if base != BIRDSEYE_JSON:
            continue
        try:
            data = json.loads(content.decode("utf-8"))
            png = plot_birdseye(check_birdseye(data, source=name))
        except (UnicodeDecodeError, json.JSONDecodeError, ReportError):
            continue
        figures[f"{folder}/{BIRDSEYE_PNG}" if folder else BIRDSEYE_PNG] = png
    return figures
