"""Rain: Marshall-Palmer drops as scatterers along the beams, and the extinction they cause.

Drop-size distribution
----------------------
Marshall and Palmer, "The distribution of raindrops with size", J.
Meteorology 5 (1948) 165-166:

.. math::

    N(D) = N_0 e^{-\\Lambda D},\\qquad N_0 = 8000\\ \\mathrm{m^{-3}\\,mm^{-1}},\\qquad
    \\Lambda = 4.1\\,R^{-0.21}\\ \\mathrm{mm^{-1}}

for a rain rate ``R`` in mm/h (also LISA's ``N_MP_rain``, Kilic et al.,
arXiv:2107.07004, 2021).  At 20 mm/h: ``Lambda = 2.19 / mm``, 3,660 drops per
m^3, of which 2 % are larger than 1.8 mm.

Extinction
----------
From the same distribution, in the large-particle limit of Mie theory
(``Q_ext = 2``, :meth:`railcert.sensors.weather.scatterers.ExponentialPSD.extinction_per_m`;
LISA integrates Mie's ``Q_ext`` over it):

.. math::

    \\alpha = Q_{ext}\\,\\frac{\\pi}{4}\\int D^2 N(D)\\,dD = \\frac{\\pi N_0}{\\Lambda^3}\\cdot 10^{-6}\\ \\mathrm{m^{-1}}
          \\approx 3.65\\cdot 10^{-4}\\, R^{0.63}\\ \\mathrm{m^{-1}},

e.g. 2.4 km^-1 at 20 mm/h, 0.36 km^-1 at 1 mm/h.  Hard returns lose
``e^{-2 alpha R}`` (:mod:`railcert.sensors.weather.power`).

Drop returns
------------
Each drop in a beam is a small target (LISA's hybrid Monte-Carlo model): it
fills ``min(1, D^2 / D_beam^2)`` of the footprint and reflects like a water
surface at normal incidence, Fresnel reflectance

.. math::

    \\rho_{drop} = \\Big|\\frac{n - 1}{n + 1}\\Big|^2 = 0.0199,\\qquad n = 1.328

(LISA's ``ref_r = abs((n - 1) / (n + 1))**2`` with its water index ``m = 1.328``
at 905 nm).  A drop returns when its received power beats the threshold
with the weather noise floor (:mod:`railcert.sensors.weather.scatterers`); the sensor
reports it instead of the hard target when it is the stronger (strongest
return) or the nearer (first return) echo.  Drops are sampled only where
they can be detected (thinning, :mod:`railcert.sensors.weather.scatterers`).

Range noise
-----------
Every return in rain has its eq. 6.2 per-ray noise scaled by ``e^{alpha R}``:
the range jitter of a pulsed LiDAR grows as ``1 / sqrt(SNR)`` (LISA:
``sigma = dR / sqrt(2 SNR)``), and the SNR falls by ``e^{-2 alpha R}``
relative to the clear-air return whose jitter the data sheet's sigma_ray
describes (:func:`railcert.sensors.weather.model.apply_weather`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .scatterers import ExponentialPSD, PrecipitationModel, precipitation_kind

__all__ = ["MP_N0_PER_M3_MM", "WATER_REFRACTIVE_INDEX", "DROP_REFLECTIVITY", "marshall_palmer", "RainModel", "RAIN"]

#: Marshall and Palmer (1948): N_0 = 8000 m^-3 mm^-1 (0.08 cm^-4).
MP_N0_PER_M3_MM = 8000.0
#: Water at 905 nm, as LISA (Kilic et al. 2021) uses it (``m = 1.328``).
WATER_REFRACTIVE_INDEX = 1.328
#: Fresnel reflectance of water at normal incidence, |(n - 1) / (n + 1)|^2 (LISA's ``ref_r``).
DROP_REFLECTIVITY = ((WATER_REFRACTIVE_INDEX - 1.0) / (WATER_REFRACTIVE_INDEX + 1.0)) ** 2


def marshall_palmer(rate_mm_h: float) -> ExponentialPSD:
    """Marshall-Palmer drop-size distribution for a rain rate in mm/h (``Lambda = 4.1 R^-0.21 / mm``)."""
    rate = float(rate_mm_h)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rain rate_mm_h must be a finite number > 0, got {rate_mm_h!r}")
    return ExponentialPSD(MP_N0_PER_M3_MM, 4.1 * rate**-0.21,
                          source="Marshall & Palmer 1948: N0 = 8000 m^-3 mm^-1, Lambda = 4.1 R^-0.21 mm^-1")


@dataclass(frozen=True)
class RainModel(PrecipitationModel):
    """Rain of a given rate.

    Attributes
    ----------
    rate_mm_h : float
        ``world.weather.rate_mm_h`` (> 0; a rate of 0 is clear weather, see
        :func:`railcert.sensors.weather.model.weather_model`).
    """

    kind = "rain"
    size_distribution = staticmethod(marshall_palmer)
    particle_reflectivity = DROP_REFLECTIVITY
    sources = "Marshall & Palmer 1948; LISA (Kilic et al. 2021) drop model, n = 1.328"


#: Rain as a weather kind (``{kind: rain, rate_mm_h}``); its returns are ``ReturnKind.RAIN``.
RAIN = precipitation_kind(RainModel, return_code=2)
