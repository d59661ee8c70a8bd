"""The autonomy's side of the bus: NMT master and a ``canopen.RemoteNode`` of the control module.

The autonomy (node 1 by default) only ever *commands*: target velocity, horn
and the emergency-brake request, by RPDO1 of the control module (on change
and every :attr:`Autonomy.command_period_s`) or by SDO
(:meth:`Autonomy.write_command_sdo`).  It reads the module's TPDOs (actual
velocity, status, applied demands) and produces its own heartbeat, which
arms the module's watchdog.

NMT start-up (:meth:`Autonomy.start_up`, CiA 301 §7.3.2 boot-up then
"start remote node"):

1. wait for the module's boot-up message (it enters PRE-OPERATIONAL);
2. read its identity (0x1018) and device name (0x1008, a segmented SDO upload);
3. read the heartbeat consumer entry 0x1016:01 and check that it names this
   node and that this node's heartbeat period is shorter than the consumer time;
4. set the module's producer heartbeat time 0x1017;
5. read the PDO configuration by SDO (0x1400/0x1600, 0x1800-0x1A01) and
   subscribe to the TPDOs;
6. start this node's heartbeat (state OPERATIONAL) and send the first one;
7. NMT *start remote node* to the module.

Timing: heartbeats and cyclic RPDOs are sent from :meth:`Autonomy.tick` at
simulation times.  No wall-clock timer of canopen is used: the SDO client
(:class:`LoopSdoClient`) and the wait for the boot-up message deliver the
bus's frames themselves (:meth:`~railcert.harness.loop.canbus.LoopBus.wait_until`)
instead of blocking on a queue with a timeout.  On the virtual bus a missing
answer is known as soon as the bus is quiet (the exchange happens at one
simulation instant); ``sdo_timeout_s`` and ``boot_timeout_s`` are wall-clock
guards only for a peer in another process or on hardware.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.sdo import SdoAbortedError, SdoClient, SdoCommunicationError
from canopen.sdo.exceptions import SdoError
from canopen.sdo.constants import RESPONSE_ABORTED

from .canbus import LoopBus
from .control_module import AUTONOMY_NODE_ID, CONTROL_MODULE_NODE_ID, EDS_PATH, OD
from .errors import LoopError

__all__ = ["ReportedState", "StartUpReport", "LoopSdoClient", "Autonomy"]


class LoopSdoClient(SdoClient):
    """canopen's SDO client that waits for a response by delivering the loop's frames.

    canopen's client blocks on a queue filled by the Notifier thread, with
    ``RESPONSE_TIMEOUT`` seconds of wall clock; railcert's networks have no
    such thread.  This client runs :meth:`LoopBus.wait_until` instead: on the
    virtual bus the response is there once the bus is quiet, or it will never
    come (then ``SdoCommunicationError``, and canopen's abort 0x05040000 goes
    out, as after a timeout).  ``RESPONSE_TIMEOUT`` is the wall-clock guard for
    a server in another process only.  No pauses or retry delays (canopen's
    ``PAUSE_BEFORE_SEND`` / ``RETRY_DELAY`` sleep on the wall clock).
    """

    PAUSE_BEFORE_SEND = 0.0
    RETRY_DELAY = 0.0

    def __init__(self, rx_cobid: int, tx_cobid: int, od, link: LoopBus):
        super().__init__(rx_cobid, tx_cobid, od)
        self.link = link

    def read_response(self) -> bytes:
        if not self.link.wait_until(lambda: not self.responses.empty(), timeout_s=self.RESPONSE_TIMEOUT):
            raise SdoCommunicationError("No SDO response received")
        response = self.responses.get_nowait()
        res_command, = struct.unpack_from("B", response)
        if res_command == RESPONSE_ABORTED:
            abort_code, = struct.unpack_from("<L", response, 4)
            raise SdoAbortedError(abort_code)
        return response


@dataclass(frozen=True)
class ReportedState:
    """What the control module last reported in its TPDOs.

    Attributes
    ----------
    velocity_mps : float or None
        0x2010 (None before the first TPDO1).
    status_word : int
    acceleration_mps2, traction_demand, brake_demand : float or None
        TPDO2 (demands as fractions).
    tpdo1_time_s, tpdo2_time_s : float or None
        Simulation time of the frames (the bus's timestamps).
    """

    velocity_mps: float | None = None
    status_word: int = 0
    acceleration_mps2: float | None = None
    traction_demand: float | None = None
    brake_demand: float | None = None
    tpdo1_time_s: float | None = None
    tpdo2_time_s: float | None = None


@dataclass(frozen=True)
class StartUpReport:
    """What the autonomy learnt while starting the control module."""

    device_name: str
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    consumer_node_id: int
    consumer_heartbeat_ms: int
    producer_heartbeat_ms: int
    rpdo_mapping: dict
    tpdo_mapping: dict


class _LoopRemoteNode(canopen.RemoteNode):
    """canopen's RemoteNode whose SDO channels are :class:`LoopSdoClient` (its PDO maps read through them too)."""

    def __init__(self, node_id: int, object_dictionary, link: LoopBus):
        self._link = link  # before RemoteNode.__init__, which opens the default SDO channel
        super().__init__(node_id, object_dictionary)

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> LoopSdoClient:
        client = LoopSdoClient(rx_cobid, tx_cobid, self.object_dictionary, self._link)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


class Autonomy:
    """The autonomous system as seen on the CAN bus.

    Parameters
    ----------
    network : SimNetwork
        Its own network (:meth:`~railcert.harness.loop.canbus.LoopBus.network`).
    node_id : int, keyword-only
        This node (its heartbeat COB-ID is ``0x700 + node_id``).
    control_module_node_id : int, keyword-only
    eds : path, keyword-only
        The control module's EDS.
    heartbeat_period_s : float, keyword-only
        Own heartbeat period (must be below the module's consumer time).
    command_period_s : float, keyword-only
        Cyclic RPDO1 refresh (0: only on change).
    control_module_heartbeat_ms : int, keyword-only
        Producer heartbeat time written to the module's 0x1017.
    sdo_timeout_s : float, keyword-only
        Wall-clock guard for an SDO response from another process (unused on the virtual bus).
    """

    def __init__(self, network: canopen.Network, *, node_id: int = AUTONOMY_NODE_ID,
                 control_module_node_id: int = CONTROL_MODULE_NODE_ID, eds: Path | str = EDS_PATH,
                 heartbeat_period_s: float = 0.1, command_period_s: float = 0.1,
                 control_module_heartbeat_ms: int = 100, sdo_timeout_s: float = 2.0):
        for name, value in (("node_id", node_id), ("control_module_node_id", control_module_node_id)):
            if not isinstance(value, int) or not 1 <= value <= 127:
                raise LoopError(f"{name}={value!r}: a CANopen node ID is 1..127")
        for name, value in (("heartbeat_period_s", heartbeat_period_s), ("command_period_s", command_period_s)):
            if not (math.isfinite(value) and value >= 0):
                raise LoopError(f"{name}={value!r}: must be a finite time >= 0 in seconds")
        if heartbeat_period_s <= 0:
            raise LoopError(f"heartbeat_period_s={heartbeat_period_s!r}: must be > 0")
        if not isinstance(control_module_heartbeat_ms, int) or not 0 <= control_module_heartbeat_ms <= 0xFFFF:
            raise LoopError(f"control_module_heartbeat_ms={control_module_heartbeat_ms!r}: allowed 0..65535 ms")
        link = getattr(network, "link", None)
        if not isinstance(link, LoopBus):
            raise LoopError(f"network={network!r}: the autonomy needs a network of a LoopBus (LoopBus.network(name)); "
                            f"its frames are delivered by the loop, not by a canopen Notifier thread")
        self.network = network
        self.link = link
        self.node_id = node_id
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.command_period_s = float(command_period_s)
        self.control_module_heartbeat_ms = control_module_heartbeat_ms
        self.remote = _LoopRemoteNode(control_module_node_id, str(eds), link)
        self.remote.sdo.RESPONSE_TIMEOUT = float(sdo_timeout_s)
        network.add_node(self.remote)
        # locks, not threads: a test may tick the autonomy from a second thread while the first waits on SDO
        self._lock = threading.Lock()
        self._command_lock = threading.RLock()
        self._booted = False
        self._module_states: list[int] = []
        self.remote.nmt.add_heartbeat_callback(self._on_module_heartbeat)
        self._reported = ReportedState()
        self.state = "PRE-OPERATIONAL"  # own NMT state, sent in the heartbeat
        self.heartbeat_enabled = True
        self._next_heartbeat_s: float | None = None
        self._next_command_s: float | None = None
        self._sent_command: tuple[int, bool, bool] | None = None
        self._command = (0, False, False)
        self.started = False
        self.now_s = 0.0

    # --- reception ---------------------------------------------------------------------------------

    def _on_module_heartbeat(self, state: int) -> None:
        with self._lock:
            self._module_states.append(state)
        if state == 0:
            self._booted = True

    def _on_tpdo(self, pdo_map) -> None:
        with self._lock:
            r = self._reported
            t = getattr(pdo_map, "timestamp", None)
            try:
                if pdo_map is self.remote.tpdo[1]:
                    self._reported = ReportedState(
                        pdo_map["Actual velocity"].raw / 100.0 / 3.6, int(pdo_map["Status word"].raw),
                        r.acceleration_mps2, r.traction_demand, r.brake_demand, t, r.tpdo2_time_s)
                elif pdo_map is self.remote.tpdo[2]:
                    self._reported = ReportedState(
                        r.velocity_mps, r.status_word, pdo_map["Actual acceleration"].raw / 1000.0,
                        pdo_map["Applied traction demand"].raw / 10000.0,
                        pdo_map["Applied brake demand"].raw / 10000.0, r.tpdo1_time_s, t)
            except Exception:  # a malformed TPDO (wrong length) leaves the last report in place
                return

    @property
    def emcy_log(self) -> list:
        """EMCY messages received from the control module (canopen ``EmcyError`` objects)."""
        return list(self.remote.emcy.log)

    @property
    def reported(self) -> ReportedState:
        """The control module's last TPDO contents."""
        with self._lock:
            return self._reported

    @property
    def module_nmt_state(self) -> str:
        """The control module's NMT state as its heartbeats report it."""
        return self.remote.nmt.state

    @property
    def booted(self) -> bool:
        """Whether the control module's boot-up message has been seen."""
        return self._booted

    # --- start-up ----------------------------------------------------------------------------------

    def start_up(self, *, boot_timeout_s: float = 5.0, time_s: float = 0.0) -> StartUpReport:
        """NMT start-up of the control module (steps in the module docstring).

        Parameters
        ----------
        boot_timeout_s : float, keyword-only
            Wall-clock guard for the boot-up message from another process
            (unused on the virtual bus: the message is there or it was never sent).
        time_s : float, keyword-only
            Simulation time of the start-up (heartbeat and command schedules begin here).

        Raises
        ------
        LoopError
            No boot-up message, the module's heartbeat consumer entry does not
            fit this node, or an SDO transfer failed.
        """
        self.now_s = float(time_s)
        if not self.link.wait_until(lambda: self._booted, timeout_s=boot_timeout_s):
            within = "" if self.link.synchronous else f" within boot_timeout_s={boot_timeout_s:g} s"
            raise LoopError(f"no boot-up message from the control module (node {self.remote.id}){within}: CiA 301 "
                            f"start-up begins with it; boot the module (ControlModule.boot()) before start_up()")
        sdo = self.remote.sdo
        try:
            name = sdo[0x1008].raw
            identity = [sdo[0x1018][i].raw for i in (1, 2, 3, 4)]
            consumer = sdo[OD.CONSUMER_HEARTBEAT][1].raw
            consumer_node, consumer_ms = (consumer >> 16) & 0xFF, consumer & 0xFFFF
            if consumer_node != self.node_id:
                raise LoopError(f"the control module's heartbeat consumer entry 0x1016:01 = 0x{consumer:08X} names node "
                                f"{consumer_node}, not this autonomy (node {self.node_id})")
            if consumer_ms and not self.heartbeat_period_s * 1000.0 < consumer_ms:
                raise LoopError(f"heartbeat_period_s={self.heartbeat_period_s!r}: must be below the control module's "
                                f"consumer heartbeat time {consumer_ms} ms (0x1016:01)")
            sdo[OD.PRODUCER_HEARTBEAT].raw = self.control_module_heartbeat_ms
            self.remote.rpdo.read()
            self.remote.tpdo.read()
        except SdoError as exc:
            raise LoopError(f"start-up of the control module (node {self.remote.id}) failed: SDO {exc}") from exc
        for number in (1, 2):
            self.remote.tpdo[number].add_callback(self._on_tpdo)
        self.state = "OPERATIONAL"
        self._next_heartbeat_s = self.now_s
        self._send_heartbeat()
        self.remote.nmt.state = "OPERATIONAL"  # NMT start remote node
        self.started = True
        self._next_command_s = self.now_s

        def mapping(pdo_map):
            return {"cob_id": pdo_map.cob_id, "trans_type": pdo_map.trans_type, "event_timer_ms": pdo_map.event_timer,
                    "variables": [(v.index, v.subindex, v.length) for v in pdo_map.map if v.length]}

        return StartUpReport(str(name), *identity, consumer_node, consumer_ms, self.control_module_heartbeat_ms,
                             {1: mapping(self.remote.rpdo[1])},
                             {n: mapping(self.remote.tpdo[n]) for n in (1, 2)})

    # --- commands ----------------------------------------------------------------------------------

    def command(self, *, target_speed_mps: float | None = None, horn: bool | None = None,
                emergency_brake: bool | None = None) -> None:
        """Set the commands; RPDO1 goes out at the next :meth:`tick` if they changed.

        Raises
        ------
        LoopError
            A target outside 0 .. the EDS limit of 0x2000 (the module also
            checks its vehicle maximum and answers with EMCY 0xFF10).
        """
        raw = None
        if target_speed_mps is not None:
            limit = self.remote.object_dictionary[OD.TARGET_VELOCITY].max
            if not math.isfinite(target_speed_mps):
                raise LoopError(f"target_speed_mps={target_speed_mps!r}: must be finite (m/s)")
            raw = int(round(float(target_speed_mps) * 3.6 * 100))
            if not 0 <= raw <= limit:
                raise LoopError(f"target_speed_mps={target_speed_mps!r}: allowed 0..{limit / 100 / 3.6:.4f} m/s "
                                f"(0x2000 is 0..{limit} in 0.01 km/h)")
        with self._command_lock:
            old_raw, h, eb = self._command
            self._command = (old_raw if raw is None else raw, h if horn is None else bool(horn),
                             eb if emergency_brake is None else bool(emergency_brake))

    def _transmit_command(self) -> None:
        with self._command_lock:
            command = self._command
            raw, horn, eb = command
            pdo = self.remote.rpdo[1]
            pdo["Target velocity"].raw = raw
            pdo["Horn"].raw = horn
            pdo["Emergency brake request"].raw = eb
            pdo.transmit()
            self._sent_command = command

    def write_command_sdo(self, *, target_speed_mps: float | None = None, horn: bool | None = None,
                          emergency_brake: bool | None = None) -> None:
        """Write commands by SDO (confirmed); raises canopen's ``SdoAbortedError`` if the module refuses.

        Accepted values also become the autonomy's command state, so the next
        cyclic RPDO1 repeats them instead of overwriting them.
        """
        sdo = self.remote.sdo
        with self._command_lock:  # no RPDO1 with the old values may overtake the SDO writes
            if target_speed_mps is not None:
                value = int(round(float(target_speed_mps) * 3.6 * 100))
                sdo[OD.TARGET_VELOCITY].raw = value
                self._command = (value,) + self._command[1:]
            if horn is not None:
                sdo[OD.HORN].raw = bool(horn)
                self._command = (self._command[0], bool(horn), self._command[2])
            if emergency_brake is not None:
                sdo[OD.EMERGENCY_BRAKE_REQUEST].raw = bool(emergency_brake)
                self._command = self._command[:2] + (bool(emergency_brake),)
            if self._sent_command is None:
                self._sent_command = self._command

    def _send_heartbeat(self) -> None:
        state = {"OPERATIONAL": 5, "PRE-OPERATIONAL": 127, "STOPPED": 4}[self.state]
        self.network.send_message(0x700 + self.node_id, [state])

    def tick(self, time_s: float) -> None:
        """Send what is due at ``time_s``: the heartbeat and RPDO1 (on change or cyclic)."""
        self.now_s = float(time_s)
        if self._next_heartbeat_s is not None and time_s >= self._next_heartbeat_s - 1e-9:
            if self.heartbeat_enabled:
                self._send_heartbeat()
            self._next_heartbeat_s += self.heartbeat_period_s
            if self._next_heartbeat_s < time_s - 1e-9:
                self._next_heartbeat_s = time_s + self.heartbeat_period_s
        if not self.started:
            return
        due = self.command_period_s > 0 and time_s >= self._next_command_s - 1e-9
        if self._command != self._sent_command or due:
            self._transmit_command()
            if self.command_period_s > 0:
                self._next_command_s = time_s + self.command_period_s

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (to exercise the control module's watchdog)."""
        self.heartbeat_enabled = False

    def resume_heartbeat(self) -> None:
        """Produce heartbeats again from the next :meth:`tick`."""
        self.heartbeat_enabled = True
        self._next_heartbeat_s = self.now_s
