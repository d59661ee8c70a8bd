"""Which combinations of axis values a scenario runs: ``exclude`` constraints and the ``expand`` mode.

An ``exclude`` entry is a mapping of axis names to values (the combination is
left out) or a ``{when: ..., then: ...}`` rule (when the ``when`` values are
chosen, only the ``then`` values are allowed); ``expand`` is ``full``,
``pairwise``, ``{random: N}`` or ``{nwise: K}``.  Problems are recorded on the
checker with file and line; the constraint with a problem is left out.
"""

from __future__ import annotations

from typing import Any, Mapping

from railcert.harness.scenario.axes import value_key
from railcert.harness.scenario.nodes import MapNode, Node, ScalarNode, SeqNode, to_python
from railcert.harness.scenario.params import PARAMETER_NAME
from railcert.harness.scenario.schema import INVALID, Checker, Int, Str, describe, suggest
from railcert.harness.scenario.spec import DEFAULT_MAX_CASES, Axis, Constraint, ExpandMode, Matcher, SearchSettings

__all__ = ["parse_constraints", "parse_expand"]


def parse_constraints(node: Node | None, axes: list[Axis], parameters: Mapping[str, Any],
                      checker: Checker) -> list[Constraint]:
    """The constraints of ``exclude``, in file order (problems recorded, their constraints left out).

    Parameters
    ----------
    node : Node or None
        The ``exclude`` list (None: no constraints).
    axes : list of Axis
        The parsed ``vary`` axes; constraints select their values.
    parameters : mapping
        Declared parameters, to tell an unvaried parameter from an unknown name.
    checker : Checker
        Collects the issues.
    """
    if node is None:
        return []
    if not isinstance(node, SeqNode):
        checker.error(node, "exclude", "expected a list of constraints such as - {posture: lying, lateral_m: 2.5}",
                      kind="parameter")
        return []
    by_name = {axis.name: axis for axis in axes}
    constraints = []
    for index, entry in enumerate(node.items):
        path = f"exclude[{index}]"
        if isinstance(entry, MapNode) and ("when" in entry.items or "then" in entry.items):
            extra = [key for key in entry.items if key not in ("when", "then")]
            if extra or "when" not in entry.items or "then" not in entry.items:
                checker.error(entry, path, "a conditional constraint has exactly the keys when: and then: "
                                           "(\"if the when values, then only the then values\")", kind="parameter")
                continue
            when = _parse_matchers(entry.items["when"], f"{path}.when", by_name, parameters, checker)
            then = _parse_matchers(entry.items["then"], f"{path}.then", by_name, parameters, checker)
            if when is not None and then is not None:
                constraints.append(Constraint(tuple(when), tuple(then), entry.loc))
            continue
        matchers = _parse_matchers(entry, path, by_name, parameters, checker)
        if matchers is not None:
            constraints.append(Constraint(tuple(matchers), (), entry.loc))
    return constraints


def _parse_matchers(node: Node, path: str, axes: dict[str, Axis], parameters: Mapping[str, Any],
                    checker: Checker) -> list[Matcher] | None:
    """One matcher per axis of a constraint's mapping, or None after recording every problem."""
    if not isinstance(node, MapNode) or not node.items:
        checker.error(node, path, "expected a mapping of axis name to a value, a list of values, or {equals: value}",
                      kind="parameter")
        return None
    matchers = []
    ok = True
    for name, child in node.items.items():
        child_path = f"{path}.{name}"
        axis = axes.get(name)
        if axis is None:
            if name in parameters:
                rule = f"parameter {name!r} is not varied; constraints select values of vary axes"
            else:
                rule = f"unknown axis {name!r}{suggest(name, axes)} Axes: {', '.join(axes) or 'none'}"
            checker.error(None, child_path, rule, loc=node.key_locs[name], kind="parameter")
            ok = False
            continue
        if axis.continuous is not None:
            checker.error(None, child_path, f"axis {name!r} is a continuous range {axis.continuous}: constraints "
                          "select values of list and {from, to, step} axes; narrow the range, or give it a step",
                          loc=node.key_locs[name], kind="parameter")
            ok = False
            continue
        wanted = _wanted_values(child, child_path, checker)
        if wanted is None:
            ok = False
            continue
        indices = _value_indices(axis, wanted, child_path, checker)
        if indices is None:
            ok = False
        elif ok:
            matchers.append(Matcher(name, frozenset(indices)))
    return matchers if ok else None


def _wanted_values(child: Node, child_path: str, checker: Checker) -> list[Node] | None:
    """The value nodes a matcher selects: a value, a list of them, or ``{equals: value}``."""
    if isinstance(child, MapNode) and set(child.items) == {"equals"}:
        return [child.items["equals"]]
    if isinstance(child, SeqNode):
        return list(child.items)
    if isinstance(child, MapNode):
        checker.error(child, child_path, "a constraint value is a value, a list of values (any of them), "
                                         "or {equals: value} for list- or mapping-valued axes", kind="parameter")
        return None
    return [child]


def _value_indices(axis: Axis, wanted: list[Node], child_path: str, checker: Checker) -> set[int] | None:
    """Indices of the wanted values in the axis, or None after recording each value the axis lacks."""
    index_of = {value_key(value): index for index, value in enumerate(axis.values)}
    indices = set()
    found_all = True
    for item in wanted:
        index = index_of.get(value_key(to_python(item)))
        if index is None:
            shown = ", ".join(describe(value) for value in axis.values)
            checker.error(item, f"{child_path}={describe(to_python(item))}",
                          f"is not a value of axis {axis.name!r} (values: {shown})", kind="parameter")
            found_all = False
        else:
            indices.add(index)
    return indices if found_all else None


def parse_expand(node: Node | None, checker: Checker) -> ExpandMode:
    """The ``expand`` mode (``full`` when absent or after recording a problem)."""
    if node is None:
        return ExpandMode("full")
    if isinstance(node, ScalarNode) and node.value in ("full", "pairwise"):
        return ExpandMode("full") if node.value == "full" else ExpandMode("nwise", strength=2)
    if isinstance(node, MapNode) and len(node.items) == 1:
        (key, child), = node.items.items()
        if key == "random":
            count = Int(min=1, max=DEFAULT_MAX_CASES).check(child, "expand.random", checker)
            return ExpandMode("random", count=count) if count is not INVALID else ExpandMode("full")
        if key == "nwise":
            strength = Int(min=1, max=32).check(child, "expand.nwise", checker)
            return ExpandMode("nwise", strength=strength) if strength is not INVALID else ExpandMode("full")
        if key == "search":
            settings = _parse_search(child, checker)
            return ExpandMode("search", search=settings, loc=node.loc) if settings is not None else ExpandMode("full")
        checker.error(None, f"expand.{key}", f"unknown expansion {key!r}{suggest(key, ('random', 'nwise', 'search'))} "
                      "Allowed: full, pairwise, {random: N}, {nwise: K}, {search: {...}}", loc=node.key_locs[key])
        return ExpandMode("full")
    shown = describe(to_python(node))
    near = suggest(node.value, ("full", "pairwise")) if isinstance(node, ScalarNode) and isinstance(node.value, str) else ""
    checker.error(node, f"expand={shown}", f"unknown expansion{near} Allowed: full, pairwise, {{random: N}}, "
                  "{nwise: K}" if near else "unknown expansion; allowed: full, pairwise, {random: N}, {nwise: K}")
    return ExpandMode("full")


_SEARCH_KEYS = ("requirement", "budget", "seed", "boundary", "shrink_towards")


def _parse_search(node: Node, checker: Checker) -> SearchSettings | None:
    """``expand: {search: {requirement, budget, seed, boundary, shrink_towards}}`` (every key optional), or None
    after recording every problem.  Names are checked against the file's requirements and axes by the search."""
    if isinstance(node, ScalarNode) and node.value is None:
        return SearchSettings()
    if not isinstance(node, MapNode):
        checker.error(node, "expand.search", "expected a mapping, e.g. {search: {requirement: REQ-OD-001, budget: 50}}")
        return None
    ok = True
    values: dict = {}
    locs = {}
    schemas = {"requirement": Str(), "budget": Int(min=1, max=DEFAULT_MAX_CASES), "seed": Int(min=0, max=2**63 - 1),
               "boundary": Str(pattern=PARAMETER_NAME.pattern, rule="must name a parameter")}
    for key, child in node.items.items():
        path = f"expand.search.{key}"
        locs[key] = child.loc
        if key in schemas:
            value = schemas[key].check(child, path, checker)
            ok = ok and value is not INVALID
            values[key] = value
        elif key == "shrink_towards":
            if not isinstance(child, MapNode) or not child.items:
                checker.error(child, path, "expected a mapping of axis name to the value the search prefers, e.g. "
                                           "{speed_kmh: 50, posture: lying}")
                ok = False
                continue
            values[key] = {name: to_python(value) for name, value in child.items.items()}
            locs.update({f"shrink_towards.{name}": child.key_locs[name] for name in child.items})
        else:
            checker.error(None, path, f"unknown key {key!r}{suggest(key, _SEARCH_KEYS)} Allowed: "
                          f"{', '.join(_SEARCH_KEYS)}", loc=node.key_locs[key])
            ok = False
    return SearchSettings(locs=locs, **values) if ok else None
