"""``railcert motion``: export the poses of objects, train and sensors over time."""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import case_arguments, load_case, parse_times
from railcert.harness.outcomes import EXIT_OK


_MOTION_EPILOG = """\
Writes the pose of every scenario object, the train and every sensor at the
given times as a Parquet table (time_s, object_id, name, kind, x_m, y_m, z_m,
qw, qx, qy, qz; world frame), so algorithms can be scored against exact
trajectories (thesis §6.4.3).

examples:
  railcert motion scenarios/person_on_track.yaml --case first --times 0:5:0.1 --out motion.parquet
"""


def register(commands: argparse._SubParsersAction) -> None:
    motion = commands.add_parser("motion", help="export the poses of objects, train and sensors over time",
                                 epilog=_MOTION_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                 description="Export object, train and sensor poses of one case (thesis §6.4.3).")
    case_arguments(motion)
    motion.add_argument("--times", default="0:10:0.1", metavar="START:STOP:STEP",
                        help="times in seconds, stop exclusive (default 0:10:0.1)")
    motion.add_argument("--out", required=True, metavar="OUT.parquet", help="Parquet table to write")
    motion.set_defaults(handler=_motion)


def _motion(args) -> int:
    from railcert.harness.motion import object_motion_table, write_motion_parquet  # lazy: only this command loads it
    from railcert.harness.scan import build_case_world  # lazy: only this command loads it

    times = parse_times(args.times)
    spec, case = load_case(args)
    world = build_case_world(spec, case)
    table = object_motion_table(world, times)
    written = write_motion_parquet(table, args.out)
    print(f"{written}: {table.num_rows} poses at {len(times)} times (case {case.case_id})")
    return EXIT_OK
