"""A bounded memo of a pure function: the one least-recently-used cache the per-process caches share."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

__all__ = ["BoundedMemo"]


class BoundedMemo(OrderedDict):
    """At most ``max_entries`` values by key, the least recently used first out.

    A mapping (``len``, ``in``, iteration, ``[key]``: the entries, oldest first) with :meth:`get_or_build`.
    Only for values that depend on nothing but their key, so that a hit is what building would give.
    """

    def __init__(self, max_entries: int) -> None:
        super().__init__()
        self.max_entries = max_entries

    def get_or_build(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The value for ``key``: ``build()`` on a miss (kept, the oldest entries out beyond the bound)."""
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = self[key] = build()
        while len(self) > self.max_entries:
            self.popitem(last=False)
        return value
