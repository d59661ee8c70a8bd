"""Search vs random sampling vs pairwise enumeration: evaluations until the first failure, boundary error.

The family is the shipped person-on-track campaign (``scenarios/person_on_track.yaml``: height × lateral ×
posture lists, speed 10-50 km/h), its speed made a searched range ``{from: 10, to: 50, resolution: 0.5}``
for the search and random sampling, and left at the file's ``step: 10`` for pairwise enumeration.

By default the evaluation is SYNTHETIC: a real person-on-track case simulates 10-20 s of HDL-64E frames,
about 8 s per case on the 2-core development machine, so hundreds of evaluations per method and seed (and
the dense grid) would take hours.  Each point is judged instead by a fixed oracle over the family's
parameters: REQ-OD-001 fails when

    speed_kmh > 36 + 8 (height_m - 1.2) / 0.7 + {standing: 8, crouching: 4, lying: 0}

(a lower, lying person is seen later, so the train may go less fast; lateral_m plays no part).  The numbers
are the benchmark's, not physics; what is measured is how each method finds a failure and its boundary.
The search itself is railcert's (:mod:`railcert.harness.search`: the space, Hypothesis's engine and
shrinker, boundary bisection), with the oracle in place of the case runner.

Per method, with the same number of evaluations: how many until the first failure, and the boundary it
reports along ``speed_kmh`` at its simplest failing combination of the other axes (the smallest failing
speed it evaluated there) against the boundary a dense grid (every 0.5 km/h) finds at that combination.

``--real`` judges every point by a real case instead (the reference detector, the default engine, in this
process; one run directory for all methods, so a point two of them, or the dense grid, evaluate runs once):
use it with a small budget and a coarse ``--resolution``.

Run: ``python benchmarks/bench_search.py [--seeds 5] [--budget 20] [--real] [--resolution 0.5]``; prints a
Markdown table and, last, one JSON line.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import pathlib
import statistics
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.harness import outcomes  # noqa: E402
from railcert.harness.expand import expand  # noqa: E402
from railcert.harness.scenario import load_scenario  # noqa: E402
from railcert.harness.scenario.spec import SearchSettings  # noqa: E402
from railcert.harness.search.boundary import find_boundary  # noqa: E402
from railcert.harness.search.engine import Trace, evaluate_point, falsify  # noqa: E402
from railcert.harness.search.space import build_space  # noqa: E402
from railcert.harness.errors import Loc  # noqa: E402

REQUIREMENT = "REQ-OD-001"
POSTURE_KMH = {"standing": 8.0, "crouching": 4.0, "lying": 0.0}


def fails(params: dict) -> bool:
    """The synthetic oracle (module docstring)."""
    limit = 36.0 + 8.0 * (float(params["height_m"]) - 1.2) / 0.7 + POSTURE_KMH[params["posture"]]
    return float(params["speed_kmh"]) > limit + 1e-9


class OracleRunner:
    """The case runner's interface (:class:`railcert.harness.search.points.PointRunner`) over the oracle."""

    def __init__(self, space) -> None:
        self.space, self.ran, self.seen = space, 0, {}

    def run(self, case_id: str, values: dict, *, repeats: int = 1) -> list[dict]:
        params = {**dict(self.space.spec.parameters), **values}
        outcome = outcomes.FAILED if fails(params) else outcomes.PASSED
        self.ran += case_id not in self.seen
        self.seen[case_id] = outcome
        row = {outcomes.outcome_column(REQUIREMENT): outcome, outcomes.cause_column(REQUIREMENT):
               "detected_too_late" if outcome == outcomes.FAILED else None}
        return [{"row": row}] * repeats


def real_runner(space, out: pathlib.Path):
    """Real cases in this process (reference detector, the default engine), one run directory for every method:
    a point two methods (or the dense grid) evaluate runs once."""
    from railcert.harness.campaign import prepare_run  # heavy: the simulation stack, only with --real
    from railcert.harness.search.points import PointRunner  # heavy: as above
    from railcert.sensors.engines import default_engine_name  # heavy: as above

    engine = default_engine_name()
    prepare_run(space.spec, out, engine=engine, detector="reference", all_cases=[])
    return PointRunner(space.spec, out, engine, "reference", in_process=True, note=lambda text: None)


def judge(space, runner, values: dict) -> str:
    """The outcome of REQ-OD-001 at a point given by its values."""
    index = {dim.axis.name: _index(dim, values[dim.axis.name]) for dim in space.dimensions}
    record = runner.run(space.case_id(index), space.values(index), repeats=1)[0]
    return outcomes.row_outcome(record["row"], REQUIREMENT)


def _variant(folder: pathlib.Path, speed: str, expansion: str) -> pathlib.Path:
    """The shipped file with another speed axis and expansion, one repeat (a copy; its rig by absolute path)."""
    original = ROOT / "scenarios" / "person_on_track.yaml"
    text = original.read_text()
    for old, new in (("  speed_kmh: {from: 10, to: 50, step: 10}", f"  speed_kmh: {speed}"),
                     ("expand: full", f"expand: {expansion}"), ("repeats: 5", "repeats: 1"),
                     ("extends: common/branch_line.yaml", f"extends: {original.parent / 'common' / 'branch_line.yaml'}")):
        if old not in text:
            raise SystemExit(f"{original}: no line {old!r}; update benchmarks/bench_search.py")
        text = text.replace(old, new)
    path = folder / f"person_on_track-{expansion}.yaml"
    path.write_text(text)
    return path


def _dense_boundary(space, runner, others: dict) -> float:
    """The smallest failing speed at the other axes' values ``others``, every grid speed evaluated."""
    dim = space.dimension("speed_kmh")
    failing = [dim.value(i) for i in range(dim.size)
               if judge(space, runner, {**others, "speed_kmh": dim.value(i)}) == outcomes.FAILED]
    return min(failing) if failing else float("nan")


def _report(space, runner, evaluated: list[tuple[dict, str]], first: int | None) -> dict:
    """What a method reports from its evaluations ``[(values, outcome)]``: the simplest failure, and along speed
    at its other axes the smallest failing speed evaluated there, against the dense grid's."""
    failures = [values for values, outcome in evaluated if outcome == outcomes.FAILED]
    if not failures:
        return {"first_failure": None, "reported_kmh": None, "dense_kmh": None, "error_kmh": None}
    index = {dim.axis.name: dim for dim in space.dimensions}
    simplest = min(failures, key=lambda v: tuple(index[n].rank_of_index(_index(index[n], v[n])) for n in index))
    others = {name: value for name, value in simplest.items() if name != "speed_kmh"}
    at = [v["speed_kmh"] for v in failures if all(v[n] == others[n] for n in others)]
    dense = _dense_boundary(space, runner, others)
    return {"first_failure": first, "reported_kmh": min(at), "dense_kmh": dense, "error_kmh": abs(min(at) - dense),
            "at": others}


def _index(dim, value) -> int:
    return next(i for i in range(dim.size) if dim.value(i) == value)


def hypothesis_search(space, runner, budget: int, seed: int) -> tuple[list, int | None, int]:
    trace = Trace(REQUIREMENT)
    with tempfile.TemporaryDirectory() as database:
        minimal = falsify(space, runner, trace, budget=budget, seed=seed, database_dir=database)
    first = trace.first_failure.number if trace.first_failure else None
    if minimal is not None:
        find_boundary(space, runner, trace, "speed_kmh", dict(minimal.indices), repeats=1, loc=Loc("bench", 1, 1),
                      path="--boundary")
    return [(e.values, e.outcome) for e in trace.evaluations], first, len(trace.evaluations)


def random_sampling(space, runner, budget: int, seed: int) -> tuple[list, int | None]:
    rng = np.random.default_rng(seed)
    trace, tried = Trace(REQUIREMENT), set()
    while len(trace.evaluations) < budget:
        point = {dim.axis.name: int(rng.integers(dim.size)) for dim in space.dimensions}
        if not space.allowed(point) or space.case_id(point) in tried:
            continue
        tried.add(space.case_id(point))
        evaluate_point(space, runner, trace, point, phase="generate")
    first = trace.first_failure.number if trace.first_failure else None
    return [(e.values, e.outcome) for e in trace.evaluations], first


def pairwise(space, runner, spec, budget: int) -> tuple[list, int | None, int]:
    cases = [case for case in expand(spec) if case.repeat == 0]
    names = [axis.name for axis in spec.axes]
    points = [{n: case.params[n] for n in names} for case in cases[:budget]]
    evaluated = [(values, judge(space, runner, values)) for values in points]
    first = next((i + 1 for i, (_, outcome) in enumerate(evaluated) if outcome == outcomes.FAILED), None)
    return evaluated, first, len(cases)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--budget", type=int, default=20, help="Hypothesis's budget before boundary bisection")
    parser.add_argument("--real", action="store_true", help="real cases (reference detector) instead of the oracle")
    parser.add_argument("--resolution", type=float, default=0.5, help="the speed grid, km/h")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        rows = _compare(pathlib.Path(folder), args)
    _print_table(rows, args)
    return 0


def _compare(folder: pathlib.Path, args) -> dict:
    searched = load_scenario(_variant(folder, f"{{from: 10, to: 50, resolution: {args.resolution:g}}}", "full"),
                             scenario_root="/")
    stepped = load_scenario(_variant(folder, "{from: 10, to: 50, step: 10}", "pairwise"), scenario_root="/")
    space = build_space(searched, SearchSettings())
    runner = real_runner(space, folder / "run") if args.real else OracleRunner(space)
    rows = {"hypothesis + boundary": [], "random sampling": [], "pairwise (speed step 10)": []}
    for seed in range(args.seeds):
        evaluated, first, total = hypothesis_search(space, runner, args.budget, seed)
        rows["hypothesis + boundary"].append({**_report(space, runner, evaluated, first), "evaluations": total})
        sampled, first_random = random_sampling(space, runner, total, seed)
        rows["random sampling"].append({**_report(space, runner, sampled, first_random), "evaluations": total})
        enumerated, first_pairwise, size = pairwise(space, runner, stepped, total)
        rows["pairwise (speed step 10)"].append({**_report(space, runner, enumerated, first_pairwise),
                                                 "evaluations": min(total, size), "covering_array": size})
    rows["cases run"] = runner.ran
    return rows


def _print_table(rows: dict, args) -> None:
    ran = rows.pop("cases run")
    print("| method | evaluations (mean) | until first failure (mean; none found) | boundary error km/h (mean, "
          f"max) | boundary within {args.resolution:g} km/h (runs) |")
    print("|---|---|---|---|---|")
    summary = {}
    for method, results in rows.items():
        firsts = [r["first_failure"] for r in results if r["first_failure"] is not None]
        errors = [r["error_kmh"] for r in results if r["error_kmh"] is not None]
        exact = sum(e <= args.resolution + 1e-9 for e in errors)
        summary[method] = {"evaluations": statistics.mean(r["evaluations"] for r in results),
                           "first_failure": statistics.mean(firsts) if firsts else None,
                           "none_found": len(results) - len(firsts),
                           "error_kmh_mean": statistics.mean(errors) if errors else None,
                           "error_kmh_max": max(errors) if errors else None, "within_step": exact,
                           "runs": len(results)}
        s = summary[method]
        first_text = f"{s['first_failure']:.1f}" if s["first_failure"] is not None else "-"
        error_text = f"{s['error_kmh_mean']:.2f}, {s['error_kmh_max']:.2f}" if errors else "-"
        print(f"| {method} | {s['evaluations']:.1f} | {first_text}; {s['none_found']} | {error_text} | "
              f"{exact}/{len(results)} |")
    family = "person-on-track (real cases, reference detector)" if args.real else "person-on-track (synthetic oracle)"
    print(json.dumps({"family": family, "budget": args.budget, "seeds": args.seeds, "resolution_kmh": args.resolution,
                      "cases_run": ran, "methods": summary}, sort_keys=True))


if __name__ == "__main__":
    raise SystemExit(main())
