"""What a scatter to firing order costs in a Dr.Jit kernel, on both portable targets (issue 15).

Kernel 1 of the fused Velodyne frame (``railcert.sensors.lidar.velodyne_fast``) traces its rays lane by lane
in scan-line packets and writes two 8-byte words per ray to the ray's *firing* position.  This benchmark
times that write alone, for one batch of ``--frames`` HDL-64E rotations (64 lasers x 2,083 sequences each):

* ``store``: the words computed and stored in lane order (a plain evaluated array, no scatter);
* ``scatter scan-line``: scattered from scan-line order (lane ``laser * S + sequence``) to the firing position
  ``sequence * 64 + laser``: consecutive lanes write 64 words apart;
* ``scatter tiles``: scattered from kernel 1's own lane order for whole frames
  (``velodyne_fast._lane_order``: scan-line packets of 16, tile by tile of 64 sequences).

Each target runs in its own process (``RAILCERT_PORTABLE_TARGET``, ``benchmarks/portable.py``):
``x86-64-v4`` (16 lanes; AVX-512 has a scatter instruction) on an AVX-512 host, and ``x86-64-v3``
(``haswell``, 8 lanes; AVX2 has none, so LLVM writes lane by lane).  The two are alternated ``--rounds``
times; each figure is the median of ``--repeat`` kernels (``dr.sync_thread`` around each).  The last line is
one JSON list of ``{"target", "round", "store_ms", "scatter_scan_line_ms", "scatter_tiles_ms"}``.

Run: ``python benchmarks/bench_scatter.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve()
N_LASERS, N_SEQUENCES = 64, 2083


def _measure(frames: int, repeat: int) -> dict:
    import portable  # noqa: F401  (before numpy: the target chosen by RAILCERT_PORTABLE_TARGET)
    import time

    import mitsuba as mi
    import numpy as np

    mi.set_variant("llvm_ad_rgb")
    import drjit as dr
    from drjit.llvm import UInt32, UInt64

    from railcert.sensors.lidar.velodyne_fast import _lane_order

    n_rays = N_LASERS * N_SEQUENCES
    scan_line = np.arange(n_rays)
    laser, sequence = scan_line // N_SEQUENCES, scan_line % N_SEQUENCES
    firing_of_scan_line = sequence * N_LASERS + laser
    frame_offset = (np.arange(frames) * n_rays)[:, None]
    orders = {"scan_line": scan_line, "tiles": _lane_order(N_LASERS, N_SEQUENCES)}
    positions = {name: UInt32((firing_of_scan_line[order][None, :] + frame_offset).ravel().astype(np.uint32))
                 for name, order in orders.items()}
    values = UInt64(np.arange(n_rays * frames, dtype=np.uint64))

    def timed(make) -> float:
        times = []
        for _ in range(repeat + 2):
            target = dr.zeros(UInt64, n_rays * frames)
            dr.eval(target)
            dr.sync_thread()
            start = time.perf_counter()
            make(target)
            dr.sync_thread()
            times.append(time.perf_counter() - start)
        return float(np.median(times[2:])) * 1e3

    def store(_target):
        dr.eval(values * UInt64(3) + UInt64(1))

    def scatter(name):
        def run(target):
            dr.scatter(target, values * UInt64(3) + UInt64(1), positions[name])
            dr.eval(target)
        return run

    return {"target": portable.INFO.jit_cpu, "store_ms": timed(store),
            "scatter_scan_line_ms": timed(scatter("scan_line")), "scatter_tiles_ms": timed(scatter("tiles"))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=16, help="rotations in the batch (default 16)")
    parser.add_argument("--repeat", type=int, default=21)
    parser.add_argument("--rounds", type=int, default=2, help="times each target runs, alternated (default 2)")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a measuring child
    args = parser.parse_args()
    if args.one:
        sys.path.insert(0, str(HERE.parent))
        print(json.dumps(_measure(args.frames, args.repeat)))
        return 0
    results = []
    for round_index in range(args.rounds):
        for level in ("x86-64-v4", "x86-64-v3"):
            env = dict(os.environ, RAILCERT_PORTABLE_TARGET=level)
            child = subprocess.run([sys.executable, str(HERE), "--one", "--frames", str(args.frames),
                                    "--repeat", str(args.repeat)], env=env, capture_output=True, text=True)
            if child.returncode != 0:
                print(f"{level}: {child.stderr.strip().splitlines()[-1]}", file=sys.stderr)
                continue
            result = dict(json.loads(child.stdout.strip().splitlines()[-1]), round=round_index, level=level)
            results.append(result)
            print(f"{level} ({result['target']}), round {round_index}: store {result['store_ms']:.2f} ms, "
                  f"scatter from scan-line order {result['scatter_scan_line_ms']:.2f} ms, from kernel 1's tiles "
                  f"{result['scatter_tiles_ms']:.2f} ms ({args.frames} x {N_LASERS * N_SEQUENCES} words)")
    print(json.dumps(results))
    return 0 if results else 1


if __name__ == "__main__":
    sys.exit(main())
