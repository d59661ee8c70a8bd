"""Field types and helpers every part of the world schema shares."""

from __future__ import annotations

from typing import Any

from railcert.harness.scenario.schema import Str

__all__ = ["NAME", "KMH", "default_of"]

#: km/h -> m/s.
KMH = 1.0 / 3.6

#: Names of sensors and objects: they become column names, file names and CLI arguments.
NAME = Str(pattern=r"[A-Za-z][A-Za-z0-9_]{0,63}",
           rule="must start with a letter and contain only letters, digits and '_' (at most 64 characters)")


def default_of(spec_class: type, name: str) -> Any:
    """The default of ``spec_class.name``: a default a file may leave out is defined once, on the dataclass of
    :mod:`railcert.harness.scenario.model` that the key builds, and the schema takes it from there."""
    return spec_class.__dataclass_fields__[name].default
