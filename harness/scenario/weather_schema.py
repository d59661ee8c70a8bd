"""The schema of ``world.weather``, derived from the registered weather kinds.

Every weather takes ``kind`` (default ``clear``); the rest of its keys, their
ranges, defaults and docs are the schema fragment of its kind's descriptor
(:class:`railcert.harness.weather_kind.WeatherKind`).  A descriptor is loaded
when a file first names its kind, so validating a file loads only the kinds
it uses, and none of their physics.
"""

from __future__ import annotations

from typing import Any

from railcert.harness.scenario import model
from railcert.harness.scenario.schema import Field, Record, Str, Tagged
from railcert.harness.weather_kind import TAG, WeatherKind, find_weather_kind, weather_kind_names

__all__ = ["WEATHER", "weather_record"]


def weather_record(kind: WeatherKind) -> Record:
    """The record of one kind's ``world.weather``: ``kind`` and the kind's fragment, built as a WeatherSpec."""
    def build(values: dict[str, Any]) -> model.WeatherSpec:
        return model.WeatherSpec.of(kind.name, values)

    return Record({TAG: Field(Str(), required=True), **kind.fields}, build=build, validators=kind.validators,
                  what=kind.what)


class _WeatherKinds(Tagged):
    """A weather record chosen by ``kind`` among the registered weather kinds (loaded when first named)."""

    def __init__(self) -> None:  # no fixed variants: Tagged's lookups are overridden
        self.tag, self.what, self.default, self.expected = TAG, "weather kind", "clear", "a mapping"
        #: kind name -> the record built from its fragment
        self._records: dict[str, Record] = {}

    @property
    def variants(self) -> dict[str, Record]:
        """Every registered kind's record, by name (loads every kind's descriptor)."""
        return {name: self.variant(name) for name in weather_kind_names()}

    def variant(self, name: str) -> Record | None:
        record = self._records.get(name)
        if record is None:
            descriptor = find_weather_kind(name)
            if descriptor is None:
                return None
            record = self._records[name] = weather_record(descriptor)
        return record

    def allowed(self) -> tuple[tuple[str, ...], str]:
        return weather_kind_names(), ""


WEATHER = _WeatherKinds()
