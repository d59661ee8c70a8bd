"""Record validators shared by the schema and the sensor models' schema fragments.

A validator is called by :class:`railcert.harness.scenario.schema.Record`
after its fields are checked, as ``validator(values, node, path, checker)``:
``values`` are the converted field values (a validator may replace one, e.g.
a path by its absolute form), ``node`` the record's mapping node, ``path`` its
dotted path in the file.  Each reports through the checker, located at the
field it is about.
"""

from __future__ import annotations

import os
from typing import Any, Callable

from railcert.harness.scenario.nodes import MapNode
from railcert.harness.scenario.schema import Checker

__all__ = ["Validator", "path_exists", "one_of_numbers", "resolved_path"]

#: ``validator(values, node, path, checker)``, reporting through the checker.
Validator = Callable[[dict[str, Any], MapNode, str, Checker], None]


def resolved_path(value: str, node: MapNode, field_name: str, checker: Checker) -> str:
    """``value`` as a path relative to the scenario file that names it (absolute paths stay as they are)."""
    base = checker.context.get("base_dir_of", {}).get(node.items[field_name].loc.file)
    return value if os.path.isabs(value) or base is None else os.path.join(base, value)


def path_exists(field_name: str, suffixes: tuple[str, ...]) -> Validator:
    """A validator: ``field_name`` names an existing file with one of ``suffixes`` (any if empty).

    The value is replaced by its absolute path, resolved relative to the
    scenario file that names it (an included file's own folder).
    """
    def validator(values: dict[str, Any], node: MapNode, path: str, checker: Checker) -> None:
        value = values.get(field_name)
        if value is None:
            return
        resolved = resolved_path(value, node, field_name, checker)
        if suffixes and not value.lower().endswith(suffixes):
            checker.bad_value(node.items[field_name], f"{path}.{field_name}",
                              f"must be a {' or '.join(suffixes)} file")
        elif not os.path.isfile(resolved):
            checker.bad_value(node.items[field_name], f"{path}.{field_name}",
                              "file not found (paths are relative to the scenario file that names them)")
        else:
            values[field_name] = os.path.abspath(resolved)
    return validator


def one_of_numbers(field_name: str, allowed: tuple[float, ...]) -> Validator:
    """A validator: ``field_name``, when given, is one of the discrete ``allowed`` numbers."""
    def validator(values: dict[str, Any], node: MapNode, path: str, checker: Checker) -> None:
        value = values.get(field_name)
        if value is not None and value not in allowed:
            checker.bad_value(node.items[field_name], f"{path}.{field_name}",
                              f"must be one of {', '.join(f'{a:g}' for a in allowed)}")
    return validator
