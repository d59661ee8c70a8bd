"""The verdict machinery of the tool validation: :class:`Check`, :func:`compare` and the registry.

A check compares a *measured* value (what railcert computes through its public
functions, the real ray engines included) with an *expected* value taken from
an independent reference (an analytic formula evaluated separately, a data
sheet, a paper) under a stated tolerance.  The comparison is deliberately
simple and the same for every check:

* ``comparison="abs"``: pass when ``|measured - expected| <= tolerance``
  for every element;
* ``comparison="rel"``: pass when ``|measured - expected| <= tolerance * |expected|``
  for every element.

Anything that is not a finite number (NaN, inf, a missing element, a shape
mismatch) fails: a check can never pass by accident because a measurement
came back empty.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from railcert.harness.errors import RailcertError

__all__ = [
    "ToolCheckError",
    "Check",
    "CHECKS",
    "COMPARISONS",
    "compare",
    "make_check",
    "register",
    "tolerance_used",
]

#: How :func:`compare` measures a deviation against the tolerance.
COMPARISONS = ("abs", "rel")


class ToolCheckError(RailcertError, ValueError):
    """A tool-validation input is invalid (an unknown check id, a bad tolerance); the message names it."""


@dataclass(frozen=True)
class Check:
    """The outcome of one validation check, one row of the tool-validation report.

    Attributes
    ----------
    id : str
        Stable identifier, ``family.name`` (e.g. ``"lidar.ring-radii.utexas"``).
    title : str
        One line for the report.
    quantity : str
        What is compared (e.g. "ring radius on flat ground per laser").
    unit : str
        Unit of ``expected``, ``measured`` and (for ``comparison="abs"``) ``tolerance``.
    reference : str
        Where the expected value comes from: equation, paper (with DOI), data sheet.
    expected, measured : tuple of float
        One value per compared point (``labels`` names them); a scalar check has one.
    tolerance : float
        Absolute (in ``unit``) or relative (a fraction), see ``comparison``.
    comparison : {"abs", "rel"}
    verdict : {"pass", "fail"}
    labels : tuple of str
        Name of each compared point (laser id, radius, ...), same length as ``expected``.
    max_deviation : float
        Largest ``|measured - expected|`` (absolute, in ``unit``); NaN when not computable.
    tolerance_used : float
        Largest ratio of a point's deviation to its allowed deviation (``<= 1`` passes);
        NaN when not computable.
    method : str
        How ``measured`` was obtained (functions called, scene, seeds).
    tolerance_basis : str
        Why the tolerance is what it is.
    detail : str
        Further facts measured on the way (counts, engine used).
    error : str
        Empty, or the exception that stopped the check (the verdict is then "fail").
    """

    id: str
    title: str
    quantity: str
    unit: str
    reference: str
    expected: tuple[float, ...]
    measured: tuple[float, ...]
    tolerance: float
    comparison: str
    verdict: str
    labels: tuple[str, ...] = ()
    max_deviation: float = math.nan
    tolerance_used: float = math.nan
    method: str = ""
    tolerance_basis: str = ""
    detail: str = ""
    error: str = ""

    @property
    def passed(self) -> bool:
        return self.verdict == "pass"

    def to_json(self) -> dict:
        """The check as a JSON object; non-finite numbers become ``None`` (JSON has no NaN)."""
        return {
            "id": self.id,
            "title": self.title,
            "quantity": self.quantity,
            "unit": self.unit,
            "reference": self.reference,
            "expected": [_json_number(v) for v in self.expected],
            "measured": [_json_number(v) for v in self.measured],
            "tolerance": _json_number(self.tolerance),
            "comparison": self.comparison,
            "verdict": self.verdict,
            "labels": list(self.labels),
            "max_deviation": _json_number(self.max_deviation),
            "tolerance_used": _json_number(self.tolerance_used),
            "method": self.method,
            "tolerance_basis": self.tolerance_basis,
            "detail": self.detail,
            "error": self.error,
        }


def _json_number(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _as_tuple(values) -> tuple[float, ...]:
    array = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if array.ndim != 1:
        raise ToolCheckError(f"values of shape {array.shape}: a check compares a flat list of numbers")
    return tuple(float(v) for v in array)


def compare(expected: float | Sequence[float], measured: float | Sequence[float], tolerance: float,
            comparison: str = "abs") -> tuple[bool, float]:
    """Whether ``measured`` agrees with ``expected`` within ``tolerance``, and the largest deviation.

    Parameters
    ----------
    expected, measured : float or sequence of float
        Same length; a non-finite element on either side fails.
    tolerance : float
        ``>= 0``; absolute (in the values' unit) for ``"abs"``, a fraction of
        ``|expected|`` for ``"rel"``.
    comparison : {"abs", "rel"}

    Returns
    -------
    passed : bool
    max_deviation : float
        Largest ``|measured - expected|``; NaN when the lengths differ or nothing is finite.

    Raises
    ------
    ToolCheckError
        A negative or non-finite tolerance, or an unknown comparison.
    """
    if comparison not in COMPARISONS:
        raise ToolCheckError(f"comparison={comparison!r}: allowed {list(COMPARISONS)}")
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ToolCheckError(f"tolerance={tolerance!r}: must be a finite number >= 0")
    e = np.asarray(_as_tuple(expected))
    m = np.asarray(_as_tuple(measured))
    if e.shape != m.shape or len(e) == 0:
        return False, math.nan
    deviation = np.abs(m - e)
    finite = np.isfinite(deviation)
    max_deviation = float(deviation[finite].max()) if finite.any() else math.nan
    if not finite.all():
        return False, max_deviation
    bound = tolerance if comparison == "abs" else tolerance * np.abs(e)
    return bool(np.all(deviation <= bound)), max_deviation


def tolerance_used(expected: float | Sequence[float], measured: float | Sequence[float], tolerance: float,
                   comparison: str = "abs") -> float:
    """Largest ``|measured - expected| / allowed`` over the points (0 where both are 0; NaN if not computable)."""
    e = np.asarray(_as_tuple(expected))
    m = np.asarray(_as_tuple(measured))
    if e.shape != m.shape or len(e) == 0:
        return math.nan
    deviation = np.abs(m - e)
    bound = np.full(e.shape, float(tolerance)) if comparison == "abs" else float(tolerance) * np.abs(e)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(deviation == 0, 0.0, deviation / bound)
    return float(ratio.max()) if np.all(np.isfinite(deviation)) else math.nan


def make_check(*, id: str, title: str, quantity: str, unit: str, reference: str, expected: float | Sequence[float],
               measured: float | Sequence[float], tolerance: float, comparison: str = "abs", labels: Sequence[str] = (),
               method: str = "", tolerance_basis: str = "", detail: str = "") -> Check:
    """A :class:`Check` with its verdict from :func:`compare`.

    Raises
    ------
    ToolCheckError
        ``labels`` given with a length other than ``expected``'s, or a bad tolerance.
    """
    e, m = _as_tuple(expected), _as_tuple(measured)
    labels = tuple(str(label) for label in labels)
    if labels and len(labels) != len(e):
        raise ToolCheckError(f"check {id}: labels has {len(labels)} entries for {len(e)} expected values")
    passed, max_deviation = compare(e, m, tolerance, comparison)
    return Check(id=id, title=title, quantity=quantity, unit=unit, reference=reference, expected=e, measured=m,
                 tolerance=float(tolerance), comparison=comparison, verdict="pass" if passed else "fail",
                 labels=labels, max_deviation=max_deviation,
                 tolerance_used=tolerance_used(e, m, tolerance, comparison), method=method, tolerance_basis=tolerance_basis,
                 detail=detail)


@dataclass(frozen=True)
class _Entry:
    id: str
    title: str
    function: Callable[..., Check]
    uses_engine: bool = field(default=False)


#: Every check of the validation suite by id, in report order (filled by :func:`register`).
CHECKS: dict[str, _Entry] = {}


def register(id: str, title: str, *, uses_engine: bool = False
            ) -> Callable[[Callable[..., Check]], Callable[..., Check]]:
    """Decorator: add a check function to :data:`CHECKS` under ``id``.

    The function takes keyword arguments only (its reference values and model
    functions, so that a test can pass a wrong one) and returns a :class:`Check`
    with that ``id``.  ``uses_engine`` checks also take ``engine_name``.
    """

    def decorate(function):
        if id in CHECKS:
            raise ToolCheckError(f"check id {id!r} is registered twice ({CHECKS[id].function.__qualname__} and "
                                 f"{function.__qualname__}); ids must be unique")
        CHECKS[id] = _Entry(id, title, function, uses_engine)
        return function

    return decorate
