"""``railcert world``: export the 3D world of a case as PLY."""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import case_arguments, load_case
from railcert.harness.outcomes import EXIT_OK


_WORLD_EPILOG = """\
Builds the 3D world of one case and writes it as a PLY mesh whose vertex
colours encode the object ids (railcert.harness.world.export.object_id_to_rgb), plus a
JSON object table beside it (scene.objects.json): id, name, kind, class,
material.

examples:
  railcert world scenarios/person_on_track.yaml --case first --out scene.ply
  railcert world scenarios/curve_radius.yaml --case b570 --time-s 2.5 --out scene.ply
"""


def register(commands: argparse._SubParsersAction) -> None:
    world = commands.add_parser("world", help="export the 3D world of a case", epilog=_WORLD_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                description="Build the world of one case and write it as PLY.")
    case_arguments(world)
    world.add_argument("--time-s", type=float, default=0.0, metavar="T",
                       help="place moving objects at time T in seconds (default 0)")
    world.add_argument("--section-m", type=float, default=None, metavar="M",
                       help="metres of track built ahead of the train (default 300 or the rest of the track)")
    world.add_argument("--out", required=True, metavar="OUT.ply", help="PLY file to write")
    world.set_defaults(handler=_world)


def _world(args) -> int:
    from railcert.harness.scan import build_case_world  # lazy: only this command loads it
    from railcert.harness.world.export import write_world  # lazy: only this command loads it

    spec, case = load_case(args)
    world = build_case_world(spec, case, section_m=args.section_m)
    ply, table = write_world(world, args.out, time_s=args.time_s)
    print(f"{ply}: {len(world.objects)} objects, {world.triangle_count} triangles (case {case.case_id}); "
          f"object table {table}")
    return EXIT_OK
