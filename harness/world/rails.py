"""Flat-bottom rail profiles (EN 13674-1) as 2-D cross-section polygons.

A :class:`RailProfile` holds the key dimensions of one rail section and builds
its outline polygon in the rail's own cross-section plane: ``y`` lateral
(positive to the left, REP 103, the profile is symmetric), ``z`` up, the
origin on the rail's vertical axis of symmetry at the top of the rail head
(the running surface), so the whole profile lies at ``z <= 0``.

Key dimensions (millimetres)
----------------------------

====== ====== ===== ===== ===== ====== ====== ================= ==================
name   height foot  head  web   head   foot   nominal mass      source
                                depth  depth
====== ====== ===== ===== ===== ====== ====== ================= ==================
49E1   149    125   67    14    51.5*  28.5*  49.39 kg/m        EN 13674-1 [1]_ [3]_
54E1   159    140   70    16    49.4   30.2   54.77 kg/m        EN 13674-1 [1]_ [2]_
60E1   172    150   72    16.5  51.0   31.5   60.21 kg/m        EN 13674-1 [1]_ [2]_ [3]_
====== ====== ===== ===== ===== ====== ====== ================= ==================

``head depth`` is the depth of the head from the running surface to where the
upper fishing surface meets the web, ``foot depth`` the thickness of the foot
where the lower fishing surface meets the web (the "E" and "F" columns of the
EN 13674-1 summary table in [2]_).  Values marked * are not in that table and
are estimates for the S49 section (same family as 54E1/60E1); they only move
the underside of the head and the top of the foot, which a train-mounted
sensor barely sees.

The polygon approximates the profile drawing: a crown of radius 300 mm, the
gauge corner of radius 13 mm, a vertical head flank, an upper fishing surface
of slope 1:2.75 down to the web, the web, a straight upper foot surface down
to a foot-edge thickness of 11 mm and the vertical foot edge.  Fillets, the
1:20 head-flank taper and the exact multi-radius crown are not modelled; the
cross-section area therefore differs from the nominal mass / 7850 kg/m^3 by a
few per cent (the tests bound it at 10 %).

The gauge is measured between the inner faces of the rail heads
:data:`GAUGE_DEPTH_M` = 14 mm below the running surface (EN 13848-1 track
geometry, consistent with the EN 13715 wheel profile's measuring plane); the
polygon has a vertex at exactly that depth on both flanks, and
:meth:`RailProfile.gauge_half_width_m` returns the half-width there, so the
world builder places each rail's axis at ``gauge / 2 + gauge_half_width_m``
from the centreline and the inner-face distance equals the gauge exactly.

References
----------
.. [1] EN 13674-1:2011+A1:2017, Railway applications - Track - Rail - Part 1:
   Vignole railway rails 46 kg/m and above (profile drawings, Annex A).
.. [2] Summary table "Standard dimensions and weights" (EN13674-1:2011 rows for
   54E1 and 60E1: height, foot width, head width, web thickness, E, F),
   https://www.scribd.com/document/620477792/Rail-Section-Properties
.. [3] Masses per metre and foot widths of S49 (49E1, 49.39 kg/m, 125 mm) and
   UIC60 (60E1, 60.21 kg/m, 150 mm), https://www.harterhund.de/schienenformen.html
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from railcert.harness.catalog import RAIL_PROFILES

__all__ = ["GAUGE_DEPTH_M", "STEEL_DENSITY_KG_M3", "RailProfile", "RAIL_PROFILE_DATA", "rail_profile"]

#: Depth below the running surface at which the gauge is measured (EN 13848-1: 14 mm).
GAUGE_DEPTH_M = 0.014
#: Density EN 13674-1 uses for the theoretical mass of a rail.
STEEL_DENSITY_KG_M3 = 7850.0

#: Slope (run / rise) of the upper fishing surface, approximately 1:2.75 on 54E1/60E1.
_FISHING_RUN_PER_RISE = 2.75
_CROWN_POINTS = 6
_CORNER_POINTS = 5


@dataclass(frozen=True)
class RailProfile:
    """Key dimensions of one flat-bottom rail section (all in metres).

    Attributes
    ----------
    name : str
        EN 13674-1 designation (a name in :data:`railcert.harness.catalog.RAIL_PROFILES`).
    height_m, foot_width_m, head_width_m, web_thickness_m : float
        Overall height, width of the foot, width of the head, thickness of the web.
    head_depth_m : float
        Running surface to the junction of the upper fishing surface and the web.
    foot_depth_m : float
        Foot thickness at the junction of the lower fishing surface and the web.
    foot_edge_m : float
        Thickness of the foot at its edge (approximate).
    crown_radius_m, corner_radius_m : float
        Radius of the running surface and of the gauge corner.
    nominal_mass_kg_per_m : float
        Mass per metre from EN 13674-1.
    """

    name: str
    height_m: float
    foot_width_m: float
    head_width_m: float
    web_thickness_m: float
    head_depth_m: float
    foot_depth_m: float
    nominal_mass_kg_per_m: float
    foot_edge_m: float = 0.011
    crown_radius_m: float = 0.300
    corner_radius_m: float = 0.013

    # --- the polygon --------------------------------------------------------

    def _crown_z(self, y):
        """Height of the running surface at lateral offset ``y`` (circle of radius R through the origin)."""
        radius = self.crown_radius_m
        return np.sqrt(radius * radius - np.square(y)) - radius  # +0.0 at the top, never -0.0

    def _corner(self):
        """Centre ``(y, z)`` of the gauge-corner arc (tangent to the flank, meeting the crown)."""
        y_c = self.head_width_m / 2 - self.corner_radius_m
        return y_c, float(self._crown_z(y_c)) - self.corner_radius_m

    def outline_yz(self, *, part: str = "all") -> np.ndarray:
        """The cross-section polygon.

        Parameters
        ----------
        part : {"all", "head", "body"}
            ``"all"``: the closed outline, counter-clockwise in the ``(y, z)``
            plane (positive shoelace area; seen from ``+x``, looking back along
            the rail, ``y`` points to the viewer's right).  ``"head"``: the
            open polyline of the running surface and both gauge corners (the
            polished band), ordered from ``+y`` to ``-y``.  ``"body"``: the open
            polyline of the rest (flanks, fishing surfaces, web, foot),
            starting where ``"head"`` ends and ending where it starts, so the
            two together make exactly the closed outline.

        Returns
        -------
        ndarray of shape (P, 2)
            ``(y, z)`` vertices in metres; ``z = 0`` at the top of the rail.
        """
        half_head = self.head_width_m / 2
        half_web = self.web_thickness_m / 2
        half_foot = self.foot_width_m / 2
        y_c, z_c = self._corner()
        # The +y half (the profile is symmetric; mirrored below), from the top centre outwards and down.
        crown_y = np.linspace(0.0, y_c, _CROWN_POINTS)
        crown = np.column_stack([crown_y, self._crown_z(crown_y)])
        angles = np.linspace(np.pi / 2, 0.0, _CORNER_POINTS)[1:]
        corner = np.column_stack([y_c + self.corner_radius_m * np.cos(angles),
                                  z_c + self.corner_radius_m * np.sin(angles)])
        flank_bottom_z = -self.head_depth_m + (half_head - half_web) / _FISHING_RUN_PER_RISE
        flank = []
        if -GAUGE_DEPTH_M < z_c:
            # A vertex exactly at the gauge-measuring depth: the rail placement and the tests rely on it.
            flank.append([half_head, -GAUGE_DEPTH_M])
        else:  # the corner arc reaches below 14 mm: put the gauge point on the arc
            angle = np.arcsin((-GAUGE_DEPTH_M - z_c) / self.corner_radius_m)
            keep = corner[:, 1] > -GAUGE_DEPTH_M
            corner = np.vstack([corner[keep], [[y_c + self.corner_radius_m * np.cos(angle), -GAUGE_DEPTH_M]]])
        body = np.array(flank + [
            [half_head, flank_bottom_z],
            [half_web, -self.head_depth_m],
            [half_web, -(self.height_m - self.foot_depth_m)],
            [half_foot, -(self.height_m - self.foot_edge_m)],
            [half_foot, -self.height_m],
        ], dtype=np.float64).reshape(-1, 2)
        head_right = np.vstack([crown, corner])            # top centre -> end of the gauge corner
        # Profile coordinates: +y is the rail's left.  Build the head band from +y to -y.
        head = np.vstack([head_right[::-1] * [1.0, 1.0], head_right[1:] * [-1.0, 1.0]])
        # Body: from the end of the head at -y, down the -y flank, across the bottom, up the +y flank.
        body_left = body * [-1.0, 1.0]
        body_path = np.vstack([body_left, body[::-1]])
        if part == "head":
            return head
        if part == "body":
            return np.vstack([head[-1:], body_path, head[:1]])
        if part != "all":
            raise ValueError(f"part={part!r}: allowed 'all', 'head', 'body'")
        # Closed outline: head band (+y -> -y over the top) then the body back to +y.  Going over the
        # top from +y to -y and down is counter-clockwise in the (y, z) plane seen from +x.
        return np.vstack([head, body_path])

    def top_z_m(self, offset_m: npt.ArrayLike) -> np.ndarray:
        """Height of the top of the head (crown, then gauge corner) at lateral offsets from the rail axis.

        ``nan`` beyond the head's half-width.
        """
        u = np.abs(np.asarray(offset_m, dtype=np.float64))
        y_c, z_c = self._corner()
        corner = z_c + np.sqrt(np.clip(self.corner_radius_m ** 2 - np.square(u - y_c), 0.0, None))
        z = np.where(u <= y_c, self._crown_z(np.minimum(u, y_c)), corner)
        return np.where(u <= self.head_width_m / 2 + 1e-12, z, np.nan)

    @cached_property
    def _gauge_half_width(self) -> float:
        outline = self.outline_yz()
        at_depth = np.isclose(outline[:, 1], -GAUGE_DEPTH_M, rtol=0.0, atol=1e-12)
        return float(np.abs(outline[at_depth, 0]).max())

    def gauge_half_width_m(self) -> float:
        """Half-width of the head at :data:`GAUGE_DEPTH_M` below the running surface."""
        return self._gauge_half_width

    def area_m2(self) -> float:
        """Cross-section area of the polygon (shoelace formula)."""
        y, z = self.outline_yz().T
        return 0.5 * float(np.dot(y, np.roll(z, -1)) - np.dot(z, np.roll(y, -1)))


#: The profiles of :data:`railcert.harness.catalog.RAIL_PROFILES`, keyed by name.
RAIL_PROFILE_DATA: dict[str, RailProfile] = {
    "49E1": RailProfile("49E1", height_m=0.149, foot_width_m=0.125, head_width_m=0.067, web_thickness_m=0.014,
                        head_depth_m=0.0515, foot_depth_m=0.0285, nominal_mass_kg_per_m=49.39, foot_edge_m=0.0105),
    "54E1": RailProfile("54E1", height_m=0.159, foot_width_m=0.140, head_width_m=0.070, web_thickness_m=0.016,
                        head_depth_m=0.0494, foot_depth_m=0.0302, nominal_mass_kg_per_m=54.77),
    "60E1": RailProfile("60E1", height_m=0.172, foot_width_m=0.150, head_width_m=0.072, web_thickness_m=0.0165,
                        head_depth_m=0.0510, foot_depth_m=0.0315, nominal_mass_kg_per_m=60.21, foot_edge_m=0.0115),
}


def rail_profile(name: str) -> RailProfile:
    """The :class:`RailProfile` called ``name``.

    Raises
    ------
    ValueError
        ``name`` is not one of :data:`railcert.harness.catalog.RAIL_PROFILES`.
    """
    if name not in RAIL_PROFILE_DATA:
        raise ValueError(f"track.rail_profile={name!r}: unknown rail profile; allowed: {', '.join(RAIL_PROFILES)}")
    return RAIL_PROFILE_DATA[name]
