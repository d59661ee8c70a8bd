"""``railcert scan``: simulate one sensor frame of a case."""

from __future__ import annotations

import argparse
import sys

from railcert.harness.cli.case import UsageError, case_arguments, load_case
from railcert.harness.defaults import DEFAULT_EXECUTOR, ENGINE_NAMES
from railcert.harness.outcomes import EXIT_OK


_SCAN_EPILOG = """\
Simulates one frame (one rotation) of a sensor in one case: the sensor on the
moving train and the world at one instant per simulation interval (1 ms by
default), each point stamped with its pulse's firing time, detection rule and
noise, exact ground truth per point. The format follows the file
name: .parquet (every column, metadata with poses and the object table), .pcd
(clean points in OUT.pcd and noisy ones in OUT_noisy.pcd, as BlenSor writes
them), .ply, or .evd (BlenSor's binary records). Coordinates are in the sensor
frame. For a depth camera (tof-sr4000): .png (the 16-bit depth image of thesis
§6.3.7, value = 65535 d / max_distance, with OUT_ids.png holding object id + 1
per pixel), .npz (every image: range, clean range, validity, ids, amplitude),
.pcd or .ply.

examples:
  railcert scan scenarios/person_on_track.yaml --case first --sensor roof_lidar --out scan.parquet
  railcert scan scenarios/person_on_track.yaml --case 1054 --sensor roof_lidar --time-s 1.0 --engine open3d --out scan.pcd
  railcert scan scenarios/person_on_track.yaml --case first --sensor roof_lidar --slices 8 --out scan.parquet

With --slices N the N slices run as tasks of --executor (process: this
machine's pool; ray --address auto: the running Ray cluster) and are merged
into exactly the single pass's file.
"""


_SCAN_SUFFIXES = (".parquet", ".pcd", ".ply", ".evd")


#: Depth cameras: 16-bit depth PNG (thesis §6.3.7) with an object-id PNG beside it, all images as .npz, points.
_DEPTH_SUFFIXES = (".png", ".npz", ".pcd", ".ply")


def register(commands: argparse._SubParsersAction) -> None:
    scan = commands.add_parser("scan", help="simulate one sensor frame of a case", epilog=_SCAN_EPILOG,
                               formatter_class=argparse.RawDescriptionHelpFormatter,
                               description="Simulate one frame of a sensor in one case.")
    case_arguments(scan)
    scan.add_argument("--sensor", required=True, metavar="NAME", help="sensor name from world.sensors")
    scan.add_argument("--time-s", type=float, default=0.0, metavar="T", help="start of the frame in seconds (default 0)")
    scan.add_argument("--engine", choices=ENGINE_NAMES, default=None,
                      help="ray engine (default: mitsuba, or open3d where libLLVM 19 is missing)")
    scan.add_argument("--pcd-data", choices=("binary", "ascii"), default="binary", help="PCD encoding (default binary)")
    scan.add_argument("--out", required=True, metavar="OUT", help="output file: .parquet, .pcd, .ply or .evd")
    scan.add_argument("--slice", type=_slice_argument, default=None, metavar="K/N",
                      help="time slicing (thesis §6.5.2): only the K-th of N equal parts of the scan interval "
                           "(1 <= K <= N; a LiDAR's rotation, or a depth camera's --frames); the parts merge into "
                           "exactly the single pass (railcert.harness.scan.merge_scan_slices)")
    scan.add_argument("--slices", type=int, default=None, metavar="N",
                      help="the whole scan interval in N time slices run as tasks on --executor (a huge frame on "
                           "many cores or machines), merged into exactly the single pass")
    scan.add_argument("--executor", default=None, metavar="NAME",
                      help="with --slices: where the slices run: process (the local process pool, the default), "
                           "ray (Ray tasks; see --address), or a registered executor")
    scan.add_argument("--workers", type=int, default=None, metavar="W",
                      help="with --slices: slices at once (default: all cores; with --executor ray the cluster's CPUs)")
    scan.add_argument("--address", default=None, metavar="ADDR",
                      help="with --slices --executor ray: the cluster, as railcert run --address")
    scan.add_argument("--no-failures", action="store_true",
                      help="the clean frame: ignore world.failures (default: the frame the detector receives)")
    scan.add_argument("--frames", type=int, default=1, metavar="M",
                      help="depth cameras: a scan interval of M frames at the sensor's rate from --time-s "
                           "(default 1); with M > 1 or --slice each frame k is written to OUT_fKKKK.<suffix>")
    scan.set_defaults(handler=_scan)


def _scan(args) -> int:
    import os

    from railcert.harness.scan import (  # lazy: only this command loads it
        annotate_scan_outputs, build_case_world, scan_case_delivered)
    from railcert.sensors.rig import is_lidar, lidar_spec_for  # lazy: only this command loads it

    _check_slices_options(args)
    root, suffix = os.path.splitext(args.out)
    suffix = suffix.lower()
    spec, case = load_case(args)
    world = build_case_world(spec, case)
    names = [sensor.name for sensor in world.spec.sensors]
    if args.sensor not in names:
        from railcert.harness.scenario.schema import suggest  # lazy: only this command loads it
        raise UsageError(f"--sensor={args.sensor}: no such sensor in {args.file}{suggest(args.sensor, names)} "
                         f"Sensors: {', '.join(names) or 'none'}")
    lidar = is_lidar(world.spec.sensor(args.sensor))
    allowed = _SCAN_SUFFIXES if lidar else _DEPTH_SUFFIXES
    if suffix not in allowed:
        kind = "a LiDAR" if lidar else "a depth camera"
        raise UsageError(f"--out={args.out}: unknown format {suffix or '(none)'!r} for {kind}; "
                         f"allowed: {', '.join(allowed)}")
    part = None
    if args.slice is not None:
        k, n = args.slice
        if not 1 <= k <= n:
            raise UsageError(f"--slice={k}/{n}: K must lie in [1, N = {n}]")
        part = (k - 1, n)
    if args.slices is not None:
        from railcert.harness.scan_slices import scan_in_slices  # lazy: only a sliced scan loads the executors

        scanned = scan_in_slices(args.file, case.case_id, args.sensor, args.slices, time_s=args.time_s,
                                 n_frames=args.frames, failures=not args.no_failures, engine_name=args.engine,
                                 executor=args.executor or DEFAULT_EXECUTOR, workers=args.workers,
                                 address=args.address, max_cases=args.max_cases, scenario_root=args.scenario_root,
                                 max_texture_mpixel=args.max_texture_mpixel, prepared=(spec, case, world))
    else:
        scanned = scan_case_delivered(spec, case, args.sensor, time_s=args.time_s, engine_name=args.engine,
                                      world=world, time_slice=part, n_frames=args.frames,
                                      failures=not args.no_failures)
    print(scanned.note(), file=sys.stderr)
    if not scanned.delivered:
        print(f"{args.out}: not written: the detector receives no frame (case {case.case_id}, "
              f"sensor {args.sensor}, t = {args.time_s:g} s)")
        return EXIT_OK
    frame = scanned.frame
    if lidar:
        written, count, rays = _write_lidar(frame, args, root, suffix), len(frame.points), frame.n_rays
    elif hasattr(frame, "frame_indices"):  # a DepthSequence: one set of files per frame
        written, count, rays = [], 0, 0
        for index, one in zip(frame.frame_indices, frame.frames):
            root_k = f"{root}_f{index:04d}"
            written += _write_depth(one, argparse.Namespace(**{**vars(args), "out": root_k + suffix}), root_k, suffix)
            count, rays = count + int(one.valid.sum()), rays + one.valid.size
    else:
        written, count, rays = _write_depth(frame, args, root, suffix), int(frame.valid.sum()), frame.valid.size
    annotate_scan_outputs(written, scanned)
    sliced = "" if args.slice is None else f", slice {args.slice[0]}/{args.slice[1]}"
    if args.slices is not None:
        sliced = f", in {args.slices} slices on the {args.executor or DEFAULT_EXECUTOR} executor"
    sector = getattr(lidar_spec_for(world.spec.sensor(args.sensor)), "sector_deg", None) if lidar else None
    fired = "" if sector is None else f" in the forward sector {sector[0]:g}° to {sector[1]:g}° (option sector_deg)"
    print(f"{', '.join(map(str, written))}: {count} points from {rays} rays{fired} "
          f"(case {case.case_id}, sensor {args.sensor}, t = {args.time_s:g} s{sliced})")
    return EXIT_OK


def _check_slices_options(args) -> None:
    """``--executor``, ``--workers`` and ``--address`` belong to ``--slices``, which ``--slice`` excludes."""
    if args.slices is None:
        given = [f"--{name}={value}" for name, value in (("executor", args.executor), ("workers", args.workers),
                                                        ("address", args.address)) if value is not None]
        if given:
            raise UsageError(f"{given[0]}: only with --slices N (the scan's slices run as tasks there); add "
                             "--slices N, or drop it")
        return
    if args.slice is not None:
        raise UsageError(f"--slice={args.slice[0]}/{args.slice[1]} with --slices={args.slices}: --slice scans one "
                         "slice here, --slices all of them on an executor; give one of the two")
    if args.slices < 1:
        raise UsageError(f"--slices={args.slices}: must be at least 1")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers={args.workers}: must be at least 1")


def _slice_argument(text: str) -> tuple[int, int]:
    """``K/N`` of ``railcert scan --slice``, as two ints (range-checked by the command)."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write it as K/N with integers, e.g. 2/4") from None
    return k, n


def _write_lidar(frame, args, root, suffix):
    from railcert.sensors.lidar import io as lidar_io  # lazy: only this command loads it

    if suffix == ".parquet":
        return [lidar_io.write_parquet(args.out, frame)]
    if suffix == ".pcd":
        return list(lidar_io.write_pcd_pair(args.out, f"{root}_noisy{suffix}", frame, data=args.pcd_data))
    if suffix == ".ply":
        return [lidar_io.write_ply(args.out, frame)]
    return [lidar_io.write_evd(args.out, frame)]


def _write_depth(frame, args, root, suffix):
    import io

    import numpy as np  # heavy: numpy (only this command loads it)

    from railcert.harness.fileio import atomic_write_bytes  # lazy: only this command loads it
    from railcert.sensors.lidar import io as lidar_io  # lazy: only this command loads it

    if suffix == ".pcd":
        return list(lidar_io.write_pcd_pair(args.out, f"{root}_noisy{suffix}", frame.points(), data=args.pcd_data))
    if suffix == ".ply":
        return [lidar_io.write_ply(args.out, frame.points())]
    if suffix == ".npz":
        buffer = io.BytesIO()
        np.savez_compressed(buffer, range_m=frame.range_m, range_clean_m=frame.range_clean_m, valid=frame.valid,
                            object_id=frame.object_id, intensity=frame.intensity, depth_m=frame.depth_m,
                            rays_sensor=frame.rays_sensor, pose_world=frame.header.pose_world[0],
                            **{f"extra_{k}": v for k, v in frame.extras.items()})
        return [atomic_write_bytes(args.out, buffer.getvalue())]
    from PIL import Image  # heavy: Pillow (only depth images written as PNG load it)

    def png(array, path):
        buffer = io.BytesIO()
        Image.fromarray(array.astype(np.uint16)).save(buffer, format="PNG")
        return atomic_write_bytes(path, buffer.getvalue())

    ids = np.where(frame.object_id >= 0, frame.object_id + 1, 0)  # 0: nothing hit
    return [png(frame.depth16(), args.out), png(ids, f"{root}_ids{suffix}")]
