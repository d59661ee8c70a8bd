"""What changed between two runs of one campaign, and whether it is a regression.

Per requirement, the pass rate ``passed / (passed + failed)`` of each run
(crashed and not-run cases carry no verdict, see
:mod:`railcert.harness.outcomes`), the change, Fisher's exact test of a drop
and both runs' Clopper-Pearson intervals.  A requirement *regresses* when its
pass rate drops by more than ``max_pass_rate_drop`` **and** the one-sided
Fisher p-value is below ``alpha``: a drop that chance explains as well is
reported but does not fail the night.

Per case: the flips (``pass->fail``, ``fail->pass``, new crashes) with their
parameters and replay commands, and the cases that only one run has (the
scenario changed).  Per metric (first-detection distance, false alarms): the
Mann-Whitney test and the median shift with a bootstrap interval.

References
----------
.. [1] R. A. Fisher, "On the interpretation of chi-squared from contingency tables, and the calculation of P",
   Journal of the Royal Statistical Society 85(1):87-94 (1922), doi:10.2307/2340521
.. [2] H. B. Mann and D. R. Whitney, "On a test of whether one of two random variables is stochastically larger
   than the other", Annals of Mathematical Statistics 18(1):50-60 (1947), doi:10.1214/aoms/1177730491
.. [3] C. J. Clopper and E. S. Pearson, Biometrika 26(4):404-413 (1934), doi:10.1093/biomet/26.4.404
.. [4] B. Efron, "Bootstrap methods: another look at the jackknife", Annals of Statistics 7(1):1-26 (1979),
   doi:10.1214/aos/1176344552
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import jinja2
from markupsafe import Markup
import numpy as np
import numpy.typing as npt
from scipy.stats import fisher_exact, mannwhitneyu

from railcert.harness import outcomes
from railcert.harness.errors import RailcertError
from railcert.harness.history.settings import DEFAULT_ALPHA, DEFAULT_MAX_PASS_RATE_DROP
from railcert.harness.history.store import RunData, _Borrowed, load_run, read_run
from railcert.reports.stats import clopper_pearson_interval, clopper_pearson_upper

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.harness.history.store import History

__all__ = ["DEFAULT_MAX_PASS_RATE_DROP", "DEFAULT_ALPHA", "BOOTSTRAP_SEED", "BOOTSTRAP_RESAMPLES", "DiffError",
           "RequirementChange", "Flip", "MetricShift", "Diff", "diff_runs", "median_shift", "load_ref",
           "render_text", "render_json", "render_html"]

#: The bootstrap's seed: the same two runs give the same interval on every machine.
BOOTSTRAP_SEED = 20251
#: Bootstrap resamples of the median shift.
BOOTSTRAP_RESAMPLES = 2000

PASS_TO_FAIL, FAIL_TO_PASS, NEW_CRASH = "pass->fail", "fail->pass", "new crash"


class DiffError(RailcertError):
    """Two runs that cannot be compared, or thresholds out of range."""


@dataclass(frozen=True)
class RequirementChange:
    """One requirement in both runs."""

    requirement: str
    baseline_passed: int
    baseline_n: int          #: cases with a verdict (passed + failed)
    candidate_passed: int
    candidate_n: int
    baseline_rate: float | None
    candidate_rate: float | None
    change: float | None     #: candidate_rate - baseline_rate
    p_value: float | None    #: one-sided Fisher exact test of a drop (None without verdicts on both sides)
    baseline_interval: tuple  #: two-sided 1 - alpha Clopper-Pearson interval of the pass rate (None, None) if n = 0
    candidate_interval: tuple
    baseline_failure_upper: float | None   #: one-sided 1 - alpha Clopper-Pearson upper bound of the failure rate
    candidate_failure_upper: float | None
    baseline_verdict: str
    candidate_verdict: str
    regression: bool


@dataclass(frozen=True)
class Flip:
    """A case whose outcome of a requirement changed between the runs."""

    case_id: str
    requirement: str
    kind: str                #: pass->fail, fail->pass or new crash
    baseline: str
    candidate: str
    cause: str | None        #: the candidate's failure cause
    params: dict
    replay: str | None       #: the candidate's replay command
    report: str | None       #: the candidate report's anchor of the case


@dataclass(frozen=True)
class MetricShift:
    """One metric over the cases of each run that have it."""

    metric: str
    baseline_n: int
    candidate_n: int
    baseline_median: float | None
    candidate_median: float | None
    shift: float | None      #: median(candidate) - median(baseline)
    interval: tuple          #: bootstrap 1 - alpha percentile interval of the shift
    p_value: float | None    #: two-sided Mann-Whitney U test


@dataclass(frozen=True)
class Diff:
    """The comparison of a candidate run with its baseline (:func:`diff_runs`)."""

    campaign: str
    baseline: dict           #: id, run_dir, created_utc, verdict, detector, commit, scenario_sha256
    candidate: dict
    max_pass_rate_drop: float
    alpha: float
    scenario_changed: bool
    requirements: tuple = ()
    flips: tuple = ()
    metrics: tuple = ()
    added_cases: tuple = ()
    removed_cases: tuple = ()

    @property
    def regressions(self) -> tuple:
        return tuple(r for r in self.requirements if r.regression)

    @property
    def exit_code(self) -> int:
        """1 when a requirement regressed past the thresholds, 0 otherwise."""
        return outcomes.EXIT_FAILED if self.regressions else outcomes.EXIT_OK

    def to_json(self) -> dict:
        return _json_safe(asdict(self) | {"regressions": [r.requirement for r in self.regressions],
                                          "exit_code": self.exit_code})


def _json_safe(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def load_ref(ref: str | os.PathLike | RunData, history: History | str | os.PathLike | None = None) -> RunData:
    """A run directory is read directly (whether or not it is in the history); any other reference (id, prefix,
    tag, ``last-green``) is resolved in ``history``."""
    if isinstance(ref, RunData):
        return ref
    if Path(os.fspath(ref)).is_dir():
        return read_run(ref)
    with _Borrowed(history, create=False) as store:
        return load_run(store, ref)


def median_shift(baseline: npt.ArrayLike, candidate: npt.ArrayLike, *, alpha: float = DEFAULT_ALPHA,
                 resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, tuple[float, float]]:
    """``median(candidate) - median(baseline)`` and its bootstrap percentile interval [4]_.

    Each sample is resampled with replacement ``resamples`` times from a
    generator seeded with ``seed``, so the interval is reproducible.

    References
    ----------
    .. [4] B. Efron, Annals of Statistics 7(1):1-26 (1979), doi:10.1214/aos/1176344552
    """
    a = np.asarray(baseline, dtype=np.float64)
    b = np.asarray(candidate, dtype=np.float64)
    rng = np.random.default_rng(seed)
    shifts = (np.median(rng.choice(b, size=(resamples, b.size)), axis=1)
              - np.median(rng.choice(a, size=(resamples, a.size)), axis=1))
    low, high = np.quantile(shifts, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(np.median(b) - np.median(a)), (float(low), float(high))


def _rate(passed: int, n: int) -> float | None:
    return passed / n if n else None


def _requirement_change(requirement, base, cand, *, alpha, max_drop) -> RequirementChange:
    bp, bn, cp, cn = base.passed, base.with_verdict, cand.passed, cand.with_verdict
    b_rate, c_rate = _rate(bp, bn), _rate(cp, cn)
    change = c_rate - b_rate if b_rate is not None and c_rate is not None else None
    p_value = None
    if bn and cn:
        # rows baseline, candidate; columns passed, failed: "greater" asks whether the baseline's odds of passing
        # exceed the candidate's, i.e. the one-sided test of a drop [1]
        p_value = float(fisher_exact([[bp, bn - bp], [cp, cn - cp]], alternative="greater").pvalue)

    def interval(k, n):
        return tuple(float(x) for x in clopper_pearson_interval(k, n, alpha)) if n else (None, None)

    def failure_upper(k, n):
        return float(clopper_pearson_upper(k, n, alpha)) if n else None

    regression = change is not None and -change > max_drop and p_value is not None and p_value < alpha
    return RequirementChange(
        requirement=requirement, baseline_passed=bp, baseline_n=bn, candidate_passed=cp, candidate_n=cn,
        baseline_rate=b_rate, candidate_rate=c_rate, change=change, p_value=p_value,
        baseline_interval=interval(bp, bn), candidate_interval=interval(cp, cn),
        baseline_failure_upper=failure_upper(bn - bp, bn), candidate_failure_upper=failure_upper(cn - cp, cn),
        baseline_verdict=base.verdict, candidate_verdict=cand.verdict, regression=regression)


def _metric_shift(metric, base_values, cand_values, *, alpha) -> MetricShift:
    a = [v for v in base_values if v is not None]
    b = [v for v in cand_values if v is not None]
    if not a or not b:
        return MetricShift(metric, len(a), len(b), float(np.median(a)) if a else None,
                           float(np.median(b)) if b else None, None, (None, None), None)
    if len(set(a) | set(b)) == 1:
        # every value equal on both sides: no shift, and Mann-Whitney's normal approximation has zero variance
        p_value = 1.0
    else:
        p_value = float(mannwhitneyu(a, b, alternative="two-sided").pvalue)
    shift, interval = median_shift(a, b, alpha=alpha)
    return MetricShift(metric, len(a), len(b), float(np.median(a)), float(np.median(b)), shift, interval, p_value)


def _summary(run: RunData) -> dict:
    info = run.info
    return {"id": info.id, "run_dir": info.run_dir, "created_utc": info.created_utc, "verdict": info.verdict,
            "detector": info.detector_name, "detector_version": info.detector_version, "engine": info.engine,
            "commit": info.git_commit, "scenario_sha256": info.scenario_sha256, "cases": info.cases}


def diff_runs(baseline: str | os.PathLike | RunData, candidate: str | os.PathLike | RunData, *,
              history: History | str | os.PathLike | None = None,
              max_pass_rate_drop: float = DEFAULT_MAX_PASS_RATE_DROP, alpha: float = DEFAULT_ALPHA) -> Diff:
    """Compare ``candidate`` with ``baseline`` (run directories, ids, id prefixes or tags in ``history``).

    Parameters
    ----------
    baseline, candidate : path-like, str or RunData
        The two runs; both of one campaign.
    history : History, path or URL, optional
        Where ids and tags are resolved (default ``runs/history.sqlite``).
    max_pass_rate_drop : float, default 0
        A requirement regresses only when its pass rate drops by more than this fraction ...
    alpha : float, default 0.05
        ... and the one-sided Fisher exact test [1]_ of the drop has ``p < alpha``; also the level of the
        Clopper-Pearson bounds [3]_ and the bootstrap intervals.

    Returns
    -------
    Diff

    Raises
    ------
    DiffError
        The runs are of different campaigns, or a threshold is out of range.
    RunNotFoundError
        A reference names no run.

    Notes
    -----
    Per requirement the 2x2 table (rows baseline, candidate; columns passed,
    failed) is tested with ``scipy.stats.fisher_exact(..., alternative="greater")``:
    the p-value of seeing the baseline pass this much more often than the
    candidate if both had one pass probability.  Metrics are compared with
    ``scipy.stats.mannwhitneyu`` (two-sided) [2]_ and :func:`median_shift`.

    References
    ----------
    .. [1] R. A. Fisher, Journal of the Royal Statistical Society 85(1):87-94 (1922), doi:10.2307/2340521
    .. [2] H. B. Mann and D. R. Whitney, Annals of Mathematical Statistics 18(1):50-60 (1947),
       doi:10.1214/aoms/1177730491
    .. [3] C. J. Clopper and E. S. Pearson, Biometrika 26(4):404-413 (1934), doi:10.1093/biomet/26.4.404
    """
    if not (isinstance(alpha, (int, float)) and 0.0 < alpha < 1.0):
        raise DiffError(f"alpha={alpha!r}: must be a probability strictly between 0 and 1 (e.g. --alpha 0.05)")
    if not (isinstance(max_pass_rate_drop, (int, float)) and 0.0 <= max_pass_rate_drop < 1.0):
        raise DiffError(f"max_pass_rate_drop={max_pass_rate_drop!r}: must be a fraction in [0, 1) "
                        "(e.g. --max-pass-rate-drop 0.05 tolerates a drop of five percentage points)")
    with _Borrowed(history, create=False) if not _both_dirs(baseline, candidate) else _NoHistory() as store:
        base = load_ref(baseline, store)
        cand = load_ref(candidate, store)
    if base.info.campaign != cand.info.campaign:
        raise DiffError(f"baseline campaign={base.info.campaign}, candidate campaign={cand.info.campaign}: a diff "
                        "compares two runs of one campaign; give two runs of the same scenario file")
    base_tallies = {t.requirement: t for t in base.tallies()}
    cand_tallies = {t.requirement: t for t in cand.tallies()}
    requirements = list(dict.fromkeys([*base.info.requirements, *cand.info.requirements]))
    empty = outcomes.RequirementTally(requirement="", case_outcomes=())
    changes = tuple(_requirement_change(req, base_tallies.get(req, empty), cand_tallies.get(req, empty),
                                        alpha=alpha, max_drop=max_pass_rate_drop) for req in requirements)
    report = Path(cand.info.run_dir) / "report.html"
    flips = []
    for case_id, case in cand.cases.items():
        before = base.cases.get(case_id)
        if before is None:
            continue
        for req, (outcome, cause) in case.outcomes.items():
            old = before.outcomes.get(req, (outcomes.NOT_RUN, None))[0]
            kind = None
            if old == outcomes.PASSED and outcome == outcomes.FAILED:
                kind = PASS_TO_FAIL
            elif old == outcomes.FAILED and outcome == outcomes.PASSED:
                kind = FAIL_TO_PASS
            elif outcome == outcomes.CRASHED and old != outcomes.CRASHED:
                kind = NEW_CRASH
            if kind:
                flips.append(Flip(case_id=case_id, requirement=req, kind=kind, baseline=old, candidate=outcome,
                                  cause=cause, params=dict(case.params), replay=case.replay,
                                  report=f"{report}#case-{case_id}" if report.exists() else None))
    metrics = tuple(_metric_shift(name, [getattr(c, name) for c in base.cases.values()],
                                  [getattr(c, name) for c in cand.cases.values()], alpha=alpha)
                    for name in ("first_detection_m", "false_alarms"))
    return Diff(campaign=cand.info.campaign, baseline=_summary(base), candidate=_summary(cand),
                max_pass_rate_drop=float(max_pass_rate_drop), alpha=float(alpha),
                scenario_changed=base.info.scenario_sha256 != cand.info.scenario_sha256,
                requirements=changes, flips=tuple(flips), metrics=metrics,
                added_cases=tuple(sorted(set(cand.cases) - set(base.cases))),
                removed_cases=tuple(sorted(set(base.cases) - set(cand.cases))))


def _both_dirs(*refs) -> bool:
    return all(isinstance(r, RunData) or Path(os.fspath(r)).is_dir() for r in refs)


class _NoHistory:
    """Two run directories need no history (none is created)."""

    def __enter__(self):
        return None

    def __exit__(self, *exc_info) -> None:
        return None


# --- output --------------------------------------------------------------------------------------------------

def _pct(value) -> str:
    return "n/a" if value is None else f"{100.0 * value:.1f} %"


def _num(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def _interval(pair) -> str:
    low, high = pair
    return "n/a" if low is None else f"[{_pct(low)}, {_pct(high)}]"


def render_text(diff: Diff) -> str:
    """The diff as text (what ``railcert diff`` prints)."""
    lines = [f"campaign {diff.campaign}: baseline {diff.baseline['id']} ({diff.baseline['verdict']}, "
             f"{diff.baseline['created_utc']}) -> candidate {diff.candidate['id']} ({diff.candidate['verdict']}, "
             f"{diff.candidate['created_utc']})",
             f"thresholds: max pass-rate drop {_pct(diff.max_pass_rate_drop)}, alpha {diff.alpha:g}"]
    if diff.scenario_changed:
        lines.append(f"scenario changed: {len(diff.added_cases)} case(s) added, {len(diff.removed_cases)} removed")
    for r in diff.requirements:
        mark = "REGRESSION" if r.regression else "ok"
        lines.append(f"{r.requirement}: {r.baseline_passed}/{r.baseline_n} -> {r.candidate_passed}/{r.candidate_n} "
                     f"passed ({_pct(r.baseline_rate)} -> {_pct(r.candidate_rate)}, change "
                     f"{'n/a' if r.change is None else f'{100.0 * r.change:+.1f} points'}); Fisher one-sided "
                     f"p = {_num(r.p_value)}; Clopper-Pearson {_interval(r.baseline_interval)} -> "
                     f"{_interval(r.candidate_interval)}; {mark}")
    if diff.flips:
        lines.append(f"{len(diff.flips)} flipped case(s):")
        for f in diff.flips:
            params = ", ".join(f"{k}={v}" for k, v in f.params.items())
            lines.append(f"  {f.case_id} {f.requirement} {f.kind}{f' ({f.cause})' if f.cause else ''}: {params}")
            if f.replay:
                lines.append(f"    replay: {f.replay}")
    else:
        lines.append("no flipped cases")
    for m in diff.metrics:
        if m.shift is None:
            lines.append(f"{m.metric}: not comparable ({m.baseline_n} vs {m.candidate_n} cases with a value)")
        else:
            lines.append(f"{m.metric}: median {_num(m.baseline_median, 4)} -> {_num(m.candidate_median, 4)} "
                         f"(shift {m.shift:+.4g}, bootstrap [{m.interval[0]:+.4g}, {m.interval[1]:+.4g}]); "
                         f"Mann-Whitney p = {_num(m.p_value)}")
    if diff.added_cases:
        lines.append("added cases: " + " ".join(diff.added_cases))
    if diff.removed_cases:
        lines.append("removed cases: " + " ".join(diff.removed_cases))
    lines.append(f"{len(diff.regressions)} regression(s)" + (": " + ", ".join(r.requirement for r in diff.regressions)
                                                             if diff.regressions else ""))
    return "\n".join(lines) + "\n"


def render_json(diff: Diff) -> str:
    """The diff as JSON (every field of :class:`Diff`, ``regressions`` and ``exit_code``)."""
    return json.dumps(diff.to_json(), indent=1, sort_keys=True) + "\n"


_ENV = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
_ENV.filters.update(pct=_pct, num=_num, interval=_interval)

#: A fragment (the nightly page embeds it) ...
DIFF_FRAGMENT = _ENV.from_string("""\
<section class="diff">
<h2>{{ d.campaign }}: {{ d.baseline.id }} &rarr; {{ d.candidate.id }}</h2>
<p>baseline {{ d.baseline.id }} ({{ d.baseline.verdict }}, {{ d.baseline.created_utc }}, detector
{{ d.baseline.detector }}); candidate {{ d.candidate.id }} ({{ d.candidate.verdict }},
{{ d.candidate.created_utc }}, detector {{ d.candidate.detector }}).
Thresholds: a drop of more than {{ d.max_pass_rate_drop | pct }} with one-sided Fisher p &lt; {{ d.alpha }}.</p>
{% if d.scenario_changed %}<p class="warn">The scenario changed: {{ d.added_cases | length }} case(s) added,
{{ d.removed_cases | length }} removed.</p>{% endif %}
<table class="requirements">
<tr><th>requirement</th><th>baseline</th><th>candidate</th><th>change</th><th>Fisher p (drop)</th>
<th>Clopper-Pearson baseline</th><th>Clopper-Pearson candidate</th><th></th></tr>
{% for r in d.requirements %}<tr class="{{ 'bad' if r.regression else 'ok' }}"><td>{{ r.requirement }}</td>
<td>{{ r.baseline_passed }}/{{ r.baseline_n }} ({{ r.baseline_rate | pct }})</td>
<td>{{ r.candidate_passed }}/{{ r.candidate_n }} ({{ r.candidate_rate | pct }})</td>
<td>{{ 'n/a' if r.change is none else '%+.1f points' % (100 * r.change) }}</td><td>{{ r.p_value | num }}</td>
<td>{{ r.baseline_interval | interval }}</td><td>{{ r.candidate_interval | interval }}</td>
<td>{{ 'REGRESSION' if r.regression else 'ok' }}</td></tr>
{% endfor %}</table>
<h3>Flipped cases ({{ d.flips | length }})</h3>
{% if d.flips %}<table class="flips">
<tr><th>case</th><th>requirement</th><th>flip</th><th>cause</th><th>parameters</th><th>replay</th></tr>
{% for f in d.flips %}<tr class="flip"><td>
{%- if f.report %}<a href="{{ links.get(f.case_id, f.report) }}">{{ f.case_id }}</a>
{%- else %}{{ f.case_id }}{% endif %}</td>
<td>{{ f.requirement }}</td><td>{{ f.kind }}</td><td>{{ f.cause or '' }}</td>
<td>{% for k, v in f.params.items() %}{{ k }}={{ v }}{% if not loop.last %}, {% endif %}{% endfor %}</td>
<td><code>{{ f.replay or '' }}</code></td></tr>
{% endfor %}</table>{% else %}<p>No case changed its outcome.</p>{% endif %}
<h3>Metric shifts</h3>
<table class="metrics"><tr><th>metric</th><th>baseline median</th><th>candidate median</th><th>shift</th>
<th>bootstrap interval</th><th>Mann-Whitney p</th></tr>
{% for m in d.metrics %}<tr><td>{{ m.metric }}</td><td>{{ m.baseline_median | num(4) }}</td>
<td>{{ m.candidate_median | num(4) }}</td><td>{{ m.shift | num(4) }}</td>
<td>{% if m.shift is none %}n/a{% else %}[{{ m.interval[0] | num(4) }}, {{ m.interval[1] | num(4) }}]{% endif %}</td>
<td>{{ m.p_value | num }}</td></tr>
{% endfor %}</table>
{% if d.added_cases %}<p>Added cases: {{ d.added_cases | join(' ') }}</p>{% endif %}
{% if d.removed_cases %}<p>Removed cases: {{ d.removed_cases | join(' ') }}</p>{% endif %}
</section>
""")

#: ... and a page of its own (``railcert diff --format html``).
PAGE_STYLE = """body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse;margin:1em 0}
td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left;vertical-align:top}tr.bad td{background:#fdd}
.warn{color:#a40}code{font-size:90%}"""

_PAGE = _ENV.from_string("""\
<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>railcert diff {{ d.campaign }}</title>
<style>{{ style }}</style></head><body>
<h1>railcert diff: {{ d.campaign }}</h1>
<p><strong>{{ d.regressions | length }} regression(s)</strong></p>
{{ fragment }}
</body></html>
""")


def render_html(diff: Diff, *, links: dict | None = None) -> str:
    """The diff as a self-contained HTML page (autoescaped; no external file)."""
    return _PAGE.render(d=diff, style=PAGE_STYLE, fragment=html_fragment(diff, links=links))


def html_fragment(diff: Diff, *, links: dict | None = None) -> Markup:
    """The diff's ``<section>`` (the nightly page embeds one per campaign); ``links``: case id -> report link."""
    return Markup(DIFF_FRAGMENT.render(d=diff, links=links or {}))
