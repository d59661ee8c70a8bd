"""railcert.reports.plots: deterministic bytes, no metadata that changes between runs, checked bird's-eye input."""

import copy
import io
import json
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from railcert.reports.errors import ReportError
from railcert.reports.plots import (check_birdseye, plot_birdseye, plot_detection_distance, plot_detection_distance_histogram,
                           plot_detection_probability, plot_first_visible, write_plots)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

SPEEDS = [10, 10, 10, 20, 20, 20, 30, 30]
DETECTED = [True, True, False, True, None, True, False, False]
DISTANCES = [80.0, 75.5, None, 62.0, 70.0, 64.5, None, float("nan")]
BRAKING = [4.0, 4.0, 4.0, 15.4, 15.4, 15.4, 34.7, 34.7]


def png_chunks(data: bytes) -> list:
    assert data.startswith(PNG_SIGNATURE)
    chunks, pos = [], len(PNG_SIGNATURE)
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        assert struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])[0] == zlib.crc32(kind + body)
        chunks.append((kind, body))
        pos += 12 + length
    return chunks


@pytest.fixture(scope="module")
def bird(mini_run):
    run_dir, cases = mini_run
    return json.loads((run_dir / "artefacts" / cases[3]["case_id"] / "birdseye.json").read_text())


def test_png_is_deterministic_and_carries_no_software_or_time_chunk():
    first = plot_detection_probability(SPEEDS, DETECTED, axis="speed_kmh")
    second = plot_detection_probability(SPEEDS, DETECTED, axis="speed_kmh")
    assert first == second
    kinds = [kind for kind, _ in png_chunks(first)]
    assert b"tEXt" not in kinds and b"tIME" not in kinds and b"iTXt" not in kinds
    assert b"Matplotlib" not in first and b"Software" not in first


def test_figures_depend_on_the_data():
    base = plot_detection_probability(SPEEDS, DETECTED, axis="speed_kmh")
    flipped = plot_detection_probability(SPEEDS, [not d if d is not None else None for d in DETECTED], axis="speed_kmh")
    assert base != flipped
    assert plot_detection_distance(SPEEDS, DISTANCES, axis="speed_kmh") != plot_detection_distance(
        SPEEDS, DISTANCES, axis="speed_kmh", braking_point_m=BRAKING)


def test_order_of_cases_does_not_change_the_bytes():
    order = [5, 2, 7, 0, 3, 6, 1, 4]
    shuffled = [[seq[i] for i in order] for seq in (SPEEDS, DISTANCES, BRAKING)]
    assert plot_detection_distance(SPEEDS, DISTANCES, axis="speed_kmh", braking_point_m=BRAKING) == \
        plot_detection_distance(shuffled[0], shuffled[1], axis="speed_kmh", braking_point_m=shuffled[2])
    assert plot_detection_distance_histogram(DISTANCES, braking_point_m=BRAKING) == \
        plot_detection_distance_histogram(shuffled[1], braking_point_m=shuffled[2])


def test_svg_is_deterministic_without_date_or_creator():
    first = plot_detection_distance_histogram(DISTANCES, braking_point_m=BRAKING, fmt="svg")
    assert first == plot_detection_distance_histogram(DISTANCES, braking_point_m=BRAKING, fmt="svg")
    assert first.lstrip().startswith(b"<?xml") and b"<dc:date>" not in first and b"Matplotlib v" not in first


def test_categorical_levels_and_empty_inputs_still_draw():
    png = plot_detection_probability(["lying", "standing", "lying"], [True, False, None], axis="posture",
                                     levels=["standing", "crouching", "lying"])
    assert png.startswith(PNG_SIGNATURE)
    assert plot_detection_probability([], [], axis="posture").startswith(PNG_SIGNATURE)
    assert plot_detection_distance([], [], axis="posture").startswith(PNG_SIGNATURE)
    assert plot_detection_distance_histogram([None]).startswith(PNG_SIGNATURE)


def test_mismatched_lengths_and_bad_format_are_named():
    with pytest.raises(ValueError, match=r"len\(values\)=3, len\(detected\)=2"):
        plot_detection_probability([1, 2, 3], [True, False], axis="speed_kmh")
    with pytest.raises(ValueError, match="fmt=.jpeg."):
        plot_detection_distance_histogram([1.0], fmt="jpeg")


def test_birdseye_is_deterministic_and_reads_its_own_checked_form(bird):
    png = plot_birdseye(bird)
    assert png.startswith(PNG_SIGNATURE) and png == plot_birdseye(bird)
    assert plot_birdseye(check_birdseye(bird)) == png
    moved = copy.deepcopy(bird)
    moved["detections"][0]["yaw_rad"] += 0.8
    assert plot_birdseye(moved) != png


@pytest.mark.parametrize("edit, words", [
    (lambda b: b.pop("points_xy"), ["points_xy", "missing"]),
    (lambda b: b["point_is_obstacle"].pop(), ["point_is_obstacle", "entries but points_xy has"]),
    (lambda b: b.__setitem__("centreline_xy", [[0, 1, 2]]), ["centreline_xy"]),
    (lambda b: b["objects"][1].pop("footprint_xy"), ["objects[1].footprint_xy"]),
    (lambda b: b["detections"][0].__setitem__("size_m", [1.0]), ["detections[0].size_m"]),
    (lambda b: b.__setitem__("train_xy", ["a", "b"]), ["train_xy"]),
])
def test_malformed_birdseye_names_the_key(bird, edit, words):
    broken = copy.deepcopy(bird)
    edit(broken)
    with pytest.raises(ReportError) as info:
        plot_birdseye(broken)
    for word in words:
        assert word in str(info.value)


def test_write_plots_writes_every_figure(mini_run, tmp_path):
    run_dir, cases = mini_run
    paths = write_plots(run_dir, tmp_path / "figures")
    names = sorted(p.name for p in paths)
    assert names == sorted([
        "detection_probability_speed_kmh.png", "detection_probability_posture.png",
        "detection_distance_speed_kmh.png", "detection_distance_posture.png", "detection_distance_histogram.png",
        "first_visible_vs_detection.png",
        f"birdseye_{cases[3]['case_id']}.png", f"birdseye_{cases[7]['case_id']}.png"])
    assert all(p.read_bytes().startswith(PNG_SIGNATURE) for p in paths)
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == names  # no temporary files left


def test_track_error_quantiles_per_distance_count_missing_frames():
    from railcert.reports.plots import track_error_quantiles

    frames = [[0.01 * k, None if k % 4 == 0 else 0.1 * k] for k in range(1, 41)]
    q = track_error_quantiles([10.0, 40.0], frames)
    assert q["frames"] == 40 and q["reached"] == [40, 30]
    first = np.array([0.01 * k for k in range(1, 41)])
    assert q["q50"][0] == pytest.approx(np.quantile(first, 0.5))
    assert q["q975"][0] == pytest.approx(np.quantile(first, 0.975))
    second = np.array([0.1 * k for k in range(1, 41) if k % 4])
    assert q["q75"][1] == pytest.approx(np.quantile(second, 0.75))
    assert track_error_quantiles([5.0], [[None], [None]])["q50"] == [None]


def test_track_error_plot_is_a_deterministic_png():
    from railcert.reports.plots import plot_track_error

    rng = np.random.default_rng(4)
    frames = np.abs(rng.normal(0.0, 0.05, (50, 9))).tolist()
    distances = [5.0 * k for k in range(1, 10)]
    png = plot_track_error(distances, frames, target_m=(40.0, 0.10))
    assert png.startswith(b"\x89PNG") and png == plot_track_error(distances, frames, target_m=(40.0, 0.10))
    assert plot_track_error(distances, [[None] * 9]).startswith(b"\x89PNG")  # "no track detections"


# --- first visible against first detected --------------------------------------------------

VISIBLE = [120.0, 95.0, 80.0, None, 60.0, 140.0]
FIRST = [100.0, 50.0, None, None, 58.0, 90.0]
REQUIRED = [40.0, 40.0, 40.0, 40.0, 70.0, 70.0]


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_first_visible_figure_is_deterministic_and_order_independent():
    first = plot_first_visible(VISIBLE, FIRST, required_m=REQUIRED)
    assert first == plot_first_visible(VISIBLE, FIRST, required_m=REQUIRED)
    order = [3, 5, 0, 4, 1, 2]
    assert first == plot_first_visible([VISIBLE[i] for i in order], [FIRST[i] for i in order],
                                       required_m=[REQUIRED[i] for i in order])
    kinds = [kind for kind, _ in png_chunks(first)]
    assert b"tEXt" not in kinds and b"tIME" not in kinds
    svg = plot_first_visible(VISIBLE, FIRST, required_m=40.0, fmt="svg")
    assert svg == plot_first_visible(VISIBLE, FIRST, required_m=40.0, fmt="svg") and b"<dc:date>" not in svg


def test_first_visible_figure_depends_on_detections_misses_and_the_required_distance():
    base = plot_first_visible(VISIBLE, FIRST, required_m=REQUIRED)
    assert base != plot_first_visible(VISIBLE, FIRST, required_m=None)
    assert base != plot_first_visible(VISIBLE, FIRST, required_m=[r + 10 for r in REQUIRED])
    found = [f if f is not None else v for f, v in zip(FIRST, VISIBLE)]  # the miss detected after all
    assert base != plot_first_visible(VISIBLE, found, required_m=REQUIRED)
    # a detection late for its case's required distance is drawn red (the marker colour _IN), one in time is not
    late = _pixels(plot_first_visible([100.0], [30.0], required_m=40.0))
    in_time = _pixels(plot_first_visible([100.0], [50.0], required_m=40.0))
    red = np.array([0xd6, 0x27, 0x28])

    def red_pixels(image):
        return int((np.abs(image.astype(int) - red).sum(axis=2) < 30).sum())

    assert red_pixels(late) > red_pixels(in_time)
    with pytest.raises(ValueError, match="same length"):
        plot_first_visible(VISIBLE, FIRST[:-1])
    with pytest.raises(ValueError, match="same length"):
        plot_first_visible(VISIBLE, FIRST, required_m=REQUIRED[:-1])


def test_first_visible_figure_without_visible_cases_says_so():
    assert plot_first_visible([None, None], [None, 10.0]).startswith(PNG_SIGNATURE)


def test_report_figures_are_the_bytes_savefig_writes(mini_run, monkeypatch):
    # figures._encode draws once (savefig lays the figure out in a pass of its own first): the same PNG
    from railcert.reports import evidence, figures, plots

    run = evidence.load_run(mini_run[0])
    drawn_once = plots.campaign_plots(run)

    def by_savefig(fig, fmt):
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=figures.DPI, metadata={"Software": None})
        return buffer.getvalue()

    monkeypatch.setattr(figures, "_encode", by_savefig)
    assert len(drawn_once) >= 6 and plots.campaign_plots(run) == drawn_once
