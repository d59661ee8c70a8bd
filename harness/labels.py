"""Readable, stable names and keywords of a campaign's cases (pytest items, JUnit test cases, the report).

``case_label`` names a case from its axis values and repeat
(``h1.7-lat0.0-standing-50kmh-r0``); ``case_markers`` gives the marker names
of its axis values (``standing``, ``speed_kmh_50``); ``case_keywords`` adds
the case id and every parameter, fixed or varied, so that ``pytest -k
93ff2214c5c0`` or ``-k "posture_lying"`` selects cases.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.harness.expand import Case
    from railcert.harness.scenario.loader import ScenarioSpec

__all__ = ["case_label", "case_markers", "case_keywords", "marker_name"]

#: Axis name stems shortened in item names (others are used whole).
_ABBREVIATIONS = {"height": "h", "lateral": "lat", "distance": "d", "radius": "r", "visibility": "vis"}
#: Unit suffixes written after the value (``50kmh``) rather than as a prefix name.
_TRAILING_UNITS = ("kmh", "mps", "hz", "mm_h")


def case_label(spec: ScenarioSpec, case: Case) -> str:
    """A readable, stable item name from the case's axis values and repeat."""
    parts = []
    for axis in spec.axes:
        value = case.params[axis.name]
        if isinstance(value, str):
            parts.append(value)
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if isinstance(value, float) and math.isinf(value):
                text = "inf"
            elif isinstance(value, float):
                text = repr(value)  # 1.7, 0.0: the value as written
            else:
                text = str(value)
            stem, _, unit = axis.name.rpartition("_")
            if unit in _TRAILING_UNITS:
                parts.append(f"{text}{unit}")
                continue
            if axis.name.endswith("_mm_h"):
                parts.append(f"{text}mmh")
                continue
            base = stem or axis.name
            parts.append(f"{_ABBREVIATIONS.get(base, base)}{text}")
            continue
        parts.append(f"{axis.name}{case.axis_indices[axis.name]}")
    parts.append(f"r{case.repeat}")
    return "-".join(parts)


def marker_name(text: str) -> str:
    """A valid marker/keyword name from any text (non-word characters become ``_``)."""
    return re.sub(r"\W", "_", text).strip("_") or "value"


def case_markers(spec: ScenarioSpec, case: Case) -> list[str]:
    """Marker names of a case's axis values (``standing``, ``speed_kmh_50``)."""
    markers = []
    for axis in spec.axes:
        value = case.params[axis.name]
        if isinstance(value, str):
            markers.append(marker_name(value))
        shown = value if isinstance(value, str) else ("inf" if isinstance(value, float) and math.isinf(value)
                                                      else f"{value:g}" if isinstance(value, (int, float)) else
                                                      str(case.axis_indices[axis.name]))
        markers.append(marker_name(f"{axis.name}_{shown}"))
    return markers


def _value_text(value) -> str:
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return f"{value:g}"
    return str(value)


def case_keywords(spec: ScenarioSpec, case: Case) -> list[str]:
    """Keywords of a case: its id, the axis markers, and ``<parameter>_<value>`` for every parameter."""
    keywords = [case.case_id, *case_markers(spec, case)]
    for name, value in case.params.items():
        if isinstance(value, (str, int, float, bool)) or value is None:
            keywords.append(marker_name(f"{name}_{_value_text(value)}"))
            if isinstance(value, str):
                keywords.append(marker_name(value))
        else:
            keywords.append(marker_name(name))
    return list(dict.fromkeys(keywords))
