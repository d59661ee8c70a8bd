"""Veiling glare of a low sun near the optical axis (issue 7: low sun).

Stray light in a lens (reflections between its surfaces, scatter at the surfaces and the barrel)
spreads a bright source's light over the whole image.  ISO 9358:1994 ("Optics and optical
instruments -- Veiling glare of image forming systems") describes it by the *glare spread function*
``G(theta)`` (sr^-1): a source of irradiance ``E`` at the lens adds, at image directions an angle
``theta`` away from it, the veiling radiance ``L_veil = E G(theta)``; over a uniform field of radiance
``L`` it adds ``L_veil = VGI L`` with the veiling glare index ``VGI = ∫ G dω`` (the hemisphere in
front of the lens).  Here

.. math::

    G(\\theta) = \\frac{k}{\\max(\\theta, \\theta_0)^2},\\qquad
    k = \\frac{VGI}{2\\pi \\int_0^{\\pi/2} \\sin\\theta\\,\\max(\\theta, \\theta_0)^{-2}\\,d\\theta}

-- the ``theta^-2`` fall-off of the Stiles-Holladay glare formula (Holladay 1926, Stiles 1929; the
CIE's disability-glare equation for the eye, ``L_veil = 10 E / theta^2`` with ``theta`` in degrees,
CIE 146/147:2002) and of lens scatter with a Harvey slope of -2 -- normalised to a lens's ``VGI``
instead of the eye's constant; ``theta_0`` is the sun's angular radius (the core is the sun's own
image).  The camera's VGI is not known: :data:`DEFAULT_VGI` = 0.02 (2 %, an estimate in the range of
multi-coated lenses; measure yours by ISO 9358).

Only the sun is a glare source (the sky's and the scene's own veil, ``VGI`` times the mean image, is
not added: it would change every daylight frame by ~``VGI``; stated).  The sun reaches the front lens
only through the lens hood: fully when its angle ``theta_s`` to the optical axis is within the
image's half-diagonal field angle ``theta_f``, not at all beyond ``theta_f + HOOD_MARGIN_DEG``, linearly
in between (the hood's penumbra; an estimate of a hood cut for the field), and not when the scene
blocks the line of sight to the sun from the camera (one ray at mid-exposure).  ``E`` is the sun's
direct-normal band irradiance times ``cos theta_s`` (the lens aperture's foreshortening).  The sun's
disc itself is rendered by the primary rays (:mod:`railcert.sensors.camera.render`) and saturates the pixels
it covers at any practical exposure.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["DEFAULT_VGI", "HOOD_MARGIN_DEG", "glare_spread_constant", "glare_spread", "hood_factor",
           "sun_veiling_radiance"]

#: Veiling glare index of the camera lens (ISO 9358), estimate.
DEFAULT_VGI = 0.02
#: Width of the lens hood's penumbra beyond the field's half-diagonal, deg (estimate).
HOOD_MARGIN_DEG = 10.0


def glare_spread_constant(vgi: float, theta0_rad: float, samples: int = 200_000) -> float:
    """``k`` of ``G = k / max(theta, theta0)^2`` with ``∫ G dω = vgi`` over the hemisphere (midpoint rule)."""
    th = (np.arange(samples) + 0.5) * (math.pi / 2.0) / samples
    integral = float(np.sum(np.sin(th) / np.maximum(th, theta0_rad) ** 2) * (math.pi / 2.0) / samples)
    return vgi / (2.0 * math.pi * integral)


def glare_spread(theta_rad: npt.ArrayLike, *, vgi: float = DEFAULT_VGI, theta0_rad: float) -> np.ndarray:
    """``G(theta)``, sr^-1 (0 beyond 90 deg)."""
    th = np.asarray(theta_rad, dtype=np.float64)
    k = glare_spread_constant(vgi, theta0_rad)
    return np.where(th <= math.pi / 2.0, k / np.maximum(th, theta0_rad) ** 2, 0.0)


def hood_factor(theta_sun_rad: float, field_half_diagonal_rad: float, margin_deg: float = HOOD_MARGIN_DEG) -> float:
    """Share of the front lens the sun lights through the hood: 1 inside the field, 0 beyond the margin."""
    margin = math.radians(margin_deg)
    return float(np.clip((field_half_diagonal_rad + margin - theta_sun_rad) / margin, 0.0, 1.0))


def sun_veiling_radiance(rays_world: npt.ArrayLike, axis_world: npt.ArrayLike, sun_direction: npt.ArrayLike,
                         sun_irradiance: float, *,
                         field_half_diagonal_rad: float, theta0_rad: float, vgi: float = DEFAULT_VGI,
                         visible: bool = True) -> np.ndarray | None:
    """Veiling radiance ``E cos(theta_s) hood G(theta)`` at pixels with world ray directions ``rays_world (..., 3)``.

    Returns None when the sun adds no glare (behind the hood, below the horizon, hidden, or ``vgi = 0``).
    """
    s = np.asarray(sun_direction, dtype=np.float64)
    a = np.asarray(axis_world, dtype=np.float64)
    cos_s = float(np.clip(np.dot(s, a) / (np.linalg.norm(s) * np.linalg.norm(a)), -1.0, 1.0))
    hood = hood_factor(math.acos(cos_s), field_half_diagonal_rad)
    if not visible or sun_irradiance <= 0.0 or hood <= 0.0 or vgi <= 0.0 or cos_s <= 0.0:
        return None
    rays = np.asarray(rays_world, dtype=np.float64)
    theta = np.arccos(np.clip(rays @ s, -1.0, 1.0))
    return sun_irradiance * cos_s * hood * glare_spread(theta, vgi=vgi, theta0_rad=theta0_rad)
