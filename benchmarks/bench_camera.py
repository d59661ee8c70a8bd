"""Seconds per camera frame of the standard branch-line world, per camera model and samples per pixel.

Models (``--camera``, default all three): the Basler scout (1296 x 966 grey),
the FLIR PathFindIR (320 x 240 thermal) and the OSDaR23 ``rgb_center`` camera
(2464 x 1600 RGB from its real calibration).

The world is the first case of ``scenarios/person_on_track.yaml`` (metre-gauge
branch line, 49E1 rails, sleepers, textured ballast and ground, masts and a
person 60 m ahead; ~196k triangles) seen by a cab camera mounted 2.5 m above
the rail, pitched 4 deg down (a campaign's rig takes no free camera, so the
mount is applied to the train's pose here), the train moving at 10 km/h.
The daylight is :func:`railcert.sensors.camera.sky.sun_sky`'s default (clear, Linz, 21
June 10:00 CET).  The Mitsuba scene and the ray engine are built once (as a
campaign reuses them) and not timed.  For each samples-per-pixel setting:

* ``radiance_s``: :func:`railcert.sensors.camera.render.render_radiance` alone (the
  Dr.Jit direct-lighting integrator: primary rays, sun shadow rays, one sky
  visibility ray and the rail heads' GGX sky ray per sample, textures);
* ``ground_truth_s``: :func:`railcert.sensors.camera.groundtruth.ground_truth` alone
  (object ids, classes, depth, rail polylines with occlusion);
* ``render_s``: the whole :func:`railcert.sensors.camera.render.render` call (fixed
  exposure: radiance, EMVA 1288 noise and digitisation, ground truth);
* ``render_cpu_s``: the CPU time (all threads) of that call: on a shared
  machine the wall times grow with other load, the CPU time much less;
* ``render_auto_s``: the same with automatic exposure (adds the metering image).

Each figure is the median of ``--repeat`` runs after a warm-up (the first run
compiles the Dr.Jit kernels).  The last line is one JSON object
``{"frames": [...]}`` with ``{"model", "modality", "spp", "width", "height",
"radiance_s", "ground_truth_s", "render_s", "render_cpu_s", "render_auto_s"}``
each (``render_auto_s`` null for thermal cameras).  Run:
``python benchmarks/bench_camera.py``.

``--sequence N`` (issue 15) measures instead, in one run, plain Mitsuba
against railcert's frame with the scene reused: ``mi.render`` of the same
geometry (a ``perspective`` sensor at the camera's pose and horizontal field
of view, the same resolution and samples per pixel, the ``direct``
integrator, a ``directional`` sun of the direct-normal irradiance and a
``constant`` sky, Lambertian surfaces) and frames 2..N of an N-frame
sequence (``1 / rate_hz`` apart) rendered by :func:`~railcert.sensors.camera.render.render`
with one :class:`~railcert.sensors.camera.render.CameraScene` (the first
frame, which compiles the kernels, is not timed), with the per-stage
breakdown of those frames: ``kernel_s`` (the Dr.Jit radiance launches),
``kernel_setup_s`` (shading tables, per-sample poses), ``glare_s``,
``digitise_s`` (EMVA 1288 noise and digitisation, with the pixels' field
angles), ``ground_truth_s`` (ids, depth, normals: one ray per pixel centre;
rail polylines), ``other_s`` (the rest of :func:`render`) and ``write_s``
(:func:`~railcert.sensors.camera.render.write_frame`'s PNG encoding, outside
``render``).  The last line is then ``{"sequence": {...}}`` with these
medians, ``mitsuba_s``, the CPU times (all threads) ``frame_cpu_s`` and ``mitsuba_cpu_s``, and the
medians of the per-frame ratios ``ratio`` (frame / plain Mitsuba), ``cpu_ratio`` and ``kernel_ratio``
(radiance launches / plain Mitsuba): one ``mi.render`` runs right before each frame, so each pair
sees the same load on a shared machine.  ``--repeat`` is not used there.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")

from railcert import expand, load_scenario  # noqa: E402
from railcert.harness.frames import mount_pose  # noqa: E402
from railcert.harness.scan import build_case_world  # noqa: E402
from railcert.sensors.camera.groundtruth import ground_truth  # noqa: E402
from railcert.sensors.camera.model import camera_spec  # noqa: E402
from railcert.sensors.camera.render import CameraRequest, camera_scene, render, render_radiance  # noqa: E402
from railcert.sensors.engines import make_engine  # noqa: E402
from railcert.sensors.engines.mitsuba_engine import _variant_scope  # noqa: E402


def _median_time(fn, repeat: int, cpu: list | None = None) -> float:
    """Median wall time of ``fn`` over ``repeat`` runs after a warm-up; appends the median CPU time to ``cpu``."""
    fn()  # warm-up: kernel compilation
    times, cpu_times = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - start_cpu)
    if cpu is not None:
        cpu.append(float(np.median(cpu_times)))
    return float(np.median(times))


#: Camera models measured by default: the data-sheet models and a real OSDaR23 calibration (2464 x 1600 RGB).
DEFAULT_MODELS = ("basler-sca1300", "flir-pathfindir", "osdar23:rgb_center")


def measure(spp_values, repeat: int, models=DEFAULT_MODELS) -> list[dict]:
    spec = load_scenario(ROOT / "scenarios" / "person_on_track.yaml")
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    start = time.perf_counter()
    scene = camera_scene(world)
    scene_s = time.perf_counter() - start
    engine = make_engine(None, world.to_mesh_instances())

    mount = mount_pose(z_m=2.5, pitch_deg=4.0)

    def pose(t):
        return world.train_pose_at(t) @ mount

    results = []
    for model, spp in ((m, n) for m in models for n in spp_values):
        cam = camera_spec(model, samples_per_pixel=spp)
        rng = np.random.default_rng(2012)
        mid = np.array([0.5 * cam.exposure_s])
        radiance_s = _median_time(lambda: render_radiance(world, cam, sensor_pose_at=pose, time_s=0.0,
                                                          window_s=cam.exposure_s, rng=rng, scene=scene), repeat)
        gt_s = _median_time(lambda: ground_truth(world, cam, pose=pose(mid)[0], time_s=float(mid[0]), engine=engine),
                            repeat)
        cpu = []
        render_s = _median_time(lambda: render(cam, engine, pose, scene=world,
                                               request=CameraRequest(start_time_s=0.0, rng=rng, camera_scene=scene)),
                                repeat, cpu)
        auto_s = None  # thermal cameras have no exposure to meter
        if cam.modality != "thermal":
            auto_s = _median_time(lambda: render(cam, engine, pose, scene=world,
                                                 request=CameraRequest(start_time_s=0.0, rng=rng, auto_exposure=True,
                                                                       camera_scene=scene)), repeat)
        results.append({"model": model, "modality": cam.modality, "spp": spp, "width": cam.width_px, "height": cam.height_px, "radiance_s": radiance_s,
                        "ground_truth_s": gt_s, "render_s": render_s, "render_cpu_s": cpu[0],
                        "render_auto_s": auto_s, "threads": os.cpu_count(),
                        "scene_build_s": scene_s, "triangles": int(world.triangle_count)})
    return results


def _plain_mitsuba_scene(cs, world, cam, pose: np.ndarray):
    """A Mitsuba scene of the same meshes for ``mi.render``: perspective sensor at ``pose``, direct integrator."""
    from railcert.sensors.camera.sky import sun_sky  # only when --sequence: the daylight of the frames

    mi = cs.mi
    sun = sun_sky()
    origin, forward, up = pose[:3, 3], pose[:3, 0], pose[:3, 2]
    scene = {"type": "scene", "integrator": {"type": "direct"},
             "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
             "sun": {"type": "directional", "direction": [float(-v) for v in sun.sun_direction_world],
                     "irradiance": {"type": "rgb", "value": float(sun.direct_normal_w_m2)}},
             "sensor": {"type": "perspective", "fov_axis": "x",
                        "fov": float(np.degrees(2.0 * np.arctan(0.5 * cam.width_px / cam.fx_px))),
                        "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(),
                                                                  target=(origin + forward).tolist(),
                                                                  up=up.tolist()),
                        "sampler": {"type": "independent", "sample_count": cam.samples_per_pixel},
                        "film": {"type": "hdrfilm", "width": cam.width_px, "height": cam.height_px,
                                 "rfilter": {"type": "box"}, "pixel_format": "luminance"}}}
    for i, obj in enumerate(o for o in world.objects if len(o.faces)):
        vertices = obj.vertices
        if obj.is_moving:  # posed once: plain Mitsuba has no per-sample object motion
            p = np.asarray(obj.pose_at(np.array([0.0])), dtype=np.float64)[0]
            vertices = vertices @ p[:3, :3].T + p[:3, 3]
        scene[f"o{i}"] = cs._mesh(f"o{i}", vertices, obj.faces)
    with _variant_scope(mi, cs.variant):
        return mi.load_dict(scene)


#: Stages of a frame timed by --sequence: (module, function name in it, stage).
_STAGES = (("radiance", "_integrate", "kernel_s"), ("radiance", "_kernel", "kernel_setup_s"),
           ("radiance", "_sun_glare", "glare_s"), ("render", "_digitise", "digitise_s"),
           ("render", "make_ground_truth", "ground_truth_s"))


def measure_sequence(model: str, spp: int, frames: int, repeat: int) -> dict:
    """Plain ``mi.render`` vs frames 2..``frames`` of a sequence with the scene reused, per stage (docstring)."""
    from railcert.sensors.camera import radiance as radiance_mod  # only when --sequence: stages wrapped
    from railcert.sensors.camera import render as render_mod
    from railcert.sensors.camera.render import write_frame

    spec = load_scenario(ROOT / "scenarios" / "person_on_track.yaml")
    world = build_case_world(spec, expand(spec)[0])
    cs = camera_scene(world)
    engine = make_engine(None, world.to_mesh_instances())
    mount = mount_pose(z_m=2.5, pitch_deg=4.0)

    def pose(t):
        return world.train_pose_at(t) @ mount

    cam = camera_spec(model, samples_per_pixel=spp)
    plain = _plain_mitsuba_scene(cs, world, cam, pose(np.array([0.0]))[0])

    def plain_render() -> tuple[float, float]:
        start, start_cpu = time.perf_counter(), time.process_time()
        with _variant_scope(cs.mi, cs.variant):
            np.asarray(cs.mi.render(plain, spp=spp))
        return time.perf_counter() - start, time.process_time() - start_cpu

    plain_render()  # warm-up: Mitsuba's kernels compile
    spent: dict[str, float] = {}
    modules = {"radiance": radiance_mod, "render": render_mod}
    originals = [(modules[mod], name, getattr(modules[mod], name)) for mod, name, _ in _STAGES]
    for (module, name, fn), (_, _, stage) in zip(originals, _STAGES):
        setattr(module, name, _timed(fn, stage, spent))
    rows = []
    out = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-camera-"))
    try:
        rng = np.random.default_rng(2012)
        for i in range(frames):
            # plain Mitsuba right before each frame, so the pair sees the same load on a shared machine
            mitsuba_s, mitsuba_cpu_s = plain_render()
            spent.clear()
            start, start_cpu = time.perf_counter(), time.process_time()
            frame = render(cam, engine, pose, scene=world,
                           request=CameraRequest(start_time_s=i / cam.rate_hz, rng=rng, camera_scene=cs))
            total, total_cpu = time.perf_counter() - start, time.process_time() - start_cpu
            start = time.perf_counter()
            write_frame(frame, out, stem=f"frame{i}")
            row = dict(spent, frame_s=total, frame_cpu_s=total_cpu, write_s=time.perf_counter() - start,
                       mitsuba_s=mitsuba_s, mitsuba_cpu_s=mitsuba_cpu_s, ratio=total / mitsuba_s,
                       cpu_ratio=total_cpu / mitsuba_cpu_s, kernel_ratio=spent["kernel_s"] / mitsuba_s)
            row["other_s"] = total - sum(spent.values())
            rows.append(row)
    finally:
        for module, name, fn in originals:
            setattr(module, name, fn)
    timed = rows[1:]  # frame 1 compiles the kernels
    result = {key: float(np.median([r.get(key, 0.0) for r in timed]))
              for key in ("mitsuba_s", "mitsuba_cpu_s", "ratio", "cpu_ratio", "kernel_ratio", "frame_s", "frame_cpu_s",
                          "kernel_s", "kernel_setup_s", "glare_s", "digitise_s", "ground_truth_s",
                          "other_s", "write_s")}
    result.update(model=model, spp=spp, frames=frames, width=cam.width_px, height=cam.height_px,
                  repeat=repeat)
    return result


def _timed(fn, stage: str, spent: dict):
    """``fn`` adding its wall time to ``spent[stage]``."""
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[stage] = spent.get(stage, 0.0) + time.perf_counter() - start
    return wrapper


def _main_sequence(args) -> int:
    r = measure_sequence((args.camera or ["basler-sca1300"])[0], (args.spp or [4])[0], args.sequence, args.repeat)
    print(f"{r['model']} {r['width']}x{r['height']}, {r['spp']} spp: plain mi.render {r['mitsuba_s']:.3f} s; "
          f"railcert frame (scene reused, median of frames 2..{r['frames']}) {r['frame_s']:.3f} s = "
          f"{r['ratio']:.2f}x (kernel alone {r['kernel_ratio']:.2f}x); CPU time (all threads) {r['mitsuba_cpu_s']:.3f} s vs {r['frame_cpu_s']:.3f} s = "
          f"{r['cpu_ratio']:.2f}x")
    for key in ("kernel_s", "kernel_setup_s", "glare_s", "digitise_s", "ground_truth_s", "other_s", "write_s"):
        print(f"  {key[:-2]:<14} {r[key]:.3f} s  ({r[key] / r['mitsuba_s']:.2f}x plain Mitsuba)")
    print(json.dumps({"sequence": r}))  # one JSON object as the last line, as every benchmark prints
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per figure (median)")
    parser.add_argument("--spp", type=int, action="append", help="samples per pixel (repeatable; default 1, 4, 16)")
    parser.add_argument("--camera", action="append", metavar="MODEL",
                        help=f"camera model (repeatable; default {', '.join(DEFAULT_MODELS)})")
    parser.add_argument("--sequence", type=int, metavar="N",
                        help="plain mi.render vs frames 2..N of a sequence (scene reused), per stage; first --spp "
                             "(default 4) and --camera (default basler-sca1300)")
    args = parser.parse_args(argv)
    os.environ.setdefault("HOME", tempfile.mkdtemp(prefix="railcert-bench-home-"))
    if args.sequence:
        if args.sequence < 2:
            parser.error("--sequence needs at least 2 frames (the first compiles the kernels)")
        return _main_sequence(args)
    results = measure(args.spp or [1, 4, 16], args.repeat, models=args.camera or DEFAULT_MODELS)
    for r in results:
        auto = "n/a" if r["render_auto_s"] is None else f"{r['render_auto_s']:.3f} s"
        print(f"{r['model']} {r['width']}x{r['height']} {r['modality']}, {r['spp']:>2} spp, {r['triangles']} triangles: "
              f"radiance {r['radiance_s']:.3f} s, ground truth {r['ground_truth_s']:.3f} s, "
              f"frame {r['render_s']:.3f} s ({r['render_cpu_s']:.3f} s CPU on {r['threads']} cores), "
              f"frame with auto exposure {auto} "
              f"(scene built once in {r['scene_build_s']:.2f} s)")
    keys = ("model", "modality", "spp", "width", "height", "radiance_s", "ground_truth_s", "render_s", "render_cpu_s",
            "render_auto_s")
    # one JSON object as the last line, as every benchmark prints
    print(json.dumps({"frames": [{key: r[key] for key in keys} for r in results]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
