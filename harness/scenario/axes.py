"""The ``vary`` axes of a scenario: lists of values, ranges and sensor subsets.

An axis is a list of values, a range ``{from, to, step}`` (decimal steps, at
most :data:`MAX_RANGE_VALUES` values), a continuous range ``{from, to}`` or
``{from, to, log: true}`` (searched by ``railcert search``, never enumerated:
:func:`continuous_range`), or ``{all_subsets_of: [sensor names]}``
(thesis §6.1, "combinations of the available sensors simulating sensor
failures"): every subset of the named sensors failed with mode ``dead``, the
empty subset included -- ``2^n`` values, each a list for ``world.failures``
(see :func:`subset_values`).  Every problem is recorded on the checker with
its file and line; an axis with a problem is left out.
"""

from __future__ import annotations

import itertools
import math
from decimal import Decimal
from typing import Any

from railcert.harness.scenario import world_schema
from railcert.harness.scenario.nodes import MapNode, Node, ScalarNode, SeqNode, to_python
from railcert.harness.scenario.schema import Checker, describe, suggest
from railcert.harness.scenario.spec import Axis, ContinuousRange

__all__ = ["MAX_RANGE_VALUES", "MAX_SUBSET_SENSORS", "MAX_GRID_STEPS", "SUBSETS_KEY", "parse_axes", "range_values",
           "continuous_range", "subset_values", "declared_sensors", "value_key"]

#: Most values one ``{from, to, step}`` range may produce.
MAX_RANGE_VALUES = 100_000
#: Most sensors one ``{all_subsets_of: [...]}`` axis may name (2^12 = 4096 values, each resolved at load time).
MAX_SUBSET_SENSORS = 12
#: The key of the sensor-subset axis helper.
SUBSETS_KEY = "all_subsets_of"
#: Most grid steps of a continuous range (``(to - from) / resolution``).
MAX_GRID_STEPS = 10**9
#: What an axis may be, for messages.
_AXIS_FORMS = ("a list of values, a range {from, to, step}, a continuous range {from, to} or {from, to, log: true}, "
               "or {all_subsets_of: [sensor names]}")


def value_key(value: Any) -> str:
    """The canonical JSON of an axis value: equal values (``1`` and ``1.0``, key order) have equal keys."""
    from railcert.harness.expand import canonical_json  # cycle: expand reads the scenario types

    return canonical_json(value)


def declared_sensors(root: MapNode) -> tuple[str, ...] | None:
    """Names of ``world.sensors`` when the merged file writes it as a mapping (None: known only per case)."""
    world = root.items.get("world")
    if not isinstance(world, MapNode):
        return None
    sensors = world.items.get("sensors")
    if sensors is None:
        return ()
    return tuple(sensors.items) if isinstance(sensors, MapNode) else None


def parse_axes(node: Node | None, parameters: dict[str, tuple[Node, str]], checker: Checker,
               sensors: tuple[str, ...] | None = None) -> list[Axis]:
    """The axes of ``vary``, in file order; problems are recorded and their axes left out.

    Parameters
    ----------
    node : Node or None
        The ``vary`` mapping (None: no axes).
    parameters : dict
        Declared parameters (name -> (default node, source)); every axis varies one of them.
    checker : Checker
        Collects the issues.
    sensors : tuple of str or None
        Names of ``world.sensors`` for ``all_subsets_of`` (None: the rig is known only per case).
    """
    if node is None:
        return []
    if not isinstance(node, MapNode):
        checker.error(node, "vary", "expected a mapping of parameter name to a list of values, "
                                    "{from, to, step} or {all_subsets_of: [sensor names]}", kind="parameter")
        return []
    axes = []
    for name, child in node.items.items():
        path = f"vary.{name}"
        if name not in parameters:
            checker.error(None, path, f"axis {name!r} is not a declared parameter{suggest(name, parameters)} "
                          f"Declare it under parameters: with a default (declared: {', '.join(parameters) or 'none'})",
                          loc=node.key_locs[name], kind="parameter")
            continue
        if isinstance(child, MapNode) and "step" not in child.items and not any(
                key == SUBSETS_KEY or suggest(key, (SUBSETS_KEY,)) for key in child.items):
            searched = continuous_range(child, path, checker)
            if searched is not None:
                ends = (searched.low, searched.high)
                nodes = (ScalarNode(ends[0], child.items["from"].loc), ScalarNode(ends[1], child.items["to"].loc))
                axes.append(Axis(name, ends, nodes, (f"{path}.from", f"{path}.to"), continuous=searched,
                                 loc=node.key_locs[name]))
            continue
        result = _axis_values(child, path, sensors, checker)
        if result is None:
            continue
        values, nodes, sources = result
        if not _has_duplicates(values, nodes, path, checker):
            axes.append(Axis(name, tuple(values), tuple(nodes), tuple(sources), loc=node.key_locs[name]))
    return axes


def _axis_values(child: Node, path: str, sensors: tuple[str, ...] | None,
                 checker: Checker) -> tuple[list[Any], list[Node], list[str]] | None:
    """(values, nodes, sources) of one axis in whichever form it is written, or None after recording why not."""
    if isinstance(child, SeqNode):
        if not child.items:
            checker.error(child, path, "an axis needs at least one value", kind="parameter")
            return None
        values = [to_python(item) for item in child.items]
        return values, list(child.items), [f"{path}[{index}]" for index in range(len(values))]
    if isinstance(child, MapNode) and any(key == SUBSETS_KEY or suggest(key, (SUBSETS_KEY,)) for key in child.items):
        return subset_values(child, path, sensors, checker)
    if isinstance(child, MapNode):
        result = range_values(child, path, checker)
        if result is None:
            return None
        values, nodes = result
        return values, nodes, [f"{path} (range value {describe(value)})" for value in values]
    checker.error(child, f"{path}={describe(to_python(child))}", f"an axis is {_AXIS_FORMS}", kind="parameter")
    return None


def _has_duplicates(values: list[Any], nodes: list[Node], path: str, checker: Checker) -> bool:
    """Whether two values of the axis are equal (each duplicate recorded): every such case would run twice."""
    seen: dict[str, int] = {}
    duplicate = False
    for index, value in enumerate(values):
        key = value_key(value)
        if key in seen:
            checker.error(nodes[index], f"{path}[{index}]={describe(value)}",
                          f"duplicate axis value (same as {path}[{seen[key]}]); each case would run twice",
                          kind="parameter")
            duplicate = True
        seen.setdefault(key, index)
    return duplicate


# --- ranges {from, to, step} ---------------------------------------------------

def _decimal(value: float | int) -> Decimal:
    return Decimal(repr(value)) if isinstance(value, float) else Decimal(value)


def range_values(node: MapNode, path: str, checker: Checker) -> tuple[list[Any], list[Node]] | None:
    """Values of a ``{from, to, step}`` axis (decimal steps; ints when all three are ints), or None after
    recording the problems (unknown or missing keys, non-finite numbers, ``step <= 0``, ``to < from``, more than
    :data:`MAX_RANGE_VALUES` values)."""
    numbers = _range_numbers(node, path, checker)
    if numbers is None:
        return None
    start, stop, step = numbers["from"], numbers["to"], numbers["step"]
    if step <= 0:
        checker.error(node.items["step"], f"{path}.step={describe(step)}", "must be > 0 (write from ≤ to)",
                      kind="parameter")
        return None
    if stop < start:
        checker.error(node.items["to"], f"{path}.to={describe(stop)}", f"must be ≥ from={describe(start)}",
                      kind="parameter")
        return None
    d_start, d_stop, d_step = _decimal(start), _decimal(stop), _decimal(step)
    count = int((d_stop - d_start) / d_step) + 1
    if count > MAX_RANGE_VALUES:
        checker.error(node, path, f"the range gives {count} values; at most {MAX_RANGE_VALUES} are allowed",
                      kind="parameter")
        return None
    integral = all(isinstance(number, int) for number in numbers.values())
    # decimal arithmetic so that {from: 0.1, to: 0.5, step: 0.1} gives 0.3, not 0.30000000000000004
    values = [int(d_start + i * d_step) if integral else float(d_start + i * d_step) for i in range(count)]
    return values, [ScalarNode(value, node.loc) for value in values]


def _range_numbers(node: MapNode, path: str, checker: Checker) -> dict[str, int | float] | None:
    """``from``, ``to`` and ``step`` as finite numbers, or None after recording every bad or missing key."""
    allowed = ("from", "to", "step")
    ok = True
    for key in node.items:
        if key not in allowed:
            checker.error(None, f"{path}.{key}", f"unknown key {key!r}{suggest(key, allowed)} "
                          "A range is {from, to, step}", loc=node.key_locs[key], kind="parameter")
            ok = False
    numbers = _finite_numbers(node, path, checker, required=allowed, optional=(),
                              forms="a range is {from, to, step}")
    return numbers if ok and numbers is not None else None


def _finite_numbers(node: MapNode, path: str, checker: Checker, *, required: tuple[str, ...],
                    optional: tuple[str, ...], forms: str) -> dict[str, int | float] | None:
    """The keys of a range mapping as finite numbers (an absent optional key left out), or None after
    recording every missing required key and every value that is not a finite number."""
    ok = True
    numbers: dict[str, int | float] = {}
    for key in (*required, *optional):
        child = node.items.get(key)
        if child is None:
            if key in required:
                checker.error(node, f"{path}.{key}", f"required key {key!r} is missing; {forms}", kind="parameter")
                ok = False
            continue
        value = child.value if isinstance(child, ScalarNode) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            checker.error(child, f"{path}.{key}={describe(to_python(child))}", "must be a finite number",
                          kind="parameter")
            ok = False
            continue
        numbers[key] = value
    return numbers if ok else None


# --- continuous ranges {from, to} and {from, to, log: true} ----------------------

_CONTINUOUS_KEYS = ("from", "to", "log", "resolution")
_RANGE_FORMS = "a range is {from, to, step} (enumerated) or {from, to} / {from, to, log: true} (searched)"


def continuous_range(node: MapNode, path: str, checker: Checker) -> ContinuousRange | None:
    """The continuous range of a ``{from, to}``, ``{from, to, log: true}`` or ``{from, to, resolution}`` axis,
    or None after recording every problem.

    Rules (each broken one is a located error): ``from`` and ``to`` are finite
    numbers with ``from < to`` (one value is a list, ``[v]``); ``log`` is true
    or false and needs ``from > 0``; ``resolution`` (linear ranges only) is a
    number above 0 and at most ``to - from``, giving at most
    :data:`MAX_GRID_STEPS` grid steps.  Values are floats, integers when
    ``from``, ``to`` and ``resolution`` are all integers.
    """
    ok = True
    for key in node.items:
        if key not in _CONTINUOUS_KEYS:
            checker.error(None, f"{path}.{key}", f"unknown key {key!r}{suggest(key, _CONTINUOUS_KEYS + ('step',))} "
                          f"{_RANGE_FORMS[0].upper()}{_RANGE_FORMS[1:]}", loc=node.key_locs[key], kind="parameter")
            ok = False
    numbers = _finite_numbers(node, path, checker, required=("from", "to"), optional=("resolution",),
                              forms=_RANGE_FORMS)
    log = _range_log(node, path, checker)
    if not ok or numbers is None or log is None:
        return None
    return _checked_range(node, path, numbers, log, checker)


def _range_log(node: MapNode, path: str, checker: Checker) -> bool | None:
    """``log`` of a continuous range (False when absent), or None after recording a value that is no boolean."""
    child = node.items.get("log")
    if child is None:
        return False
    if isinstance(child, ScalarNode) and isinstance(child.value, bool):
        return child.value
    checker.error(child, f"{path}.log={describe(to_python(child))}", "expected true or false", kind="parameter")
    return None


def _checked_range(node: MapNode, path: str, numbers: dict[str, int | float], log: bool,
                   checker: Checker) -> ContinuousRange | None:
    """The range of checked numbers, or None after recording the rule they break."""
    start, stop, resolution = numbers["from"], numbers["to"], numbers.get("resolution")
    if stop <= start:
        checker.error(node.items["to"], f"{path}.to={describe(stop)}", f"must be > from={describe(start)} (a "
                      f"continuous range needs from < to; a single value is a list, [{describe(start)}])",
                      kind="parameter")
        return None
    if log and start <= 0:
        checker.error(node.items["from"], f"{path}.from={describe(start)}", "must be > 0 with log: true (a log "
                      "range steps by factors; use a linear range {from, to} to include 0 or negative values)",
                      kind="parameter")
        return None
    if resolution is not None:
        where = node.items["resolution"]
        shown = f"{path}.resolution={describe(resolution)}"
        if log:
            checker.error(where, shown, "resolution is for linear ranges; a log range has a fixed grid of "
                          "1,000 geometric steps (leave resolution out, or drop log: true)", kind="parameter")
            return None
        if not 0 < resolution <= stop - start:
            checker.error(where, shown, f"must be > 0 and ≤ to - from = {describe(stop - start)}", kind="parameter")
            return None
        if (stop - start) / resolution > MAX_GRID_STEPS:
            checker.error(where, shown, f"gives {(stop - start) / resolution:.3g} grid steps; at most "
                          f"{MAX_GRID_STEPS} are allowed (a coarser resolution)", kind="parameter")
            return None
    integral = all(isinstance(number, int) for number in numbers.values()) and resolution is not None
    if not integral:
        start, stop = float(start), float(stop)
    return ContinuousRange(start, stop, log=log, resolution=resolution, integral=integral)


# --- sensor subsets {all_subsets_of: [...]} ------------------------------------

def subset_values(node: MapNode, path: str, sensors: tuple[str, ...] | None,
                  checker: Checker) -> tuple[list[Any], list[Node], list[str]] | None:
    """Values of an ``{all_subsets_of: [sensor names]}`` axis: every subset of the sensors failed ``dead``.

    Syntax (each value is a list of failures, written as the whole of
    ``world.failures``)::

        parameters:
          failed: []                    # the default: no failure
        vary:
          failed: {all_subsets_of: [roof_lidar, cab_camera]}
        world:
          failures: "${failed}"

    gives the four values, in this order (by subset size, then in the order
    the sensors are listed; within a value the failures keep that order)::

        []
        [{sensor: roof_lidar, mode: dead}]
        [{sensor: cab_camera, mode: dead}]
        [{sensor: roof_lidar, mode: dead}, {sensor: cab_camera, mode: dead}]

    A failure that should hold in every case besides the subset cannot be
    spliced into the same list (``${name}`` replaces a whole value); list it
    in another sensor's entry or vary it on its own axis.  ``exclude`` selects
    values as for any list-valued axis, ``{failed: {equals: [{sensor:
    roof_lidar, mode: dead}]}}``.

    Errors name the file and line of the offending name: an unknown sensor
    (checked against the keys of ``world.sensors`` when it is written as a
    mapping; a rig given by a parameter is checked per resolved case), a
    duplicate, a name that is not a sensor name, an empty list, more than
    :data:`MAX_SUBSET_SENSORS` names, a key other than ``all_subsets_of``.

    Returns
    -------
    (values, nodes, sources), or None after recording the problems
    """
    keys_ok = _subset_keys_ok(node, path, checker)
    list_node = node.items.get(SUBSETS_KEY)
    if list_node is None:
        return None
    list_path = f"{path}.{SUBSETS_KEY}"
    if not _subset_list_ok(list_node, list_path, checker):
        return None
    named = _subset_sensor_names(list_node, list_path, sensors, checker)
    if named is None or not keys_ok:
        return None
    return _subsets(*named, list_node, path)


def _subset_keys_ok(node: MapNode, path: str, checker: Checker) -> bool:
    """Whether ``all_subsets_of`` is the only key (each other key recorded)."""
    ok = True
    for key in node.items:
        if key != SUBSETS_KEY:
            near = suggest(key, (SUBSETS_KEY,))
            rule = f"{SUBSETS_KEY} axis is {{{SUBSETS_KEY}: [sensor names]}} and has no other key"
            checker.error(None, f"{path}.{key}", f"unknown key {key!r}{near} An {rule}" if near else
                          f"unknown key {key!r}; an {rule}", loc=node.key_locs[key], kind="parameter")
            ok = False
    return ok


def _subset_list_ok(list_node: Node, list_path: str, checker: Checker) -> bool:
    """Whether the sensors are a list of 1 to :data:`MAX_SUBSET_SENSORS` entries (else recorded)."""
    if not isinstance(list_node, SeqNode):
        checker.error(list_node, f"{list_path}={describe(to_python(list_node))}",
                      f"expected a list of sensor names, e.g. {{{SUBSETS_KEY}: [roof_lidar, cab_camera]}}",
                      kind="parameter")
        return False
    if not list_node.items:
        checker.error(list_node, list_path, "needs at least one sensor name", kind="parameter")
        return False
    if len(list_node.items) > MAX_SUBSET_SENSORS:
        checker.error(list_node, list_path, f"{len(list_node.items)} sensors give 2^{len(list_node.items)} = "
                      f"{2 ** len(list_node.items)} subsets; at most {MAX_SUBSET_SENSORS} sensors are allowed "
                      "(split the rig over several campaigns)", kind="parameter")
        return False
    return True


def _subset_sensor_names(list_node: SeqNode, list_path: str, sensors: tuple[str, ...] | None,
                         checker: Checker) -> tuple[list[str], list[Any]] | None:
    """(names, their locations) of the listed sensors, or None after recording every bad name."""
    ok = True
    names: list[str] = []
    locs = []
    seen: dict[str, int] = {}
    for index, item in enumerate(list_node.items):
        item_path = f"{list_path}[{index}]"
        value = item.value if isinstance(item, ScalarNode) else None
        if not isinstance(value, str) or not world_schema.NAME.pattern.fullmatch(value):
            shown = describe(to_python(item))
            checker.error(item, f"{item_path}={shown}", f"is not a sensor name: a name "
                          f"{world_schema.NAME.rule}", kind="parameter")
            ok = False
            continue
        if value in seen:
            checker.error(item, f"{item_path}={describe(value)}", f"duplicate sensor (same as "
                          f"{list_path}[{seen[value]}]); every subset would run twice", kind="parameter")
            ok = False
            continue
        seen[value] = index
        if sensors is not None and value not in sensors:
            near = suggest(value, sensors)
            listed = ", ".join(sensors) or "none"
            checker.error(item, f"{item_path}={describe(value)}",
                          f"no such sensor in world.sensors{near} Sensors: {listed}" if near else
                          f"no such sensor in world.sensors; sensors: {listed}", kind="parameter")
            ok = False
            continue
        names.append(value)
        locs.append(item.loc)
    return (names, locs) if ok else None


def _subsets(names: list[str], locs: list[Any], list_node: SeqNode,
             path: str) -> tuple[list[Any], list[Node], list[str]]:
    """Every subset of the sensors failed ``dead``, by size, then in list order."""
    values, nodes, sources = [], [], []
    for size in range(len(names) + 1):
        for subset in itertools.combinations(range(len(names)), size):
            values.append([{"sensor": names[i], "mode": "dead"} for i in subset])
            # each generated failure sits where its sensor is named, so errors point there
            failures = [MapNode({"sensor": ScalarNode(names[i], locs[i]), "mode": ScalarNode("dead", locs[i])},
                                {"sensor": locs[i], "mode": locs[i]}, locs[i]) for i in subset]
            nodes.append(SeqNode(failures, list_node.loc))
            sources.append(f"{path} (subset [{', '.join(names[i] for i in subset)}])")
    return values, nodes, sources
