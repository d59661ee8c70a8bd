"""Boundary mode: the largest value of one parameter that still passes, the others fixed.

Along the parameter's grid (a continuous range's, or an increasing list of
numbers) the search bisects between a passing and a failing index until they
are neighbours, one case per probe; then it runs ``repeats`` repeats (their own
case ids and seeds) at both sides of the boundary, so the statement rests on
more than one lucky run: the largest passing value with the Clopper-Pearson
upper bound on its failure probability, and the smallest failing value with
its failure count.  Bisection assumes one boundary along the parameter (passing
below, failing above); a repeat that contradicts it is reported, not hidden.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from railcert.harness import outcomes
from railcert.harness.errors import Loc
from railcert.harness.scenario.schema import describe
from railcert.harness.search.engine import Trace, evaluate_point
from railcert.harness.search.points import PointRunner
from railcert.harness.search.space import SearchSpace, input_error
from railcert.reports.stats import clopper_pearson_upper

__all__ = ["Boundary", "find_boundary", "CONFIDENCE"]

#: The confidence level of the boundary statement.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Boundary:
    """Where a requirement stops holding along one parameter."""

    parameter: str
    fixed: Mapping[str, Any]                 #: the other axes' values
    passing: Any | None                      #: largest value that passed (None: the lowest already fails)
    failing: Any | None                      #: smallest value that failed (None: the whole range passes)
    step: Any | None                         #: failing - passing (the grid step at the boundary)
    passing_failures: int = 0                #: failures among the repeats at ``passing``
    failing_failures: int = 0                #: failures among the repeats at ``failing``
    repeats: int = 0                         #: repeats run at each side
    probes: int = 0                          #: bisection probes (one case each)

    @property
    def upper_failure_probability(self) -> float | None:
        """Clopper-Pearson upper bound (:data:`CONFIDENCE`) on the failure probability at ``passing``."""
        if self.passing is None or not self.repeats:
            return None
        return float(clopper_pearson_upper(self.passing_failures, self.repeats, 1 - CONFIDENCE))

    def statement(self) -> str:
        """The boundary in one sentence, with its confidence."""
        name = self.parameter
        if self.passing is None:
            return (f"{name}: already the lowest value {describe(self.failing)} fails ({self.failing_failures}/"
                    f"{self.repeats} repeats); no passing value in the range")
        if self.failing is None:
            return (f"{name}: the whole range passes up to {describe(self.passing)} ({self.repeats - self.passing_failures}"
                    f"/{self.repeats} repeats at the top); no boundary inside it")
        bound = self.upper_failure_probability
        text = (f"{name}: largest passing value {describe(self.passing)}, smallest failing value "
                f"{describe(self.failing)} (step {describe(self.step)}); at {describe(self.passing)} "
                f"{self.repeats - self.passing_failures}/{self.repeats} repeats passed, failure probability ≤ "
                f"{100 * bound:.1f} % at {100 * CONFIDENCE:.0f} % confidence (Clopper-Pearson); at "
                f"{describe(self.failing)} {self.failing_failures}/{self.repeats} repeats failed")
        if self.passing_failures:
            text += "; the passing side also failed in some repeats: the boundary is not sharp there"
        return text


def _fails(space: SearchSpace, runner: PointRunner, trace: Trace, point: dict) -> bool:
    return evaluate_point(space, runner, trace, point, phase="boundary").outcome == outcomes.FAILED


def find_boundary(space: SearchSpace, runner: PointRunner, trace: Trace, parameter: str, fixed: Mapping[str, int],
                  *, repeats: int, loc: Loc, path: str) -> Boundary:
    """Bisect along ``parameter`` with the other axes at the grid indices ``fixed``; repeats at the boundary.

    Raises
    ------
    SearchInputError
        ``parameter`` is no axis of the file, or its values are not ordered numbers.
    """
    try:
        dim = space.dimension(parameter)
    except KeyError:
        axes = ", ".join(d.axis.name for d in space.dimensions)
        raise input_error(loc, f"{path}={describe(parameter)}", f"is not an axis of the file; axes: {axes}") from None
    if not dim.ordered:
        raise input_error(loc, f"{path}={describe(parameter)}", "a boundary needs ordered numbers: a range "
                          "{from, to} or {from, to, step}, or a list of increasing numbers")
    point = dict(fixed)
    low, high = 0, dim.size - 1
    probes = 0

    def probe(index: int) -> bool:
        nonlocal probes
        probes += 1
        return _fails(space, runner, trace, {**point, parameter: index})

    if probe(low):
        return _sides(space, runner, dim, point, parameter, None, low, repeats, probes, trace.requirement)
    if not probe(high):
        return _sides(space, runner, dim, point, parameter, high, None, repeats, probes, trace.requirement)
    while high - low > 1:
        middle = (low + high) // 2
        if probe(middle):
            high = middle
        else:
            low = middle
    return _sides(space, runner, dim, point, parameter, low, high, repeats, probes, trace.requirement)


def _sides(space: SearchSpace, runner: PointRunner, dim, point: dict, parameter: str, passing: int | None,
           failing: int | None, repeats: int, probes: int, requirement: str) -> Boundary:
    """Run ``repeats`` repeats at the passing and failing index and count their failures."""
    counts = {}
    for index in (passing, failing):
        if index is None:
            continue
        indices = {**point, parameter: index}
        records = runner.run(space.case_id(indices), space.values(indices), repeats=repeats)
        counts[index] = sum(outcomes.row_outcome(r["row"], requirement) == outcomes.FAILED for r in records)
    value = dim.value
    return Boundary(parameter=parameter, fixed={name: space.dimension(name).value(i) for name, i in point.items()
                                                if name != parameter},
                    passing=None if passing is None else value(passing),
                    failing=None if failing is None else value(failing),
                    step=None if passing is None or failing is None else _step(value(failing), value(passing)),
                    passing_failures=counts.get(passing, 0), failing_failures=counts.get(failing, 0),
                    repeats=repeats, probes=probes)


def _step(high: Any, low: Any) -> Any:
    step = high - low
    return float(f"{step:.12g}") if isinstance(step, float) else step
