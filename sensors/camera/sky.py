"""Sun and sky: solar position, clear/overcast irradiance, sky radiance, air and sky temperature.

One frozen :class:`SunSky` describes the daylight of a frame.  Build it with
:func:`sun_sky` from the time, date, place and cloud cover; the renderer
(:mod:`railcert.sensors.camera.render`) reads the sun direction, the direct-normal and
diffuse irradiance and the sky's radiance distribution, the thermal model
(:mod:`railcert.sensors.camera.radiometry`) reads the air and sky temperatures.

Defaults
--------
Linz, Upper Austria (48.3069 N, 14.2858 E; the thesis's train ran on Austrian
lines), 21 June 2012 (day 173; the thesis's year), 10:00 Central European
Time (``utc_offset_h = 1``; 11:00 CEST), clear sky, air at 288.15 K (15 °C, ISO
2533 standard atmosphere, as :data:`railcert.harness.world.materials.AMBIENT_TEMPERATURE_K`),
2 m/s wind, and the world's +x axis pointing north (``world_x_bearing_deg = 0``;
world +y, to the left, is then west).

Solar position
--------------
The NOAA Solar Calculator's equations (NOAA Global Monitoring Laboratory,
"General Solar Position Calculations" and the ``NOAA_Solar_Calculations_day``
spreadsheet, after Meeus, *Astronomical Algorithms*, 1991): Julian century,
geometric mean longitude and anomaly, eccentricity, equation of centre,
apparent longitude, corrected obliquity, declination, equation of time, true
solar time, hour angle, zenith, azimuth, and NOAA's piecewise atmospheric
refraction correction.  Stated accuracy about 1 arc minute for 1800-2100; the
tests check it against the NREL SPA worked example (Reda & Andreas 2004,
NREL/TP-560-34302, Table A5.1: 17 Oct 2003 12:30:30 UTC-7, 39.742476 N,
105.1786 W: topocentric zenith 50.11162 deg, azimuth 194.34024 deg).  Time is
treated as UT (ΔT ignored: 67 s shift the sun's ecliptic longitude by 0.0008 deg).

Irradiance (Kasten & Czeplak 1980)
----------------------------------
Kasten, F., Czeplak, G. (1980), "Solar and terrestrial radiation dependent on
the amount and type of cloud", *Solar Energy* 24, 177-189, fitted to ten years
of Hamburg data (a central European climate):

* clear-sky global horizontal irradiance ``G0 = 910 sin(h) - 30`` W/m^2 (``h``
  the refracted solar elevation; 0 when negative);
* with cloud cover ``N`` (fraction of the sky, 0..1; K&C use oktas / 8):
  ``G = G0 (1 - 0.75 N^3.4)``;
* diffuse fraction ``D / G = 0.3 + 0.7 N^2``;
* the direct part ``B = G - D`` on the horizontal, ``DNI = B / sin(h)``.

These are broadband (0.3-3 µm) short-wave irradiances; the visible-band share
is applied by the camera (:data:`railcert.sensors.camera.radiometry.VISIBLE_BAND_FRACTION`).

Sky radiance distribution (CIE S 011/E:2003)
--------------------------------------------
The CIE general standard sky (ISO 15469:2004 / CIE S 011/E:2003; parameters as
tabulated by Darula & Kittler 2002): relative radiance of a sky element at
zenith angle ``Z`` and angular distance ``chi`` from the sun

.. math::

    \\frac{L}{L_z} = \\frac{f(\\chi) \\varphi(Z)}{f(Z_s) \\varphi(0)}, \\quad
    \\varphi(Z) = 1 + a \\exp(b / \\cos Z), \\quad
    f(\\chi) = 1 + c (e^{d \\chi} - e^{d \\pi / 2}) + e \\cos^2 \\chi

with type 12 "CIE standard clear sky, low illuminance turbidity" (``a = -1, b
= -0.32, c = 10, d = -3, e = 0.45``) for a clear sky and type 1 "CIE standard
overcast sky, steep gradation" (``a = 4, b = -0.7, c = 0, d = -1, e = 0``) for
an overcast one.  For partial cover the two distributions, each normalised to
unit horizontal irradiance, are blended with weights ``1 - N`` and ``N``.  The
blend is scaled so that it integrates (``∫ L cos Z dω``, numerically on a
180 x 360 grid) to the diffuse irradiance ``D``: the sky radiance is therefore
radiometrically consistent with the irradiance model.  The CIE distribution
is a *luminance* distribution; using it for the band radiance assumes a
spectrally flat sky (stated simplification).

Below the horizon the world's ground stops at its section edge; directions
that leave the world downwards see :attr:`SunSky.far_ground_radiance`, a
Lambertian far ground of albedo :data:`FAR_GROUND_ALBEDO` lit by ``G``.

Air and sky temperature (thermal cameras)
-----------------------------------------
Clear-sky long-wave emission after Swinbank (1963), "Long-wave radiation from
clear skies", *Q. J. R. Meteorol. Soc.* 89, 339-348: ``L_down = 5.31e-13
T_air^6`` W/m^2, i.e. an emissivity ``eps_clear = 5.31e-13 T_air^2 / sigma``;
clouds raise it with Bolz's (1949) correction ``eps = eps_clear (1 + 0.22 N^2)``
(capped at 1).  The effective sky temperature is ``T_sky = eps^(1/4) T_air``.

Night
-----
With the sun below the horizon (:attr:`SunSky.is_night`) Kasten & Czeplak give no
daylight; the sky then has a uniform luminance
:attr:`SunSky.night_sky_luminance_cd_m2`, by default the natural (unpolluted,
moonless) night-sky brightness of Falchi et al., "The new world atlas of
artificial night sky brightness", *Science Advances* 2 (2016) e1600377:
174 µcd/m^2 (22.0 mag/arcsec^2 in V).  Light pollution raises it (in Falchi et
al.'s atlas, sites near a town reach several times the natural value) and the
moon more (not modelled): set it per frame.  Twilight (sun 0-18 deg below the
horizon) is not modelled: the sky is at its night value as soon as the sun
sets (stated simplification).  The camera converts luminance to its band
radiance with :data:`railcert.sensors.camera.lights.BAND_LUMINOUS_EFFICACY_LM_W`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from railcert.harness.errors import RailcertError

__all__ = [
    "SkyError",
    "SolarPosition",
    "SunSky",
    "solar_position",
    "julian_day",
    "sun_sky",
    "cie_relative_radiance",
    "CIE_CLEAR_SKY",
    "CIE_OVERCAST_SKY",
    "DEFAULT_LATITUDE_DEG",
    "DEFAULT_LONGITUDE_DEG",
    "DEFAULT_DAY_OF_YEAR",
    "DEFAULT_TIME_OF_DAY_H",
    "DEFAULT_UTC_OFFSET_H",
    "DEFAULT_YEAR",
    "FAR_GROUND_ALBEDO",
    "STEFAN_BOLTZMANN",
    "NIGHT_SKY_LUMINANCE_CD_M2",
]

#: Linz, Upper Austria (Hauptplatz), WGS 84.
DEFAULT_LATITUDE_DEG = 48.3069
DEFAULT_LONGITUDE_DEG = 14.2858
#: 21 June 2012 (a leap year: 31 + 29 + 31 + 30 + 31 + 21 = 173), the summer solstice.
DEFAULT_DAY_OF_YEAR = 173
#: 10:00 local clock time.
DEFAULT_TIME_OF_DAY_H = 10.0
#: Central European Time (UTC+1).
DEFAULT_UTC_OFFSET_H = 1.0
#: The thesis's year (Gschwandtner 2012).
DEFAULT_YEAR = 2012
#: ISO 2533 standard atmosphere at sea level, 15 °C (as railcert.harness.world.materials.AMBIENT_TEMPERATURE_K).
DEFAULT_AIR_TEMPERATURE_K = 288.15
#: Wind speed for the convective heat-transfer coefficient (a light breeze, Beaufort 2; estimate).
DEFAULT_WIND_SPEED_M_S = 2.0
#: Albedo of the ground beyond the built world (grass / soil, 0.15-0.25 in Oke, *Boundary Layer
#: Climates*, 1987, Table 1.1; 0.2 taken).
FAR_GROUND_ALBEDO = 0.2
#: Stefan-Boltzmann constant, W m^-2 K^-4 (CODATA 2018, exact from h, c, k).
STEFAN_BOLTZMANN = 5.670374419e-8

#: Natural moonless night-sky luminance, cd/m^2 (Falchi et al. 2016: 174 µcd/m^2, 22.0 mag/arcsec^2).
NIGHT_SKY_LUMINANCE_CD_M2 = 174e-6

#: CIE standard sky type 12 (clear, low turbidity): gradation (a, b), indicatrix (c, d, e).
CIE_CLEAR_SKY = (-1.0, -0.32, 10.0, -3.0, 0.45)
#: CIE standard sky type 1 (overcast, steep gradation towards the zenith).
CIE_OVERCAST_SKY = (4.0, -0.70, 0.0, -1.0, 0.0)

#: Kasten & Czeplak (1980) clear-sky global irradiance G0 = A sin(h) - B, W/m^2.
_KC_A, _KC_B = 910.0, 30.0
_SKY_GRID = (180, 360)  # zenith x azimuth cells for the normalisation integral


class SkyError(RailcertError, ValueError):
    """A sun/sky option has a wrong type or is out of range."""


def _number(name, value, low, high, unit=""):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SkyError(f"{name}={value!r} must be a number in [{low:g}, {high:g}]{unit}")
    v = float(value)
    if not (math.isfinite(v) and low <= v <= high):
        raise SkyError(f"{name}={value!r} is out of range; allowed [{low:g}, {high:g}]{unit}")
    return v


# --- solar position (NOAA) -------------------------------------------------------------------

@dataclass(frozen=True)
class SolarPosition:
    """Where the sun is.

    Attributes
    ----------
    zenith_deg : float
        Apparent (refracted) zenith angle.
    azimuth_deg : float
        Clockwise from true north, 0..360.
    elevation_deg : float
        ``90 - zenith_deg``.
    declination_deg, equation_of_time_min, hour_angle_deg : float
        Intermediate NOAA quantities (for checks).
    """

    zenith_deg: float
    azimuth_deg: float
    elevation_deg: float
    declination_deg: float
    equation_of_time_min: float
    hour_angle_deg: float

    def direction_enu(self) -> np.ndarray:
        """Unit vector towards the sun, (east, north, up), ndarray of shape (3,)."""
        z, a = math.radians(self.zenith_deg), math.radians(self.azimuth_deg)
        return np.array([math.sin(z) * math.sin(a), math.sin(z) * math.cos(a), math.cos(z)])


def julian_day(year: int, day_of_year: float, hours_utc: float) -> float:
    """Julian day of ``hours_utc`` on day ``day_of_year`` (1 = 1 January) of the Gregorian ``year``."""
    y = int(year) - 1
    jd_jan1 = 1721425.5 + 365 * y + y // 4 - y // 100 + y // 400
    return jd_jan1 + (float(day_of_year) - 1.0) + float(hours_utc) / 24.0


def _refraction_deg(elevation_deg: float) -> float:
    """NOAA's approximate atmospheric refraction correction (degrees) at geometric elevation ``e``."""
    e = elevation_deg
    if e > 85.0:
        return 0.0
    t = math.tan(math.radians(e))
    if e > 5.0:
        arcsec = 58.1 / t - 0.07 / t ** 3 + 0.000086 / t ** 5
    elif e > -0.575:
        arcsec = 1735.0 + e * (-518.2 + e * (103.4 + e * (-12.79 + e * 0.711)))
    else:
        arcsec = -20.772 / t
    return arcsec / 3600.0


def solar_position(*, day_of_year: float = DEFAULT_DAY_OF_YEAR, time_of_day_h: float = DEFAULT_TIME_OF_DAY_H,
                   latitude_deg: float = DEFAULT_LATITUDE_DEG, longitude_deg: float = DEFAULT_LONGITUDE_DEG,
                   utc_offset_h: float = DEFAULT_UTC_OFFSET_H, year: int = DEFAULT_YEAR,
                   refraction: bool = True) -> SolarPosition:
    """Solar zenith and azimuth by the NOAA Solar Calculator's equations (module docstring).

    Parameters
    ----------
    day_of_year : float, keyword-only
        1 = 1 January, up to 366.
    time_of_day_h : float, keyword-only
        Local clock time in hours, 0..24 (may carry seconds as a fraction).
    latitude_deg, longitude_deg : float, keyword-only
        WGS 84; north and east positive.
    utc_offset_h : float, keyword-only
        Local clock minus UTC (Austria: 1 in winter, 2 in summer).
    year : int, keyword-only
        Gregorian year (fixes the Julian day).
    refraction : bool, keyword-only
        Apply NOAA's refraction correction to the zenith angle.

    Returns
    -------
    SolarPosition
    """
    doy = _number("day_of_year", day_of_year, 1.0, 366.999)
    hour = _number("time_of_day_h", time_of_day_h, 0.0, 24.0, " h")
    lat = _number("latitude_deg", latitude_deg, -90.0, 90.0, " deg")
    lon = _number("longitude_deg", longitude_deg, -180.0, 180.0, " deg")
    tz = _number("utc_offset_h", utc_offset_h, -14.0, 14.0, " h")
    if isinstance(year, bool) or not isinstance(year, (int, np.integer)) or not 1800 <= year <= 2200:
        raise SkyError(f"year={year!r} must be an integer in [1800, 2200] (the NOAA equations' range)")
    jd = julian_day(int(year), doy, hour - tz)
    jc = (jd - 2451545.0) / 36525.0
    rad = math.radians
    l0 = (280.46646 + jc * (36000.76983 + jc * 0.0003032)) % 360.0
    m = 357.52911 + jc * (35999.05029 - 0.0001537 * jc)
    ecc = 0.016708634 - jc * (0.000042037 + 0.0000001267 * jc)
    centre = (math.sin(rad(m)) * (1.914602 - jc * (0.004817 + 0.000014 * jc))
              + math.sin(rad(2 * m)) * (0.019993 - 0.000101 * jc) + math.sin(rad(3 * m)) * 0.000289)
    true_long = l0 + centre
    omega = 125.04 - 1934.136 * jc
    app_long = true_long - 0.00569 - 0.00478 * math.sin(rad(omega))
    obliq0 = 23.0 + (26.0 + (21.448 - jc * (46.815 + jc * (0.00059 - jc * 0.001813))) / 60.0) / 60.0
    obliq = obliq0 + 0.00256 * math.cos(rad(omega))
    decl = math.degrees(math.asin(math.sin(rad(obliq)) * math.sin(rad(app_long))))
    y = math.tan(rad(obliq / 2.0)) ** 2
    eot = 4.0 * math.degrees(y * math.sin(2 * rad(l0)) - 2 * ecc * math.sin(rad(m))
                             + 4 * ecc * y * math.sin(rad(m)) * math.cos(2 * rad(l0))
                             - 0.5 * y * y * math.sin(4 * rad(l0)) - 1.25 * ecc * ecc * math.sin(2 * rad(m)))
    true_solar_min = (hour * 60.0 + eot + 4.0 * lon - 60.0 * tz) % 1440.0
    hour_angle = true_solar_min / 4.0 + 180.0 if true_solar_min < 0 else true_solar_min / 4.0 - 180.0
    cos_zen = (math.sin(rad(lat)) * math.sin(rad(decl))
               + math.cos(rad(lat)) * math.cos(rad(decl)) * math.cos(rad(hour_angle)))
    zenith = math.degrees(math.acos(max(-1.0, min(1.0, cos_zen))))
    sin_zen = math.sin(rad(zenith))
    if abs(math.cos(rad(lat)) * sin_zen) < 1e-12:  # at a pole or the sun in the zenith
        azimuth = 180.0 if lat > 0 else 0.0
    else:
        c = ((math.sin(rad(lat)) * math.cos(rad(zenith))) - math.sin(rad(decl))) / (math.cos(rad(lat)) * sin_zen)
        a = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        azimuth = (a + 180.0) % 360.0 if hour_angle > 0 else (540.0 - a) % 360.0
    if refraction:
        zenith -= _refraction_deg(90.0 - zenith)
    return SolarPosition(zenith_deg=zenith, azimuth_deg=azimuth, elevation_deg=90.0 - zenith,
                         declination_deg=decl, equation_of_time_min=eot, hour_angle_deg=hour_angle)


# --- sky radiance ----------------------------------------------------------------------------

def cie_relative_radiance(cos_zenith: npt.ArrayLike, cos_sun_angle: npt.ArrayLike,
                          params: tuple[float, float, float, float, float]) -> np.ndarray:
    """``f(chi) phi(Z)`` of the CIE general sky (module docstring), unnormalised.

    Parameters
    ----------
    cos_zenith : array_like
        ``cos Z`` of the sky elements (> 0 above the horizon).
    cos_sun_angle : array_like
        ``cos chi``, the cosine of the angle between the element and the sun.
    params : (a, b, c, d, e)
        Gradation and indicatrix parameters (:data:`CIE_CLEAR_SKY`, :data:`CIE_OVERCAST_SKY`).

    Returns
    -------
    ndarray
        ``(1 + a exp(b / cos Z)) (1 + c (exp(d chi) - exp(d pi / 2)) + e cos^2 chi)``; 0 below the horizon.
    """
    a, b, c, d, e = params
    cz = np.asarray(cos_zenith, dtype=np.float64)
    cc = np.clip(np.asarray(cos_sun_angle, dtype=np.float64), -1.0, 1.0)
    chi = np.arccos(cc)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        grad = np.where(cz > 0.0, 1.0 + a * np.exp(b / np.maximum(cz, 1e-9)), 0.0)
    indicatrix = 1.0 + c * (np.exp(d * chi) - math.exp(d * math.pi / 2.0)) + e * cc * cc
    return grad * indicatrix


def _horizontal_integral(params, sun_enu: np.ndarray) -> float:
    """``∫ f phi cos Z dω`` over the upper hemisphere (midpoint rule on a zenith x azimuth grid)."""
    nz, na = _SKY_GRID
    z = (np.arange(nz) + 0.5) * (math.pi / 2.0) / nz
    a = (np.arange(na) + 0.5) * (2.0 * math.pi) / na
    zz, aa = np.meshgrid(z, a, indexing="ij")
    d = np.stack([np.sin(zz) * np.sin(aa), np.sin(zz) * np.cos(aa), np.cos(zz)], axis=-1)
    rel = cie_relative_radiance(d[..., 2], d @ sun_enu, params)
    d_omega = np.sin(zz) * (math.pi / 2.0 / nz) * (2.0 * math.pi / na)
    return float(np.sum(rel * np.cos(zz) * d_omega))


@dataclass(frozen=True)
class SunSky:
    """Daylight and sky temperatures of one frame (module docstring for every model).

    Build with :func:`sun_sky`.

    Attributes
    ----------
    position : SolarPosition
    cloud_fraction : float
        ``N`` in 0..1.
    global_horizontal_w_m2, diffuse_horizontal_w_m2, direct_normal_w_m2 : float
        Broadband short-wave irradiances (Kasten & Czeplak 1980).
    air_temperature_k : float
    wind_speed_m_s : float
    world_x_bearing_deg : float
        Compass bearing of the world's +x axis (0 = north, 90 = east).
    night_sky_luminance_cd_m2 : float
        Uniform sky luminance when the sun is below the horizon (module docstring).
    """

    position: SolarPosition
    cloud_fraction: float
    global_horizontal_w_m2: float
    diffuse_horizontal_w_m2: float
    direct_normal_w_m2: float
    air_temperature_k: float = DEFAULT_AIR_TEMPERATURE_K
    wind_speed_m_s: float = DEFAULT_WIND_SPEED_M_S
    world_x_bearing_deg: float = 0.0
    night_sky_luminance_cd_m2: float = NIGHT_SKY_LUMINANCE_CD_M2

    # --- geometry ---------------------------------------------------------------------------

    @property
    def enu_to_world(self) -> np.ndarray:
        """Rotation (3, 3) taking (east, north, up) vectors into the world frame (z up)."""
        b = math.radians(self.world_x_bearing_deg)
        x_axis = np.array([math.sin(b), math.cos(b), 0.0])      # world +x in ENU
        y_axis = np.array([-math.cos(b), math.sin(b), 0.0])     # world +y: 90 deg left of +x
        return np.stack([x_axis, y_axis, [0.0, 0.0, 1.0]])

    @property
    def sun_direction_world(self) -> np.ndarray:
        """Unit vector towards the sun in the world frame, ndarray of shape (3,)."""
        return self.enu_to_world @ self.position.direction_enu()

    @property
    def sun_up(self) -> bool:
        return self.position.elevation_deg > 0.0

    @property
    def is_night(self) -> bool:
        """The sun is below the horizon: the night sky applies and the train's headlights are on by default."""
        return not self.sun_up

    # --- sky radiance --------------------------------------------------------------------------

    @cached_property
    def _weights(self) -> tuple[float, float]:
        """Scale factors turning the unnormalised clear / overcast CIE functions into W m^-2 sr^-1."""
        if self.diffuse_horizontal_w_m2 <= 0.0:
            return 0.0, 0.0
        sun = self.position.direction_enu()
        n = self.cloud_fraction
        clear = (1.0 - n) / _horizontal_integral(CIE_CLEAR_SKY, sun) if n < 1.0 else 0.0
        overcast = n / _horizontal_integral(CIE_OVERCAST_SKY, sun) if n > 0.0 else 0.0
        return clear * self.diffuse_horizontal_w_m2, overcast * self.diffuse_horizontal_w_m2

    @property
    def sky_weights(self) -> tuple[float, float]:
        """``(w_clear, w_overcast)``: ``L = w_clear F_12 + w_overcast F_1`` (F: :func:`cie_relative_radiance`)."""
        return self._weights

    def sky_radiance_world(self, directions: npt.ArrayLike) -> np.ndarray:
        """Broadband short-wave sky radiance (W m^-2 sr^-1) towards world ``directions (N, 3)``.

        Directions below the horizon get :attr:`far_ground_radiance`.  The
        direct sun is *not* included (it is the separate directional source).
        """
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        sun = self.sun_direction_world
        cz, cc = d[:, 2], d @ sun
        w_clear, w_over = self._weights
        sky = w_clear * cie_relative_radiance(cz, cc, CIE_CLEAR_SKY) + \
            w_over * cie_relative_radiance(cz, cc, CIE_OVERCAST_SKY)
        return np.where(cz > 0.0, sky, self.far_ground_radiance)

    @property
    def far_ground_radiance(self) -> float:
        """Radiance of the Lambertian far ground below the horizon, ``albedo G / pi`` (W m^-2 sr^-1)."""
        return FAR_GROUND_ALBEDO * self.global_horizontal_w_m2 / math.pi

    # --- temperatures ------------------------------------------------------------------------

    @property
    def sky_emissivity(self) -> float:
        """Swinbank (1963) clear-sky emissivity with Bolz's cloud correction, capped at 1."""
        t = self.air_temperature_k
        clear = 5.31e-13 * t ** 2 / STEFAN_BOLTZMANN
        return min(1.0, clear * (1.0 + 0.22 * self.cloud_fraction ** 2))

    @property
    def sky_temperature_k(self) -> float:
        """Effective sky temperature ``eps^(1/4) T_air`` (module docstring)."""
        return self.sky_emissivity ** 0.25 * self.air_temperature_k


def sun_sky(*, time_of_day_h: float = DEFAULT_TIME_OF_DAY_H, day_of_year: float = DEFAULT_DAY_OF_YEAR,
            latitude_deg: float = DEFAULT_LATITUDE_DEG, longitude_deg: float = DEFAULT_LONGITUDE_DEG,
            utc_offset_h: float = DEFAULT_UTC_OFFSET_H, year: int = DEFAULT_YEAR,
            overcast: bool | float = False, air_temperature_k: float = DEFAULT_AIR_TEMPERATURE_K,
            wind_speed_m_s: float = DEFAULT_WIND_SPEED_M_S, world_x_bearing_deg: float = 0.0,
            night_sky_luminance_cd_m2: float = NIGHT_SKY_LUMINANCE_CD_M2) -> SunSky:
    """Sun position, irradiance and sky of a moment and place (module docstring).

    Parameters
    ----------
    time_of_day_h, day_of_year, latitude_deg, longitude_deg, utc_offset_h, year : keyword-only
        As :func:`solar_position`; defaults: Linz, 10:00 CET, 21 June 2012 (day 173).
    overcast : bool or float, keyword-only
        Cloud cover: False (0, clear), True (1, overcast) or a fraction in [0, 1].
    air_temperature_k : float, keyword-only
        Air temperature near the ground, 200-340 K.
    wind_speed_m_s : float, keyword-only
        For the convective cooling of sun-lit surfaces (thermal cameras), 0-40 m/s.
    world_x_bearing_deg : float, keyword-only
        Compass bearing of the world's +x axis (0 = north, 90 = east).
    night_sky_luminance_cd_m2 : float, keyword-only
        Sky luminance after sunset, 0-10 cd/m^2 (default: the natural night sky, module docstring).

    Returns
    -------
    SunSky

    Raises
    ------
    SkyError
        A value out of range; the message names it and the allowed range.
    """
    if isinstance(overcast, (bool, np.bool_)):
        cloud = 1.0 if overcast else 0.0
    else:
        cloud = _number("overcast", overcast, 0.0, 1.0, " (cloud fraction; or true/false)")
    air = _number("air_temperature_k", air_temperature_k, 200.0, 340.0, " K")
    wind = _number("wind_speed_m_s", wind_speed_m_s, 0.0, 40.0, " m/s")
    bearing = _number("world_x_bearing_deg", world_x_bearing_deg, -360.0, 360.0, " deg")
    night = _number("night_sky_luminance_cd_m2", night_sky_luminance_cd_m2, 0.0, 10.0, " cd/m^2")
    pos = solar_position(day_of_year=day_of_year, time_of_day_h=time_of_day_h, latitude_deg=latitude_deg,
                         longitude_deg=longitude_deg, utc_offset_h=utc_offset_h, year=year)
    sin_h = math.sin(math.radians(pos.elevation_deg))
    g0 = max(0.0, _KC_A * sin_h - _KC_B)
    g = g0 * (1.0 - 0.75 * cloud ** 3.4)
    d = g * (0.3 + 0.7 * cloud ** 2)
    b = max(0.0, g - d)
    dni = b / sin_h if sin_h > 0.01 else 0.0
    return SunSky(position=pos, cloud_fraction=cloud, global_horizontal_w_m2=g, diffuse_horizontal_w_m2=d,
                  direct_normal_w_m2=dni, air_temperature_k=air, wind_speed_m_s=wind,
                  world_x_bearing_deg=bearing % 360.0, night_sky_luminance_cd_m2=night)
