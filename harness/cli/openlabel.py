"""``railcert export-openlabel``: a case's ground truth as OSDaR23 OpenLABEL."""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import UsageError, case_arguments, load_case, parse_times
from railcert.harness.outcomes import EXIT_OK


_EXPORT_OPENLABEL_EPILOG = """\
Writes the case's ground truth as OSDaR23-style OpenLABEL JSON (the format of
Deutsche Bahn's OSDaR23 data set, loaded by its devkit raillabel): the rig's
LiDARs and cameras with intrinsics and extrinsics, every obstacle, mast and
signal with its OSDaR23 class, and per frame the objects as cuboids in each
LiDAR frame and boxes in each camera, the rails as poly3d and poly2d.

examples:
  railcert export-openlabel scenarios/track_beds.yaml --case first --out scene.json
  railcert export-openlabel scenarios/track_beds.yaml --case first --times 0:2:0.1 --with-data --out ds/scene.json
"""


def register(commands: argparse._SubParsersAction) -> None:
    openlabel = commands.add_parser("export-openlabel", help="write a case's ground truth as OSDaR23 OpenLABEL",
                                    epilog=_EXPORT_OPENLABEL_EPILOG,
                                    formatter_class=argparse.RawDescriptionHelpFormatter,
                                    description="Export one case's sensors, objects and rails as OpenLABEL JSON.")
    case_arguments(openlabel)
    openlabel.add_argument("--times", default="0:0.1:0.1", metavar="START:STOP:STEP",
                           help="frame times in seconds, stop exclusive (default 0:0.1:0.1, one frame at 0)")
    openlabel.add_argument("--sensors", nargs="+", default=None, metavar="NAME",
                           help="only these sensors (default every LiDAR and camera)")
    openlabel.add_argument("--with-data", action="store_true",
                           help="also simulate and write the referenced sensor data beside OUT.json "
                                "(<sensor>/<frame>.pcd and .png)")
    openlabel.add_argument("--out", required=True, metavar="OUT.json", help="OpenLABEL file to write")
    openlabel.set_defaults(handler=_export_openlabel)


def _export_openlabel(args) -> int:
    from railcert.harness.openlabel import write_case_openlabel  # lazy: only this command loads it
    from railcert.harness.scan import build_case_world  # lazy: only this command loads it

    times = parse_times(args.times)
    spec, case = load_case(args)
    world = build_case_world(spec, case)
    try:
        path = write_case_openlabel(world, case.case_id, args.out, times_s=times, sensors=args.sensors)
    except KeyError as error:
        raise UsageError(f"--sensors: {error.args[0]}") from None
    data = ""
    if args.with_data:
        from railcert.harness.openlabel import write_case_data  # lazy: only this command loads it

        written = write_case_data(spec, case, world, path.parent, times_s=times, sensors=args.sensors)
        data = f"; {len(written)} sensor data files under {path.parent}"
    print(f"{path}: OpenLABEL scene of case {case.case_id}, {len(times)} frame(s){data}")
    return EXIT_OK
