"""Tool-validation checks of the weather model: fog extinction (Koschmieder), rain extinction (Marshall-Palmer).

Both measure the extinction coefficient the LiDAR pipeline actually applies:
hard targets at known ranges go through :func:`railcert.sensors.weather.apply_weather`
(the entry :func:`railcert.sensors.lidar.simulate` calls), and the attenuated apparent
reflectivity it reports, ``rho e^{-2 alpha R}``, gives ``alpha`` back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import integrate

from railcert.sensors.lidar import velodyne_spec
from railcert.sensors.weather import DetectionRule, FogModel, RainModel, apply_weather, draw_key, optics_for

from .core import Check, make_check, register

__all__ = ["measured_extinction_per_m", "check_koschmieder", "check_marshall_palmer"]

_HAHNER = ("M. Hahner, C. Sakaridis, D. Dai, L. Van Gool, 'Fog Simulation on Real LiDAR Point Clouds for 3D "
           "Object Detection in Adverse Weather', ICCV 2021, §3 (alpha = ln(20) / MOR), "
           "arXiv:2108.05249")
_WMO = "WMO Guide to Instruments and Methods of Observation (WMO-No. 8), Part I ch. 9: MOR at 5 % transmission"
_MARSHALL_PALMER = ("J. S. Marshall and W. McK. Palmer, 'The distribution of raindrops with size', J. Meteorology "
                    "5(4):165-166, 1948, doi:10.1175/1520-0469(1948)005<0165:TDORWS>2.0.CO;2 "
                    "(N(D) = N0 e^(-Lambda D), N0 = 8000 m^-3 mm^-1, Lambda = 4.1 R^-0.21 mm^-1)")

#: Hard-target ranges and reflectivity: bright targets well inside d_lower, so every one returns.
_RANGES_M = (5.0, 10.0, 20.0, 30.0, 40.0)
_RHO = 0.9


def measured_extinction_per_m(weather: Any, *, rng_seed: int = 3) -> tuple[float, int]:
    """Extinction ``alpha`` recovered from the apparent reflectivity :func:`apply_weather` reports.

    Rays hit a target of reflectivity 0.9 at 5-40 m; with ``echo="last"`` the
    hard return is reported wherever it is detected (drops in front of it do
    not replace it), and its intensity is ``rho e^{-2 alpha R}``.

    Parameters
    ----------
    weather : WeatherModel
        ``FogModel``, ``RainModel`` or ``SnowModel`` (anything :func:`apply_weather` takes).
    rng_seed : int, keyword-only
        Seed of the frame's weather key (rain and snow draw their particles from it).

    Returns
    -------
    alpha_per_m : float
        Median over the rays of ``-ln(I / rho) / (2 R)``.
    n : int
        Hard returns used.
    """
    spec = velodyne_spec()
    ranges = np.repeat(np.asarray(_RANGES_M, dtype=np.float32), 200)
    out = apply_weather(weather, ranges_m=ranges, reflectivity=np.full(len(ranges), _RHO, dtype=np.float32),
                        rule=DetectionRule.from_spec(spec), optics=optics_for(spec), echo="last",
                        ray_ids=np.arange(len(ranges)), key=draw_key(np.random.default_rng(rng_seed)))
    hard = out.kind == 0
    r = ranges[out.index[hard]].astype(np.float64)
    intensity = out.intensity[hard].astype(np.float64)
    if len(r) == 0:
        return math.nan, 0
    return float(np.median(-np.log(intensity / _RHO) / (2.0 * r))), int(len(r))


_VISIBILITIES_M = (50.0, 200.0, 1000.0)


@register("weather.fog.koschmieder", "Fog extinction alpha = ln 20 / MOR (Koschmieder)")
def check_koschmieder(*, visibilities_m: Sequence[float] = _VISIBILITIES_M, threshold: float = 0.05) -> Check:
    """Fog extinction applied to LiDAR returns, against Koschmieder's ``alpha = -ln(threshold) / MOR``.

    Parameters
    ----------
    visibilities_m : sequence of float
        Meteorological optical ranges.
    threshold : float
        The reference contrast threshold, 5 % (WMO MOR definition) -> ``ln 20``.

    Returns
    -------
    Check

    Notes
    -----
    Measured with :func:`measured_extinction_per_m` on
    ``FogModel(MOR, backscatter=False)`` (attenuation only: the fog's own
    returns would otherwise replace some hard ones).  The intensities are
    float32 (relative 6e-8) and ``2 alpha R`` is at least 0.03, so the
    recovered ``alpha`` is good to ~1e-5 relative; tolerance 1e-4 relative.
    """
    expected = [-math.log(threshold) / v for v in visibilities_m]
    measured, counts = [], []
    for v in visibilities_m:
        alpha, n = measured_extinction_per_m(FogModel(v, backscatter=False))
        measured.append(alpha)
        counts.append(n)
    return make_check(
        id="weather.fog.koschmieder", title="Fog extinction, Koschmieder alpha = ln 20 / MOR",
        quantity="extinction coefficient applied to hard returns", unit="1/m",
        reference=f"{_WMO}; Koschmieder's law with the 5 % threshold; {_HAHNER}",
        expected=expected, measured=measured, tolerance=1e-4, comparison="rel",
        labels=[f"MOR = {v:g} m" for v in visibilities_m],
        method=("apply_weather(FogModel(MOR, backscatter=False), echo='last') on 1000 rays hitting a rho = 0.9 "
                "target at 5-40 m; median of -ln(intensity / rho) / (2 R)"),
        tolerance_basis="1e-4 relative: float32 intensities give ~1e-5 on alpha at 2 alpha R >= 0.03",
        detail="hard returns used: " + ", ".join(str(n) for n in counts),
    )


_RAIN_RATES_MM_H = (1.0, 20.0, 100.0)


def _mp_extinction_per_m(rate_mm_h: float, n0_per_m3_mm: float, lambda_coefficient: float) -> float:
    """``Q_ext (pi / 4) int D^2 N(D) dD`` with ``Q_ext = 2``, by quadrature (D in mm, result 1/m)."""
    lam = lambda_coefficient * rate_mm_h ** -0.21
    value, _ = integrate.quad(lambda d: 2.0 * math.pi / 4.0 * d * d * n0_per_m3_mm * math.exp(-lam * d),
                              0.0, math.inf, epsabs=0.0, epsrel=1e-12)
    return value * 1e-6  # mm^2 per m^3 -> 1/m


@register("weather.rain.marshall-palmer", "Rain extinction from the Marshall-Palmer distribution")
def check_marshall_palmer(*, rates_mm_h: Sequence[float] = _RAIN_RATES_MM_H, n0_per_m3_mm: float = 8000.0,
                          lambda_coefficient: float = 4.1) -> Check:
    """Rain extinction applied to LiDAR returns, against the Marshall-Palmer drop-size integral.

    Parameters
    ----------
    rates_mm_h : sequence of float
    n0_per_m3_mm, lambda_coefficient : float
        The reference distribution's ``N0`` and the 4.1 of ``Lambda = 4.1 R^-0.21``.

    Returns
    -------
    Check

    Notes
    -----
    Expected: the extinction of drops large against the wavelength (Mie's
    ``Q_ext -> 2``), ``alpha = 2 (pi / 4) int D^2 N(D) dD``, integrated
    numerically here from Marshall and Palmer's ``N(D)`` (closed form ``pi N0
    / Lambda^3``: 0.36 /km at 1 mm/h, 2.4 /km at 20 mm/h).  Measured as for
    fog, with ``RainModel(R)`` and ``echo="last"`` so that drops do not hide
    the hard returns.  ``2 alpha R`` is at least 3.6e-3, so float32
    intensities (6e-8) give alpha to ~3e-5 relative; tolerance 2e-4 relative.
    """
    expected = [_mp_extinction_per_m(r, n0_per_m3_mm, lambda_coefficient) for r in rates_mm_h]
    measured, counts = [], []
    for r in rates_mm_h:
        alpha, n = measured_extinction_per_m(RainModel(r))
        measured.append(alpha)
        counts.append(n)
    return make_check(
        id="weather.rain.marshall-palmer", title="Rain extinction from the Marshall-Palmer drop sizes",
        quantity="extinction coefficient applied to hard returns", unit="1/m",
        reference=(f"{_MARSHALL_PALMER}; extinction efficiency Q_ext = 2 of large drops (van de Hulst, Light "
                   "Scattering by Small Particles, 1957, extinction paradox)"),
        expected=expected, measured=measured, tolerance=2e-4, comparison="rel",
        labels=[f"R = {r:g} mm/h" for r in rates_mm_h],
        method=("apply_weather(RainModel(R), echo='last', key from seed 3) on 1000 rays hitting a rho = 0.9 "
                "target at 5-40 m; median of -ln(intensity / rho) / (2 R); expected by scipy quad"),
        tolerance_basis="2e-4 relative: float32 intensities give ~3e-5 on alpha at 2 alpha R >= 3.6e-3",
        detail="hard returns used: " + ", ".join(str(n) for n in counts),
    )
