"""railcert's foundation and application layers (``railcert.harness``); see ``docs/ARCHITECTURE.md``.

The names below are the same objects as ``railcert``'s public face, and load
the same way, on first use (so ``railcert --version`` stays cheap)::

    from railcert.harness import load_scenario, expand
    spec = load_scenario("scenarios/person_on_track.yaml")
    for case in expand(spec):
        world = spec.resolve(case.axis_indices).world
"""

from __future__ import annotations

import railcert
from railcert import __version__

__all__ = railcert.__all__


def __getattr__(name: str) -> object:
    if name.startswith("__"):
        raise AttributeError(f"module 'railcert.harness' has no attribute {name!r}")
    try:
        value = getattr(railcert, name)
    except AttributeError:
        raise AttributeError(f"module 'railcert.harness' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return list(__all__)
