"""The height of the walkable/supporting surface at track coordinates: where objects stand.

:meth:`TrackSurface.height_m` answers "at arc length ``s`` and plan lateral
offset ``lateral``, how high is the top of whatever is there?" consistently
with the meshes the builder makes:

* inside the ballast toe: the track bed (ballast, sleeper tops, optionally the
  rail tops) rolled with the cant about the centreline;
* beyond the toe: the ground, ``z_toe + smoothstep(d / BLEND_M) * h(x, y)``
  exactly as :func:`railcert.harness.world.terrain.build_ground` builds it;
* on a platform: its top, ``height_m`` above the top-of-rail level.

Object placement (:mod:`railcert.harness.world.objects`) takes the maximum of this over
the object's footprint, so a box rests on the highest thing under it.  The
ballast roughness (+/-12 mm) and the crown of the rail head (< 1 mm) are
ignored.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from railcert.harness.world.alignment import Alignment
from railcert.harness.world.terrain import BLEND_M, Terrain, smoothstep
from railcert.harness.world.track_geometry import TrackBed

__all__ = ["PLATFORM_DEPTH_M", "TrackSurface"]

#: Depth of a platform away from its edge (a modelling choice, not from the scenario).
PLATFORM_DEPTH_M = 3.0


class TrackSurface:
    """Supporting-surface heights of one built world.

    Parameters
    ----------
    alignment : Alignment
    bed : TrackBed
    terrain : Terrain
    platforms : sequence of PlatformSpec
        Platforms on the ``left`` or ``right``; their top is ``height_m`` above
        the centreline's top-of-rail height at the same ``s``.
    """

    def __init__(self, alignment: Alignment, bed: TrackBed, terrain: Terrain, platforms=()) -> None:
        self.alignment = alignment
        self.bed = bed
        self.terrain = terrain
        self.platforms = tuple(platforms)

    def height_m(self, s_m: npt.ArrayLike, lateral_m: npt.ArrayLike, *, include_rails: bool = True) -> np.ndarray:
        """World ``z`` of the supporting surface at plan track coordinates.

        Parameters
        ----------
        s_m, lateral_m : array_like
            Broadcast together; ``lateral_m`` along the horizontal left normal.
        include_rails : bool
            Whether the rail heads count as support (rigid objects rest on
            them; a person's feet do not).

        Returns
        -------
        ndarray of the broadcast shape
        """
        s, lateral = np.broadcast_arrays(np.asarray(s_m, dtype=np.float64), np.asarray(lateral_m, dtype=np.float64))
        shape = s.shape
        s = s.ravel()
        lateral = lateral.ravel()
        bed = self.bed
        point = self.alignment.evaluate(s)
        roll = point.roll_rad
        cos_r, sin_r = np.cos(roll), np.sin(roll)
        z_centre = point.position_m[:, 2]
        # Track-frame lateral y' of the surface point above plan offset `lateral`:
        # plan = y' cos(roll) - z'(y') sin(roll); two fixed-point steps are exact to < 0.1 mm for real cant.
        y_track = lateral / cos_r
        for _ in range(3):
            z_track = bed.bed_z_m(s, y_track, include_rails=include_rails)
            y_track = (lateral + z_track * sin_r) / cos_r
        z_track = bed.bed_z_m(s, y_track, include_rails=include_rails)
        height = z_centre + y_track * sin_r + z_track * cos_r
        # Ground beyond each toe: the toe's plan offset and height, then the faded-in heightfield.
        toe_y, toe_z = bed.toe_lateral_m, bed.toe_z_m
        toe_plan_left = toe_y * cos_r - toe_z * sin_r
        toe_plan_right = -toe_y * cos_r - toe_z * sin_r
        beyond_left = lateral - toe_plan_left
        beyond_right = toe_plan_right - lateral
        outside = (beyond_left > 0.0) | (beyond_right > 0.0)
        if outside.any():
            left = beyond_left > 0.0
            d = np.where(left, beyond_left, beyond_right)
            z_toe = z_centre + np.where(left, toe_y, -toe_y) * sin_r + toe_z * cos_r
            xy = self.alignment.plan_point(s[outside], lateral[outside])
            ground = z_toe[outside] + smoothstep(d[outside] / BLEND_M) * self.terrain.height_m(xy[:, 0], xy[:, 1])
            height[outside] = ground
        for platform in self.platforms:
            sign = 1.0 if platform.side == "left" else -1.0
            offset = sign * lateral
            on = ((s >= platform.from_s_m) & (s <= platform.to_s_m) & (offset >= platform.edge_lateral_m)
                  & (offset <= platform.edge_lateral_m + PLATFORM_DEPTH_M))
            height = np.where(on, np.maximum(height, z_centre + platform.height_m), height)
        return height.reshape(shape)
