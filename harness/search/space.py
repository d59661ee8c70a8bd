"""The parameter space of a search: one dimension per ``vary`` axis, ordered from simple to less simple.

Hypothesis shrinks integers towards 0 and ``sampled_from`` towards its first
element; raw floats it shrinks towards integers (``1.0`` is simpler than
``0.6`` to it), which is no use to an engineer.  So every axis becomes a
dimension of grid indices -- a continuous range's grid
(:class:`~railcert.harness.scenario.spec.ContinuousRange`), a list's
positions -- in an order of *simplicity*: the lower end of a range and the
first value of a list come first, or, with ``shrink_towards: {axis: value}``,
that value and then its neighbours, alternately above and below.  The minimal
failing case Hypothesis reports is then the one an engineer would call
simplest: the lowest speed at which a lying person is missed.

A point of the space is a case like any other: its parameters are the
defaults with the point's axis values, its id :func:`railcert.harness.expand.case_id_for`
of them (so a point of a list-only file has the id the full expansion gives
it), and it is pinned as a scenario file that ``extends:`` the original
(:func:`pinned_scenario`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import yaml

from railcert.harness.errors import Issue, Loc, ScenarioError
from railcert.harness.expand import canonical_json, case_id_for
from railcert.harness.scenario import ScenarioSpec
from railcert.harness.scenario.schema import describe
from railcert.harness.scenario.spec import Axis, SearchSettings

__all__ = ["SearchInputError", "Dimension", "SearchSpace", "build_space", "pinned_scenario"]


class SearchInputError(ScenarioError):
    """A search that cannot start: no varying parameter, an unknown requirement or axis, a budget below 1."""


def input_error(loc: Loc, path: str, message: str) -> SearchInputError:
    """One located problem of a search's input."""
    return SearchInputError([Issue(loc, path, message, kind="search")])


@dataclass(frozen=True)
class Dimension:
    """One axis as grid indices ``0 .. size - 1`` and their order of simplicity (rank 0: the simplest)."""

    axis: Axis
    size: int
    towards: int = 0   #: the index of rank 0 (``shrink_towards``; default the first value, the lower end)

    def index_of_rank(self, rank: int) -> int:
        """The grid index of simplicity rank ``rank``: ``towards``, then alternately above and below it."""
        k, last = self.towards, self.size - 1
        both = min(k, last - k)
        if rank <= 2 * both:
            return k if rank == 0 else (k + (rank + 1) // 2 if rank % 2 else k - rank // 2)
        beyond = rank - 2 * both
        return k + both + beyond if last - k > k else k - both - beyond

    def rank_of_index(self, index: int) -> int:
        """The inverse of :meth:`index_of_rank`."""
        k, last = self.towards, self.size - 1
        both = min(k, last - k)
        offset = index - k
        if abs(offset) <= both:
            return 0 if offset == 0 else (2 * offset - 1 if offset > 0 else -2 * offset)
        return 2 * both + abs(offset) - both

    def value(self, index: int) -> Any:
        """The axis value of grid index ``index``."""
        if self.axis.continuous is not None:
            return self.axis.continuous.value(index)
        return self.axis.values[index]

    @property
    def ordered(self) -> bool:
        """Whether the dimension's values are ordered numbers (a range, or a list of increasing numbers)."""
        if self.axis.continuous is not None:
            return True
        values = self.axis.values
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        return numeric and all(a < b for a, b in zip(values, values[1:]))


@dataclass(frozen=True)
class SearchSpace:
    """The dimensions of a spec's axes, its constraints and its defaults."""

    spec: ScenarioSpec
    dimensions: tuple[Dimension, ...]

    def allowed(self, indices: Mapping[str, int]) -> bool:
        """Whether no ``exclude`` or ``when``/``then`` constraint removes the point (list axes only carry them)."""
        for constraint in self.spec.constraints:
            if all(indices[m.axis] in m.indices for m in constraint.when):
                if not constraint.then or not all(indices[m.axis] in m.indices for m in constraint.then):
                    return False
        return True

    def values(self, indices: Mapping[str, int]) -> dict[str, Any]:
        """The axis values of a point given as grid indices."""
        return {dim.axis.name: dim.value(indices[dim.axis.name]) for dim in self.dimensions}

    def params(self, indices: Mapping[str, int]) -> dict[str, Any]:
        """Every parameter of the point: the defaults with the point's axis values."""
        return {**dict(self.spec.parameters), **self.values(indices)}

    def case_id(self, indices: Mapping[str, int], repeat: int = 0) -> str:
        """The point's case id (repeat ``repeat``), a function of its parameter values only."""
        return case_id_for(self.params(indices), repeat)

    def simplicity(self, indices: Mapping[str, int]) -> tuple[int, ...]:
        """The point's ranks, axis by axis (smaller: simpler), to compare points the way the shrinker does."""
        return tuple(dim.rank_of_index(indices[dim.axis.name]) for dim in self.dimensions)

    def dimension(self, name: str) -> Dimension:
        """The dimension of axis ``name`` (KeyError when no axis varies it)."""
        for dim in self.dimensions:
            if dim.axis.name == name:
                return dim
        raise KeyError(name)


def _towards_index(axis: Axis, value: Any, loc: Loc, path: str) -> int:
    """The grid index of ``shrink_towards: {axis: value}`` (a located error when the axis has no such value)."""
    if axis.continuous is not None:
        span = axis.continuous
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not span.low <= value <= span.high:
            raise input_error(loc, f"{path}={describe(value)}", f"must be a number in the range of axis "
                              f"{axis.name!r}, {span}")
        return span.index(float(value))
    keys = [canonical_json(v) for v in axis.values]
    if canonical_json(value) not in keys:
        shown = ", ".join(describe(v) for v in axis.values)
        raise input_error(loc, f"{path}={describe(value)}", f"is not a value of axis {axis.name!r} (values: {shown})")
    return keys.index(canonical_json(value))


def build_space(spec: ScenarioSpec, settings: SearchSettings) -> SearchSpace:
    """The search space of ``spec`` with the file's ``shrink_towards``.

    Raises
    ------
    SearchInputError
        The file varies no parameter, or ``shrink_towards`` names an axis or value the file does not have.
    """
    if not spec.axes:
        params = ", ".join(spec.parameters) or "none"
        raise input_error(Loc(spec.path, 1, 1), "vary", f"the file varies no parameter, so there is nothing to search "
                          f"(parameters: {params}); add an axis under vary:, e.g. speed_kmh: {{from: 10, to: 50}}")
    names = {axis.name: axis for axis in spec.axes}
    towards: dict[str, int] = {}
    for name, value in settings.shrink_towards.items():
        loc = settings.locs.get(f"shrink_towards.{name}", Loc(spec.path, 1, 1))
        path = f"expand.search.shrink_towards.{name}"
        if name not in names:
            raise input_error(loc, path, f"is not an axis of the file; axes: {', '.join(names)}")
        towards[name] = _towards_index(names[name], value, loc, path)
    dims = tuple(Dimension(axis, axis.continuous.steps + 1 if axis.continuous is not None else len(axis.values),
                           towards.get(axis.name, 0)) for axis in spec.axes)
    return SearchSpace(spec, dims)


def pinned_scenario(spec: ScenarioSpec, values: Mapping[str, Any], target: str | os.PathLike, *, repeats: int,
                    comment: Sequence[str] = ()) -> str:
    """The text of a scenario file at ``target`` that pins every parameter of a point of ``spec``.

    It ``extends:`` the original (relative to ``target``'s folder), sets every
    parameter, turns each axis into the one value of the point, drops the
    constraints (the point is one they allow) and expands in full, ``repeats``
    repeats: its first case has the point's case id and seed.
    """
    original = os.path.realpath(spec.files[0])
    relative = os.path.relpath(original, os.path.dirname(os.path.realpath(os.fspath(target))))
    params = {**dict(spec.parameters), **dict(values)}
    header = "".join(f"# {line}\n" for line in comment)
    body = {"extends": relative, "parameters": params, "vary": {name: [value] for name, value in values.items()},
            "exclude": [], "expand": "full", "repeats": int(repeats)}
    text = yaml.safe_dump(body, sort_keys=False, default_flow_style=None, allow_unicode=True, width=100)
    return f"railcert: 1\n{header}{text}"
