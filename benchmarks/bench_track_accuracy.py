"""Track-detector accuracy in the thesis's evaluation set-up (thesis §5.11, Figures 44-46).

Set-up (§5.11): the region of interest is 4 m left and right of the track
axis and 5-40 m ahead; the *detection error* is the lateral distance between
the detected and the true centreline (train frame) as a function of the
distance ahead, summarised by its 50 % and 97.5 % quantiles (the boxes'
medians and whiskers of Figs 44-46).  The frames are railcert's own renders
of the three camera families, ``scenarios/track_beds.yaml``,
``track_winter.yaml`` (the thesis's *Winter* scene) and ``track_trees.yaml``
(its *Problematic trees* scene), every ``--case-step``-th case of a family
and each case's camera frames (every 1 s over 3 s: 4 per case), in order, as
the runner gives them to the detector.

Rendering (Mitsuba, 4 samples per pixel) costs ~1 s per frame and a world
build per case, so the frames are rendered once into ``--cache`` (one pickle
per case: images, frame times, true centrelines, camera spec, the mount the
detector believes, the bed's options and the determinism key of the process
that rendered them) and every detector variant then runs on the same frames.
A cached case of another determinism key (another host kind, other
versions, or a process that did not pin the portable target) is rendered
again, so the table is always of the frames this host's campaigns render.
``--variants`` names option sets of
:class:`railcert.detectors.track.TrackDetector` (``VARIANTS`` below: the
thesis default and each improvement alone and together), so every change is
measured on all three families.

Output: per variant and family, the 50 % / 97.5 % quantiles at 10, 20, 30,
32, 40 m (a frame whose detection does not reach a distance counts as an
infinite error there); the last line is one JSON object.  The default
``--case-step 3`` takes 18 of the 54 cases (72 frames; ~7 min to render on a
loaded 2-core machine, then ~20 s per variant); ``--case-step 1`` all 54
(216 frames, the table in ``benchmarks/README.md``).  Run:
``python benchmarks/bench_track_accuracy.py --case-step 1``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import portable  # noqa: E402,F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)
import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import pickle  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.detectors.track import REFINED_HOUGH_OPTIONS, TrackDetector, centreline_error_m  # noqa: E402

FAMILIES = ("track_beds", "track_winter", "track_trees")
#: Distances ahead (m) reported; 32 m is where the thesis quotes the Winter scene (Fig. 44a).
DISTANCES_M = (10.0, 20.0, 30.0, 32.0, 40.0)
#: The thesis's ROI (§5.11): 4 m left, 4 m right, 5-40 m ahead.
THESIS_ROI = {"roi_left_m": 4.0, "roi_right_m": 4.0, "near_m": 5.0, "far_m": 40.0}
#: Detector option sets compared (``method`` included); "thesis-hough" is the shipped default.
ARC_STARTS_M = (0.0, 10.0, 20.0, 30.0)
#: Tukey bands of the edge-feature fit (``refine_edge_bands_m``, :mod:`railcert.detectors.track.refine`).
EDGE_BANDS_M = (0.3, 0.15, 0.08)
#: Insets of dark rail features inside the head axes (``refine_dark_insets_m``): the inner flank in view.
DARK_INSETS_M = (0.0, 0.02, 0.04, 0.06)
VARIANTS = {
    "thesis-hough": {"method": "hough", "hough_arc_starts_m": (0.0,)},
    "thesis-polynomial": {"method": "polynomial"},
    "hough+arc-starts": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M},
    "hough+prior": {"method": "hough", "hough_arc_starts_m": (0.0,), "hough_prior_m": 0.3},
    "hough+arc-starts+prior": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M, "hough_prior_m": 0.3},
    "hough+both-ridges": {"method": "hough", "hough_arc_starts_m": (0.0,), "ridge_polarity": "both"},
    "hough+all": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M, "hough_prior_m": 0.3,
                  "ridge_polarity": "both"},
    "hough+edge-fit": {"method": "hough", "hough_arc_starts_m": (0.0,), "refine_edge_bands_m": EDGE_BANDS_M},
    "hough+crown-fit": {"method": "hough", "hough_arc_starts_m": (0.0,), "refine_crown_passes": 2},
    "hough+edge-fit+crown-fit": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                 "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2},
    "hough+edge-fit+crown-fit(0.15|0.3)": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                           "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                           "refine_crown_band_m": (0.15, 0.3)},
    "hough+edge-fit+wide-crown-fit": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                      "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                      "refine_crown_band_m": (0.15, 0.3),
                                      "refine_crown_bands_m": (0.3, 0.15, 0.08, 0.05)},
    "hough+arc-starts+prior+fits": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M, "hough_prior_m": 0.3,
                                    "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2},
    "hough+fits+5-candidates": {"method": "hough", "hough_arc_starts_m": (0.0,), "refine_edge_bands_m": EDGE_BANDS_M,
                                "refine_crown_passes": 2, "refine_candidates": 5},
    "hough+arc-starts+fits+5-candidates": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M,
                                           "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                           "refine_candidates": 5},
    "hough+fits+5-candidates+auto-polarity": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                              "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                              "refine_candidates": 5, "refine_crown_polarity": "auto"},
    "hough+fits+5-candidates+best-polarity": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                              "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                              "refine_candidates": 5, "refine_crown_polarity": "best"},
    "hough+fits+5-candidates+best-polarity+insets": {"method": "hough", "hough_arc_starts_m": (0.0,),
                                                     "refine_edge_bands_m": EDGE_BANDS_M, "refine_crown_passes": 2,
                                                     "refine_candidates": 5, "refine_crown_polarity": "best",
                                                     "refine_dark_insets_m": DARK_INSETS_M},
    "railcert-hough-without-snap": {"method": "hough", **{k: v for k, v in REFINED_HOUGH_OPTIONS.items()
                                                          if k != "refine_bright_snap_band_m"}},
    "railcert-hough": {"method": "hough", **REFINED_HOUGH_OPTIONS},
    "hough+arc-starts+prior+fits+5-candidates": {"method": "hough", "hough_arc_starts_m": ARC_STARTS_M,
                                                 "hough_prior_m": 0.3, "refine_edge_bands_m": EDGE_BANDS_M,
                                                 "refine_crown_passes": 2, "refine_candidates": 5},
}


def render_family(family: str, cache: pathlib.Path, *, case_step: int) -> list[dict]:
    """Render (once) every ``case_step``-th case of a family into ``cache``; the cases' records, each read once."""
    from railcert.harness.determinism import determinism_key  # heavy: imports the engines
    from railcert.harness.expand import expand  # heavy: the renderer only when frames are missing
    from railcert.harness.scan import build_case_world  # heavy: only when frames are missing
    from railcert.harness.scenario import load_scenario  # heavy: only when frames are missing
    from railcert.harness.track_eval import TrackDetectionRun, true_centreline_train  # heavy: only when rendering

    key = determinism_key()
    spec = load_scenario(ROOT / "scenarios" / f"{family}.yaml")
    cases = expand(spec)[::case_step]
    records = []
    for case in cases:
        path = cache / f"{family}-{case.case_id}.pkl"
        cached = pickle.loads(path.read_bytes()) if path.exists() else None
        if cached is not None and cached.get("determinism_key") == key:
            records.append(cached)
            continue
        start = time.perf_counter()
        world = build_case_world(spec, case)
        run = TrackDetectionRun(world, case)
        frames = []
        for t in run.times_s(float(world.spec.duration_s)):
            frame = run.render(float(t))
            mid = frame.mid_exposure_s
            frames.append({"time_s": mid, "image": np.asarray(frame.image),
                           "truth_m": true_centreline_train(world, mid, distances_m=(45.0,))})
        detector = run.detector
        record = {"family": family, "case_id": case.case_id, "params": dict(case.params), "spec": run.spec,
                  "mount": detector.T_train_camera, "options": {
                      "gauge_m": detector.config.gauge_m, "head_width_m": detector.config.head_width_m,
                      "invert": detector.config.invert}, "frames": frames, "determinism_key": key}
        path.write_bytes(pickle.dumps(record))
        records.append(record)
        print(f"rendered {family} {case.case_id} {dict(case.params)}: {len(frames)} frames, "
              f"{time.perf_counter() - start:.1f} s", flush=True)
    return records


def evaluate(records: list[dict], options: dict) -> np.ndarray:
    """Detection errors of every frame, shape (frames, len(DISTANCES_M)); NaN where not reached."""
    rows = []
    for record in records:
        detector = TrackDetector(record["spec"], record["mount"], **{**THESIS_ROI, **record["options"], **options})
        for frame in record["frames"]:
            detection = detector.detect(frame["image"], time_s=frame["time_s"])
            if detection.found:
                rows.append(centreline_error_m(detection.centreline_m, frame["truth_m"],
                                               distances_m=np.asarray(DISTANCES_M)))
            else:
                rows.append(np.full(len(DISTANCES_M), np.nan))
    return np.asarray(rows)


def quantiles(errors: np.ndarray) -> dict:
    """50 % and 97.5 % per distance; a frame that does not reach a distance counts as an infinite error."""
    filled = np.where(np.isfinite(errors), errors, np.inf)
    out = {}
    for k, d in enumerate(DISTANCES_M):
        q50, q975 = np.quantile(filled[:, k], [0.5, 0.975], method="inverted_cdf")
        out[f"{d:g}"] = {"q50": float(q50), "q975": float(q975)}
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default="/tmp/railcert-track-frames", help="rendered frames (created)")
    parser.add_argument("--case-step", type=int, default=3, help="every N-th case of a family (default 3)")
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--render-only", action="store_true")
    args = parser.parse_args(argv)
    cache = pathlib.Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    data = {f: render_family(f, cache, case_step=args.case_step) for f in args.families}
    if args.render_only:
        return {}
    result = {"distances_m": list(DISTANCES_M), "case_step": args.case_step, "variants": {}}
    header = " | ".join(f"{d:g} m" for d in DISTANCES_M)
    for name in args.variants:
        per_family = {}
        for family, records in data.items():
            errors = evaluate(records, VARIANTS[name])
            q = quantiles(errors)
            per_family[family] = {"frames": len(errors), "found": int(np.isfinite(errors[:, -1]).sum()),
                                  "quantiles_m": q}
            cells = " | ".join(f"{q[f'{d:g}']['q50']:.3f} / {q[f'{d:g}']['q975']:.3f}" for d in DISTANCES_M)
            print(f"{name:28s} {family:13s} {len(errors):3d} frames  50%/97.5% at {header}: {cells}", flush=True)
        result["variants"][name] = per_family
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
