"""Cost of the portable target (:mod:`railcert.harness.determinism`): pinned against native, same run.

Two workloads of the standard branch-line world (the first case of
``scenarios/person_on_track.yaml``, ~196k triangles, train moving, noise on):

* one full HDL-64E S2 rotation (133,312 rays) on the Mitsuba engine
  (``scan_case``, forward sector off), twice: ``lidar_*`` on the general numpy
  path (the engine wrapped by a ray recorder, which has no fused hook) and
  ``lidar_fused_*`` on the engine itself, the fused Dr.Jit frame a campaign
  and ``benchmarks/bench_lidar.py`` simulate;
* one camera frame of a cab camera (the shipped Basler scout, 1296 x 966 grey,
  4 samples per pixel as ``scenarios/common/cab_camera.yaml``; fixed exposure,
  no ground truth), as ``benchmarks/bench_camera.py`` renders it (2.5 m
  above the rail, pitched 4 deg down).

Each mode runs in its own fresh process with an empty ``$HOME`` (so Dr.Jit's
kernel cache ``~/.drjit`` is cold): ``native`` does not pin (Dr.Jit compiles
for the host CPU, fast math on), ``pinned`` calls
:func:`~railcert.harness.determinism.pin_portable_target` first.  The modes
alternate (``--rounds`` times each), so both see the same load of the shared
machine; ``first_s`` is the first call (kernel compilation included),
``warm_s`` the median of ``--repeat`` calls after it.  Ratios are pinned over
native of the medians over rounds.

On a host whose portable target is the AVX-512 one (every AVX-512 group of
x86-64-v4: F, BW, CD, DQ, VL; LLVM's ``x86-64-v4`` at 16 lanes) a third mode,
``pinned_avx2``, pins with ``RAILCERT_PORTABLE_TARGET=x86-64-v3``, the AVX2
target of every other host, and the run adds its times over the pinned ones
and whether its bytes are the pinned ones (the contract says they are).

The pinned process also measures how far Embree's float32 hit distance (the
one computation the pin cannot reach) lies from the exact distance to the hit
triangle's plane, computed in float64 from the same float32 vertices and rays
the engine sees: the LiDAR rotation's rays, as relative error and in float32
ulps of the distance.  Each mode also prints the SHA-256 of the LiDAR points
and of the camera radiance, so a run shows whether the pin changes the bytes
on this host.

The last line is one JSON object ``{"modes": {...}, "ratios": {...},
"embree_t": {...}}`` (and ``avx2_over_pinned``, ``bytes_avx2_equal_pinned``
with the third mode).  Run: ``python benchmarks/bench_determinism.py``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: The shipped campaign with the full 360 deg rotation (the rig fires a forward sector only).
BENCH_CAMPAIGN = """
railcert: 1
campaign: bench-determinism
extends: {campaign}
world:
  sensors:
    roof_lidar: {{sector_deg: null}}
"""

MODES = ("native", "pinned")
#: A third mode on a host whose portable target is the AVX-512 one (x86-64-v4 at 16 lanes): the pin with
#: ``RAILCERT_PORTABLE_TARGET=x86-64-v3``, the AVX2 target every other host runs, to measure what the second
#: target saves and to show that both give the same bytes (``railcert.harness.determinism``).
AVX2_MODE = "pinned_avx2"


def host_has_v4() -> bool:
    """Whether this host's portable target is the AVX-512 one (Embree's avx512 family: AVX-512 F/BW/CD/DQ/VL)."""
    from railcert.harness.determinism import host_isa

    return host_isa()["embree_isa"] == "avx512"


class _Recorder:
    """Passes casts through to an engine and keeps the last rays (to measure Embree's t on exactly them)."""

    def __init__(self, engine):
        self.engine = engine
        self.name = engine.name
        self.rays = None

    def cast(self, origins, directions, time=0.0, **options):
        import numpy as np

        self.rays = (np.array(origins), np.array(directions))
        return self.engine.cast(origins, directions, time, **options)


def _digest(arrays) -> str:
    digest = hashlib.sha256()
    for array in arrays:
        digest.update(array.tobytes())
    return digest.hexdigest()


def _timed(fn, repeat: int) -> tuple[float, float, object]:
    import numpy as np

    start = time.perf_counter()
    result = fn()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return first, float(np.median(times)), result


def embree_t_error(engine, meshes, origins, directions) -> dict:
    """Embree's hit distance against the exact plane distance of the hit triangle (static instances).

    ``t_exact = ((v0 - o) . n) / (d . n)`` with ``n = (v1 - v0) x (v2 - v0)``, in float64 from the float32
    vertices, origins and directions the engine passes to Embree.
    """
    import numpy as np

    o32, d32 = np.asarray(origins, np.float32), np.asarray(directions, np.float32)
    hits = engine.cast(o32, d32)
    static = {inst.object_id: inst for inst in meshes if inst.motion is None}
    hit = (hits.object_id >= 0) & np.isin(hits.object_id, list(static))
    t = hits.t_hit[hit].astype(np.float64)
    t_exact = np.empty_like(t)
    o, d = o32[hit].astype(np.float64), d32[hit].astype(np.float64)
    ids, prims = hits.object_id[hit], hits.primitive_id[hit]
    for object_id in np.unique(ids):
        sel = ids == object_id
        inst = static[int(object_id)]
        tri = np.asarray(inst.vertices, np.float32).astype(np.float64)[np.asarray(inst.faces)[prims[sel]]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        t_exact[sel] = np.einsum("ij,ij->i", tri[:, 0] - o[sel], n) / np.einsum("ij,ij->i", d[sel], n)
    rel = np.abs(t - t_exact) / t_exact
    ulps = np.abs(t - t_exact) / np.spacing(t_exact.astype(np.float32)).astype(np.float64)
    return {"rays": int(len(o32)), "hits": int(hit.sum()),
            "rel_median": float(np.median(rel)), "rel_p99": float(np.quantile(rel, 0.99)),
            "rel_p999": float(np.quantile(rel, 0.999)), "rel_max": float(rel.max()),
            "ulp_median": float(np.median(ulps)), "ulp_p99": float(np.quantile(ulps, 0.99)),
            "ulp_max": float(ulps.max()), "within_2ulp": float(np.mean(ulps <= 2.0))}


def child(mode: str, repeat: int) -> dict:
    """The measurements of one mode, in this (fresh) process."""
    info = None
    if mode in ("pinned", AVX2_MODE):  # AVX2_MODE: the environment chose the AVX2 target (main)
        from railcert.harness.determinism import pin_portable_target

        info = pin_portable_target()
    import numpy as np

    from railcert import expand, load_scenario
    from railcert.harness.frames import mount_pose
    from railcert.harness.scan import build_case_world, scan_case
    from railcert.sensors.camera.model import camera_spec
    from railcert.sensors.camera.render import CameraRequest, camera_scene, render
    from railcert.sensors.engines import make_engine

    workdir = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-determinism-"))
    path = workdir / "bench_determinism.yaml"
    path.write_text(BENCH_CAMPAIGN.format(campaign=ROOT / "scenarios" / "person_on_track.yaml"))
    # the shipped campaign lies outside the temporary folder: allow both below their common ancestor
    spec = load_scenario(path, scenario_root=os.path.commonpath([workdir, ROOT]))
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    meshes = world.to_mesh_instances()
    engine = make_engine("mitsuba", meshes)
    recorder = _Recorder(engine)

    lidar_first, lidar_warm, frame = _timed(lambda: scan_case(spec, case, "roof_lidar", world=world,
                                                              engine=recorder), repeat)
    points = frame.points
    # the same rotation on the engine itself: the fused Dr.Jit frame a campaign simulates
    fused_first, fused_warm, fused = _timed(lambda: scan_case(spec, case, "roof_lidar", world=world, engine=engine),
                                            repeat)

    cam = camera_spec("basler-sca1300", samples_per_pixel=4)
    scene = camera_scene(world)

    mount = mount_pose(z_m=2.5, pitch_deg=4.0)  # the cab camera of bench_camera.py

    def pose(t):
        return world.train_pose_at(t) @ mount

    def frame_once():
        return render(cam, engine, pose, scene=world,
                      request=CameraRequest(start_time_s=0.0, rng=np.random.default_rng(2012), ground_truth=False,
                                            camera_scene=scene))

    camera_first, camera_warm, image = _timed(frame_once, repeat)
    result = {
        "mode": mode, "pinned": info.pinned if info is not None else False,
        "jit_cpu": info.jit_cpu if info is not None else None,
        "lidar_first_s": lidar_first, "lidar_warm_s": lidar_warm, "lidar_points": int(len(points)),
        "lidar_sha256": _digest(np.ascontiguousarray(points[name]) for name in points.dtype.names),
        "lidar_fused_first_s": fused_first, "lidar_fused_warm_s": fused_warm,
        "lidar_fused_sha256": _digest([np.ascontiguousarray(fused.points).view(np.uint8)]),
        "camera_first_s": camera_first, "camera_warm_s": camera_warm,
        "camera_width": cam.width_px, "camera_height": cam.height_px,
        "camera_sha256": _digest([np.ascontiguousarray(image.radiance)]),
    }
    if mode == "pinned":
        result["embree_t"] = embree_t_error(engine, meshes, *recorder.rays)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="warm calls per workload and process (median)")
    parser.add_argument("--rounds", type=int, default=2, help="processes per mode (alternating)")
    parser.add_argument("--child", choices=MODES + (AVX2_MODE,), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.repeat)))
        return 0

    from railcert.harness.determinism import PORTABLE_TARGET_VARIABLE  # the driver runs no kernel: no pin here

    modes = MODES + ((AVX2_MODE,) if host_has_v4() else ())
    runs = {mode: [] for mode in modes}
    for round_index in range(args.rounds):
        for mode in (modes if round_index % 2 == 0 else modes[::-1]):
            env = dict(os.environ, HOME=tempfile.mkdtemp(prefix="railcert-bench-home-"))
            env.pop(PORTABLE_TARGET_VARIABLE, None)
            if mode == AVX2_MODE:
                env[PORTABLE_TARGET_VARIABLE] = "x86-64-v3"
            env.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
            done = subprocess.run([sys.executable, __file__, "--child", mode, "--repeat", str(args.repeat)],
                                  env=env, cwd=ROOT, capture_output=True, text=True, check=True)
            runs[mode].append(json.loads(done.stdout.strip().splitlines()[-1]))

    import numpy as np

    keys = ("lidar_first_s", "lidar_warm_s", "lidar_fused_first_s", "lidar_fused_warm_s", "camera_first_s",
            "camera_warm_s")
    workloads = ("lidar", "lidar_fused", "camera")
    medians = {mode: {key: float(np.median([run[key] for run in runs[mode]])) for key in keys} for mode in modes}
    ratios = {key: medians["pinned"][key] / medians["native"][key] for key in keys}

    def same_bytes(*compared: str) -> dict:
        return {name: len({run[f"{name}_sha256"] for mode in compared for run in runs[mode]}) == 1
                for name in workloads}

    same = same_bytes(*MODES)
    repeatable = {name: all(len({run[f"{name}_sha256"] for run in runs[mode]}) == 1 for mode in modes)
                  for name in workloads}
    sample = runs["pinned"][0]
    print(f"HDL-64E rotation ({sample['lidar_points']} points) and camera frame "
          f"({sample['camera_width']}x{sample['camera_height']}, 4 spp), {args.rounds} processes per mode, "
          f"{args.repeat} warm calls each:")
    for key in keys:
        print(f"  {key}: native {medians['native'][key] * 1e3:.1f} ms, pinned {medians['pinned'][key] * 1e3:.1f} ms, "
              f"ratio {ratios[key]:.3f}")
    print("  bytes native == pinned: " + ", ".join(f"{name} {same[name]}" for name in workloads)
          + "; same bytes in every process of a mode: " + ", ".join(f"{name} {repeatable[name]}" for name in workloads))
    extra = {}
    if AVX2_MODE in runs:
        avx2_ratios = {key: medians[AVX2_MODE][key] / medians["pinned"][key] for key in keys}
        avx2_same = same_bytes("pinned", AVX2_MODE)
        for key in keys:
            print(f"  {key}: the AVX2 target {medians[AVX2_MODE][key] * 1e3:.1f} ms, over the pinned "
                  f"({runs['pinned'][0]['jit_cpu']}) {avx2_ratios[key]:.3f}")
        print("  bytes AVX2 target == pinned: " + ", ".join(f"{name} {avx2_same[name]}" for name in workloads))
        extra = {"avx2_over_pinned": avx2_ratios, "bytes_avx2_equal_pinned": avx2_same}
    embree = sample["embree_t"]
    print(f"  Embree t vs exact plane distance ({embree['hits']} hits): relative median {embree['rel_median']:.2e}, "
          f"p99 {embree['rel_p99']:.2e}, p99.9 {embree['rel_p999']:.2e}, max {embree['rel_max']:.2e}; "
          f"ulps median {embree['ulp_median']:.2f}, p99 {embree['ulp_p99']:.2f}, max {embree['ulp_max']:.1f}; "
          f"{embree['within_2ulp'] * 100:.3f} % within 2 ulps")
    print(json.dumps({"modes": medians, "ratios": ratios, "bytes_native_equal_pinned": same,
                      "bytes_repeatable": repeatable, "embree_t": embree, **extra}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
