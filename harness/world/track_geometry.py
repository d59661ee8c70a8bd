"""The permanent way as triangle meshes: rails, concrete sleepers and the ballast bed.

Cross-section (track frame, ``y`` left, ``z`` up, origin on the centreline at
top-of-rail height; everything below rolls with the cant, about the centreline)
---------------------------------------------------------------------------------

* **Rails** (:mod:`railcert.harness.world.rails`): the EN 13674-1 profile polygon, its
  axis ``gauge / 2 + w14`` either side of the centreline, where ``w14`` is the
  half-width of the head 14 mm below the running surface; the distance between
  the inner head faces at that depth is therefore exactly the gauge (EN
  13848-1).  Rail inclination (1:20 / 1:40) and the rail pad are not
  modelled: the rail stands upright with its foot on the sleeper.  Each rail is
  two meshes sharing their boundary vertices: the polished running band (crown
  and gauge corners, material ``rail_head``) and the rusty rest (``rail_rust``).
* **Sleepers**: monoblock prestressed concrete, one every
  ``sleeper_spacing_m`` at ``s = k * spacing`` (``k`` integer, counted from the
  track start, so sleepers do not move when the section changes), each a
  trapezoidal prism (wider at the base) placed rigidly in the track frame at
  its own ``s``.  Standard and broad gauge use the DB B 70 sleeper [B70]_:
  2.60 m long (``gauge + 1.165 m`` for other gauges), 0.30 m wide at the base,
  0.214 m high under the rail seat; the top width (0.22 m) is approximate.
  Metre and other narrow gauges (``gauge < 1.2 m``) use a 1.80 m x 0.24 m x
  0.18 m sleeper (``max(1.80, gauge + 0.80)`` long), typical of European metre-gauge
  monoblock sleepers; these metre-gauge figures are approximate, not from a
  standard.
* **Ballast**: crushed rock filling the cribs up to 30 mm below the sleeper top
  (the sleepers stay visible), a 0.40 m shoulder beyond the sleeper ends, then
  a 1:1.5 slope down to the formation 0.30 m below the sleeper bottom (minimum
  ballast depth under the sleeper and side slope for main lines per UIC Code
  719 R [UIC719]_; DB Ril 820.2010 uses the same 0.30 m and 1:1.5).  The
  ballast top is a grid about 0.1 m wide and 0.5 m long per cell whose inner
  vertices get a uniform +/-12 mm roughness drawn from the world's generator
  (the EN 13450 31.5/50 mm grading, about a quarter of a stone).  The toe
  vertices are exact, and the ground (:mod:`railcert.harness.world.terrain`) starts on
  them.

References
----------
.. [B70] ThyssenKrupp GfT Gleistechnik, Railway Track Manual, sheet 222-01
   "Pre-stressed concrete sleepers - technical data" (the B 70 W 60 sleeper is
   DB's standard); B 70 dimensions 2600 mm x 300 mm x 214 mm (DB
   "Betonschwellen ... im Netz der Deutschen Bahn AG", 2nd ed. 2017, A1).
.. [UIC719] UIC Code 719 R, Earthworks and track bed for railway lines (2008).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from railcert.harness.world.alignment import Alignment
from railcert.harness.world.materials import material
from railcert.harness.world.primitives import Part, _HEX_FACES, extrude
from railcert.harness.world.rails import RailProfile, rail_profile

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.harness.scenario.model import TrackSpec

__all__ = ["SleeperType", "SLEEPER_B70", "SLEEPER_METRE_GAUGE", "TrackBed", "build_rails", "build_sleepers",
           "build_ballast", "sleeper_positions_m"]


@dataclass(frozen=True)
class SleeperType:
    """Dimensions of a concrete sleeper (metres): across-track length, widths along the track, height."""

    name: str
    length_m: float
    width_bottom_m: float
    width_top_m: float
    height_m: float
    overhang_m: float  #: length - gauge for gauges other than the reference one


SLEEPER_B70 = SleeperType("B70", length_m=2.60, width_bottom_m=0.30, width_top_m=0.22, height_m=0.214,
                          overhang_m=2.60 - 1.435)
SLEEPER_METRE_GAUGE = SleeperType("metre-gauge monoblock", length_m=1.80, width_bottom_m=0.24, width_top_m=0.18,
                                  height_m=0.18, overhang_m=0.80)

#: Ballast-bed parameters (UIC 719 R / DB Ril 820.2010) and modelling choices.
BALLAST_DEPTH_M = 0.30
SHOULDER_WIDTH_M = 0.40
SLOPE_RUN_PER_RISE = 1.5
CRIB_BELOW_SLEEPER_TOP_M = 0.03
BALLAST_ROUGHNESS_M = 0.012
BALLAST_COLUMN_M = 0.10


@dataclass(frozen=True)
class TrackBed:
    """The cross-section of the track: gauge, rail profile, sleeper and ballast dimensions.

    All heights ``*_z_m`` are in the track frame (top of rail = 0, negative below).
    """

    gauge_m: float
    profile: RailProfile
    sleeper: SleeperType
    sleeper_length_m: float
    sleeper_spacing_m: float

    @classmethod
    def from_track(cls, track: TrackSpec) -> "TrackBed":
        """The bed of a :class:`~railcert.harness.scenario.model.TrackSpec` (validates gauge, profile, spacing)."""
        gauge = float(track.gauge_m)
        if not (math.isfinite(gauge) and 0.3 <= gauge <= 2.0):
            raise ValueError(f"track.gauge_m={track.gauge_m!r}: must be a gauge in metres within [0.3, 2.0]")
        profile = rail_profile(track.rail_profile)
        sleeper = SLEEPER_B70 if gauge >= 1.2 else SLEEPER_METRE_GAUGE
        length = gauge + sleeper.overhang_m if sleeper is SLEEPER_B70 else max(sleeper.length_m, gauge + 0.80)
        spacing = float(track.sleeper_spacing_m)
        if not (math.isfinite(spacing) and spacing > sleeper.width_bottom_m):
            raise ValueError(f"track.sleeper_spacing_m={track.sleeper_spacing_m!r}: must exceed the sleeper's base "
                             f"width {sleeper.width_bottom_m:g} m")
        return cls(gauge_m=gauge, profile=profile, sleeper=sleeper, sleeper_length_m=length,
                   sleeper_spacing_m=spacing)

    @property
    def rail_axis_m(self) -> float:
        """Lateral distance of each rail's axis from the centreline."""
        return self.gauge_m / 2.0 + self.profile.gauge_half_width_m()

    @property
    def sleeper_top_z_m(self) -> float:
        return -self.profile.height_m

    @property
    def sleeper_bottom_z_m(self) -> float:
        return self.sleeper_top_z_m - self.sleeper.height_m

    @property
    def crib_z_m(self) -> float:
        """Height of the ballast surface between the sleepers and on the shoulders."""
        return self.sleeper_top_z_m - CRIB_BELOW_SLEEPER_TOP_M

    @property
    def toe_z_m(self) -> float:
        """Formation level, where the ballast slope meets the ground."""
        return self.sleeper_bottom_z_m - BALLAST_DEPTH_M

    @property
    def shoulder_lateral_m(self) -> float:
        return self.sleeper_length_m / 2.0 + SHOULDER_WIDTH_M

    @property
    def toe_lateral_m(self) -> float:
        return self.shoulder_lateral_m + SLOPE_RUN_PER_RISE * (self.crib_z_m - self.toe_z_m)

    def ballast_z_m(self, lateral_m: npt.ArrayLike) -> np.ndarray:
        """Height of the (smooth) ballast surface at track-frame lateral offsets; the toe level beyond the toe."""
        y = np.abs(np.asarray(lateral_m, dtype=np.float64))
        slope = self.crib_z_m - (y - self.shoulder_lateral_m) / SLOPE_RUN_PER_RISE
        return np.clip(np.where(y <= self.shoulder_lateral_m, self.crib_z_m, slope), self.toe_z_m, None)

    def ballast_columns_m(self) -> np.ndarray:
        """Lateral positions of the ballast grid columns, from ``+toe`` to ``-toe`` (breakpoints included)."""
        toe, shoulder = self.toe_lateral_m, self.shoulder_lateral_m
        n = max(2, int(round(2.0 * toe / BALLAST_COLUMN_M)))
        ys = np.concatenate([np.linspace(-toe, toe, n + 1), [-shoulder, shoulder]])
        return np.unique(np.round(ys, 12))[::-1]

    def bed_z_m(self, s_m: npt.ArrayLike, lateral_m: npt.ArrayLike, *, include_rails: bool = True) -> np.ndarray:
        """Top of the track bed (ballast, sleeper tops, rail heads) at track-frame ``(s, lateral)``.

        The rail heads follow the crown and gauge-corner radii of the profile;
        the ballast roughness is not included (it is at most 12 mm).
        """
        s = np.asarray(s_m, dtype=np.float64)
        y = np.asarray(lateral_m, dtype=np.float64)
        z = self.ballast_z_m(y)
        spacing = self.sleeper_spacing_m
        on_sleeper = ((np.abs(s - np.round(s / spacing) * spacing) <= self.sleeper.width_top_m / 2.0)
                      & (np.abs(y) <= self.sleeper_length_m / 2.0))
        z = np.where(on_sleeper, np.maximum(z, self.sleeper_top_z_m), z)
        if include_rails:
            offset = np.abs(y) - self.rail_axis_m
            on_rail = np.abs(offset) <= self.profile.head_width_m / 2.0
            z = np.where(on_rail, self.profile.top_z_m(np.where(on_rail, offset, 0.0)), z)
        return z


def sleeper_positions_m(bed: TrackBed, s_from_m: float, s_to_m: float) -> np.ndarray:
    """Arc lengths ``k * spacing`` of the sleepers whose centres lie in ``[s_from_m, s_to_m]``."""
    spacing = bed.sleeper_spacing_m
    k = np.arange(math.ceil(s_from_m / spacing - 1e-9), math.floor(s_to_m / spacing + 1e-9) + 1)
    return k * spacing


def build_rails(bed: TrackBed, frames: np.ndarray) -> list[Part]:
    """The two rails swept along ``frames (N, 4, 4)``: four parts (body and running band of each rail)."""
    head = bed.profile.outline_yz(part="head")
    body = bed.profile.outline_yz(part="body")
    parts = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        offset = np.array([sign * bed.rail_axis_m, 0.0])
        vertices, faces = extrude(frames, body + offset, closed=False)
        parts.append(Part(f"rail_{side}", "rail", vertices, faces, material("rail_rust")))
        vertices, faces = extrude(frames, head + offset, closed=False)
        parts.append(Part(f"rail_{side}_head", "rail_head", vertices, faces, material("rail_head")))
    return parts


def build_sleepers(bed: TrackBed, alignment: Alignment, s_from_m: float, s_to_m: float) -> Part:
    """All sleepers in ``[s_from_m, s_to_m]`` as one mesh (8 vertices, 12 triangles each)."""
    s = sleeper_positions_m(bed, s_from_m, s_to_m)
    sl = bed.sleeper
    half_len = bed.sleeper_length_m / 2.0
    zb, zt = bed.sleeper_bottom_z_m, bed.sleeper_top_z_m
    wb, wt = sl.width_bottom_m / 2.0, sl.width_top_m / 2.0
    local = np.array([[-wb, -half_len, zb], [wb, -half_len, zb], [wb, half_len, zb], [-wb, half_len, zb],
                      [-wt, -half_len, zt], [wt, -half_len, zt], [wt, half_len, zt], [-wt, half_len, zt]])
    frames = alignment.frame_at(np.atleast_1d(s))
    vertices = np.einsum("kij,pj->kpi", frames[:, :3, :3], local) + frames[:, None, :3, 3]
    faces = (_HEX_FACES[None, :, :] + 8 * np.arange(len(s), dtype=np.int32)[:, None, None]).reshape(-1, 3)
    return Part("sleepers", "sleeper", vertices.reshape(-1, 3), faces.astype(np.int32), material("concrete"))


def build_ballast(bed: TrackBed, frames: np.ndarray, rng: np.random.Generator) -> tuple[Part, np.ndarray, np.ndarray]:
    """The ballast surface swept along ``frames (N, 4, 4)``.

    Returns
    -------
    part : Part
    toe_left, toe_right : ndarray of shape (N, 3)
        World positions of the left and right toe vertices (exactly the mesh's
        outermost columns), where the ground starts.
    """
    ys = bed.ballast_columns_m()
    zs = bed.ballast_z_m(ys)
    n = len(frames)
    profile = np.empty((n, len(ys), 2))
    profile[:, :, 0] = ys
    profile[:, :, 1] = zs
    # Stone-scale roughness on the inner columns only: the toe stays exact for the ground seam.
    profile[:, 1:-1, 1] += rng.uniform(-BALLAST_ROUGHNESS_M, BALLAST_ROUGHNESS_M, size=(n, len(ys) - 2))
    vertices, faces = extrude(frames, profile, closed=False)
    grid = vertices.reshape(n, len(ys), 3)
    return Part("ballast", "ballast", vertices, faces, material("ballast")), grid[:, 0].copy(), grid[:, -1].copy()
