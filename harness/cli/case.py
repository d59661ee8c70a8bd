"""Helpers shared by the commands: the usage error, the options of every command that loads a
scenario file, and ``FILE --case ID`` for the commands that work on one case."""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING

from railcert.harness.defaults import DEFAULT_MAX_CASES
from railcert.harness.errors import RailcertError

if TYPE_CHECKING:  # annotations only (the CLI imports them when a command runs: `railcert --version` stays fast)
    import numpy as np

    from railcert.harness.expand import Case
    from railcert.harness.scenario.loader import ScenarioSpec
    from railcert.harness.world.world import World
    from railcert.sensors.camera.model import CameraSpec


class UsageError(RailcertError):
    """A command-line argument names something that does not exist."""


def print_error(error: RailcertError) -> None:
    print(str(error), file=sys.stderr)


def scenario_options(command: argparse.ArgumentParser) -> None:
    """Options of every command that loads a scenario file."""
    command.add_argument("--scenario-root", default=None, metavar="DIR",
                         help="folder that extends/include may not leave (default: the scenario file's folder)")
    command.add_argument("--max-texture-mpixel", type=float, default=None, metavar="MPX",
                         help="refuse image textures above MPX megapixels, read from the file header (default 64)")


def scenario(file: str | os.PathLike, args: argparse.Namespace) -> ScenarioSpec:
    from railcert.harness.scenario import load_scenario  # lazy: only this command loads it

    return load_scenario(file, max_cases=args.max_cases, scenario_root=args.scenario_root,
                         max_texture_mpixel=args.max_texture_mpixel)


def case_arguments(command: argparse.ArgumentParser) -> None:
    command.add_argument("file", metavar="FILE", help="scenario file (YAML)")
    command.add_argument("--case", required=True, metavar="ID",
                         help="case id, a unique prefix of one, or 'first' (ids: railcert expand FILE)")
    command.add_argument("--max-cases", type=int, default=DEFAULT_MAX_CASES, metavar="N", help=argparse.SUPPRESS)
    scenario_options(command)


def load_case(args: argparse.Namespace) -> tuple[ScenarioSpec, Case]:
    from railcert.harness.expand import expand, find_case  # lazy: only this command loads it

    spec = scenario(args.file, args)
    return spec, find_case(expand(spec), args.case)


def case_camera(args: argparse.Namespace) -> tuple[ScenarioSpec, Case, World, CameraSpec]:
    """The case's built world and the spec of its camera ``--camera`` (a usage error naming the cameras if it is
    not one)."""
    from railcert.harness.scan import build_case_world  # lazy: only this command loads it
    from railcert.sensors.rig import camera_spec_for, is_camera  # lazy: only this command loads it

    spec, case = load_case(args)
    world = build_case_world(spec, case)
    cameras = [s.name for s in world.spec.sensors if is_camera(s)]
    if args.camera not in cameras:
        raise UsageError(f"--camera={args.camera}: not a camera of this scenario; cameras: "
                         f"{', '.join(cameras) or 'none'}")
    return spec, case, world, camera_spec_for(world.spec.sensor(args.camera))


def parse_times(text: str) -> np.ndarray:
    """``START:STOP:STEP`` (seconds, stop exclusive) to an array of times."""
    import numpy as np  # heavy: numpy (only the commands that take --times load it)

    try:
        start, stop, step = (float(v) for v in text.split(":"))
        if not step > 0 or not stop > start:
            raise ValueError
    except ValueError:
        raise UsageError(f"--times={text}: write START:STOP:STEP in seconds with STOP > START and "
                         "STEP > 0, e.g. 0:10:0.1") from None
    return start + step * np.arange(int(np.ceil((stop - start) / step - 1e-9)))
