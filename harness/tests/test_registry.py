"""One registry for every plug-in kind: code registration, entry points, errors that name and suggest."""

import subprocess
import sys
import textwrap

import pytest

from railcert.detectors.api import DETECTORS, DetectorError
from railcert.detectors.track import TRACK_DETECTORS
from railcert.harness.registry import Registry, RegistryError
from railcert.harness.testing import toy_distribution, write_scenario


def test_register_get_and_names():
    plugins = Registry("widget", "railcert.test-widgets")
    first = object()
    plugins.register("first", first)
    plugins.register("first", first)  # the same object again: fine
    assert plugins.get("first") is first and plugins.names() == ("first",) and "first" in plugins
    with pytest.raises(RegistryError, match=r"widget='first' is already registered"):
        plugins.register("first", object())

    @plugins.register("decorated")
    def decorated():
        return 1

    assert plugins.get("decorated") is decorated and plugins.origin("decorated") == "code"


def test_unknown_names_suggest_the_nearest_and_list_all():
    plugins = Registry("widget", "railcert.test-widgets", error=DetectorError)
    plugins.register("reference", object())
    with pytest.raises(DetectorError) as info:
        plugins.get("refrence")
    assert str(info.value) == ("widget='refrence' is not registered; did you mean 'reference'? Available: "
                               "reference; register one in code or through the entry-point group "
                               "'railcert.test-widgets'")


def test_builtins_are_entry_points_of_railcert_itself():
    assert DETECTORS.origin("reference") == "entry point railcert.detectors.lidar_obstacle:reference_detector (railcert)"
    assert DETECTORS.origin("fusion") == "entry point railcert.detectors.fusion:FusionDetector (railcert)"
    assert {"thesis-hough", "thesis-polynomial"} <= set(TRACK_DETECTORS.names())
    assert TRACK_DETECTORS.origin("thesis-hough").startswith("entry point railcert.detectors.track:thesis_hough")


def test_a_detector_from_a_separate_distribution_runs_a_campaign_and_a_broken_one_is_named(tmp_path):
    """The "add a detector" recipe of docs/ARCHITECTURE.md: no edit of railcert, one entry point."""
    plugins = tmp_path / "site"
    plugins.mkdir()
    toy_distribution(plugins, "toy_detector", """
        from railcert.detectors.api import Detection

        def nothing_ever(inp):
            return []
    """, """
        [railcert.detectors]
        toy-nothing = toy_detector:nothing_ever
        toy-broken = toy_detector:no_such_object
    """)
    scenario = write_scenario(tmp_path / "scenarios" / "toy.yaml", textwrap.dedent("""
        railcert: 1
        campaign: toy
        extends: common/branch_line.yaml
        requirements:
          REQ-1: Nothing outside the clearance raises an alarm.
        world:
          train: {speed_kmh: 18}
          sensors:
            roof_lidar: {sector_deg: [-20, 20]}
          duration_s: 0.2
          objects:
            - {name: person, kind: person, height_m: 1.7, posture: standing, at: {s_m: 60, lateral_m: 4.0}}
        expect:
          - {requirement: REQ-1, rule: no_false_alarm}
    """))
    env = {"PYTHONPATH": str(plugins), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    run = subprocess.run([sys.executable, "-m", "railcert", "run", str(scenario), "--workers", "1", "--engine",
                          "open3d", "--detector", "toy-nothing", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "1 passed, 0 failed, 0 not applicable, 0 crashed; verdict PASS" in run.stdout
    broken = subprocess.run([sys.executable, "-m", "railcert", "run", str(scenario), "--workers", "1",
                             "--detector", "toy-broken", "--out", str(tmp_path / "broken")],
                            capture_output=True, text=True, env=env, timeout=600)
    assert broken.returncode == 2, broken.stdout + broken.stderr
    assert ("detector='toy-broken': entry point 'toy_detector:no_such_object' of toy_detector "
            "(railcert.detectors) failed to load: AttributeError") in broken.stderr
