"""``railcert depthmap``: render a ground-truth depth map from a sensor's pose."""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import UsageError, case_arguments, load_case
from railcert.harness.defaults import ENGINE_NAMES
from railcert.harness.outcomes import EXIT_OK


_DEPTHMAP_EPILOG = """\
Renders the exact depth along the optical axis of every pixel of a pinhole
camera placed at a sensor's mount pose, at any resolution, with object ids
and surface normals: ground truth for 2.5-D algorithms (thesis §6.3.7, output
mode 4). .npz holds every image, .pfm the float depth, .png the 16-bit depth
(value = 65535 d / max_distance).

examples:
  railcert depthmap scenarios/person_on_track.yaml --case first --sensor roof_lidar --out depth.pfm
  railcert depthmap scenarios/person_on_track.yaml --case first --sensor roof_lidar --size 640x480 --fov-deg 60 --out depth.npz
"""


def register(commands: argparse._SubParsersAction) -> None:
    depthmap = commands.add_parser("depthmap", help="render a ground-truth depth map from a sensor's pose",
                                   epilog=_DEPTHMAP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                   description="Render a floating-point depth map of one case (thesis §6.3.7).")
    case_arguments(depthmap)
    depthmap.add_argument("--sensor", required=True, metavar="NAME", help="sensor whose mount pose is the camera pose")
    depthmap.add_argument("--time-s", type=float, default=0.0, metavar="T", help="time of the render (default 0)")
    depthmap.add_argument("--size", default="2000x2000", metavar="WxH", help="pixels (default 2000x2000)")
    depthmap.add_argument("--fov-deg", type=float, default=90.0, metavar="DEG",
                          help="horizontal field of view, square pixels (default 90)")
    depthmap.add_argument("--max-distance-m", type=float, default=200.0, metavar="M",
                          help="range cut-off and 16-bit PNG scale (default 200)")
    depthmap.add_argument("--engine", choices=ENGINE_NAMES, default=None, help="ray engine")
    depthmap.add_argument("--out", required=True, metavar="OUT", help="output file: .npz, .pfm or .png (16-bit)")
    depthmap.set_defaults(handler=_depthmap)


def _depthmap(args) -> int:
    import os

    from railcert.harness.scan import build_case_world  # lazy: only this command loads it
    from railcert.sensors.depth import depthmap as dm  # lazy: only this command loads it
    from railcert.sensors.engines import make_engine  # lazy: only this command loads it

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size={args.size}: write it as WIDTHxHEIGHT in pixels, e.g. 2000x2000") from None
    suffix = os.path.splitext(args.out)[1].lower()
    writers = {".npz": dm.write_npz, ".pfm": dm.write_pfm, ".png": dm.write_png16}
    if suffix not in writers:
        raise UsageError(f"--out={args.out}: unknown format {suffix or '(none)'!r}; allowed: {', '.join(writers)}")
    spec, case = load_case(args)
    world = build_case_world(spec, case)
    names = [sensor.name for sensor in world.spec.sensors]
    if args.sensor not in names:
        raise UsageError(f"--sensor={args.sensor}: no such sensor in {args.file}; sensors: {', '.join(names) or 'none'}")
    engine = make_engine(args.engine, world.to_mesh_instances())
    pose = world.sensor_pose_at(args.sensor, [args.time_s])[0]
    depth = dm.render_depth_map(engine, pose, width_px=width, height_px=height, fov_h_deg=args.fov_deg,
                                time_s=args.time_s, max_distance_m=args.max_distance_m)
    written = writers[suffix](depth, args.out)
    print(f"{written}: {width}x{height} depth map, {int(depth.hit.sum())} pixels hit (case {case.case_id}, "
          f"sensor {args.sensor}, t = {args.time_s:g} s)")
    return EXIT_OK
