"""The error every range-sensor step raises unless the sensor names its own (a subclass)."""

from __future__ import annotations

from railcert.harness.errors import RailcertError

__all__ = ["RangeSensorError"]


class RangeSensorError(RailcertError, ValueError):
    """A bad range-sensor input (spec, scene, request, poses); the message names the value and the rule."""
