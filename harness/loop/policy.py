"""Decision policies: from detections to the autonomy's commands (target speed, horn, emergency brake).

A policy is a named callable.  At every step of the loop it receives a
:class:`PolicyInput` (the train as the autonomy knows it, the detections
that became available at this step, the case's :class:`PolicyContext`) and
returns a :class:`Decision`.  Register one like a detector
(:mod:`railcert.detectors.api`)::

    from railcert.harness.loop.policy import register_policy

    @register_policy("cautious")
    class Cautious:
        def __init__(self, context): ...
        def __call__(self, inp): return Decision(...)

or from another package through the entry-point group ``railcert.policies``.
A registered *class* is instantiated once per case with the
:class:`PolicyContext` (so it can keep state); a function is called as it is.

The reference policy (``"reference"``, :class:`ReferencePolicy`): cruise at
the case's speed; remember every obstacle reported *in the clearance* at its
track position (capture position + distance); sound the horn while one is
ahead; request the emergency brake when the nearest one ahead is closer than
the stopping distance at the current speed plus the margin
(:func:`railcert.detectors.clearance.stopping_distance_m`, EN 14531-1 mean value, with
the context's reaction time); once requested, keep it (target 0) -- the
control module holds the emergency brake until standstill anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from railcert.detectors.clearance import stopping_distance_m
from railcert.harness.registry import Registry

from .errors import PolicyError

__all__ = [
    "ENTRY_POINT_GROUP", "DEFAULT_POLICY", "RangeDetection", "DetectionEvent", "PolicyContext", "PolicyInput",
    "Decision", "register_policy", "policy_names", "load_policy", "ReferencePolicy",
]

#: Entry-point group through which other packages register policies.
ENTRY_POINT_GROUP = "railcert.policies"
#: The policy a loop uses when none is named (``world.loop.policy`` default).
DEFAULT_POLICY = "reference"


@dataclass(frozen=True)
class RangeDetection:
    """What the harness's ``sense`` callback reports about one object ahead.

    Attributes
    ----------
    distance_m : float
        Along the track, from the train's front to the object (>= 0), at the
        frame's capture time.
    in_clearance : bool
        The detector's verdict: True raises an alarm.
    label : str
    confidence : float
        0..1.
    """

    distance_m: float
    in_clearance: bool = True
    label: str = "obstacle"
    confidence: float = 1.0

    def __post_init__(self):
        if not (isinstance(self.distance_m, (int, float)) and math.isfinite(self.distance_m) and self.distance_m >= 0):
            raise PolicyError(f"RangeDetection.distance_m={self.distance_m!r}: must be a finite distance >= 0 in metres")
        if not 0.0 <= float(self.confidence) <= 1.0:
            raise PolicyError(f"RangeDetection.confidence={self.confidence!r}: must be in [0, 1]")


@dataclass(frozen=True)
class DetectionEvent:
    """A detection as it reaches the policy: after the detector's latency.

    Attributes
    ----------
    detection : RangeDetection
    capture_time_s : float
        When the sensor frame was taken.
    capture_position_m : float
        The train front's position then.
    available_time_s : float
        When the policy receives it (``capture + latency``, on the step grid).
    """

    detection: RangeDetection
    capture_time_s: float
    capture_position_m: float
    available_time_s: float

    @property
    def obstacle_s_m(self) -> float:
        """Where the object is along the track (capture position + distance)."""
        return self.capture_position_m + self.detection.distance_m


@dataclass(frozen=True)
class PolicyContext:
    """What a policy knows about the case.

    Attributes
    ----------
    brake : railcert.detectors.clearance.BrakeModel
        The brake the autonomy can rely on (for stopping distances).
    cruise_speed_mps : float
        Speed to drive at when nothing is in the way.
    margin_m : float
        Distance to keep to an obstacle beyond the stopping distance.
    reaction_time_s : float
        Time from the decision to the brake command at the vehicle (bus, control module).
    gradient : float
        Rise over run for stopping distances.
    options : dict
        Policy-specific settings.
    """

    brake: Any
    cruise_speed_mps: float
    margin_m: float = 0.0
    reaction_time_s: float = 0.0
    gradient: float = 0.0
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PolicyInput:
    """One step's input to a policy.

    Attributes
    ----------
    time_s : float
    position_m : float
        The train front's position (the autonomy's localisation).
    speed_mps : float
        The speed the control module reports (TPDO1), or the true speed before the first report.
    new_events : tuple of DetectionEvent
        Detections that became available at this step.
    context : PolicyContext
    """

    time_s: float
    position_m: float
    speed_mps: float
    new_events: tuple
    context: PolicyContext


@dataclass(frozen=True)
class Decision:
    """The autonomy's commands for this step.

    Attributes
    ----------
    target_speed_mps : float
    emergency_brake : bool
    horn : bool
    reason : str
    obstacle_s_m : float or None
        The obstacle the decision reacts to (to tell true from false alarms).
    """

    target_speed_mps: float
    emergency_brake: bool = False
    horn: bool = False
    reason: str = ""
    obstacle_s_m: float | None = None

    def __post_init__(self):
        if not (isinstance(self.target_speed_mps, (int, float)) and math.isfinite(self.target_speed_mps)
                and self.target_speed_mps >= 0):
            raise PolicyError(f"Decision.target_speed_mps={self.target_speed_mps!r}: must be finite and >= 0 (m/s)")


#: Every policy: the built-in ``reference`` is an entry point of railcert's own ``pyproject.toml``
#: (``railcert.policies``), like any third-party one; ``register_policy`` adds more in code.
POLICIES: Registry[Callable] = Registry("policy", ENTRY_POINT_GROUP, error=PolicyError)


def register_policy(name: str, policy: Callable | None = None) -> Callable:
    """Register ``policy`` under ``name`` (usable as a decorator).

    Raises
    ------
    PolicyError
        ``name`` is taken by a different policy.
    """
    return POLICIES.register(name, policy)


def policy_names() -> list[str]:
    """Registered and installed policy names, sorted."""
    return list(POLICIES.names())


def load_policy(name: str, context: PolicyContext) -> Callable:
    """The policy callable for one case.

    Parameters
    ----------
    name : str
    context : PolicyContext
        Passed to a registered class's constructor.

    Returns
    -------
    callable
        ``f(PolicyInput) -> Decision``.

    Raises
    ------
    PolicyError
        Unknown name (the message lists the known ones) or a broken entry point.
    """
    obj = POLICIES.get(name)
    if isinstance(obj, type):
        return obj(context)
    return obj


class ReferencePolicy:
    """Brake when an obstacle in the clearance is closer than the stopping distance plus the margin.

    Parameters
    ----------
    context : PolicyContext
    """

    def __init__(self, context: PolicyContext):
        if context.brake is None:
            raise PolicyError("reference policy: PolicyContext.brake is None; it needs the train's brake model "
                              "(world.train.brake) for stopping distances")
        self.context = context
        self.obstacles: list[float] = []
        self.braking_for: float | None = None

    def stopping_distance_m(self, speed_mps: float) -> float:
        """EN 14531-1 stopping distance at ``speed_mps`` with the context's reaction time."""
        c = self.context
        return float(stopping_distance_m(speed_mps, c.brake, reaction_time_s=c.reaction_time_s, gradient=c.gradient))

    def __call__(self, inp: PolicyInput) -> Decision:
        c = self.context
        for event in inp.new_events:
            if event.detection.in_clearance:
                self.obstacles.append(event.obstacle_s_m)
        self.obstacles = [s for s in self.obstacles if s > inp.position_m]
        if self.braking_for is not None:
            return Decision(0.0, True, True, f"emergency brake for the obstacle at s = {self.braking_for:.2f} m",
                            self.braking_for)
        if not self.obstacles:
            return Decision(c.cruise_speed_mps, False, False, "clear")
        nearest = min(self.obstacles)
        remaining = nearest - inp.position_m
        needed = self.stopping_distance_m(inp.speed_mps) + c.margin_m
        if remaining < needed:
            self.braking_for = nearest
            return Decision(0.0, True, True, f"obstacle {remaining:.2f} m ahead < stopping distance + margin "
                                             f"{needed:.2f} m: emergency brake", nearest)
        return Decision(c.cruise_speed_mps, False, True, f"obstacle {remaining:.2f} m ahead, stopping distance + "
                                                         f"margin {needed:.2f} m: horn", nearest)
