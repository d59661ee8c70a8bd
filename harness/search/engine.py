"""Falsification with Hypothesis: its engine draws points of the space, the case runner judges them, its
shrinker reduces the first failure to the simplest failing point.

The property is "requirement REQ does not fail" (:mod:`railcert.harness.outcomes`:
the point's repeat-0 case has outcome ``failed``); a crashed case is no
failure (it is counted, and makes the search's evidence incomplete).  Hypothesis
runs with explicit settings -- ``max_examples`` the budget, the phases
explicit, reuse, generate and shrink, no deadline, its health checks off (a
case takes seconds and constraints filter points), a seed from ``--seed`` --
and its example database in ``DIR/hypothesis``, so a search started again on
the same directory first replays what it found; every point already run is
read from its record instead of run again.

The budget counts distinct points evaluated, generation and shrinking
together; once it is spent, points not evaluated yet count as passing, so the
shrinker stops at the simplest failure it could afford.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Callable

from railcert.harness import outcomes
from railcert.harness.expand import canonical_json, json_safe
from railcert.harness.search.points import PointRunner
from railcert.harness.search.space import SearchSpace

__all__ = ["Evaluation", "Trace", "falsify"]


@dataclass(frozen=True)
class Evaluation:
    """One point the search tried: its grid indices, values, case id, outcome, cause, and the phase it was tried in."""

    number: int                   #: 1, 2, ... in the order tried
    case_id: str
    indices: dict
    values: dict
    outcome: str                  #: of the requirement (railcert.harness.outcomes)
    cause: str | None
    phase: str                    #: "generate" before the first failure, "shrink" after, "boundary"
    run: bool                     #: False: the record was already in the run directory

    def to_json(self) -> dict[str, Any]:
        """JSON-ready (the trace file's line)."""
        return {"number": self.number, "case_id": self.case_id, "values": json_safe(self.values),
                "indices": self.indices, "outcome": self.outcome, "cause": self.cause, "phase": self.phase,
                "run": self.run}


@dataclass
class Trace:
    """Every evaluation of a search, in order, and the failing ones' simplicity."""

    requirement: str
    evaluations: list[Evaluation] = field(default_factory=list)
    by_case: dict[str, Evaluation] = field(default_factory=dict)
    listener: Callable[[Evaluation], None] | None = None   #: told of every new evaluation

    @property
    def failures(self) -> list[Evaluation]:
        """The evaluations whose requirement failed, in the order tried."""
        return [e for e in self.evaluations if e.outcome == outcomes.FAILED]

    @property
    def first_failure(self) -> Evaluation | None:
        """The first failing evaluation (its number: evaluations until the first failure)."""
        failures = self.failures
        return failures[0] if failures else None


def evaluate_point(space: SearchSpace, runner: PointRunner, trace: Trace, indices: dict, *, phase: str) -> Evaluation:
    """Run (or read) the repeat-0 case of a point and add its evaluation to ``trace``."""
    case_id = space.case_id(indices)
    known = trace.by_case.get(case_id)
    if known is not None:
        return known
    before = runner.ran
    record = runner.run(case_id, space.values(indices), repeats=1)[0]
    row = record["row"]
    outcome = outcomes.row_outcome(row, trace.requirement)
    evaluation = Evaluation(len(trace.evaluations) + 1, case_id, dict(indices), space.values(indices), outcome,
                            row.get(outcomes.cause_column(trace.requirement)), phase, runner.ran > before)
    trace.evaluations.append(evaluation)
    trace.by_case[case_id] = evaluation
    if trace.listener is not None:
        trace.listener(evaluation)
    return evaluation


def _database_key(space: SearchSpace, requirement: str) -> bytes:
    """The database key of a search: the scenario, its axes as searched, and the requirement."""
    axes = [[dim.axis.name, dim.size, dim.towards, str(dim.axis.continuous or ""),
             [canonical_json(v) for v in dim.axis.values]] for dim in space.dimensions]
    text = json.dumps({"scenario": space.spec.path, "campaign": space.spec.campaign, "requirement": requirement,
                       "axes": axes}, sort_keys=True)
    return hashlib.sha256(text.encode()).digest()


def _strategy(space: SearchSpace):
    """Points as ``{axis: grid index}``: integers over a range's ranks, ``sampled_from`` a list in rank order."""
    from hypothesis import strategies as st  # heavy: hypothesis, only a search loads it

    parts = {}
    for dim in space.dimensions:
        if dim.axis.continuous is not None:
            parts[dim.axis.name] = st.integers(0, dim.size - 1).map(dim.index_of_rank)
        else:
            parts[dim.axis.name] = st.sampled_from([dim.index_of_rank(rank) for rank in range(dim.size)])
    return st.fixed_dictionaries(parts)


def falsify(space: SearchSpace, runner: PointRunner, trace: Trace, *, budget: int, seed: int,
            database_dir: str, resume: bool = False) -> Evaluation | None:
    """Search for a point failing ``trace.requirement``; returns the simplest failure found (None: none).

    Parameters
    ----------
    budget : int
        Most distinct points evaluated (Hypothesis's ``max_examples`` too).
    seed : int
        Seeds Hypothesis's random generator: the same seed, the same points.
    database_dir : str
        Hypothesis's :class:`~hypothesis.database.DirectoryBasedExampleDatabase`.
    resume : bool
        The run directory holds an earlier session of this search: a failure replayed from the database is
        shrunk further by a second pass (see the code).
    """
    from hypothesis import assume  # heavy: hypothesis, only a search loads it

    def fails(indices: dict) -> bool:
        assume(space.allowed(indices))  # a point a constraint removes is never run
        case_id = space.case_id(indices)
        if case_id not in trace.by_case and len(trace.evaluations) >= budget:
            return False  # the budget is spent: what was not evaluated counts as passing
        phase = "shrink" if trace.first_failure is not None else "generate"
        return evaluate_point(space, runner, trace, indices, phase=phase).outcome == outcomes.FAILED

    found = [_hypothesis_pass(space, trace, fails, budget=budget, seed=seed, database_dir=database_dir,
                              reuse=True)]
    if found[0] is not None and resume:
        # Hypothesis does not shrink an example it replays from its database (it was shrunk when saved), but a
        # search killed while shrinking saved one half-way: a second pass generates the same points again with
        # the same seed (read from their records, free) and its shrinker goes on from where the first stopped
        found.append(_hypothesis_pass(space, trace, fails, budget=budget, seed=seed, database_dir=database_dir,
                                      reuse=False))
    failing = [indices for indices in found if indices is not None]
    if not failing:
        return None
    return trace.by_case[space.case_id(min(failing, key=space.simplicity))]


def _hypothesis_pass(space: SearchSpace, trace: Trace, fails: Callable[[dict], bool], *, budget: int, seed: int,
                     database_dir: str, reuse: bool) -> dict | None:
    """One run of Hypothesis's engine on ``fails``; the simplest failing point's grid indices (None: none)."""
    from hypothesis import HealthCheck, Phase, Verbosity, given, settings  # heavy: hypothesis
    from hypothesis import seed as seeded  # heavy: hypothesis
    from hypothesis.database import DirectoryBasedExampleDatabase  # heavy: hypothesis
    from hypothesis.errors import Unsatisfiable  # heavy: hypothesis

    last: list[dict] = []
    phases = (Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink) if reuse else (Phase.generate, Phase.shrink)

    # hypothesis.find with a seed would leave the database out (an explicit @seed turns it off): the same
    # test as find's, with the settings applied over the seed, so both hold
    @settings(max_examples=budget, phases=phases, database=DirectoryBasedExampleDatabase(database_dir),
              deadline=None, suppress_health_check=list(HealthCheck), derandomize=False, report_multiple_bugs=False,
              verbosity=Verbosity.quiet)
    @seeded(seed)
    @given(_strategy(space))
    def property_holds(indices: dict) -> None:
        if fails(indices):
            last[:] = [indices]
            raise _Falsified

    property_holds._hypothesis_internal_database_key = _database_key(space, trace.requirement)
    try:
        property_holds()
    except _Falsified:
        return last[0]
    except Unsatisfiable:
        return None
    return None


class _Falsified(Exception):
    """The requirement failed at the point drawn (Hypothesis's failure, shrunk to the simplest)."""
