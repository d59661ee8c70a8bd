"""``railcert replay``: replay a closed-loop recording with another detector."""

from __future__ import annotations

import argparse
import json


_REPLAY_EPILOG = """\
Reads a closed-loop recording (railcert run FILE --record), feeds every
recorded LiDAR frame to DETECTOR with the original timestamps, train pose and
speed, and compares per frame its alarms (detections in the clearance) and the
nearest alarm's distance with the recorded ones; then runs the case's policy
(default: the recorded one) on the new detections with the recorded train
state and compares its decisions. The physics is not re-run: after the first
different decision the train would have moved otherwise, so later frames are
"as recorded". The track is rebuilt from the recording's scenario file
(--scenario if it moved). Prints one line; --out writes the per-frame report.

exit status: 0 same alarms and decisions, 1 they differ, 2 invalid input.

examples:
  railcert replay runs/loop/artefacts/a725566b5574/loop.mcap --detector reference
  railcert replay loop.mcap --detector my-detector --out replay.json
"""


def register(commands: argparse._SubParsersAction) -> None:
    replay = commands.add_parser("replay", help="replay a closed-loop recording with another detector",
                                 epilog=_REPLAY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                 description="Feed a recording's frames to a detector and compare the decisions.")
    replay.add_argument("recording", metavar="RECORDING.mcap", help="a recording of railcert run --record")
    replay.add_argument("--detector", required=True, metavar="NAME",
                        help="detector to replay (registered name or entry point)")
    replay.add_argument("--policy", default=None, metavar="NAME",
                        help="policy deciding on the new detections (default: the recorded one)")
    replay.add_argument("--scenario", default=None, metavar="FILE",
                        help="the case's scenario file (default: the path the recording names)")
    replay.add_argument("--out", default=None, metavar="REPORT.json", help="write the full comparison as JSON")
    replay.set_defaults(handler=_replay)


def _replay(args) -> int:
    from railcert.harness.fileio import atomic_write_bytes  # lazy: only this command loads it
    from railcert.harness.loop.replay import replay  # lazy: only this command loads it

    report = replay(args.recording, args.detector, scenario=args.scenario, policy=args.policy)
    if args.out is not None:
        atomic_write_bytes(args.out, (json.dumps(report.to_json(), indent=1, allow_nan=False) + "\n").encode())
    print(report.summary())
    return report.exit_code
