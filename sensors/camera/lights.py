"""The train's headlights and photometric units for the camera renderer (issue 7: night).

Photometric to band radiometric units
-------------------------------------
The renderer works in band radiance, W m^-2 sr^-1 over 400-700 nm, with light
that is spectrally flat within the band (:mod:`railcert.sensors.camera.render`).  For
such light one watt in the band carries

.. math::

    K_{band} = 683.002\\ \\mathrm{lm/W} \\cdot \\frac{\\int_{400}^{700} V(\\lambda)\\,d\\lambda}{300\\ \\mathrm{nm}}
             = 683.002 \\cdot \\frac{106.79}{300} = 243.1\\ \\mathrm{lm/W}

(``K_m = 683.002 lm/W``, BIPM SI brochure 2019, the candela's definition; the
CIE 1931 photopic ``V = ybar`` integrates to 106.79 nm over 400-700 nm and
106.86 nm over 360-830 nm, computed from the CIE table Mitsuba ships).  So a
luminous intensity ``I_v`` (cd) is ``I_v / K_band`` W/sr in the band and a
luminance ``L_v`` (cd/m^2) is ``L_v / K_band`` W m^-2 sr^-1.  Check: daylight's
global luminous efficacy is about 110 lm/W of broadband irradiance (Littlefair,
"The luminous efficacy of daylight: a review", *Lighting Res. Technol.* 17
(1985) 162-182), i.e. 110 / 0.45 = 244 lm per watt in the band with the
renderer's :data:`~railcert.sensors.camera.radiometry.VISIBLE_BAND_FRACTION`: the two
conversions agree.  White LED or halogen headlights are not spectrally flat; the
error of treating them so is that of the renderer's flat-QE assumption.

Headlights (EN 15153-1, TSI LOC&PAS)
------------------------------------
A train shows two white head lamps at the front, at the same height, their
centres 1500-2000 mm above the rail head and at least 1000 mm apart,
symmetric to the track centreline, each with two intensity levels, a dipped
and a full beam (Commission Regulation (EU) No 1302/2014, TSI LOC&PAS,
§4.2.7.1.1, which refers to EN 15153-1:2013 for the colour and the luminous
intensity along the optical axis).  Defaults here:

====================== =================== =============================================
quantity               default             source
====================== =================== =============================================
position (train frame) x 0, y ±0.75, z 1.7 TSI: 1.5-2.0 m above the rail, >= 1.0 m
                                           apart (1.5 m taken); x = 0 is P_zero, set
                                           ``x_m`` to where the front of your train is
dipped beam on axis    12 000 cd           **to be verified** against EN 15153-1:2013
                                           Table 2 (not available here; a value inside
                                           the range recalled for it)
full beam on axis      40 000 cd           **to be verified**, as above
dipped beam aim        1.0 deg down        estimate (axis meets the rail plane ~100 m
                                           ahead)
full beam aim          0 deg               estimate
beam half-widths       dipped 10 x 5 deg,  estimates (half-intensity half-angles,
(horizontal x vertical) full 5 x 3 deg     horizontal x vertical)
====================== =================== =============================================

A lamp is a point source with an elliptical Gaussian beam around its aim,
``I(theta_h, theta_v) = I_0 2^{-((theta_h / h)^2 + (theta_v / v)^2)}`` with
``theta_h = atan2(y, x)`` and ``theta_v = atan2(z, x)`` of the emission
direction in the lamp frame (x along the aim), zero behind the lamp.  The
renderer lights every visible surface point with ``E = I cos(theta_i) / d^2``
(inverse square, Lambert's cosine), a shadow ray per lamp and sample, and the
medium's extinction ``e^{-alpha d}`` on the lamp's leg in fog, rain or snow.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from railcert.harness.errors import RailcertError
from railcert.harness.frames import rotation_rpy

__all__ = [
    "LightError",
    "Headlight",
    "LUMINOUS_EFFICACY_MAX_LM_W",
    "PHOTOPIC_INTEGRAL_400_700_NM",
    "BAND_LUMINOUS_EFFICACY_LM_W",
    "DIPPED_BEAM_CD",
    "FULL_BEAM_CD",
    "HEADLIGHT_HEIGHT_M",
    "HEADLIGHT_SPACING_M",
    "train_headlights",
    "resolve_headlights",
    "candela_to_band_w_sr",
    "luminance_to_band_radiance",
]

#: K_m, lm/W at 540 THz (SI definition of the candela).
LUMINOUS_EFFICACY_MAX_LM_W = 683.002
#: Integral of the CIE 1931 photopic V(lambda) over 400-700 nm, nm (Mitsuba's CIE 1931 table).
PHOTOPIC_INTEGRAL_400_700_NM = 106.79
#: Lumens per watt of band-flat light in the renderer's 400-700 nm band (module docstring): 243.1 lm/W.
BAND_LUMINOUS_EFFICACY_LM_W = LUMINOUS_EFFICACY_MAX_LM_W * PHOTOPIC_INTEGRAL_400_700_NM / 300.0
#: Luminous intensity on the axis of a head lamp, dipped and full beam (cd; to be verified, module docstring).
DIPPED_BEAM_CD = 12_000.0
FULL_BEAM_CD = 40_000.0
#: Head lamp centre height above the rail head and lateral spacing (TSI LOC&PAS §4.2.7.1.1 ranges).
HEADLIGHT_HEIGHT_M = 1.7
HEADLIGHT_SPACING_M = 1.5
_BEAMS = {
    # intensity, pitch down (deg), half-width h, half-width v (deg)
    "dipped": (DIPPED_BEAM_CD, 1.0, 10.0, 5.0),
    "full": (FULL_BEAM_CD, 0.0, 5.0, 3.0),
}


class LightError(RailcertError, ValueError):
    """A headlight option has a wrong value."""


def candela_to_band_w_sr(intensity_cd: npt.ArrayLike) -> np.ndarray:
    """Luminous intensity (cd) to band radiant intensity (W/sr in 400-700 nm): ``I_v / K_band``."""
    return np.asarray(intensity_cd, dtype=np.float64) / BAND_LUMINOUS_EFFICACY_LM_W


def luminance_to_band_radiance(luminance_cd_m2: npt.ArrayLike) -> np.ndarray:
    """Luminance (cd/m^2) to band radiance (W m^-2 sr^-1 in 400-700 nm): ``L_v / K_band``."""
    return np.asarray(luminance_cd_m2, dtype=np.float64) / BAND_LUMINOUS_EFFICACY_LM_W


def _number(name: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or \
            not (math.isfinite(float(value)) and low <= float(value) <= high):
        raise LightError(f"{name}={value!r} must be a number in [{low:g}, {high:g}]")
    return float(value)


@dataclass(frozen=True)
class Headlight:
    """One head lamp: a point source on the train with an elliptical Gaussian beam.

    Attributes
    ----------
    position_m : (float, float, float)
        In the train frame (origin P_zero on the rail plane, x forward, y left, z up).
    intensity_cd : float
        Luminous intensity on the beam axis.
    yaw_deg, pitch_deg : float
        Aim: yaw to the left, pitch *down* (REP 103 ``rotation_rpy``, as a sensor mount).
    half_width_deg, half_height_deg : float
        Half-intensity half-angles of the beam, horizontal and vertical, (0, 90).
    name : str
    """

    position_m: tuple[float, float, float]
    intensity_cd: float
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    half_width_deg: float = 10.0
    half_height_deg: float = 3.0
    name: str = "headlight"

    def __post_init__(self) -> None:
        pos = tuple(float(v) for v in np.asarray(self.position_m, dtype=np.float64).ravel())
        if len(pos) != 3 or not all(math.isfinite(v) for v in pos):
            raise LightError(f"headlight position_m={self.position_m!r} must be 3 finite numbers (train frame, m)")
        object.__setattr__(self, "position_m", pos)
        object.__setattr__(self, "intensity_cd", _number("intensity_cd", self.intensity_cd, 0.0, 1e7))
        object.__setattr__(self, "yaw_deg", _number("yaw_deg", self.yaw_deg, -180.0, 180.0))
        object.__setattr__(self, "pitch_deg", _number("pitch_deg", self.pitch_deg, -90.0, 90.0))
        for name in ("half_width_deg", "half_height_deg"):
            v = _number(name, getattr(self, name), 1e-3, 89.0)
            object.__setattr__(self, name, v)

    @property
    def rotation(self) -> np.ndarray:
        """``R_train_lamp`` (3, 3): the lamp frame's x is the beam axis."""
        return rotation_rpy(0.0, math.radians(self.pitch_deg), math.radians(self.yaw_deg))

    def intensity_towards(self, directions_lamp: npt.ArrayLike) -> np.ndarray:
        """Luminous intensity (cd) towards unit directions given in the *lamp* frame, (N, 3) -> (N,)."""
        q = np.asarray(directions_lamp, dtype=np.float64).reshape(-1, 3)
        th = np.arctan2(q[:, 1], q[:, 0])
        tv = np.arctan2(q[:, 2], q[:, 0])
        h, v = math.radians(self.half_width_deg), math.radians(self.half_height_deg)
        value = self.intensity_cd * np.exp2(-((th / h) ** 2 + (tv / v) ** 2))
        return np.where(q[:, 0] > 0.0, value, 0.0)

    def world_poses(self, train_poses: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Lamp positions (N, 3) and ``R_world_lamp`` (N, 3, 3) for train poses ``T_world_train (N, 4, 4)``."""
        t = np.asarray(train_poses, dtype=np.float64).reshape(-1, 4, 4)
        pos = t[:, :3, :3] @ np.asarray(self.position_m) + t[:, :3, 3]
        return pos, t[:, :3, :3] @ self.rotation


def train_headlights(beam: str = "dipped", *, x_m: float = 0.0, height_m: float = HEADLIGHT_HEIGHT_M,
                     spacing_m: float = HEADLIGHT_SPACING_M, intensity_cd: float | None = None,
                     pitch_deg: float | None = None, half_width_deg: float | None = None,
                     half_height_deg: float | None = None) -> tuple[Headlight, Headlight]:
    """The two head lamps of a train on ``beam`` ``"dipped"`` or ``"full"`` (module docstring for defaults).

    Parameters
    ----------
    beam : {"dipped", "full"}
    x_m, height_m, spacing_m : float, keyword-only
        Longitudinal position in the train frame, height above the rail head, centre-to-centre distance.
    intensity_cd, pitch_deg, half_width_deg, half_height_deg : float or None, keyword-only
        None: the beam's defaults.

    Returns
    -------
    (Headlight, Headlight)
        Left, then right lamp.
    """
    if beam not in _BEAMS:
        raise LightError(f"beam={beam!r}; allowed: {', '.join(_BEAMS)}")
    i0, pitch, hw, hh = _BEAMS[beam]
    i0 = i0 if intensity_cd is None else intensity_cd
    pitch = pitch if pitch_deg is None else pitch_deg
    hw = hw if half_width_deg is None else half_width_deg
    hh = hh if half_height_deg is None else half_height_deg
    x = _number("x_m", x_m, -100.0, 100.0)
    z = _number("height_m", height_m, 0.0, 10.0)
    half = _number("spacing_m", spacing_m, 0.0, 10.0) / 2.0
    return tuple(Headlight((x, side * half, z), i0, 0.0, pitch, hw, hh, name=f"{beam}_{label}")
                 for side, label in ((1.0, "left"), (-1.0, "right")))


def resolve_headlights(headlights: bool | str | Headlight | Sequence[Headlight] | None, *,
                       night: bool) -> tuple[Headlight, ...]:
    """The lamps of the renderer's ``headlights`` option.

    ``None``: the dipped pair when ``night`` (the sun below the horizon), none by
    day; ``True``: the dipped pair; ``False``: none; ``"dipped"`` / ``"full"``:
    that pair; a :class:`Headlight` or a sequence of them: those.
    """
    if headlights is None:
        return train_headlights("dipped") if night else ()
    if isinstance(headlights, (bool, np.bool_)):
        return train_headlights("dipped") if headlights else ()
    if isinstance(headlights, str):
        if headlights not in _BEAMS:
            raise LightError(f"headlights={headlights!r}: allowed None (on at night), true, false, "
                             f"{', '.join(repr(b) for b in _BEAMS)}, a Headlight or a sequence of Headlights")
        return train_headlights(headlights)
    if isinstance(headlights, Headlight):
        return (headlights,)
    if isinstance(headlights, Sequence) and all(isinstance(h, Headlight) for h in headlights):
        return tuple(headlights)
    raise LightError(f"headlights={headlights!r}: allowed None (on at night), true, false, 'dipped', 'full', "
                     "a Headlight or a sequence of Headlights")
