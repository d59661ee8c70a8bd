"""The train control module: a CANopen device (``canopen.LocalNode``) that drives the train.

The autonomy may only set a target velocity, sound the horn and request the
emergency brake (objects 0x2000-0x2002 of ``control_module.eds``, by SDO or
RPDO1).  The module turns the target into traction and brake demands for the
vehicle (the FMU inputs) and enforces what the autonomy cannot override:

* the vehicle's maximum speed, **maximum acceleration** and **maximum jerk**
  (the change of the acceleration demand per step), and the **service
  deceleration** (service braking never demands more);
* the **emergency brake**: requested, it applies the full brake (FMU
  ``brake_command = 1``) and stays applied until standstill (CiA 301 has no
  such rule; it is how a train's emergency brake works);
* a **watchdog**: the heartbeat consumer entry 0x1016:01 (read-only: the
  autonomy cannot disarm it) names the autonomy's node and the consumer time.
  Once the first heartbeat has arrived, a gap longer than that trips the
  watchdog: EMCY 0x8130 (CiA 301 "life guard or heartbeat error"), the brake
  of :attr:`ControlLimits.watchdog_brake` until standstill, commands refused
  until the heartbeat is back and the train stands; then the target is 0
  until the autonomy sends a new one.  Without a heartbeat, or with the
  autonomy reporting an NMT state other than OPERATIONAL, or this module not
  OPERATIONAL, the target is 0 (the train is brought to a stop and held).

Bad requests never change the train's state; each is logged
(:attr:`ControlModule.rejections`, the ``logging`` logger of this module):

* SDO (CiA 301 abort codes): unknown index 0x06020000, unknown sub-index
  0x06090011, read-only object 0x06010002, data length not matching the
  type 0x06070010, value above / below the allowed range 0x06090031 /
  0x06090032 (EDS limits and the vehicle maximum speed), a BOOLEAN other than
  0 or 1 0x06090030 ("invalid value"), a command while not OPERATIONAL or
  while the watchdog is tripped 0x08000022 ("present device state").  SDO
  requests that are not 8 bytes are ignored (no abort: without the full
  header there is no multiplexer to answer for) and logged.
* RPDO1 (PDOs are unconfirmed: CiA 301 answers with EMCY): shorter than the
  4 mapped bytes EMCY 0x8210, longer EMCY 0x8220 (the frame is dropped, not
  truncated), a value out of range EMCY 0xFF10 (device-specific; the
  manufacturer bytes carry the index, sub-index and the SDO-style abort
  code's low 16 bits); RPDOs outside OPERATIONAL or while the watchdog is
  tripped are dropped and logged without EMCY.

Timing is simulation time throughout: the master calls :meth:`ControlModule.tick`
(heartbeat production from 0x1017, TPDO event timers from 0x1800/0x1801) and
:meth:`ControlModule.step` with the simulation time; canopen's own heartbeat
thread is replaced (:class:`SimTimeNmtSlave`), and received frames are handled
when the loop delivers them (:meth:`~railcert.harness.loop.canbus.LoopBus.pump`),
not in a canopen Notifier thread; the module uses no clock of its own.

Units on the bus (see the EDS): velocities in 0.01 km/h, accelerations in
mm/s^2, jerk in mm/s^3, demands in 0.01 %.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen import objectdictionary
from canopen.nmt import NmtSlave
from canopen.sdo import SdoAbortedError, SdoServer

from .dynamics import TrainParameters
from .errors import LoopError

__all__ = [
    "EDS_PATH", "CONTROL_MODULE_NODE_ID", "AUTONOMY_NODE_ID", "OD", "STATUS", "ABORT", "EMCY",
    "ControlLimits", "Rejection", "AppliedCommand", "SimTimeNmtSlave", "ControlModule",
]

logger = logging.getLogger(__name__)

#: The control module's electronic data sheet.
EDS_PATH = Path(__file__).resolve().with_name("control_module.eds")
CONTROL_MODULE_NODE_ID = 0x10
AUTONOMY_NODE_ID = 0x01

_KMH = 1.0 / 3.6


class OD:
    """Indices of the application objects (manufacturer segment)."""
    TARGET_VELOCITY = 0x2000
    HORN = 0x2001
    EMERGENCY_BRAKE_REQUEST = 0x2002
    ACTUAL_VELOCITY = 0x2010
    STATUS_WORD = 0x2011
    ACTUAL_ACCELERATION = 0x2012
    TRACTION_DEMAND = 0x2013
    BRAKE_DEMAND = 0x2014
    VEHICLE_LIMITS = 0x2020
    REJECTED_REQUESTS = 0x2030
    LAST_REJECTION_CODE = 0x2031
    ERROR_REGISTER = 0x1001
    CONSUMER_HEARTBEAT = 0x1016
    PRODUCER_HEARTBEAT = 0x1017
    COMMANDS = (0x2000, 0x2001, 0x2002)


class STATUS:
    """Bits of the status word 0x2011."""
    COMMANDS_ACCEPTED = 1 << 0
    EMERGENCY_BRAKE = 1 << 1
    SERVICE_BRAKE = 1 << 2
    TRACTION = 1 << 3
    WATCHDOG_TRIPPED = 1 << 4
    HORN = 1 << 5
    STANDSTILL = 1 << 6
    LIMITED = 1 << 7
    EMERGENCY_LATCHED = 1 << 8


class ABORT:
    """CiA 301 SDO abort codes used by the module."""
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NOT_IN_OD = 0x06020000
    LENGTH_MISMATCH = 0x06070010
    SUBINDEX = 0x06090011
    INVALID_VALUE = 0x06090030
    TOO_HIGH = 0x06090031
    TOO_LOW = 0x06090032
    DEVICE_STATE = 0x08000022


class EMCY:
    """EMCY error codes sent by the module (CiA 301 Table 21; 0xFF10 device-specific)."""
    HEARTBEAT = 0x8130
    PDO_LENGTH = 0x8210
    PDO_LENGTH_EXCEEDED = 0x8220
    RPDO_VALUE = 0xFF10


_ERROR_REGISTER_GENERIC = 0x01
_ERROR_REGISTER_COMMUNICATION = 0x10


@dataclass(frozen=True)
class ControlLimits:
    """What the control module enforces.

    Attributes
    ----------
    max_speed_mps : float
        Highest target accepted (commands above are refused).
    max_acceleration_mps2 : float
        Largest acceleration demand.
    max_jerk_mps3 : float
        Largest change of the acceleration demand per second (traction and
        service brake; the emergency brake is not limited).
    service_deceleration_mps2 : float
        Largest service-brake deceleration demand.
    emergency_deceleration_mps2 : float
        The full brake (reported in 0x2020:05; the emergency brake always
        commands the full brake).
    watchdog_brake : str
        ``"emergency"`` or ``"service"``: the brake on a lost heartbeat.
    speed_gain_per_s : float
        Proportional gain of the speed controller: demand ``k (v_target - v)``.
    standstill_mps : float
        Below this speed the train counts as standing (latches are released).
    """

    max_speed_mps: float
    max_acceleration_mps2: float
    max_jerk_mps3: float
    service_deceleration_mps2: float
    emergency_deceleration_mps2: float
    watchdog_brake: str = "emergency"
    speed_gain_per_s: float = 0.5
    standstill_mps: float = 0.01

    def __post_init__(self):
        for name in ("max_speed_mps", "max_acceleration_mps2", "max_jerk_mps3", "service_deceleration_mps2",
                     "emergency_deceleration_mps2", "speed_gain_per_s", "standstill_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise LoopError(f"ControlLimits.{name}={value!r}: must be a finite number > 0")
        if self.watchdog_brake not in ("emergency", "service"):
            raise LoopError(f"ControlLimits.watchdog_brake={self.watchdog_brake!r}: allowed: emergency, service")
        if self.service_deceleration_mps2 > self.emergency_deceleration_mps2:
            raise LoopError(f"ControlLimits.service_deceleration_mps2={self.service_deceleration_mps2!r}: must not "
                            f"exceed emergency_deceleration_mps2={self.emergency_deceleration_mps2!r}")
        if self.max_speed_mps * 3.6 * 100 > 65535:
            raise LoopError(f"ControlLimits.max_speed_mps={self.max_speed_mps!r}: above 655.35 km/h, the range of "
                            f"0x2000 (UNSIGNED16 in 0.01 km/h)")

    @classmethod
    def for_train(cls, train: TrainParameters, *, max_jerk_mps3: float, max_acceleration_mps2: float | None = None,
                  max_speed_mps: float | None = None, **options: float | str) -> "ControlLimits":
        """Limits from the train's parameters (speed, comfort acceleration, service and emergency brake).

        ``max_jerk_mps3`` has no default: railcert cannot cite a value for a
        regional train's jerk limit.
        """
        return cls(max_speed_mps=train.max_speed_mps if max_speed_mps is None else max_speed_mps,
                   max_acceleration_mps2=(train.comfort_acceleration_mps2 if max_acceleration_mps2 is None
                                          else max_acceleration_mps2),
                   max_jerk_mps3=max_jerk_mps3, service_deceleration_mps2=train.service_deceleration_mps2,
                   emergency_deceleration_mps2=train.emergency_deceleration_mps2, **options)


@dataclass(frozen=True)
class Rejection:
    """A request or frame the module refused.

    Attributes
    ----------
    time_s : float
        Simulation time.
    service : str
        ``"SDO download"``, ``"SDO upload"``, ``"SDO"``, ``"RPDO1"``, ``"NMT"`` or ``"heartbeat"``.
    cob_id : int
    index, subindex : int or None
    code : int or None
        The SDO abort code sent, or the EMCY error code sent, or None (dropped silently).
    code_kind : str or None
        ``"SDO abort"``, ``"EMCY"`` or None.
    reason : str
    """

    time_s: float
    service: str
    cob_id: int
    index: int | None
    subindex: int | None
    code: int | None
    code_kind: str | None
    reason: str


@dataclass(frozen=True)
class AppliedCommand:
    """What the control module applies to the train for one step.

    Attributes
    ----------
    time_s : float
    traction_command : float
        FMU ``traction_command``: fraction of the maximum tractive effort.
    brake_command : float
        FMU ``brake_command``: fraction of the emergency-brake force (1: emergency brake).
    emergency : bool
    horn : bool
    target_speed_mps : float
        The target in force (0 when commands are not accepted).
    acceleration_demand_mps2 : float
        After the acceleration, jerk and service-deceleration limits.
    watchdog_tripped : bool
    status_word : int
    reason : str
    """

    time_s: float
    traction_command: float
    brake_command: float
    emergency: bool
    horn: bool
    target_speed_mps: float
    acceleration_demand_mps2: float
    watchdog_tripped: bool
    status_word: int
    reason: str


class SimTimeNmtSlave(NmtSlave):
    """canopen's NMT slave with the heartbeat producer driven by simulation time.

    canopen starts a python-can periodic task (a wall-clock thread) for the
    heartbeat; this subclass only records the period (0x1017, written by SDO
    or read at boot) and sends the heartbeat from :meth:`tick`.  NMT *reset
    node* / *reset communication* re-initialise the device as CiA 301
    describes: boot-up message, then PRE-OPERATIONAL.
    """

    def __init__(self, node_id: int, local_node: "ControlModule"):
        super().__init__(node_id, local_node)
        self._period_s = 0.0
        self._next_s: float | None = None

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = int(heartbeat_time_ms)
        if heartbeat_time_ms > 0:
            self._period_s = heartbeat_time_ms / 1000.0
            self._next_s = self._local_node.now_s
        else:
            self.stop_heartbeat()

    def stop_heartbeat(self) -> None:
        self._period_s = 0.0
        self._next_s = None

    def update_heartbeat(self) -> None:
        """The next heartbeat carries the current state; nothing to update."""

    def on_command(self, can_id: int, data: bytes | bytearray, timestamp: float) -> None:
        if len(data) != 2:
            self._local_node._reject("NMT", can_id, None, None, None, None,
                                     f"NMT command of {len(data)} bytes (CiA 301: 2) ignored")
            return
        command, node_id = struct.unpack_from("BB", data)
        if node_id not in (self.id, 0):
            return
        if command in (129, 130):  # reset node, reset communication
            self._local_node._on_reset(command)
            self._state = 0
            self.network.send_message(0x700 + self.id, [0])  # boot-up
            self._state = 127
            self.start_heartbeat(self._local_node.sdo[0x1017].raw)
            return
        super().on_command(can_id, data, timestamp)

    def tick(self, time_s: float) -> None:
        """Send the heartbeat if it is due at ``time_s``."""
        if self._next_s is not None and self._period_s > 0 and time_s >= self._next_s - 1e-9:
            self.network.send_message(0x700 + self.id, [self._state])
            self._next_s += self._period_s
            if self._next_s < time_s - 1e-9:  # after a pause: no burst of late heartbeats
                self._next_s = time_s + self._period_s


class _CheckedSdoServer(SdoServer):
    """canopen's SDO server that drops requests that are not 8 bytes (and logs them)."""

    def on_request(self, can_id: int, data: bytes | bytearray, timestamp: float) -> None:
        if len(data) != 8:
            self._node._reject("SDO", can_id, None, None, None, None,
                               f"SDO request of {len(data)} bytes (CiA 301: 8) ignored")
            return
        super().on_request(can_id, data, timestamp)


class ControlModule(canopen.LocalNode):
    """The simulated train control module (CANopen slave, node 0x10 by default).

    Parameters
    ----------
    train : TrainParameters
        The vehicle: mass, resistance and traction limit (to turn an
        acceleration demand into a traction fraction) and the brake.
    limits : ControlLimits
    node_id : int, keyword-only
    autonomy_node_id : int, keyword-only
        Whose heartbeat arms the watchdog (0x1016:01 bits 16-23).
    heartbeat_consumer_ms : int, keyword-only
        Consumer heartbeat time (0x1016:01 bits 0-15), 1..65535 ms.
    eds : path, keyword-only

    Notes
    -----
    Use: ``attach(network)``, ``measure(velocity_mps=...)`` (the train at
    start-up), ``boot()``; each step ``tick(t)`` then (after the bus settled)
    ``step(t, dt, velocity_mps=...)``.
    """

    def __init__(self, train: TrainParameters, limits: ControlLimits, *, node_id: int = CONTROL_MODULE_NODE_ID,
                 autonomy_node_id: int = AUTONOMY_NODE_ID, heartbeat_consumer_ms: int = 250,
                 eds: Path | str = EDS_PATH):
        for name, value in (("node_id", node_id), ("autonomy_node_id", autonomy_node_id)):
            if not isinstance(value, int) or not 1 <= value <= 127:
                raise LoopError(f"{name}={value!r}: a CANopen node ID is 1..127")
        if node_id == autonomy_node_id:
            raise LoopError(f"node_id={node_id!r} equals autonomy_node_id: the two nodes need different IDs")
        if not isinstance(heartbeat_consumer_ms, int) or not 1 <= heartbeat_consumer_ms <= 0xFFFF:
            raise LoopError(f"heartbeat_consumer_ms={heartbeat_consumer_ms!r}: allowed 1..65535 ms")
        super().__init__(node_id, str(eds))
        self.train = train
        self.limits = limits
        self.autonomy_node_id = autonomy_node_id
        self._lock = threading.RLock()
        self.now_s = 0.0
        # simulation-time NMT and a checking SDO server replace canopen's
        self.sdo = _CheckedSdoServer(0x600 + self.id, 0x580 + self.id, self)
        self.nmt = SimTimeNmtSlave(self.id, self)
        self._write_callbacks = [self.nmt.on_write]
        self.add_read_callback(self._on_read)
        # configuration the autonomy may read but not change
        self.data_store.setdefault(OD.CONSUMER_HEARTBEAT, {})[1] = struct.pack(
            "<L", (autonomy_node_id << 16) | heartbeat_consumer_ms)
        limit_values = {1: _u16(limits.max_speed_mps * 3.6 * 100, "max_speed"),
                        2: _u16(limits.max_acceleration_mps2 * 1000, "max_acceleration"),
                        3: _u16(limits.max_jerk_mps3 * 1000, "max_jerk"),
                        4: _u16(limits.service_deceleration_mps2 * 1000, "service_deceleration"),
                        5: _u16(limits.emergency_deceleration_mps2 * 1000, "emergency_deceleration")}
        store = self.data_store.setdefault(OD.VEHICLE_LIMITS, {})
        for sub, raw in limit_values.items():
            store[sub] = struct.pack("<H", raw)
        store[6] = struct.pack("<B", 1 if limits.watchdog_brake == "emergency" else 0)
        self._max_target_raw = min(int(self.object_dictionary[OD.TARGET_VELOCITY].max), limit_values[1])
        # commands (only validated writes change them)
        self._target_raw = 0
        self._horn = False
        self._eb_request = False
        # control state
        self._accel_demand = 0.0
        self._eb_latched = False
        self._watchdog_tripped = False
        self._last_heartbeat_s: float | None = None
        self._autonomy_state: int | None = None
        self._was_emergency = False
        self._velocity = 0.0
        self._acceleration = 0.0
        self._applied = AppliedCommand(0.0, 0.0, 0.0, False, False, 0.0, 0.0, False, 0, "not started")
        self._status = 0
        self._next_tpdo: dict[int, float] = {}
        self.rejections: list[Rejection] = []
        self.emergency_brake_applications = 0
        self.watchdog_trips = 0

    # --- setup -----------------------------------------------------------------------------------

    def attach(self, network: canopen.Network) -> None:
        """Join ``network`` (as a local node), set up the static PDOs and the heartbeat consumer."""
        network.add_node(self)
        self.tpdo.read(from_od=True)
        self.rpdo.read(from_od=True)
        self.rpdo[1].add_callback(self._on_rpdo)
        network.subscribe(0x700 + self.autonomy_node_id, self._on_heartbeat)

    def boot(self) -> None:
        """Power on: INITIALISING (boot-up message) then PRE-OPERATIONAL (CiA 301 NMT)."""
        self.nmt.state = "INITIALISING"
        self.nmt.state = "PRE-OPERATIONAL"

    @property
    def consumer_heartbeat_s(self) -> float:
        """Consumer heartbeat time from 0x1016:01."""
        raw = struct.unpack("<L", self.data_store[OD.CONSUMER_HEARTBEAT][1])[0]
        return (raw & 0xFFFF) / 1000.0

    @property
    def applied(self) -> AppliedCommand:
        """The command applied in the last :meth:`step`."""
        return self._applied

    @property
    def commands(self) -> tuple[float, bool, bool]:
        """The accepted commands: (target speed in m/s, horn, emergency-brake request)."""
        with self._lock:
            return self._target_raw / 100.0 / 3.6, self._horn, self._eb_request

    # --- rejections ------------------------------------------------------------------------------

    def _reject(self, service, cob_id, index, subindex, code, code_kind, reason) -> None:
        with self._lock:
            rejection = Rejection(self.now_s, service, cob_id, index, subindex, code, code_kind, reason)
            self.rejections.append(rejection)
        where = "" if index is None else f" 0x{index:04X}:{subindex or 0:02X}"
        what = "" if code is None else f" -> {code_kind} 0x{code:0{8 if code_kind == 'SDO abort' else 4}X}"
        logger.warning("control module t=%.3f s: rejected %s%s%s: %s", self.now_s, service, where, what, reason)

    def _emcy(self, code: int, payload: bytes = b"") -> None:
        self.emcy.send(code, _ERROR_REGISTER_GENERIC | _ERROR_REGISTER_COMMUNICATION, payload[:5])

    # --- object dictionary access (SDO server) -------------------------------------------------------

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        try:
            return super().get_data(index, subindex, check_readable)
        except SdoAbortedError as exc:
            if check_readable:
                self._reject("SDO upload", 0x600 + self.id, index, subindex, exc.code, "SDO abort",
                             _abort_text(exc.code, self.object_dictionary, index, subindex))
            raise

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        if not check_writable:  # the module's own writes
            super().set_data(index, subindex, data, check_writable)
            return
        data = bytes(data)
        try:
            obj = self._find_object(index, subindex)
            if not obj.writable:
                raise SdoAbortedError(ABORT.READ_ONLY)
            if obj.data_type in objectdictionary.NUMBER_TYPES and 8 * len(data) != len(obj):
                raise _Refused(ABORT.LENGTH_MISMATCH,
                               f"{obj.name}: {len(data)} byte(s); the data type takes {len(obj) // 8}")
            with self._lock:
                if index in OD.COMMANDS:
                    value = self._check_command(obj, index, data)
                    self._check_state(obj)
                    super().set_data(index, subindex, data, check_writable)
                    self._apply_command(index, value)
                    return
            super().set_data(index, subindex, data, check_writable)
        except _Refused as exc:
            self._reject("SDO download", 0x600 + self.id, index, subindex, exc.code, "SDO abort", exc.reason)
            raise SdoAbortedError(exc.code) from None
        except SdoAbortedError as exc:
            self._reject("SDO download", 0x600 + self.id, index, subindex, exc.code, "SDO abort",
                         _abort_text(exc.code, self.object_dictionary, index, subindex))
            raise

    def _check_command(self, obj, index: int, data: bytes):
        """Decode and range-check a command object; raises :class:`_Refused`."""
        if index == OD.TARGET_VELOCITY:
            value = struct.unpack("<H", data)[0]
            low = int(obj.min) if obj.min is not None else 0
            if value < low:
                raise _Refused(ABORT.TOO_LOW, f"{obj.name} = {value} (0.01 km/h): allowed {low}..{self._max_target_raw}")
            if value > self._max_target_raw:
                raise _Refused(ABORT.TOO_HIGH, f"{obj.name} = {value} (0.01 km/h): allowed {low}..{self._max_target_raw}"
                                               f" (vehicle maximum {self.limits.max_speed_mps * 3.6:g} km/h)")
            return value
        raw = data[0]
        if raw not in (0, 1):
            raise _Refused(ABORT.INVALID_VALUE, f"{obj.name} = {raw}: a BOOLEAN is 0 or 1")
        return bool(raw)

    def _check_state(self, obj) -> None:
        if self.nmt.state != "OPERATIONAL":
            raise _Refused(ABORT.DEVICE_STATE, f"{obj.name}: commands are accepted only in NMT state OPERATIONAL "
                                               f"(now {self.nmt.state})")
        if self._watchdog_tripped:
            raise _Refused(ABORT.DEVICE_STATE, f"{obj.name}: the watchdog is tripped (autonomy heartbeat lost); "
                                               f"commands are refused until the heartbeat is back at standstill")

    def _apply_command(self, index: int, value) -> None:
        if index == OD.TARGET_VELOCITY:
            self._target_raw = int(value)
            raw = struct.pack("<H", int(value))
        elif index == OD.HORN:
            self._horn = bool(value)
            raw = bytes([int(value)])
        else:
            self._eb_request = bool(value)
            if value:
                self._eb_latched = True
            raw = bytes([int(value)])
        self.data_store.setdefault(index, {})[0] = raw

    def _on_read(self, index: int, subindex: int, od):
        with self._lock:
            applied = self._applied
            if index == OD.ACTUAL_VELOCITY:
                return _u16(self._velocity * 3.6 * 100, None)
            if index == OD.STATUS_WORD:
                return self._status
            if index == OD.ACTUAL_ACCELERATION:
                return max(-32768, min(32767, int(round(self._acceleration * 1000))))
            if index == OD.TRACTION_DEMAND:
                return int(round(applied.traction_command * 10000))
            if index == OD.BRAKE_DEMAND:
                return int(round(applied.brake_command * 10000))
            if index == OD.REJECTED_REQUESTS:
                return len(self.rejections) & 0xFFFFFFFF
            if index == OD.LAST_REJECTION_CODE:
                for r in reversed(self.rejections):
                    if r.code is not None:
                        return r.code
                return 0
            if index == OD.ERROR_REGISTER:
                return (_ERROR_REGISTER_GENERIC | _ERROR_REGISTER_COMMUNICATION) if self._watchdog_tripped else 0
        return None

    # --- PDO and heartbeat reception (notifier thread) --------------------------------------------

    def _on_rpdo(self, pdo_map) -> None:
        data = bytes(pdo_map.data)
        cob = pdo_map.cob_id
        with self._lock:
            if self.nmt.state != "OPERATIONAL":
                self._reject("RPDO1", cob, None, None, None, None,
                             f"RPDO in NMT state {self.nmt.state} dropped (CiA 301: PDOs only in OPERATIONAL)")
                return
            expected = pdo_map.length // 8
            if len(data) != expected:
                code = EMCY.PDO_LENGTH if len(data) < expected else EMCY.PDO_LENGTH_EXCEEDED
                self._reject("RPDO1", cob, None, None, code, "EMCY",
                             f"RPDO1 of {len(data)} byte(s); its mapping takes {expected}")
                self._emcy(code)
                return
            if self._watchdog_tripped:
                self._reject("RPDO1", cob, None, None, None, None,
                             "RPDO1 dropped: the watchdog is tripped (autonomy heartbeat lost)")
                return
            values = {}
            for var in pdo_map.map:
                if not var.length:
                    continue
                start = var.offset // 8
                raw = data[start:start + var.length // 8]
                obj = self.object_dictionary[var.index]
                try:
                    values[var.index] = self._check_command(obj, var.index, raw)
                except _Refused as exc:
                    self._reject("RPDO1", cob, var.index, var.subindex, EMCY.RPDO_VALUE, "EMCY", exc.reason)
                    self._emcy(EMCY.RPDO_VALUE, struct.pack("<HBH", var.index, var.subindex, exc.code & 0xFFFF))
                    return
            for index, value in values.items():
                self._apply_command(index, value)

    def _on_heartbeat(self, can_id, data, timestamp) -> None:
        with self._lock:
            if len(data) != 1:
                self._reject("heartbeat", can_id, None, None, None, None,
                             f"heartbeat of {len(data)} bytes (CiA 301: 1) ignored")
                return
            self._last_heartbeat_s = self.now_s
            self._autonomy_state = data[0] & 0x7F

    def _on_reset(self, command: int) -> None:
        with self._lock:
            self._target_raw = 0
            self._horn = False
            self._eb_request = False
            for index in OD.COMMANDS:
                self.data_store.pop(index, None)
            self._next_tpdo.clear()

    # --- simulation-time behaviour ---------------------------------------------------------------

    def tick(self, time_s: float) -> None:
        """Produce what is due at ``time_s``: the heartbeat (0x1017) and, in OPERATIONAL, the TPDOs.

        The TPDOs carry the state of the last :meth:`step` or :meth:`measure` (event timers 0x1800:05 / 0x1801:05).
        """
        with self._lock:
            self.now_s = float(time_s)
            self.nmt.tick(time_s)
            if self.nmt.state != "OPERATIONAL":
                return
            for number in (1, 2):
                pdo = self.tpdo[number]
                period = (pdo.event_timer or 0) / 1000.0
                due = self._next_tpdo.get(number, time_s)
                if period > 0 and time_s >= due - 1e-9:
                    self._fill_tpdo(number)
                    pdo.transmit()
                    due += period
                    self._next_tpdo[number] = due if due > time_s - 1e-9 else time_s + period

    def _fill_tpdo(self, number: int) -> None:
        pdo = self.tpdo[number]
        for var in pdo.map:
            if var.length:
                value = self._on_read(var.index, var.subindex, var.od)
                var.raw = value

    def measure(self, *, velocity_mps: float, acceleration_mps2: float = 0.0) -> None:
        """Take the train's measured state, what the TPDOs report until the next :meth:`step` or ``measure``.

        :meth:`step` measures too; call this before :meth:`boot` so that a TPDO
        sent before the first step reports the train, not the constructor's
        standstill.

        Parameters
        ----------
        velocity_mps, acceleration_mps2 : float, keyword-only
            The train's measured speed (finite, >= 0) and acceleration.

        Raises
        ------
        LoopError
            A speed that is not finite and >= 0, or an acceleration that is not finite.
        """
        if not (math.isfinite(velocity_mps) and velocity_mps >= 0):
            raise LoopError(f"velocity_mps={velocity_mps!r}: must be finite and >= 0")
        if not math.isfinite(acceleration_mps2):
            raise LoopError(f"acceleration_mps2={acceleration_mps2!r}: must be finite (m/s^2)")
        with self._lock:
            self._velocity, self._acceleration = float(velocity_mps), float(acceleration_mps2)

    def step(self, time_s: float, dt: float, *, velocity_mps: float, acceleration_mps2: float = 0.0) -> AppliedCommand:
        """Decide the traction and brake demands for the step starting at ``time_s``.

        Parameters
        ----------
        time_s, dt : float
            Start and length of the step (s).
        velocity_mps, acceleration_mps2 : float, keyword-only
            The train's measured state at ``time_s``.

        Returns
        -------
        AppliedCommand
        """
        if not (math.isfinite(dt) and dt > 0):
            raise LoopError(f"dt={dt!r}: must be a finite step > 0 in seconds")
        lim = self.limits
        with self._lock:
            self.measure(velocity_mps=velocity_mps, acceleration_mps2=acceleration_mps2)
            self.now_s = float(time_s)
            v = self._velocity
            standstill = v <= lim.standstill_mps
            operational = self.nmt.state == "OPERATIONAL"
            monitored = self._last_heartbeat_s is not None
            self._watch_heartbeat(time_s, standstill=standstill, monitored=monitored)
            autonomy_ok = (operational and monitored and not self._watchdog_tripped and self._autonomy_state == 5)
            target = self._target_raw / 100.0 / 3.6 if autonomy_ok else 0.0
            if self._eb_latched and standstill and not self._eb_request:
                self._eb_latched = False
            horn = self._horn and autonomy_ok
            emergency = self._eb_latched or (self._watchdog_tripped and lim.watchdog_brake == "emergency")
            limited = False
            if emergency:
                reason = "emergency brake: " + ("watchdog (autonomy heartbeat lost)" if self._watchdog_tripped
                                                else "requested by the autonomy")
                traction, brake = 0.0, 1.0
                self._accel_demand = -lim.emergency_deceleration_mps2
            else:
                if self._watchdog_tripped:
                    wanted = -lim.service_deceleration_mps2
                    reason = "service brake: watchdog (autonomy heartbeat lost)"
                else:
                    wanted = lim.speed_gain_per_s * (target - v)
                    reason = "speed control" if autonomy_ok else f"holding: commands not accepted ({self._why_not(operational, monitored)})"
                traction, brake, reason, limited = self._service_demands(wanted, reason, dt, v, target=target,
                                                                         standstill=standstill)
            if emergency and not self._was_emergency:
                self.emergency_brake_applications += 1
            self._was_emergency = emergency
            status = self._status_word(autonomy_ok=autonomy_ok, emergency=emergency, brake=brake, traction=traction,
                                       horn=horn, standstill=standstill, limited=limited)
            self._status = status
            self._applied = AppliedCommand(float(time_s), float(traction), float(brake), bool(emergency), bool(horn),
                                           float(target), float(self._accel_demand), self._watchdog_tripped, status,
                                           reason)
            return self._applied

    def _watch_heartbeat(self, time_s: float, *, standstill: bool, monitored: bool) -> None:
        """Trip the watchdog when the autonomy's heartbeat is overdue (EMCY); reset it at standstill once it is back."""
        consumer = self.consumer_heartbeat_s
        if (monitored and not self._watchdog_tripped and consumer > 0
                and time_s - self._last_heartbeat_s > consumer + 1e-9):
            self._watchdog_tripped = True
            self.watchdog_trips += 1
            self._reject("heartbeat", 0x700 + self.autonomy_node_id, None, None, EMCY.HEARTBEAT, "EMCY",
                         f"no heartbeat from node {self.autonomy_node_id} for "
                         f"{time_s - self._last_heartbeat_s:.3f} s (consumer time {consumer:g} s)")
            self._emcy(EMCY.HEARTBEAT)
        if self._watchdog_tripped and standstill and time_s - self._last_heartbeat_s <= consumer + 1e-9:
            self._watchdog_tripped = False
            self._target_raw = 0
            self.data_store.pop(OD.TARGET_VELOCITY, None)
            self.emcy.reset()

    def _service_demands(self, wanted: float, reason: str, dt: float, v: float, *, target: float,
                         standstill: bool) -> tuple[float, float, str, bool]:
        """Traction and brake for a wanted acceleration (m/s^2) within the service limits and the jerk limit.

        Returns ``(traction, brake, reason, limited)``; ``limited``: the jerk limit cut the demand.
        """
        lim, train = self.limits, self.train
        wanted = min(max(wanted, -lim.service_deceleration_mps2), lim.max_acceleration_mps2)
        previous = max(self._accel_demand, -lim.service_deceleration_mps2)  # after an emergency brake
        step_limit = lim.max_jerk_mps3 * dt
        demand = min(max(wanted, previous - step_limit), previous + step_limit)
        limited = demand != wanted
        self._accel_demand = demand
        if standstill and target == 0.0:
            self._accel_demand = 0.0
            return (0.0, lim.service_deceleration_mps2 / lim.emergency_deceleration_mps2,
                    reason if self._watchdog_tripped else "holding at standstill", limited)
        m_eff = train.effective_mass_kg
        force = m_eff * demand + (train.resistance_n(v) if v > 0 else 0.0)
        if force >= 0:
            f_max = train.max_traction_force_at(v)
            return (min(1.0, force / f_max) if f_max > 0 else 0.0), 0.0, reason, limited
        return 0.0, min(lim.service_deceleration_mps2, -force / m_eff) / lim.emergency_deceleration_mps2, reason, limited

    def _status_word(self, *, autonomy_ok: bool, emergency: bool, brake: float, traction: float, horn: bool,
                     standstill: bool, limited: bool) -> int:
        """The status word of TPDO1 (:class:`STATUS` bits)."""
        status = 0
        if autonomy_ok:
            status |= STATUS.COMMANDS_ACCEPTED
        if emergency:
            status |= STATUS.EMERGENCY_BRAKE
        elif brake > 0:
            status |= STATUS.SERVICE_BRAKE
        if traction > 0:
            status |= STATUS.TRACTION
        if self._watchdog_tripped:
            status |= STATUS.WATCHDOG_TRIPPED
        if horn:
            status |= STATUS.HORN
        if standstill:
            status |= STATUS.STANDSTILL
        if limited:
            status |= STATUS.LIMITED
        if self._eb_latched:
            status |= STATUS.EMERGENCY_LATCHED
        return status

    def _why_not(self, operational: bool, monitored: bool) -> str:
        if not operational:
            return f"NMT state {self.nmt.state}"
        if not monitored:
            return f"no heartbeat from node {self.autonomy_node_id} yet"
        if self._autonomy_state != 5:
            return f"node {self.autonomy_node_id} reports NMT state {self._autonomy_state}"
        return "watchdog"


class _Refused(Exception):
    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


def _u16(value: float, name: str | None) -> int:
    raw = int(round(value))
    if name is not None and not 0 <= raw <= 0xFFFF:
        raise LoopError(f"ControlLimits: {name} = {value!r} does not fit the UNSIGNED16 object (0..65535)")
    return max(0, min(0xFFFF, raw))


def _abort_text(code: int, od, index: int, subindex: int) -> str:
    text = SdoAbortedError.CODES.get(code, "abort code without description")
    try:
        name = od[index].name
    except KeyError:
        name = None
    what = f"0x{index:04X}:{subindex:02X}" + (f" ({name})" if name else "")
    return f"{what}: {text}"
