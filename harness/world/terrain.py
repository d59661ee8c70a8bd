"""The ground beside the track: flat, or a seeded gentle heightfield.

The ground starts exactly on the ballast toe vertices on each side
(:func:`railcert.harness.world.track_geometry.build_ballast`) and extends outwards, in
plan, along the horizontal normal of the centreline, to a width of
:data:`GROUND_WIDTH_M` (wider when trackside objects or trees need it; on the
inside of a curve it is capped at 80 % of the smallest radius so the ribbon
never folds over itself).  Its height is the toe height (formation level,
which follows the track's gradient and cant) plus the terrain heightfield
faded in over :data:`BLEND_M` from the toe, so the track bed is never buried:

``z(d) = z_toe + smoothstep(d / BLEND_M) * h(x, y)``,  ``d`` = plan distance beyond the toe.

``h`` is a sum of :data:`N_WAVES` plane waves with random directions, phases
and wavelengths ``wavelength_m * U(0.6, 1.6)`` and weights normalised so that
``|h| <= amplitude_m`` (``TerrainSpec``); it is a pure function of world
``(x, y)`` once its parameters are drawn from the generator passed in.  Flat
terrain has ``h = 0`` (and ignores ``amplitude_m``).

Columns (distance from the toe, m) grow from 0.25 m to 5 m spacing; rows are
the track stations, so the seam with the ballast has no T-junctions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from railcert.harness.catalog import TERRAIN_KINDS
from railcert.harness.scenario.model import TerrainSpec
from railcert.harness.world.materials import material
from railcert.harness.world.primitives import Part, strip_faces

__all__ = ["GROUND_WIDTH_M", "BLEND_M", "N_WAVES", "Terrain", "ground_columns_m", "smoothstep", "build_ground"]

GROUND_WIDTH_M = 40.0
BLEND_M = 10.0
N_WAVES = 8


def smoothstep(t: npt.ArrayLike) -> np.ndarray:
    """``3 t^2 - 2 t^3`` on ``clip(t, 0, 1)``: 0 at the toe, 1 from BLEND_M outwards, C1-continuous."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True, eq=False)
class Terrain:
    """A heightfield ``h(x, y)`` (metres) as a sum of plane waves.

    Attributes
    ----------
    kind : str
        ``"flat"`` or ``"heightfield"`` (:data:`railcert.harness.catalog.TERRAIN_KINDS`).
    amplitude_m, wavelength_m : float
    wave_vectors : ndarray of shape (K, 2)
        Angular wave vectors (rad/m).
    phases : ndarray of shape (K,)
    weights : ndarray of shape (K,)
        Sum to ``amplitude_m``.
    """

    kind: str
    amplitude_m: float
    wavelength_m: float
    wave_vectors: np.ndarray
    phases: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_spec(cls, spec: TerrainSpec, rng: np.random.Generator) -> "Terrain":
        """Draw the heightfield of ``spec`` from ``rng`` (nothing is drawn for flat terrain).

        Raises
        ------
        ValueError
            Unknown kind, negative amplitude or non-positive wavelength.
        """
        if spec.kind not in TERRAIN_KINDS:
            raise ValueError(f"terrain.kind={spec.kind!r}: allowed: {', '.join(TERRAIN_KINDS)}")
        amplitude = float(spec.amplitude_m)
        wavelength = float(spec.wavelength_m)
        if spec.kind == "flat" or amplitude == 0.0:
            empty = np.zeros(0)
            return cls(spec.kind, 0.0 if spec.kind == "flat" else amplitude, wavelength, np.zeros((0, 2)), empty,
                       empty)
        if not (math.isfinite(amplitude) and amplitude >= 0.0):
            raise ValueError(f"terrain.amplitude_m={spec.amplitude_m!r}: must be a non-negative height in metres")
        if not (math.isfinite(wavelength) and wavelength > 0.0):
            raise ValueError(f"terrain.wavelength_m={spec.wavelength_m!r}: must be a positive length in metres")
        direction = rng.uniform(0.0, 2.0 * np.pi, N_WAVES)
        wavelengths = wavelength * rng.uniform(0.6, 1.6, N_WAVES)
        phases = rng.uniform(0.0, 2.0 * np.pi, N_WAVES)
        weights = rng.uniform(0.5, 1.0, N_WAVES)
        weights = amplitude * weights / weights.sum()
        k = (2.0 * np.pi / wavelengths)[:, None] * np.column_stack([np.cos(direction), np.sin(direction)])
        return cls(spec.kind, amplitude, wavelength, k, phases, weights)

    def height_m(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> np.ndarray:
        """The raw heightfield at world points (0 for flat terrain), same shape as the broadcast inputs."""
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        if len(self.weights) == 0:
            return np.zeros(x.shape)
        phase = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1] + self.phases
        return np.cos(phase) @ self.weights


def ground_columns_m(width_m: float) -> np.ndarray:
    """Distances from the toe of the ground grid's columns: 0.25 m steps near the track growing to 5 m."""
    steps = np.concatenate([np.full(4, 0.25), np.full(4, 0.5), np.full(4, 1.0), np.full(4, 2.0), np.full(200, 5.0)])
    d = np.concatenate([[0.0], np.cumsum(steps)])
    d = d[d < width_m]
    return np.append(d, width_m)


def build_ground(headings_rad: np.ndarray, toe_left: np.ndarray, toe_right: np.ndarray, terrain: Terrain, *,
                 width_left_m: float, width_right_m: float) -> Part:
    """The ground on both sides of the track.

    Parameters
    ----------
    headings_rad : ndarray of shape (N,)
        Centreline heading at the stations.
    toe_left, toe_right : ndarray of shape (N, 3)
        Ballast toe vertices at the stations.
    terrain : Terrain
    width_left_m, width_right_m : float
        Plan width of the ground beyond each toe.

    Returns
    -------
    Part
        One mesh, both sides (two strips).
    """
    normal = np.column_stack([-np.sin(headings_rad), np.cos(headings_rad)])  # horizontal left normal
    strips = []
    for toe, sign, width in ((toe_left, 1.0, width_left_m), (toe_right, -1.0, width_right_m)):
        d = ground_columns_m(width)
        # Columns ordered from +y to -y so the normals point up: the left strip runs outer -> toe.
        d_ordered = d[::-1] if sign > 0 else d
        xy = toe[:, None, :2] + sign * d_ordered[None, :, None] * normal[:, None, :]
        z = toe[:, None, 2] + smoothstep(d_ordered / BLEND_M)[None, :] * terrain.height_m(xy[..., 0], xy[..., 1])
        vertices = np.concatenate([xy, z[..., None]], axis=-1).reshape(-1, 3)
        toe_column = len(d) - 1 if sign > 0 else 0
        # The toe column must be the ballast's vertices bit for bit (no crack at the seam).
        vertices.reshape(len(toe), len(d), 3)[:, toe_column] = toe
        strips.append((vertices, strip_faces(len(toe), len(d))))
    offset = len(strips[0][0])
    vertices = np.concatenate([strips[0][0], strips[1][0]])
    faces = np.concatenate([strips[0][1], strips[1][1] + np.int32(offset)]).astype(np.int32)
    return Part("ground", "ground", vertices, faces, material("grass"))
