"""Named sensor options: the one check every sensor spec's ``from_options`` shares (Mitsuba-plugin style)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Mapping

__all__ = ["merge_options", "pop_model"]


def merge_options(options: Mapping | None, overrides: Mapping, *, allowed: Iterable[str], error: type[Exception]
                 ) -> dict:
    """``options`` updated by ``overrides``; unknown names are rejected, all of them named at once."""
    merged = dict(options or {})
    merged.update(overrides)
    unknown = sorted(set(merged) - set(allowed))
    if unknown:
        raise error(f"unknown option(s) {unknown}; allowed: {list(allowed)}")
    return merged


def pop_model(merged: dict, *, default: str, models: Mapping, error: type[Exception]) -> str:
    """Take the ``model`` option out of ``merged`` (default ``default``) and check it names a known model."""
    name = merged.pop("model", default)
    if name not in models:
        raise error(f"option 'model' = {name!r} is unknown; allowed: {sorted(models)}")
    return name
