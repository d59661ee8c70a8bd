"""A control module in its own process on a udp_multicast bus (helper of test_udp_multicast.py).

Usage: ``python harness/loop/tests/udp_peer.py GROUP PORT``.  Prints ``ready``
once connected, boots the module when it reads ``boot`` on stdin, ticks it
every 10 ms with the elapsed wall time as simulation time (this process has no
simulation of its own; it delivers the frames it received at each tick), and exits when the autonomy sends NMT *stop*
(or after 30 s), printing one JSON line with what it accepted and rejected.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from railcert.harness.loop.canbus import BusConfig, LoopBus  # noqa: E402
from railcert.harness.loop.control_module import ControlLimits, ControlModule  # noqa: E402
from railcert.harness.loop.dynamics import TrainParameters  # noqa: E402


def main(group: str, port: int) -> int:
    train = TrainParameters.regional_dmu()
    module = ControlModule(train, ControlLimits.for_train(train, max_jerk_mps3=0.5))
    with LoopBus(BusConfig.udp_multicast(group, port)) as bus:
        module.attach(bus.network("control_module"))
        print("ready", flush=True)
        if sys.stdin.readline().strip() != "boot":
            return 2
        # the whole start-up can arrive in the first pump, before the first step: its TPDO must not say 0 m/s
        module.measure(velocity_mps=5.0)
        module.boot()
        start = time.monotonic()
        seen_operational = False
        while time.monotonic() - start < 30.0:
            t = time.monotonic() - start
            bus.time_s = t
            bus.pump()
            module.tick(t)
            module.step(t, 0.01, velocity_mps=5.0)
            state = module.nmt.state
            seen_operational = seen_operational or state == "OPERATIONAL"
            if seen_operational and state == "STOPPED":
                break
            time.sleep(0.01)
        target, horn, eb = module.commands
        print(json.dumps({"target_speed_mps": target, "horn": horn, "emergency_brake": eb,
                          "state": module.nmt.state, "operational": seen_operational,
                          "rejections": [[r.service, r.index, r.code] for r in module.rejections]}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
