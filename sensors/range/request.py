"""One frame's request: the one parameter vocabulary of the range sensors' ``simulate``.

Every range family (Velodyne, Ibeo, ToF, structured light) is called the same way::

    simulate(spec, engine, sensor_pose_fn, *, scene=SceneOptics(...), request=FrameRequest(...)) -> frame

``scene`` (:class:`railcert.harness.scene.SceneOptics`) is what the sensor looks
its hits up in, built once per world; ``request`` (:class:`FrameRequest`) is
what changes per frame: its time, its random stream, the part of the scan and
the sensor instance's fixed draws.  :func:`resolve_call` also accepts the
keywords of the earlier per-sensor calls (``reflectivity_by_object=``,
``time_s=``, ``sequences=``, ``steps=`` ...) and turns them into the same two
objects, so callers outside the sensors keep working.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from railcert.harness.scene import SceneError, SceneOptics

from .errors import RangeSensorError

__all__ = ["FrameRequest", "SCENE_KEYWORDS", "resolve_call"]


@dataclass(frozen=True, eq=False)
class FrameRequest:
    """What one ``simulate`` call is asked for (the per-frame inputs of a range sensor).

    Attributes
    ----------
    start_time_s : float
        The frame's time, s: a LiDAR's rotation (scan) start, a depth camera's
        exposure instant.
    rng : numpy.random.Generator or None
        The frame's noise stream (``sensor/<name>/noise@<t>``); each model
        documents its draws.  None where the model draws nothing.
    part : (int, int) or None
        Time slicing (thesis §6.5.2): the scan units ``first <= j < last`` --
        a Velodyne's firing sequences, an Ibeo's mirror steps
        (:mod:`railcert.sensors.range.slicing`).  None: the whole scan.  A depth
        camera's frame has no parts (slice its sequence of frames instead).
    weather : optional
        ``world.weather`` for the LiDARs (:mod:`railcert.sensors.weather`); None: clear air, untouched.
    laser_bias_m : ndarray of shape (L,), optional
        A LiDAR instance's per-laser distance bias (eq. 6.2), drawn once per instance.
    rng_bias : numpy.random.Generator, optional
        A LiDAR instance's bias stream, drawn from when ``laser_bias_m`` is None.
    speckle_map : optional
        A structured-light camera instance's projected pattern (``draw_speckle_map``).
    max_mirror_bounces : int
        Reflections a ray may take at mirrors (thesis §6.3.5).  Default 3.
    """

    start_time_s: float
    rng: np.random.Generator | None = None
    part: tuple[int, int] | None = None
    weather: Any = None
    laser_bias_m: np.ndarray | None = None
    rng_bias: np.random.Generator | None = None
    speckle_map: Any = None
    max_mirror_bounces: int = 3

    def check_supported(self, supported: tuple[str, ...], *, sensor: str,
                        error: type[Exception] = RangeSensorError) -> None:
        """Refuse, naming them, the fields set (not at their default) that ``sensor`` does not model."""
        # every optional field defaults to None (max_mirror_bounces, read by every sensor, aside)
        unsupported = [f.name for f in fields(self) if f.name not in supported + ("start_time_s", "max_mirror_bounces")
                       and getattr(self, f.name) is not None]
        if unsupported:
            raise error(f"FrameRequest.{', '.join(unsupported)}: not modelled by the {sensor}; it reads "
                        f"{', '.join(('start_time_s',) + supported)}")

    def checked_time_s(self, *, error: type[Exception] = RangeSensorError) -> float:
        """``start_time_s`` as a finite float."""
        start = float(self.start_time_s)
        if not math.isfinite(start):
            raise error(f"start_time_s must be finite, got {self.start_time_s!r}")
        return start


#: The keywords of the earlier calls that :func:`resolve_call` puts into the scene.
SCENE_KEYWORDS: tuple[str, ...] = ("reflectivity_by_object", "semantic_class_by_object", "rgb_by_object",
                                   "object_table", "mirror_by_object", "materials", "texcoords")
#: Earlier request keywords and the :class:`FrameRequest` field each one fills.
_REQUEST_FIELD = {"start_time_s": "start_time_s", "time_s": "start_time_s", "rng": "rng", "sequences": "part",
                  "steps": "part", "weather": "weather", "laser_bias_m": "laser_bias_m", "rng_bias": "rng_bias",
                  "speckle_map": "speckle_map", "max_mirror_bounces": "max_mirror_bounces"}


def _scene_of(keywords: Mapping[str, Any], error: type[Exception]) -> SceneOptics:
    if "reflectivity_by_object" not in keywords:
        raise TypeError("simulate() needs scene=SceneOptics(...) (or the keyword reflectivity_by_object=)")
    try:
        return SceneOptics(**{name: keywords[name] for name in SCENE_KEYWORDS if name in keywords
                              and not (name == "object_table" and keywords[name] is None)})
    except SceneError as exc:
        raise error(str(exc)) from None  # the sensor's own error type, as its callers catch it


def resolve_call(scene: SceneOptics | None, request: FrameRequest | None, keywords: Mapping[str, Any], *,
                 accepted: tuple[str, ...], error: type[Exception] = RangeSensorError) -> tuple[SceneOptics, FrameRequest]:
    """The ``(scene, request)`` of one ``simulate`` call: given, or built from the earlier keywords.

    Parameters
    ----------
    scene, request : SceneOptics, FrameRequest, or None
        The call's contract; both given, or neither (then from ``keywords``).
    keywords : mapping
        The earlier keywords of the call (``reflectivity_by_object=``, ``start_time_s=`` / ``time_s=``,
        ``rng=``, ``sequences=`` / ``steps=`` ...).
    accepted : tuple of str
        The earlier keywords this sensor took.
    error : type
        The sensor's error type, for a bad scene table given as keywords.

    Raises
    ------
    TypeError
        Keywords this sensor never took, keywords beside ``scene`` / ``request``, or a missing one.
    """
    unknown = sorted(set(keywords) - set(accepted))
    if unknown:
        raise TypeError(f"simulate() got unexpected keyword argument(s) {unknown}; the call is "
                        f"simulate(spec, engine, sensor_pose_fn, *, scene=SceneOptics(...), request=FrameRequest(...))")
    if scene is not None or request is not None:
        if keywords or scene is None or request is None:
            raise TypeError("simulate(): pass both scene= and request= and nothing else, or only the earlier "
                            f"keywords; got scene={type(scene).__name__}, request={type(request).__name__} and "
                            f"keywords {sorted(keywords)}")
        return scene, request
    time_names = [name for name in ("start_time_s", "time_s") if name in keywords]
    if not time_names or "rng" not in keywords:
        raise TypeError("simulate() needs request=FrameRequest(start_time_s=, rng=, ...) (or the keywords "
                        f"{' / '.join(n for n in ('start_time_s', 'time_s') if n in accepted)}= and rng=)")
    values = {_REQUEST_FIELD[name]: value for name, value in keywords.items() if name in _REQUEST_FIELD}
    return _scene_of(keywords, error), FrameRequest(**values)
