"""One plug-in registry for every kind of plug-in: detectors, track detectors, loop policies, ...

A :class:`Registry` holds named objects of one kind.  They come from two
places, the same way for every kind:

* code: ``registry.register("name", obj)`` (or as a decorator), e.g. in a
  user's ``conftest.py``;
* entry points: a distribution declares ``[project.entry-points."<group>"]``
  ``name = "module:object"``; railcert's own built-ins are declared this way
  in its ``pyproject.toml``, so a built-in and a third-party plug-in are found,
  loaded and reported alike (no registration by import side effect).

Errors echo ``kind=name``, list what is available and suggest the nearest
name; an entry point that fails to load is reported with its distribution,
its value and the exception.
"""

from __future__ import annotations

import difflib
import importlib
import sys
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Generic, Iterator, TypeVar

from railcert.harness.errors import RailcertError

__all__ = ["Registry", "RegistryError", "DeferredFunction"]

T = TypeVar("T")


class RegistryError(RailcertError):
    """A plug-in name is unknown or taken, or its entry point does not load."""


@dataclass(frozen=True)
class DeferredFunction:
    """A function named by ``"module:qualified.name"``, imported on its first call.

    Parameters
    ----------
    reference : str
        ``"railcert.sensors.lidar.velodyne:simulate"``; the part after ``:`` may be dotted
        (``"pkg.model:Spec.from_options"``).
    where : str
        What names the reference, for messages (``"sensor model 'velodyne-vlp16': simulate"``).

    Raises
    ------
    ValueError
        ``reference`` is not ``module:name`` (on construction).
    """

    reference: str
    where: str = "function"

    def __post_init__(self) -> None:
        module, separator, name = self.reference.partition(":")
        if not (separator and module and name) or ":" in name:
            raise ValueError(f"{self.where}={self.reference!r}: a deferred function is 'module:name' "
                             "(e.g. 'my_package.radar:simulate')")

    def resolve(self) -> Callable[..., Any]:
        """The function itself (imports its module the first time).

        Raises
        ------
        railcert.harness.registry.RegistryError
            The module does not import or has no such name (named with the reference and the exception).
        """
        resolved = self.__dict__.get("_function")
        if resolved is None:
            module_name, _, name = self.reference.partition(":")
            try:
                resolved = importlib.import_module(module_name)
                for part in name.split("."):
                    resolved = getattr(resolved, part)
            except (ImportError, AttributeError) as error:
                raise RegistryError(f"{self.where}={self.reference!r} does not load: "
                                    f"{type(error).__name__}: {error}") from error
            object.__setattr__(self, "_function", resolved)  # frozen: the cache is not part of its value
        return resolved

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"DeferredFunction({self.reference!r})"


#: Every installed distribution's entry points by group, and the ``sys.path`` they were read for: one scan
#: serves every registry (reading them opens each distribution's metadata, ~120 here: validating a campaign
#: asks three groups, 11 ms each when read apart).
_ALL_ENTRY_POINTS: tuple[tuple[str, ...], dict[str, list[metadata.EntryPoint]]] | None = None


def _entry_points_of(group: str) -> list[metadata.EntryPoint]:
    """The entry points of ``group`` in distribution order, as ``metadata.entry_points(group=group)`` lists them."""
    global _ALL_ENTRY_POINTS
    key = tuple(sys.path)
    if _ALL_ENTRY_POINTS is None or _ALL_ENTRY_POINTS[0] != key:
        by_group: dict[str, list[metadata.EntryPoint]] = {}
        for entry in metadata.entry_points():
            by_group.setdefault(entry.group, []).append(entry)
        _ALL_ENTRY_POINTS = (key, by_group)
    return _ALL_ENTRY_POINTS[1].get(group, [])


def _suggestion(word: str, choices) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


class Registry(Generic[T]):
    """Named plug-ins of one kind.

    Parameters
    ----------
    kind : str
        What a plug-in is, as messages say it (``"detector"``, ``"track detector"``).
    group : str
        The entry-point group (``"railcert.detectors"``).
    error : type, default RegistryError
        The exception class raised (a subclass of :class:`RegistryError` or of
        the kind's own error, so callers can catch what they caught before).
    """

    def __init__(self, kind: str, group: str, *, error: type[Exception] = RegistryError):
        self.kind, self.group, self.error = kind, group, error
        self._registered: dict[str, T] = {}
        self._entry_points: tuple[tuple[str, ...], dict[str, metadata.EntryPoint]] | None = None

    def register(self, name: str, obj: T | None = None) -> Callable[[T], T] | T:
        """Register ``obj`` as ``name`` (usable as a decorator); the same object again is a no-op.

        Raises
        ------
        error
            ``name`` is already taken by a different object (registered in code or by an entry point).
        """
        def add(item: T) -> T:
            existing = self._registered.get(name)
            if existing is None and name in self.entry_points():
                existing = self._load(name)
            if existing is not None and existing is not item:
                raise self.error(f"{self.kind}={name!r} is already registered ({existing!r}); choose another name")
            self._registered[name] = item
            return item

        return add if obj is None else add(obj)

    def entry_points(self) -> dict[str, metadata.EntryPoint]:
        """The group's entry points by name (a name declared twice: the first distribution's).

        Read once per ``sys.path`` for every registry at once (:func:`_entry_points_of`): reading them scans
        every installed distribution's metadata, and validation asks for every case of a campaign.
        """
        key = tuple(sys.path)
        if self._entry_points is None or self._entry_points[0] != key:
            found: dict[str, metadata.EntryPoint] = {}
            for entry in _entry_points_of(self.group):
                found.setdefault(entry.name, entry)
            self._entry_points = (key, found)
        return self._entry_points[1]

    def names(self) -> tuple[str, ...]:
        """Every available name, registered in code or declared as an entry point, sorted."""
        return tuple(sorted(set(self._registered) | set(self.entry_points())))

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._registered or name in self.entry_points())

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def _load(self, name: str) -> T:
        entry = self.entry_points()[name]
        try:
            obj = entry.load()
        except Exception as exc:  # whatever a plug-in's import raises is the plug-in's fault: report it, named
            dist = getattr(entry.dist, "name", None) or "unknown distribution"
            raise self.error(f"{self.kind}={name!r}: entry point {entry.value!r} of {dist} ({self.group}) failed "
                             f"to load: {type(exc).__name__}: {exc}") from exc
        self._registered[name] = obj
        return obj

    def get(self, name: str) -> T:
        """The object registered as ``name``, loading its entry point on first use.

        Raises
        ------
        error
            Unknown name (the message suggests the nearest and lists every name) or an entry point
            that fails to load.
        """
        obj = self._registered.get(name)
        if obj is not None:
            return obj
        if name not in self.entry_points():
            names = self.names()
            raise self.error(f"{self.kind}={name!r} is not registered{_suggestion(name, names)} "
                             f"Available: {', '.join(names) or '(none)'}; register one in code or through the "
                             f"entry-point group {self.group!r}")
        return self._load(name)

    def origin(self, name: str) -> str:
        """Where ``name`` comes from: ``"code"`` or ``"entry point <value> (<distribution>)"``."""
        entry = self.entry_points().get(name)
        if entry is not None and (name not in self._registered or self._registered[name] is entry.load()):
            return f"entry point {entry.value} ({getattr(entry.dist, 'name', 'unknown distribution')})"
        return "code"
