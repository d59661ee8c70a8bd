"""Trackside furniture: catenary masts, signal posts, platforms and simple trees.

Conventions (all positions in plan track coordinates, heights above the
centreline's top-of-rail level at the same ``s``, which is how railway
drawings give them):

* **Masts** (``MastSpec``): at ``s = first_s_m + k * spacing_m`` inside the
  built section, ``lateral_m`` from the centreline on ``side`` (``both``: a
  mast on each side).  A tapered 12-sided steel pole, 0.30 m diameter at the
  foot and 0.20 m at the top (galvanised), from 0.3 m below the ground (so it
  never floats on uneven terrain) to ``height_m`` above top of rail.
* **Signals** (``SignalSpec``): a 0.12 m post from below ground to
  ``height_m - 0.7`` m and a 0.35 m x 0.15 m x 0.70 m signal head on top, its
  face toward the oncoming train.  ``lateral_m`` is signed (positive left).
* **Platforms** (``PlatformSpec``): a slab from ``edge_lateral_m`` to
  ``edge_lateral_m + PLATFORM_DEPTH_M`` (3 m) on ``side``, from ``from_s_m`` to
  ``to_s_m`` (clipped to the section), top at ``height_m`` above top of rail
  (platform heights are quoted above the rail: 550 / 760 mm in the TSI PRM),
  bottom at formation level.  It follows the plan of the track but not its
  cant.
* **Trees** (``TreeSpec``): a Poisson number of trees with mean ``per_100m *
  section / 100``, uniform in ``s`` over the section and in ``lateral`` over
  ``[min_lateral_m, max_lateral_m]`` on ``side`` (``both``: each side with
  probability 1/2), each 8-16 m tall with a crown radius of 1.5-3.5 m, drawn
  from the generator in that order.  A tree is two parts: trunk (bark) and
  crown (an ellipsoid of foliage), both class ``vegetation``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any
import numpy as np

from railcert.harness.catalog import SIDES
from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.harness.world.alignment import Alignment
from railcert.harness.world.materials import material
from railcert.harness.world.primitives import Part, box, ellipsoid, extrude, frustum, merge, transform
from railcert.harness.world.surface import PLATFORM_DEPTH_M, TrackSurface

__all__ = ["MAST_FOOT_DIAMETER_M", "build_masts", "build_signals", "build_platforms", "build_trees"]

MAST_FOOT_DIAMETER_M = 0.30
MAST_TOP_DIAMETER_M = 0.20
FOUNDATION_DEPTH_M = 0.30


def _check_side(side: str, where: str, *, allow_both: bool = True) -> None:
    allowed = SIDES if allow_both else tuple(s for s in SIDES if s != "both")
    if side not in allowed:
        raise ValueError(f"{where}.side={side!r}: allowed: {', '.join(allowed)}")


def _ground_z(surface: TrackSurface, s, lateral) -> np.ndarray:
    return surface.height_m(s, lateral, include_rails=False)


def build_masts(spec: Any, alignment: Alignment, surface: TrackSurface, s_from_m: float, s_to_m: float) -> list[Part]:
    """Masts of ``spec`` (a :class:`~railcert.harness.scenario.model.MastSpec` or None) within the section."""
    if spec is None:
        return []
    _check_side(spec.side, "trackside.masts")
    if not spec.spacing_m > 0.0:
        raise ValueError(f"trackside.masts.spacing_m={spec.spacing_m!r}: must be a positive length in metres")
    k_first = int(np.ceil((s_from_m - spec.first_s_m) / spec.spacing_m - 1e-9))
    k_last = int(np.floor((s_to_m - spec.first_s_m) / spec.spacing_m + 1e-9))
    s = spec.first_s_m + spec.spacing_m * np.arange(max(k_first, 0), k_last + 1)
    signs = {"left": (1.0,), "right": (-1.0,), "both": (1.0, -1.0)}[spec.side]
    parts = []
    for s_k in s:  # one object per mast: the clearance's track atlas lists them individually
        for sign in signs:
            lateral = sign * abs(spec.lateral_m)
            base = alignment.plan_point(s_k, lateral)[0]
            foot_z = float(_ground_z(surface, s_k, lateral)[()]) - FOUNDATION_DEPTH_M
            top_z = base[2] + spec.height_m
            vertices, faces = frustum([base[0], base[1], foot_z], [base[0], base[1], top_z],
                                      MAST_FOOT_DIAMETER_M / 2, MAST_TOP_DIAMETER_M / 2, n_around=12)
            parts.append(Part(f"mast_{len(parts)}", "mast", vertices, faces, material("galvanised_steel")))
    return parts


def build_signals(signals: Sequence[Any], alignment: Alignment, surface: TrackSurface) -> list[Part]:
    """Signal posts with heads, one part each (``signal_0`` ...)."""
    parts = []
    for index, spec in enumerate(signals):
        base = alignment.plan_point(spec.s_m, spec.lateral_m)[0]
        heading = float(alignment.heading_rad(spec.s_m)[0])
        foot_z = float(_ground_z(surface, spec.s_m, spec.lateral_m)[()]) - FOUNDATION_DEPTH_M
        head_height = 0.70
        top_z = base[2] + spec.height_m
        post = frustum([base[0], base[1], foot_z], [base[0], base[1], top_z - head_height], 0.06, 0.06, n_around=10)
        head = transform(box([0.15, 0.35, head_height], [0.0, 0.0, 0.0]),
                         pose_matrix(rotation_rpy(0.0, 0.0, heading), [base[0], base[1], top_z - head_height / 2]))
        vertices, faces = merge([post, head])
        parts.append(Part(f"signal_{index}", "signal", vertices, faces, material("signal_paint")))
    return parts


def build_platforms(platforms: Sequence[Any], alignment: Alignment, surface: TrackSurface, s_from_m: float,
                    s_to_m: float, station_m: float) -> list[Part]:
    """Platform slabs clipped to the section (``platform_0`` ...)."""
    parts = []
    for index, spec in enumerate(platforms):
        _check_side(spec.side, f"trackside.platforms[{index}]", allow_both=False)
        if not spec.to_s_m > spec.from_s_m:
            raise ValueError(f"trackside.platforms[{index}].to_s_m={spec.to_s_m!r}: must exceed from_s_m="
                             f"{spec.from_s_m!r}")
        lo, hi = max(spec.from_s_m, s_from_m), min(spec.to_s_m, s_to_m)
        if hi <= lo:
            continue
        n = max(2, int(np.ceil((hi - lo) / station_m)) + 1)
        s = np.linspace(lo, hi, n)
        point = alignment.evaluate(s)
        frames = pose_matrix(rotation_rpy(np.zeros(n), np.zeros(n), point.heading_rad), point.position_m)
        sign = 1.0 if spec.side == "left" else -1.0
        near, far = sign * spec.edge_lateral_m, sign * (spec.edge_lateral_m + PLATFORM_DEPTH_M)
        top, bottom = spec.height_m, surface.bed.toe_z_m
        y_hi, y_lo = max(near, far), min(near, far)
        # Counter-clockwise in (y, z): over the top from +y to -y, down, back along the bottom.
        profile = np.array([[y_hi, top], [y_lo, top], [y_lo, bottom], [y_hi, bottom]])
        vertices, faces = extrude(frames, profile, closed=True)
        last = (n - 1) * 4
        caps = np.array([[0, 2, 1], [0, 3, 2], [last, last + 1, last + 2], [last, last + 2, last + 3]], np.int32)
        parts.append(Part(f"platform_{index}", "platform", vertices, np.concatenate([faces, caps]),
                          material("platform_concrete")))
    return parts


def build_trees(spec: Any, alignment: Alignment, surface: TrackSurface, s_from_m: float, s_to_m: float,
                rng: np.random.Generator) -> list[Part]:
    """Trees of ``spec`` (a :class:`~railcert.harness.scenario.model.TreeSpec` or None): trunk and crown parts."""
    if spec is None:
        return []
    _check_side(spec.side, "trackside.trees")
    if spec.per_100m < 0.0 or spec.max_lateral_m < spec.min_lateral_m:
        raise ValueError(f"trackside.trees: per_100m={spec.per_100m!r} must be >= 0 and max_lateral_m="
                         f"{spec.max_lateral_m!r} >= min_lateral_m={spec.min_lateral_m!r}")
    count = int(rng.poisson(spec.per_100m * (s_to_m - s_from_m) / 100.0))
    s = rng.uniform(s_from_m, s_to_m, count)
    distance = rng.uniform(spec.min_lateral_m, spec.max_lateral_m, count)
    if spec.side == "both":
        sign = np.where(rng.integers(0, 2, count) == 1, 1.0, -1.0)
    else:
        sign = np.full(count, 1.0 if spec.side == "left" else -1.0)
    height = rng.uniform(8.0, 16.0, count)
    crown_r = rng.uniform(1.5, 3.5, count)
    order = np.argsort(s, kind="stable")  # name trees along the track
    lateral = sign * distance
    base = alignment.plan_point(s, lateral) if count else np.zeros((0, 3))
    foot = _ground_z(surface, s, lateral) if count else np.zeros(0)
    parts = []
    for rank, i in enumerate(order):
        ground = float(foot[i])
        x, y = base[i, 0], base[i, 1]
        crown_centre = ground + height[i] - 1.3 * crown_r[i]
        trunk_r = 0.10 + 0.012 * height[i]
        trunk = frustum([x, y, ground - FOUNDATION_DEPTH_M], [x, y, crown_centre], trunk_r, 0.6 * trunk_r,
                        n_around=10)
        crown = ellipsoid([x, y, crown_centre], [crown_r[i], crown_r[i], 1.3 * crown_r[i]], n_around=14, n_rings=8)
        parts.append(Part(f"tree_{rank}_trunk", "tree_trunk", trunk[0], trunk[1], material("bark")))
        parts.append(Part(f"tree_{rank}_crown", "tree_crown", crown[0], crown[1], material("foliage")))
    return parts
