"""Radiance of rain drops and snow flakes towards the camera (issue 7), before the path's extinction.

Particles come from :func:`railcert.sensors.camera.precipitation.sample_particles`.

Garg & Nayar (2007, §3; "Photometric model of a rain drop", Columbia tech. report 2003): a drop is
a wide-angle lens that refracts and reflects light from a field of view of about 165 deg towards
the camera, so its brightness hardly depends on the background right behind it and follows the
environment's radiance.  Here the drop is a water sphere (``n = 1.333``, Hale & Querry 1973) in
geometric optics (van de Hulst, *Light Scattering by Small Particles*, 1957, ch. 12): the rays
through its disc (impact parameter ``b = sin i``, uniform over the disc) leave after ``p = 0``
(external reflection), 1 (two refractions), 2 (one internal reflection: the primary rainbow at
138 deg) or 3 chords with the deviation ``pi - 2i`` (p = 0) or ``2(i - r) + (p - 1)(pi - 2r)`` and the
Fresnel weight ``R`` or ``(1 - R)^2 R^(p-1)`` per polarisation (unpolarised light);
:func:`drop_phase_function` histograms them over the scattering angle into
``F(theta)`` (sr^-1, ``∫ F dω = 0.997``: the orders p >= 4 and diffraction's forward peak left out), the
disc-averaged radiance a drop sends towards the camera per unit irradiance arriving at angle
``theta`` from the camera direction.  So

.. math::

    L_{drop} = \\int F(\\theta(\\omega))\\,L_{env}(\\omega)\\,d\\omega
             + F(\\theta_{sun}) E_{sun} + \\sum_{lamps} F(\\theta_j) E_j

with ``L_env`` the sky and far-ground radiance (:meth:`~railcert.sensors.camera.sky.SunSky.sky_radiance_world`,
the night sky at night; the world's own geometry is not in the environment), integrated once per
frame for drops on the optical axis; the sun's direct irradiance and each head lamp's (beam,
inverse square, extinction; no shadows) per drop.  Near backscatter (a lamp next to the camera)
``F = 0.0078`` sr^-1, a tenth of an isotropic scatterer's: the p = 2 axial rays (``0.0059``) and the
external reflection ``R(0) / (4 pi)`` (``0.0016``).

Radiance of a flake
-------------------
A Lambertian sphere (albedo ``rho``, the linear RGB of the ``snow`` material,
:data:`railcert.harness.world.materials.MATERIALS`, Warren 1982): lit by a point source of irradiance ``E`` at
phase angle ``alpha`` its disc-averaged radiance is ``(2/3) rho (E / pi) Phi(alpha)`` with the
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .precipitation import Particles
from .sky import SunSky

__all__ = ["DROP_FIELD_OF_VIEW_DEG", "WATER_REFRACTIVE_INDEX_VISIBLE", "fresnel_reflectance", "drop_phase_function",
           "Environment", "environment", "lambert_sphere_phase", "particle_radiance"]

#: Garg & Nayar (2007): a drop's field of view, deg.
DROP_FIELD_OF_VIEW_DEG = 165.0
#: Water in the visible (Hale & Querry 1973), as the renderer's water film.
WATER_REFRACTIVE_INDEX_VISIBLE = 1.333


def fresnel_reflectance(cos_i: ArrayLike, n: float = WATER_REFRACTIVE_INDEX_VISIBLE) -> np.ndarray:
    """Unpolarised Fresnel reflectance from air into a medium of index ``n`` at ``cos(incidence)``."""
    ci = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    si2 = 1.0 - ci * ci
    ct = np.sqrt(np.maximum(0.0, 1.0 - si2 / (n * n)))
    rs = (ci - n * ct) / (ci + n * ct)
    rp = (n * ci - ct) / (n * ci + ct)
    return 0.5 * (rs * rs + rp * rp)


@functools.lru_cache(maxsize=4)
def _drop_phase_table(n: float = WATER_REFRACTIVE_INDEX_VISIBLE, rays: int = 1_000_000, bins: int = 2000,
                      orders: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres in cos(theta) and ``F`` (sr^-1): a water sphere's geometric-optics scattering (module docstring)."""
    b2 = (np.arange(rays) + 0.5) / rays  # uniform over the disc: b^2 = sin^2 i
    si = np.sqrt(b2)
    i = np.arcsin(si)
    ci = np.cos(i)
    r = np.arcsin(si / n)
    cr = np.cos(r)
    rs = ((ci - n * cr) / (ci + n * cr)) ** 2
    rp = ((n * ci - cr) / (n * ci + cr)) ** 2
    edges = np.linspace(-1.0, 1.0, bins + 1)
    weight = np.zeros(bins)
    for p in range(orders):
        deviation = (math.pi - 2.0 * i) if p == 0 else 2.0 * (i - r) + (p - 1) * (math.pi - 2.0 * r)
        cos_t = np.cos(deviation)
        for refl in (rs, rp):
            eps = refl if p == 0 else (1.0 - refl) ** 2 * refl ** (p - 1)
            weight += np.histogram(cos_t, bins=edges, weights=0.5 * eps / rays)[0]
    centres = 0.5 * (edges[1:] + edges[:-1])
    table = weight / (2.0 * math.pi * np.diff(edges))
    centres.setflags(write=False)
    table.setflags(write=False)
    return centres, table


def drop_phase_function(cos_theta: ArrayLike) -> np.ndarray:
    """``F(theta)``, sr^-1: radiance of a drop's disc per unit irradiance scattered by ``theta`` (module docstring).

    ``cos_theta`` is the cosine between the light's propagation direction and the direction to the camera
    (1: forward, the light source behind the drop; -1: back to the source).
    """
    centres, table = _drop_phase_table()
    return np.interp(np.asarray(cos_theta, dtype=np.float64), centres, table)


def _sphere_directions(count: int = 4096) -> np.ndarray:
    """Equal-area (Fibonacci) unit directions over the sphere, (count, 3)."""
    j = np.arange(count) + 0.5
    z = 1.0 - 2.0 * j / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = j * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass(frozen=True)
class Environment:
    """Band radiances of the environment a frame's particles see (W m^-2 sr^-1; sun excluded).

    Attributes
    ----------
    drop : float
        ``∫ F(theta) L_env dω`` for a drop on the optical axis (rain).
    cone_mean : float
        Mean over the drop's 165 deg field of view around the optical axis (for reference).
    sky_mean, ground_mean : float
        Means over the upper and lower hemisphere.
    horizon : float
        Horizon sky radiance in the optical axis's azimuth (Koschmieder's airlight, as the renderer's fog).
    """

    drop: float
    cone_mean: float
    sky_mean: float
    ground_mean: float
    horizon: float


def environment(sun: SunSky, axis_world: ArrayLike, *, band_fraction: float, night_radiance: float,
                far_ground_albedo: float) -> Environment:
    """Sky and far-ground radiance means for the particle radiance (module docstring)."""
    dirs = _sphere_directions()
    env = band_fraction * sun.sky_radiance_world(dirs)
    up = dirs[:, 2] > 0.0
    env = env + np.where(up, night_radiance, far_ground_albedo * night_radiance)
    axis = np.asarray(axis_world, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    cone = dirs @ axis >= math.cos(math.radians(DROP_FIELD_OF_VIEW_DEG / 2.0))
    horizon_dir = np.array([axis[0], axis[1], 0.0])
    horizon_dir = horizon_dir / max(np.linalg.norm(horizon_dir), 1e-12) + np.array([0.0, 0.0, 0.05])
    horizon = band_fraction * float(sun.sky_radiance_world(horizon_dir[None])[0]) + night_radiance
    # light arriving from omega propagates along -omega; towards the camera (-axis): cos theta = omega . axis
    drop = float(np.sum(drop_phase_function(dirs @ axis) * env) * (4.0 * math.pi / len(dirs)))
    return Environment(drop=drop, cone_mean=float(env[cone].mean()), sky_mean=float(env[up].mean()),
                       ground_mean=float(env[~up].mean()), horizon=horizon)


def lambert_sphere_phase(phase_rad: ArrayLike) -> np.ndarray:
    """``Phi(alpha) = (sin alpha + (pi - alpha) cos alpha) / pi``, 1 at full phase (alpha = 0)."""
    a = np.clip(np.asarray(phase_rad, dtype=np.float64), 0.0, math.pi)
    return (np.sin(a) + (math.pi - a) * np.cos(a)) / math.pi


def particle_radiance(particles: Particles, *, env: Environment, albedo: ArrayLike, camera_position: ArrayLike,
                      sun_direction: ArrayLike, sun_irradiance: float, lamp_irradiance: ArrayLike | None = None,
                      lamp_positions: ArrayLike | None = None) -> np.ndarray:
    """Band radiance of each particle towards the camera, before the path's extinction, (N, c).

    Parameters
    ----------
    particles : Particles
    env : Environment
    albedo : sequence of float
        Per channel: the flakes' albedo (snow); ignored for rain (drops are grey).
    camera_position : ndarray of shape (3,)
        World position of the camera at mid-exposure.
    sun_direction : ndarray of shape (3,)
        Towards the sun (world).
    sun_irradiance : float
        Band direct-normal irradiance (0 at night).
    lamp_irradiance : ndarray of shape (L, N) or None
        Band irradiance of each head lamp at each particle (beam, inverse square and extinction applied).
    lamp_positions : ndarray of shape (L, 3) or None
    """
    pos = particles.position_m
    n = len(particles)
    albedo = np.asarray(albedo, dtype=np.float64).ravel()
    to_cam = np.asarray(camera_position, dtype=np.float64) - pos
    to_cam = to_cam / np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
    lamps = [] if lamp_irradiance is None else list(zip(np.asarray(lamp_positions), np.asarray(lamp_irradiance)))
    if particles.kind == "rain":
        value = np.full(n, env.drop)
        if sun_irradiance > 0.0:
            # the sun's light propagates along -s: cos theta = -s . to_cam
            value = value + drop_phase_function(-(to_cam @ np.asarray(sun_direction, dtype=np.float64))) * \
                sun_irradiance
        for lamp_pos, e in lamps:
            to_lamp = lamp_pos - pos
            to_lamp = to_lamp / np.maximum(np.linalg.norm(to_lamp, axis=1, keepdims=True), 1e-12)
            value = value + drop_phase_function(-np.einsum("ni,ni->n", to_lamp, to_cam)) * e
        return np.repeat(value[:, None], len(albedo), axis=1)
    light = np.zeros(n)
    if sun_irradiance > 0.0:
        phase = np.arccos(np.clip(to_cam @ np.asarray(sun_direction, dtype=np.float64), -1.0, 1.0))
        light = light + (2.0 / 3.0) * sun_irradiance / math.pi * lambert_sphere_phase(phase)
    for lamp_pos, e in lamps:
        to_lamp = lamp_pos - pos
        to_lamp = to_lamp / np.maximum(np.linalg.norm(to_lamp, axis=1, keepdims=True), 1e-12)
        phase = np.arccos(np.clip(np.einsum("ni,ni->n", to_lamp, to_cam), -1.0, 1.0))
        light = light + (2.0 / 3.0) * e / math.pi * lambert_sphere_phase(phase)
    light = light + 0.5 * (env.sky_mean + env.ground_mean)
    return light[:, None] * albedo[None, :]

