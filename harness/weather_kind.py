"""Weather kinds as descriptors on the one plug-in registry: what the scenario language knows of a kind.

A :class:`WeatherKind` is the schema-facing part of one kind of ``world.weather``:
its name (the value of ``kind``), the schema fragment of its own fields
(:class:`~railcert.harness.scenario.schema.Field` records) with their record
validators, and the ``"module:object"`` reference of its simulation part --
the :class:`railcert.sensors.weather.WeatherPhysics` that says what the kind
does to the rays of a LiDAR.  The scenario schema
(:mod:`railcert.harness.scenario.weather_schema`), the catalog's
``WEATHER_KINDS`` and the results' ``weather_kind`` categories are derived
from the registered descriptors.

A descriptor is loaded whenever a scenario file names its kind (``railcert
validate`` too, and every world without ``weather`` names ``clear``), so its
module imports only what the schema needs; the simulation part is imported on
first use (:meth:`WeatherKind.physics`).  railcert's own ``clear``, ``fog``,
``rain`` and ``snow`` are entry points of the group ``railcert.weather_kinds``
in its ``pyproject.toml`` (:mod:`railcert.sensors.weather_schema`); a
third-party distribution adds a kind the same way (docs/ARCHITECTURE.md,
"Recipe: add a weather kind").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

from railcert.harness.registry import Registry, RegistryError
from railcert.harness.sensor_model import DeferredFunction

if TYPE_CHECKING:  # annotations only: the scenario package imports this module while it loads
    from railcert.harness.scenario.schema import Field
    from railcert.harness.scenario.validators import Validator

__all__ = ["WeatherKind", "WEATHER_KINDS", "find_weather_kind", "weather_kind_names", "TAG"]

#: The key of ``world.weather`` that names its kind.
TAG = "kind"


@dataclass(frozen=True)
class WeatherKind:
    """One kind of ``world.weather``: its name, its schema fragment and where its simulation lives.

    Attributes
    ----------
    name : str
        The value of ``world.weather.kind`` (and the ``kind`` of the kind's models).
    simulation : str or object
        The kind's LiDAR physics, a :class:`railcert.sensors.weather.WeatherPhysics`: given as a
        ``"module:object"`` reference (``"railcert.sensors.weather.fog:FOG"``), imported on first use,
        or as the object itself.
    fields : mapping of str to Field
        Schema fragment: the keys of ``world.weather`` beyond ``kind``, with their types, units, ranges,
        defaults and docs.  A value of a :class:`~railcert.harness.scenario.model.WeatherSpec` attribute
        (``visibility_m``, ``rate_mm_h``, ``ground_cover``) is that attribute; any other is in its
        ``options``.
    validators : tuple of callable
        Record validators of the fragment (:mod:`railcert.harness.scenario.validators`).
    what : str
        How messages name the record (``Record.what``); empty: the schema's default wording.
    """

    name: str
    simulation: Any
    fields: Mapping[str, Field] = field(default_factory=dict)
    validators: tuple[Validator, ...] = ()
    what: str = ""

    def __post_init__(self) -> None:
        if TAG in self.fields:
            raise ValueError(f"weather kind {self.name!r}: {TAG!r} is the tag of world.weather, not a field "
                             "of a kind")
        if isinstance(self.simulation, str):
            object.__setattr__(self, "simulation",
                               DeferredFunction(self.simulation, where=f"weather kind {self.name!r}: simulation"))

    def physics(self) -> Any:
        """The kind's simulation part (imports its module the first time).

        Raises
        ------
        railcert.harness.registry.RegistryError
            The reference does not load (named with the reference and the exception).
        """
        if isinstance(self.simulation, DeferredFunction):
            return self.simulation.resolve()
        return self.simulation


#: Every weather kind a scenario may name; the built-ins are entry points of railcert's own pyproject.toml.
WEATHER_KINDS: Registry[WeatherKind] = Registry("weather kind", "railcert.weather_kinds")


def weather_kind_names() -> tuple[str, ...]:
    """The registered kinds' names, sorted (reads the entry points, loads none)."""
    return WEATHER_KINDS.names()


def find_weather_kind(name: str) -> WeatherKind | None:
    """The descriptor of the kind called ``name``, or None if no kind has that name.

    Raises
    ------
    railcert.harness.registry.RegistryError
        The name's entry point is declared but fails to load, or holds no :class:`WeatherKind`.
    """
    if name not in WEATHER_KINDS:
        return None
    found = WEATHER_KINDS.get(name)
    if not isinstance(found, WeatherKind):
        raise RegistryError(f"weather kind {name!r} ({WEATHER_KINDS.origin(name)}) is a {type(found).__name__}, "
                            "not a railcert.harness.weather_kind.WeatherKind (docs/ARCHITECTURE.md, "
                            "\"Recipe: add a weather kind\")")
    if found.name != name:
        raise RegistryError(f"weather kind {name!r} ({WEATHER_KINDS.origin(name)}) is registered under another "
                            f"name than its descriptor's {found.name!r}")
    return found
