"""railcert's foundation and application layers (``railcert.harness``); see ``docs/ARCHITECTURE.md``.

The public face is the top-level package, whose names load on first use::

    import railcert
    spec = railcert.load_scenario("scenarios/person_on_track.yaml")
    for case in railcert.expand(spec):
        world = spec.resolve(case.axis_indices).world

This package re-exports none of them: ``railcert.harness.expand`` is the
expansion module (``railcert.harness.expand.expand`` its function), whichever
module was imported first.
"""

from __future__ import annotations

from railcert import __version__

__all__ = ["__version__"]
