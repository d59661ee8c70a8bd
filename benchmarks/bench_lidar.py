"""One full HDL-64E S2 rotation on the standard branch-line world, per engine.

The world is the first case of ``scenarios/person_on_track.yaml`` (the shared
branch-line rig: metre gauge, 49E1 rails, sleepers, ballast, ground and masts;
≥ 150k triangles) with the train moving and noise on, and the full 360°
rotation (the campaign's forward sector option switched off).  For each engine:

* ``raw_cast_s``: the engine's fastest cast of exactly the rays the simulation
  casts (captured from it), against one scene of the whole world, t only; for
  Mitsuba the better of ``coherent=True`` and the engine's automatic choice,
  rays in scan-line order;
* ``simulate_s``: the whole frame: ray generation, per-block sensor poses,
  the full cast with ids and normals, eq. 6.1 detection, eq. 6.2 noise and
  the point records, on the engine a campaign's case builds (Mitsuba: the
  static world's scene kept per process and a second scene of the case's
  objects, both traced);
* ``ratio = simulate_s / raw_cast_s`` and ``rays_per_s = rays / simulate_s``;
* ``*_min_s`` and ``min_ratio``: the fastest run of each (less moved by other
  jobs on a shared machine than the medians);
* ``paired_ratio``: the median over the runs of each run's frame against the
  raw cast timed in the same run, just before it (a VM whose speed drifts
  within minutes moves both alike; ``ratio`` and ``min_ratio`` compare runs
  minutes apart); ``paired_batched_ratio`` likewise for the batch;
* Mitsuba, when the world has objects of its own besides the kept static world:
  ``one_scene_s`` and ``one_scene_ratio``, the frame on an engine with every
  triangle in one scene (as the raw cast), timed interleaved, the two frames
  taking turns to come first (until 2026-12-25 the one-scene frame always
  came second, right after the frame): what the second scene's trace costs
  per frame (it saves the static world's build per case);
* ``batched_s`` and ``batched_ratio``: the time per frame of
  ``railcert.harness.scan.scan_case_batch`` over ``FRAME_BATCH`` (16)
  consecutive frames of the case, 0.1 s apart, as an open-loop case of a
  campaign simulates them (one launch of the fused kernels for all;
  ``railcert.harness.runner``), against ``raw_batched_s``, the raw cast of
  the 16 frames' rays (captured from each) in one call, per frame, timed
  interleaved; ``batched_identical``: whether each batched frame's points are
  byte for byte ``scan_case``'s;
* Mitsuba only: ``general_s`` and ``general_ratio``, the same frame through the
  general numpy path (``make_engine("mitsuba", ..., fused=False)``), timed
  interleaved with ``simulate_s``, whose frame goes through the fused kernels
  (``railcert.sensors.lidar.velodyne_fast``, issue 15), and ``identical``:
  whether the two frames' points are byte for byte equal.

``--sector``: the campaign's own frame instead, the rig's ±60° forward sector.
``--kernels`` (Mitsuba): where a frame's time goes, from Dr.Jit's kernel history (``dr.kernel_history``,
the kernels' own execution times), in separate runs after the timed ones, alternating the raw cast and the
frame: ``kernels_s`` for a frame alone, ``kernels_batched_s`` per frame of a batch of ``FRAME_BATCH``, each
``{"raw cast", "kernel 1 (rays, trace, eq. 6.1)", "prefix sum", "kernel 3 (eq. 6.2, records)", "small
kernels", "host and waits"}`` (medians in seconds; "host and waits" is the frame's wall time less its
kernels': the Python work, the launches and the kernels' start-up).
``--threads N``: Dr.Jit's thread count (default Dr.Jit's own, one per core; ``drjit_threads`` in the JSON,
Mitsuba).  A campaign gives each worker its share of the cores (``railcert.harness.executor.cores_per_worker``):
on a 2-core machine two workers of one Dr.Jit thread each, so ``--threads 1`` is a campaign worker's frame.
``--stages``: per-stage medians of both paths (Mitsuba), in separate runs
after the timed ones: the fused path waits for its kernels after each stage
(``simulate_fused(stage_s=...)``), the general path's stages are its
functions (``velodyne._world_rays``, ``steps.cast_rays``, ``velodyne._returns``,
``velodyne._records``); "frame set-up" is the rest of ``scan_case`` (the spec,
the noise stream, the block poses).

Each figure is the median of ``--repeat`` runs after a warm-up.  The last
line is one JSON list of ``{"engine", "rays", "raw_cast_s", "simulate_s",
"ratio", "rays_per_s", "batched_s", "raw_batched_s", "batched_ratio", ...}``.
Run: ``python benchmarks/bench_lidar.py``.
For scale, BlenSor needed 6.158 s per rotation (thesis Table 3).
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import os
import pathlib
import shutil
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert import expand, load_scenario  # noqa: E402
from railcert.harness.runner import FRAME_BATCH  # noqa: E402
from railcert.harness.scan import build_case_world, scan_case, scan_case_batch  # noqa: E402
from railcert.sensors.engines import MeshInstance, available_engines, make_engine  # noqa: E402
from railcert.sensors.lidar import velodyne  # noqa: E402
from railcert.sensors.range import steps  # noqa: E402

BLENSOR_S = 6.158


class _Recorder:
    """Passes casts through to an engine and keeps the last rays (to time the raw cast on exactly them)."""

    def __init__(self, engine):
        self.engine = engine
        self.name = engine.name
        self.rays = None

    def cast(self, origins, directions, time=0.0, **options):
        self.rays = (np.array(origins), np.array(directions))
        return self.engine.cast(origins, directions, time, **options)


#: The shipped campaign with the full 360° rotation (the rig fires a forward sector only).
FULL_ROTATION = """
railcert: 1
campaign: bench-lidar
extends: {campaign}
world:
  sensors:
    roof_lidar: {{sector_deg: null}}
"""


def _timed_scan(spec, case, world, engine) -> float:
    start = time.perf_counter()
    scan_case(spec, case, "roof_lidar", world=world, engine=engine)
    return time.perf_counter() - start


def measure(engine_name: str, repeat: int, workdir: pathlib.Path, stages: bool = False, sector: bool = False,
            kernels: bool = False) -> dict:
    # extends are confined to the scenario's folder: the benchmark's file sits in a copy of scenarios/
    shutil.copytree(ROOT / "scenarios", workdir / "scenarios", dirs_exist_ok=True)
    path = workdir / "scenarios" / "bench_lidar.yaml"
    path.write_text(FULL_ROTATION.format(campaign="person_on_track.yaml"))
    spec = load_scenario(ROOT / "scenarios" / "person_on_track.yaml" if sector else path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    meshes = world.to_mesh_instances()
    # the simulation's engine as a campaign builds it (Mitsuba: the static world's scene kept per process, the
    # case's objects in a second scene); the raw cast on one scene of every triangle, without keys
    engine = make_engine(engine_name, meshes)
    one_scene = [MeshInstance(m.object_id, m.vertices, m.faces, m.motion) for m in meshes]
    recorder = _Recorder(engine)  # no fused trace: the general path, whose cast it records
    frame = scan_case(spec, case, "roof_lidar", world=world, engine=recorder)
    origins, directions = recorder.rays
    one_scene_engine = make_engine(engine_name, one_scene)
    raw_engines = [one_scene_engine]
    general = None
    if engine_name == "mitsuba":
        raw_engines.append(make_engine(engine_name, one_scene, coherent=True))
        general = make_engine(engine_name, meshes, fused=False)
    # whether the engine traces a second scene (it keeps one scene when the case's own part is large)
    split = engine_name == "mitsuba" and len(engine._groups) > 1
    raw_times, simulate_times, general_times, one_scene_times, batched_times = [], [], [], [], []
    raw_batched_times = []
    batch_times_s = [0.1 * k for k in range(FRAME_BATCH)]
    batch_rays = []
    for t in batch_times_s:
        scan_case(spec, case, "roof_lidar", world=world, engine=recorder, time_s=t)
        batch_rays.append(recorder.rays)
    batch_origins = np.concatenate([o for o, _ in batch_rays])
    batch_directions = np.concatenate([d for _, d in batch_rays])
    for k in range(repeat + 1):
        best = np.inf
        for raw_engine in raw_engines:
            start = time.perf_counter()
            raw_engine.cast_raw(origins, directions)
            best = min(best, time.perf_counter() - start)
        raw_times.append(best)
        # neither engine's frame always runs right after the other's: they take turns coming first
        if split and k % 2:
            one_scene_times.append(_timed_scan(spec, case, world, one_scene_engine))
        simulate_times.append(_timed_scan(spec, case, world, engine))
        if split and not k % 2:
            one_scene_times.append(_timed_scan(spec, case, world, one_scene_engine))
        if general is not None:
            general_times.append(_timed_scan(spec, case, world, general))
        start = time.perf_counter()
        scan_case_batch(spec, case, "roof_lidar", times_s=batch_times_s, world=world, engine=engine)
        batched_times.append((time.perf_counter() - start) / FRAME_BATCH)
        best = np.inf
        for raw_engine in raw_engines:
            start = time.perf_counter()
            raw_engine.cast_raw(batch_origins, batch_directions)
            best = min(best, time.perf_counter() - start)
        raw_batched_times.append(best / FRAME_BATCH)
    raw = float(np.median(raw_times[1:]))
    simulate = float(np.median(simulate_times[1:]))
    result = {"engine": engine_name, "rays": int(len(origins)), "raw_cast_s": raw, "simulate_s": simulate,
              "ratio": simulate / raw, "rays_per_s": len(origins) / simulate, "points": int(len(frame.points)),
              "triangles": int(world.triangle_count), "raw_cast_min_s": float(np.min(raw_times[1:])),
              "simulate_min_s": float(np.min(simulate_times[1:]))}
    result["min_ratio"] = result["simulate_min_s"] / result["raw_cast_min_s"]
    result["paired_ratio"] = _paired_ratio(simulate_times, raw_times)
    result["batched_s"] = float(np.median(batched_times[1:]))
    result["raw_batched_s"] = float(np.median(raw_batched_times[1:]))
    result["batched_ratio"] = result["batched_s"] / result["raw_batched_s"]
    result["paired_batched_ratio"] = _paired_ratio(batched_times, raw_batched_times)
    batch = scan_case_batch(spec, case, "roof_lidar", times_s=batch_times_s, world=world, engine=engine)
    result["batched_identical"] = all(
        batched.points.tobytes() == scan_case(spec, case, "roof_lidar", world=world, engine=engine,
                                              time_s=t).points.tobytes() for batched, t in zip(batch, batch_times_s))
    if split:
        result["one_scene_s"] = float(np.median(one_scene_times[1:]))
        result["one_scene_ratio"] = result["one_scene_s"] / raw
    if general is not None:
        general_s = float(np.median(general_times[1:]))
        result["general_min_s"] = float(np.min(general_times[1:]))
        fused_frame = scan_case(spec, case, "roof_lidar", world=world, engine=engine)
        result.update(general_s=general_s, general_ratio=general_s / raw,
                      identical=fused_frame.points.tobytes() == frame.points.tobytes())
        if stages:
            result["stages_fused_s"] = _fused_stages(spec, case, world, engine, repeat)
            result["stages_general_s"] = _general_stages(spec, case, world, general, repeat)
        if kernels:
            coherent = raw_engines[-1]  # the raw cast's coherent variant (one Dr.Jit kernel per call)
            result["kernels_s"] = _kernel_breakdown(
                lambda: coherent.cast_raw(origins, directions),
                lambda: scan_case(spec, case, "roof_lidar", world=world, engine=engine), len(origins), 1, repeat)
            result["kernels_batched_s"] = _kernel_breakdown(
                lambda: coherent.cast_raw(batch_origins, batch_directions),
                lambda: scan_case_batch(spec, case, "roof_lidar", times_s=batch_times_s, world=world, engine=engine),
                len(batch_origins), FRAME_BATCH, repeat)
    return result


def _paired_ratio(frame_times: list[float], raw_times: list[float]) -> float:
    """Median over the timed runs (the warm-up left out) of each run's frame time over its own raw cast's."""
    return float(np.median([frame / raw for frame, raw in zip(frame_times[1:], raw_times[1:])]))


#: Names of the fused frame's kernels in launch order (railcert.sensors.lidar.velodyne_fast, "The kernels").
_FUSED_KERNELS = ("kernel 1 (rays, trace, eq. 6.1)", "kernel 3 (eq. 6.2, records)")


def _kernel_times(run, n_lanes: int) -> tuple[float, dict]:
    """``run()``'s wall time and its kernels' execution times by part, in seconds (Dr.Jit's kernel history).

    Kernels over ``n_lanes`` lanes or more are the frame's large ones (kernel 1 and kernel 3, in launch
    order); the prefix sum's passes are Dr.Jit's ``BlockPrefixReduce`` kernels; the rest (memsets, the totals'
    one-lane kernel) are "small kernels".  Only what ran inside ``run`` counts (it waits for its results).
    """
    import drjit as dr  # heavy, and only for Mitsuba (the engine's own Dr.Jit)

    dr.kernel_history_clear()  # only what runs below
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        start = time.perf_counter()
        run()
        dr.sync_thread()
        wall = time.perf_counter() - start
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    parts = {"prefix sum": 0.0, "small kernels": 0.0}
    large = []
    for kernel in history:
        seconds = kernel["execution_time"] * 1e-3  # milliseconds in the history
        if kernel["type"] == dr.KernelType.BlockPrefixReduce:
            parts["prefix sum"] += seconds
        elif kernel["type"] == dr.KernelType.JIT and kernel.get("size", 0) >= n_lanes:
            large.append(seconds)
        else:
            parts["small kernels"] += seconds
    names = (_FUSED_KERNELS if len(large) == len(_FUSED_KERNELS)
             else [f"large kernel {k + 1}" for k in range(len(large))])
    parts.update(zip(names, large))
    return wall, parts


def _launch_order(part: tuple[str, float]) -> int:
    # kernel 1, the prefix sum, kernel 3, the rest: the order the fused frame launches them in
    order = (_FUSED_KERNELS[0], "prefix sum", _FUSED_KERNELS[1])
    return order.index(part[0]) if part[0] in order else len(order)


def _kernel_breakdown(raw_cast, frame, n_lanes: int, n_frames: int, repeat: int) -> dict:
    """Medians per frame of :func:`_kernel_times` for ``frame`` (``n_frames`` frames per call) and of the raw
    cast's kernels (``raw_cast``, the same rays), alternated, after one warm-up of each."""
    runs = []
    for k in range(repeat + 1):
        _, raw_parts = _kernel_times(raw_cast, n_lanes)
        wall, parts = _kernel_times(frame, n_lanes)
        if k == 0:
            continue  # warm-up
        per_frame = {"raw cast": sum(raw_parts.values()) / n_frames}
        per_frame.update((name, seconds / n_frames) for name, seconds in sorted(parts.items(), key=_launch_order))
        per_frame["host and waits"] = (wall - sum(parts.values())) / n_frames
        runs.append(per_frame)
    return _median_stages(runs)


def _median_stages(runs: list[dict]) -> dict:
    return {name: float(np.median([run.get(name, 0.0) for run in runs])) for name in runs[0]}


def _fused_stages(spec, case, world, engine, repeat) -> dict:
    runs = []
    original = velodyne.simulate_fused
    try:
        for _ in range(repeat + 1):
            stage_s: dict[str, float] = {}
            velodyne.simulate_fused = lambda *a, **k: original(*a, **k, stage_s=stage_s)
            total = _timed_scan(spec, case, world, engine)
            stage_s["frame set-up"] = total - sum(stage_s.values())
            stage_s["total"] = total
            runs.append(stage_s)
    finally:
        velodyne.simulate_fused = original
    return _median_stages(runs[1:])


def _general_stages(spec, case, world, engine, repeat) -> dict:
    wrapped = {"rays (velodyne._world_rays)": (velodyne, "_world_rays"), "cast (steps.cast_rays)": (steps, "cast_rays"),
               "eq. 6.1, noise (velodyne._returns)": (velodyne, "_returns"),
               "records (velodyne._records)": (velodyne, "_records")}
    originals = {name: getattr(module, attr) for name, (module, attr) in wrapped.items()}
    runs = []
    try:
        for _ in range(repeat + 1):
            stage_s: dict[str, float] = {}
            for name, (module, attr) in wrapped.items():
                def timed(*a, _f=originals[name], _name=name, **k):
                    start = time.perf_counter()
                    out = _f(*a, **k)
                    stage_s[_name] = stage_s.get(_name, 0.0) + time.perf_counter() - start
                    return out
                setattr(module, attr, timed)
            total = _timed_scan(spec, case, world, engine)
            stage_s["gathers to firing order, frame set-up"] = total - sum(stage_s.values())
            stage_s["total"] = total
            runs.append(stage_s)
    finally:
        for name, (module, attr) in wrapped.items():
            setattr(module, attr, originals[name])
    return _median_stages(runs[1:])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="timed runs per figure (median)")
    parser.add_argument("--engine", action="append", choices=("mitsuba", "open3d"),
                        help="engine to measure (repeatable; default all available)")
    parser.add_argument("--stages", action="store_true", help="per-stage medians of the fused and general paths")
    parser.add_argument("--kernels", action="store_true",
                        help="Dr.Jit's kernel times per frame, alone and batched, against the raw cast's (Mitsuba)")
    parser.add_argument("--sector", action="store_true",
                        help="the campaign's own frame (the rig's forward sector) instead of the full rotation")
    parser.add_argument("--threads", type=int, default=None,
                        help="Dr.Jit threads (default: Dr.Jit's own, one per core; 1: a campaign worker's on a "
                             "2-core machine)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads={args.threads}: must be 1 or more")
        import drjit

        drjit.set_thread_count(args.threads)  # before the first kernel; Open3D's casts keep their own threads
    import tempfile

    results = []
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-"))
    for name in args.engine or available_engines():
        result = measure(name, args.repeat, workdir, stages=args.stages, sector=args.sector, kernels=args.kernels)
        if name == "mitsuba":
            import drjit

            result["drjit_threads"] = drjit.thread_count()
        results.append(result)
        print(f"{name}: {result['rays']} rays, {result['triangles']} triangles, {result['points']} points: "
              f"raw cast {result['raw_cast_s'] * 1e3:.2f} ms, simulate {result['simulate_s'] * 1e3:.2f} ms, "
              f"ratio {result['ratio']:.2f}, {result['rays_per_s'] / 1e6:.1f} Mrays/s, "
              f"{BLENSOR_S / result['simulate_s']:.0f}x BlenSor's {BLENSOR_S} s; fastest runs: raw "
              f"{result['raw_cast_min_s'] * 1e3:.2f} ms, simulate {result['simulate_min_s'] * 1e3:.2f} ms, ratio "
              f"{result['min_ratio']:.2f}; run by run {result['paired_ratio']:.2f}")
        print(f"{name} {FRAME_BATCH} frames in one batch (scan_case_batch, as a campaign's open-loop case): "
              f"{result['batched_s'] * 1e3:.2f} ms per frame against a raw cast of their rays in one call of "
              f"{result['raw_batched_s'] * 1e3:.2f} ms per frame, ratio {result['batched_ratio']:.2f} (run by run "
              f"{result['paired_batched_ratio']:.2f}); "
              f"points identical to scan_case's: {result['batched_identical']}")
        if "one_scene_s" in result:
            print(f"{name} with every triangle in one scene (no scene kept between cases): "
                  f"{result['one_scene_s'] * 1e3:.2f} ms, ratio {result['one_scene_ratio']:.2f}; the case's own scene "
                  f"costs {result['simulate_s'] / result['one_scene_s']:.3f}x")
        if "general_s" in result:
            print(f"{name} general path (fused=False): {result['general_s'] * 1e3:.2f} ms (fastest "
                  f"{result['general_min_s'] * 1e3:.2f} ms), ratio "
                  f"{result['general_ratio']:.2f}; fused / general {result['simulate_s'] / result['general_s']:.2f}; "
                  f"points identical: {result['identical']}")
        for path in ("fused", "general"):
            for stage, seconds in result.get(f"stages_{path}_s", {}).items():
                print(f"  {path:7s} {stage:45s} {seconds * 1e3:7.2f} ms")
        for field, label in (("kernels_s", "a frame alone"), ("kernels_batched_s", f"per frame of {FRAME_BATCH}")):
            parts = result.get(field)
            if parts:
                print(f"{name} kernel times, {label} (dr.kernel_history, medians):")
                for part, seconds in parts.items():
                    print(f"  {part:35s} {seconds * 1e3:7.3f} ms  ({seconds / parts['raw cast']:.2f}x the raw cast)")
    keys = ("engine", "rays", "raw_cast_s", "simulate_s", "ratio", "rays_per_s", "raw_cast_min_s", "simulate_min_s",
            "min_ratio", "paired_ratio", "batched_s", "raw_batched_s", "batched_ratio", "paired_batched_ratio",
            "batched_identical", "one_scene_s", "one_scene_ratio", "general_s", "general_min_s", "general_ratio",
            "identical", "stages_fused_s", "stages_general_s", "kernels_s", "kernels_batched_s", "drjit_threads")
    print(json.dumps([{key: result[key] for key in keys if key in result} for result in results]))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
