"""Snow: Gunn-Marshall flakes as scatterers along the beams, and extinction by snowfall rate.

Flake-size distribution
-----------------------
Hahner et al., "LiDAR Snowfall Simulation for Robust 3D Object Detection",
CVPR 2022, §3, sample snowflakes from the exponential distribution of Gunn
and Marshall ("The distribution with size of aggregate snowflakes", J.
Meteorology 15 (1958) 452-461) for a snowfall rate ``R`` in mm/h of water
equivalent:

.. math::

    N(D) = N_0 e^{-\\Lambda D},\\qquad N_0 = 7.6\\cdot 10^3\\,R^{-0.87}\\ \\mathrm{m^{-3}\\,mm^{-1}},\\qquad
    \\Lambda = 2.55\\,R^{-0.48}\\ \\mathrm{mm^{-1}}

(the same figures as LISA's ``N_MG_snow``, Kilic et al. 2021).  Gunn and
Marshall's ``D`` is the diameter of the melted flake; like both LiDAR papers
we use it as the flake's diameter.  At 5 mm/h: ``Lambda = 1.18 / mm``, 1,590
flakes per m^3.

Extinction
----------
``alpha = Q_ext (pi / 4) int D^2 N(D) dD = pi N0 / Lambda^3 * 1e-6`` 1/m
with the geometric-optics ``Q_ext = 2``
(:meth:`railcert.sensors.weather.scatterers.ExponentialPSD.extinction_per_m`):
1.4 km^-1 at 1 mm/h, 3.6 km^-1 at 5 mm/h (Koschmieder visibility
``ln 20 / alpha`` about 2.1 km and 830 m).

Flake returns
-------------
Hahner et al. (CVPR 2022) treat each flake in a beam as a small hard target
of 90 % reflectivity occluding part of the beam ("set i to 90% reflectivity"
in their simulation), and report the strongest peak of the summed
waveform.  Here a flake fills ``min(1, D^2 / D_beam^2)`` of the footprint
(area, where Hahner et al. use the occluded share of the beam's angle in
bird's-eye view), has ``rho_flake = 0.9``, and returns when its received
power beats the threshold with the weather noise floor
(:mod:`railcert.sensors.weather.scatterers`); echoes are not summed (each flake and
the hard target are separate candidates of the strongest / first / last
echo).  Range noise grows with ``e^{alpha R}`` as in rain
(:mod:`railcert.sensors.weather.rain`).

Not modelled here: snow cover on the ground (its reflectivity) and the
camera's appearance of snow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .scatterers import ExponentialPSD, PrecipitationModel, precipitation_kind

__all__ = ["FLAKE_REFLECTIVITY", "gunn_marshall", "SnowModel", "SNOW"]

#: Hahner et al. CVPR 2022: snowflakes as targets of 90 % reflectivity.
FLAKE_REFLECTIVITY = 0.9


def gunn_marshall(rate_mm_h: float) -> ExponentialPSD:
    """Gunn-Marshall flake-size distribution for a snowfall rate (mm/h water equivalent), as Hahner et al. use it."""
    rate = float(rate_mm_h)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"snow rate_mm_h must be a finite number > 0, got {rate_mm_h!r}")
    return ExponentialPSD(7.6e3 * rate**-0.87, 2.55 * rate**-0.48,
                          source="Gunn & Marshall 1958 as in Hahner et al. CVPR 2022 and LISA: "
                                 "N0 = 7.6e3 R^-0.87 m^-3 mm^-1, Lambda = 2.55 R^-0.48 mm^-1")


@dataclass(frozen=True)
class SnowModel(PrecipitationModel):
    """Snowfall of a given rate.

    Attributes
    ----------
    rate_mm_h : float
        ``world.weather.rate_mm_h``, water equivalent (> 0; 0 is clear weather).
    """

    kind = "snow"
    size_distribution = staticmethod(gunn_marshall)
    particle_reflectivity = FLAKE_REFLECTIVITY
    sources = "Gunn & Marshall 1958 via Hahner et al. CVPR 2022; flakes at 90 % reflectivity"


#: Snowfall as a weather kind (``{kind: snow, rate_mm_h}``); its returns are ``ReturnKind.SNOW``.
SNOW = precipitation_kind(SnowModel, return_code=3)
