"""The control module in another process, over python-can's udp_multicast on an ff11:: group."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import canopen
import pytest

from railcert.harness.loop.autonomy import Autonomy
from railcert.harness.loop.canbus import BusConfig, LoopBus
from railcert.harness.loop.control_module import ABORT

PEER = Path(__file__).with_name("udp_peer.py")


def test_sdo_nmt_and_pdo_across_two_processes():
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    group = f"ff11:7261:696c:6365:7274::{rng.randrange(2, 0xFFFF):x}"  # a fresh group per run: no cross-talk
    port = rng.randrange(40000, 50000)
    with LoopBus(BusConfig.udp_multicast(group, port)) as bus:
        autonomy = Autonomy(bus.network("autonomy"), sdo_timeout_s=2.0)
        stop = threading.Event()
        ticker = None
        peer = subprocess.Popen([sys.executable, str(PEER), group, str(port)], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert peer.stdout.readline().strip() == "ready"
            peer.stdin.write("boot\n")
            peer.stdin.flush()
            report = autonomy.start_up(boot_timeout_s=10.0)
            assert report.device_name == "railcert simulated train control module"
            assert report.tpdo_mapping[1]["cob_id"] == 0x190
            # across processes there is no common simulation clock: keep the heartbeat going on wall time
            t0 = time.monotonic()

            def keep_ticking():
                while not stop.wait(0.02):
                    autonomy.tick(time.monotonic() - t0)

            ticker = threading.Thread(target=keep_ticking, daemon=True)
            ticker.start()
            # a PRE-OPERATIONAL heartbeat sent just before the module took the NMT start may be read after it
            bus.wait_until(lambda: autonomy.reported.velocity_mps is not None
                           and autonomy.module_nmt_state == "OPERATIONAL", timeout_s=5.0)
            assert autonomy.reported.velocity_mps == pytest.approx(5.0, abs=0.01)
            assert autonomy.module_nmt_state == "OPERATIONAL"
            autonomy.write_command_sdo(target_speed_mps=10.0, horn=True)
            assert autonomy.remote.sdo[0x2000].raw == 3600
            with pytest.raises(canopen.SdoAbortedError) as info:
                autonomy.remote.sdo.download(0x2000, 0, (20000).to_bytes(2, "little"))
            assert info.value.code == ABORT.TOO_HIGH
            autonomy.remote.nmt.state = "STOPPED"
            out, err = peer.communicate(timeout=20)
        finally:
            stop.set()
            if ticker is not None:
                ticker.join(timeout=5)
            if peer.poll() is None:
                peer.kill()
                peer.communicate()
    assert peer.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["operational"] and summary["state"] == "STOPPED"
    assert summary["target_speed_mps"] == pytest.approx(10.0) and summary["horn"] is True
    assert ["SDO download", 0x2000, ABORT.TOO_HIGH] in summary["rejections"]
