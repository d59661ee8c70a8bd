import itertools
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railcert.harness.errors import ExpansionError
from railcert.harness.expand import _Constraints, canonical_json, case_id_for, case_seed, covering_array, expand, stream_rng
from railcert.harness.scenario import load_scenario
from railcert.harness.scenario.loader import Constraint, Matcher

ROOT = pathlib.Path(__file__).resolve().parents[2]
PERSON = ROOT / "scenarios" / "person_on_track.yaml"


def campaign(tmp_path, vary: str, extra: str = "", name: str = "c.yaml") -> str:
    text = textwrap.dedent("""
        railcert: 1
        campaign: c
        parameters: {height_m: 1.7, lateral_m: 0.0, posture: standing, speed_kmh: 40}
        vary:
        %s
        %s
        world:
          track: {alignment: [{straight_m: 300}]}
          train: {speed_kmh: "${speed_kmh}"}
          objects:
            - {name: p, kind: person, height_m: "${height_m}", posture: "${posture}",
               at: {s_m: 100, lateral_m: "${lateral_m}"}}
    """) % (textwrap.indent(textwrap.dedent(vary).strip(), "  "), textwrap.dedent(extra).strip())
    path = tmp_path / name
    path.write_text(text)
    return str(path)


THESIS_AXES = """
height_m: [1.2, 1.7, 1.9]
lateral_m: [0.0, 1.2, 2.5]
posture: [standing, crouching, lying]
speed_kmh: {from: 10, to: 50, step: 10}
"""


def pairs_of(rows, sizes):
    return {(a, b, row[a], row[b]) for row in rows for a, b in itertools.combinations(range(len(sizes)), 2)}


def test_shipped_campaign_has_675_cases():
    cases = expand(load_scenario(PERSON))
    assert len(cases) == 675
    assert len({case.case_id for case in cases}) == 675
    assert len({case.seed for case in cases}) == 675
    assert cases[0].requirements == ("REQ-OD-001", "REQ-OD-002")


def test_full_count_is_product_minus_exclusions(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, "exclude:\n  - {posture: lying, lateral_m: 2.5}\nrepeats: 5"))
    cases = expand(spec)
    assert len(cases) == (135 - 15) * 5 == 600
    assert not any(c.params["posture"] == "lying" and c.params["lateral_m"] == 2.5 for c in cases)


def test_when_then_constraint(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, """
        exclude:
          - when: {posture: lying}
            then: {lateral_m: [0.0, 1.2], speed_kmh: 10}
    """))
    cases = expand(spec)
    lying = [c for c in cases if c.params["posture"] == "lying"]
    assert len(lying) == 3 * 2 * 1
    assert {c.params["lateral_m"] for c in lying} == {0.0, 1.2}
    assert len(cases) == 90 + 6


def test_list_matches_any_value(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, "exclude:\n  - {speed_kmh: [10, 50]}"))
    assert len(expand(spec)) == 27 * 3


def test_pairwise_on_the_thesis_axes(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, "expand: pairwise"))
    cases = expand(spec)
    assert 15 <= len(cases) <= 20  # lower bound 5 × 3
    sizes = [len(axis.values) for axis in spec.axes]
    rows = [tuple(case.axis_indices[axis.name] for axis in spec.axes) for case in cases]
    every_pair = {(a, b, x, y) for a, b in itertools.combinations(range(4), 2)
                  for x in range(sizes[a]) for y in range(sizes[b])}
    assert pairs_of(rows, sizes) == every_pair


def test_pairwise_respects_constraints(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, "expand: pairwise\nexclude:\n  - {posture: lying, lateral_m: 2.5}"))
    cases = expand(spec)
    assert not any(c.params["posture"] == "lying" and c.params["lateral_m"] == 2.5 for c in cases)
    assert len(cases) <= 20


def test_nwise_three_covers_all_triples(tmp_path):
    spec = load_scenario(campaign(tmp_path, THESIS_AXES, "expand: {nwise: 3}"))
    cases = expand(spec)
    rows = [tuple(c.axis_indices[a.name] for a in spec.axes) for c in cases]
    sizes = [len(a.values) for a in spec.axes]
    for axes in itertools.combinations(range(4), 3):
        seen = {tuple(row[a] for a in axes) for row in rows}
        assert len(seen) == np.prod([sizes[a] for a in axes])
    assert len(cases) < 135


def test_random_sampling_is_seeded_and_distinct(tmp_path):
    first = expand(load_scenario(campaign(tmp_path, THESIS_AXES, "expand: {random: 12}\nseed: 7")))
    again = expand(load_scenario(campaign(tmp_path, THESIS_AXES, "expand: {random: 12}\nseed: 7", "d.yaml")))
    other = expand(load_scenario(campaign(tmp_path, THESIS_AXES, "expand: {random: 12}\nseed: 8", "e.yaml")))
    assert [c.case_id for c in first] == [c.case_id for c in again]
    assert len({c.case_id for c in first}) == 12
    assert [c.case_id for c in first] != [c.case_id for c in other]


def test_random_larger_than_space_is_refused(tmp_path):
    with pytest.raises(ExpansionError, match=r"\{random: 200\} asks for more cases than the 135 allowed"):
        load_scenario(campaign(tmp_path, THESIS_AXES, "expand: {random: 200}"))


def test_max_cases_is_configurable(tmp_path):
    path = campaign(tmp_path, THESIS_AXES, "repeats: 5")
    with pytest.raises(ExpansionError, match="675 cases"):
        load_scenario(path, max_cases=100)


def test_case_ids_ignore_axis_order_and_number_spelling(tmp_path):
    reordered = """
    speed_kmh: {from: 10, to: 50, step: 10}
    posture: [lying, crouching, standing]
    lateral_m: [2.5, 1.2, 0.0]
    height_m: [1.9, 1.7, 1.2]
    """
    a = {c.case_id: c.params for c in expand(load_scenario(campaign(tmp_path, THESIS_AXES)))}
    b = {c.case_id: c.params for c in expand(load_scenario(campaign(tmp_path, reordered, name="r.yaml")))}
    assert a == b
    assert case_id_for({"speed_kmh": 40}, 0) == case_id_for({"speed_kmh": 40.0}, 0)
    assert case_id_for({"speed_kmh": 40}, 0) != case_id_for({"speed_kmh": 40}, 1)


def test_canonical_json():
    assert canonical_json({"b": 1.0, "a": [0.1, True, None, float("inf")]}) == \
        '{"a":[0.1,true,null,{"float":"inf"}],"b":1}'


def test_case_ids_are_stable_across_processes_and_hash_seeds():
    script = ("import json,sys; from railcert import load_scenario, expand; "
              "print(json.dumps([(c.case_id, c.seed) for c in expand(load_scenario(sys.argv[1]))]))")
    outputs = []
    for hash_seed in ("0", "12345"):
        env = dict(os.environ, PYTHONHASHSEED=hash_seed)
        result = subprocess.run([sys.executable, "-c", script, str(PERSON)], capture_output=True, text=True,
                                env=env, check=True, cwd=ROOT)
        outputs.append(json.loads(result.stdout))
    assert outputs[0] == outputs[1]
    # a golden value: changing the canonical form or the hash would silently re-key every result database
    assert outputs[0][0] == ["1054e3f8e1e5", outputs[0][0][1]]


def test_seeds_derive_from_campaign_seed_and_case_id():
    assert case_seed(2012, "1054e3f8e1e5") == case_seed(2012, "1054e3f8e1e5")
    assert case_seed(2012, "1054e3f8e1e5") != case_seed(2013, "1054e3f8e1e5")
    assert 0 <= case_seed(2012, "1054e3f8e1e5") < 2**63
    a = stream_rng(5, "lidar.noise").normal(size=4)
    b = stream_rng(5, "lidar.noise").normal(size=4)
    c = stream_rng(5, "lidar.bias").normal(size=4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_repeats_get_their_own_seeds():
    cases = expand(load_scenario(PERSON))
    first = [c for c in cases if c.params == cases[0].params]
    assert [c.repeat for c in first] == [0, 1, 2, 3, 4]
    assert len({c.seed for c in first}) == 5


def test_expansion_order_is_deterministic():
    a = [c.case_id for c in expand(load_scenario(PERSON))]
    b = [c.case_id for c in expand(load_scenario(PERSON))]
    assert a == b


@st.composite
def axis_sets(draw):
    sizes = draw(st.lists(st.integers(1, 5), min_size=2, max_size=6))
    constraints = []
    for _ in range(draw(st.integers(0, 3))):
        axes = draw(st.lists(st.integers(0, len(sizes) - 1), min_size=1, max_size=2, unique=True))
        matchers = tuple(Matcher(f"a{axis}", frozenset({draw(st.integers(0, sizes[axis] - 1))})) for axis in axes)
        constraints.append(Constraint(matchers))
    return sizes, constraints


@settings(max_examples=150, deadline=None, derandomize=True)
@given(axis_sets(), st.sampled_from([2, 3]))
def test_covering_array_covers_every_allowed_tuple(case, strength):
    sizes, constraints = case
    checks = _Constraints(constraints, {f"a{i}": i for i in range(len(sizes))}, sizes)
    rows = covering_array(sizes, strength, checks)
    allowed = [row for row in itertools.product(*(range(s) for s in sizes)) if checks.allowed(row)]
    assert all(checks.allowed(row) for row in rows)
    assert len(set(rows)) == len(rows)
    t = min(strength, len(sizes))
    for axes in itertools.combinations(range(len(sizes)), t):
        needed = {tuple(row[a] for a in axes) for row in allowed}
        covered = {tuple(row[a] for a in axes) for row in rows}
        assert needed <= covered
    if allowed:
        assert len(rows) <= len(allowed)
