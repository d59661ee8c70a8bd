"""The bird's-eye pictures drawn in the worker (railcert.reports.birdseye.case_figures) and embedded by the report.

The worker draws ``artefacts/<case_id>/birdseye.png`` next to ``birdseye.json`` right after the case; the report
embeds it when both match the manifest and draws the picture from the record otherwise.  Whichever way, the
report's bytes are the same: matplotlib's Agg output for the same decoded record is the same in every process.
"""

import base64
import hashlib
import json
import os
import re
import subprocess
import sys

import pytest

from railcert.harness.identity import document_id
from railcert.reports import html as report_html
from railcert.reports import plots
from railcert.reports.birdseye import BIRDSEYE_PNG, case_figures, check_birdseye, plot_birdseye

# The worker's side, in a fresh interpreter with another hash seed: the record files in, the pictures out.
_DRAW_IN_WORKER = """
import json, sys
from pathlib import Path
from railcert.reports.birdseye import case_figures
root = Path(sys.argv[1])
files = {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.glob("artefacts/*/birdseye.json"))}
for name, content in case_figures(files).items():
    (root / name).write_bytes(content)
print(json.dumps(sorted(files)))
"""


def _images(html: str) -> list:
    return [base64.b64decode(src) for src in re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


def _draw_in_worker(run_dir) -> list:
    """Draw the run's pictures in another process and record them in its manifest, as a campaign does."""
    env = dict(os.environ, PYTHONHASHSEED="12345")
    done = subprocess.run([sys.executable, "-c", _DRAW_IN_WORKER, str(run_dir)], env=env, check=True,
                          capture_output=True, text=True)
    records = json.loads(done.stdout)
    manifest_path = run_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    for record in records:
        picture = record.rsplit("/", 1)[0] + "/" + BIRDSEYE_PNG
        manifest["files"][picture] = hashlib.sha256((run_dir / picture).read_bytes()).hexdigest()
    manifest["document_id"] = document_id(manifest)
    manifest_path.write_text(json.dumps(manifest, indent=2))
    return records


@pytest.fixture
def pictured_run(make_run):
    """The 12-case run with its two bird's-eye pictures drawn by a worker: ``(run_dir, cases, records)``."""
    run_dir, cases = make_run()
    return run_dir, cases, _draw_in_worker(run_dir)


def test_a_worker_draws_the_same_bytes_as_this_process(pictured_run):
    run_dir, _, records = pictured_run
    assert len(records) == 2
    for record in records:
        drawn_here = plot_birdseye(check_birdseye(json.loads((run_dir / record).read_text())))
        assert (run_dir / record).with_name(BIRDSEYE_PNG).read_bytes() == drawn_here


def test_the_report_embeds_the_worker_pictures_and_its_bytes_do_not_change(pictured_run, monkeypatch):
    run_dir, _, _ = pictured_run
    drawn = report_html.render_report(run_dir)  # first with every picture drawn now, as before
    monkeypatch.setattr(plots, "recorded_birdseye_png", lambda *args, **kwargs: None)
    assert report_html.render_report(run_dir) == drawn
    monkeypatch.undo()

    def no_drawing(*args, **kwargs):
        raise AssertionError("the report drew a picture its worker had drawn")

    monkeypatch.setattr(plots, "plot_birdseye", no_drawing)
    embedded = report_html.render_report(run_dir)
    assert embedded == report_html.render_report(run_dir)
    pictures = [(run_dir / name).read_bytes() for name in sorted(json.loads((run_dir / "manifest.json").read_text())
                                                                  ["files"]) if name.endswith(BIRDSEYE_PNG)]
    assert all(picture in _images(embedded) for picture in pictures)


def test_the_report_of_a_changed_picture_draws_it_from_the_record(pictured_run):
    run_dir, cases, records = pictured_run
    clean = _images(report_html.render_report(run_dir))
    first, second = ((run_dir / record).with_name(BIRDSEYE_PNG) for record in records)
    first.write_bytes(second.read_bytes())  # a picture that no longer matches its record nor the manifest
    changed = report_html.render_report(run_dir)
    assert _images(changed) == clean
    assert f"{first.relative_to(run_dir).as_posix()}</code>: modified" in changed


def test_a_picture_the_manifest_does_not_list_is_not_embedded(make_run):
    run_dir, cases = make_run()
    before = report_html.render_report(run_dir)
    record = next(iter(sorted(run_dir.glob("artefacts/*/birdseye.json"))))
    record.with_name(BIRDSEYE_PNG).write_bytes(b"\x89PNG\r\n\x1a\nnot the picture")
    assert report_html.render_report(run_dir) == before


def test_a_run_directory_without_pictures_gets_them_drawn(mini_run, mini_html, monkeypatch):
    run_dir, _ = mini_run
    assert not list(run_dir.glob(f"artefacts/*/{BIRDSEYE_PNG}"))
    calls = []
    original = plots.plot_birdseye
    monkeypatch.setattr(plots, "plot_birdseye", lambda *a, **k: calls.append(1) or original(*a, **k))
    assert report_html.render_report(run_dir) == mini_html
    assert len(calls) == 2


def test_write_plots_copies_the_worker_pictures(pictured_run, tmp_path):
    run_dir, _, records = pictured_run
    written = {path.name: path.read_bytes() for path in plots.write_plots(run_dir, tmp_path / "png")}
    for record in records:
        case_id = record.split("/")[1]
        assert written[f"birdseye_{case_id}.png"] == (run_dir / record).with_name(BIRDSEYE_PNG).read_bytes()
    svg = {path.name for path in plots.write_plots(run_dir, tmp_path / "svg", fmt="svg")}
    assert {f"birdseye_{record.split('/')[1]}.svg" for record in records} <= svg


def test_case_figures_draws_a_picture_per_record_and_skips_what_does_not_check(mini_run):
    run_dir, _ = mini_run
    record = next(iter(sorted(run_dir.glob("artefacts/*/birdseye.json"))))
    content = record.read_bytes()
    figures = case_figures({"artefacts/a/birdseye.json": content, "artefacts/a/loop.mcap": b"\x00",
                            "artefacts/b/birdseye.json": b'{"centreline_xy": []}',
                            "artefacts/c/birdseye.json": b"\xff not json"})
    assert list(figures) == ["artefacts/a/birdseye.png"]
    assert figures["artefacts/a/birdseye.png"] == plot_birdseye(json.loads(content))
