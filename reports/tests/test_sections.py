"""Recipe "add a report section": a toy distribution's section appears in the report; a failing one is contained."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from railcert.harness.testing import toy_distribution

SECTION_MODULE = """
    import html

    from railcert.reports.sections import ReportSection


    def _render(run, evidence):
        failed = sum(1 for outcome in evidence.case_outcomes.values() if outcome == "failed")
        cases = len(evidence.case_outcomes)
        return f"<p id='toy-count'>{failed} failed cases of {cases} ({html.escape(run.manifest['campaign'])})</p>"


    def _broken(run, evidence):
        raise RuntimeError("toy section is broken")


    SECTION = ReportSection("Toy speed profile", _render)
    BROKEN = ReportSection("Broken toy", _broken)
    SILENT = ReportSection("Never shown", lambda run, evidence: None)
"""

ENTRY_POINTS = """
    [railcert.report_sections]
    toy-speed = toy_section:SECTION
    toy-broken = toy_section:BROKEN
    toy-silent = toy_section:SILENT
"""

RENDER = textwrap.dedent("""
    import sys
    from railcert.reports.html import render_report
    sys.stdout.write(render_report(sys.argv[1]))
""")


def test_a_section_from_a_toy_distribution_is_in_the_report(tmp_path, mini_run, mini_spec):
    toy_distribution(tmp_path, "toy_section", SECTION_MODULE, ENTRY_POINTS)
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    html = subprocess.run([sys.executable, "-c", RENDER, str(mini_run[0])], env=env, capture_output=True,
                          text=True, check=True).stdout

    assert '<section id="section-toy-speed" class="plugin-section">' in html
    assert "<h2>Toy speed profile</h2>" in html
    assert '<a href="#section-toy-speed">Toy speed profile</a>' in html  # in the table of contents
    # counted from the report's own evidence: the mini run's failed cases, the same number the report shows
    assert f"<p id='toy-count'>{mini_spec.EXPECTED_CASES['failed']} failed cases of {sum(mini_spec.EXPECTED_CASES.values())}" in html
    # the failing section is shown as failed in its place; the others are untouched
    assert ("the report section <code>toy-broken</code> failed with <code>RuntimeError: toy section is broken"
            "</code>") in html
    assert "Never shown" not in html
    assert html.index("section-toy-broken") < html.index("section-toy-speed") < html.index('<section id="figures">')


def test_without_plugins_the_report_has_no_plugin_section(mini_html):
    assert "plugin-section" not in mini_html
