"""The CAN bus of the closed loop: configuration, networks, frame log and synchronisation.

Three python-can interfaces (``railcert.harness.catalog.CAN_INTERFACES``):

``virtual`` (default)
    python-can's in-process virtual bus: every bus opened on the same channel
    name in this process sees the others' frames.  Frames keep the
    *simulation* timestamp they were sent with (``preserve_timestamps``), so
    what canopen sees as a frame's time is simulation time.
``udp_multicast``
    python-can's UDP multicast bus on an IPv6 group, for a detector or
    autonomy under test in another process on the same host.  The default
    group ``ff11:7261:696c:6365:7274::1`` has interface-local scope (``ff11``):
    the frames never leave the host.  The kernel stamps received frames with
    the wall clock; :class:`SimNetwork` replaces that with the simulation
    time of delivery.  A socket also receives its own frames (multicast loopback).
``socketcan``
    A Linux SocketCAN interface (``can0``, ``vcan0``) for real CAN hardware.
    **Configuration only: not testable here** (no SocketCAN in the test
    environment); the bitrate is set with ``ip link``, not by railcert.

Determinism.  No thread and no clock of this process decides what the loop
does.  canopen normally hands received frames to its nodes in a python-can
``Notifier`` thread per network; a :class:`SimNetwork` starts none.  Instead
:meth:`LoopBus.pump` delivers the frames waiting at every network of this
process, in the calling thread, network by network in the order they were
created and each network's frames in the order they were sent, until no
frame is left (the frames a handler sends in turn, e.g. SDO responses,
included).  The master pumps after each phase of a step
(:meth:`LoopBus.settle`), the autonomy's SDO client pumps while it waits for
a response and its start-up pumps while it waits for the boot-up message
(:meth:`LoopBus.wait_until`).  On the ``virtual`` bus, once the pump has
run, every frame sent in this process has been handled and nothing else can
arrive, so a response that is not there will never come: waits end at once,
with no timeout and no clock.  Received frames carry the simulation time
(``virtual``: the sender's, kept by ``preserve_timestamps``; other
interfaces: :attr:`LoopBus.time_s` at delivery, not the kernel's wall-clock
receive time).

Frames from another process or from hardware (``udp_multicast``,
``socketcan``) arrive when that process or device sends them: there
:meth:`LoopBus.wait_until` polls the sockets until the condition holds, with a
wall-clock guard (``settle_timeout_s``, the SDO timeout, the boot-up timeout)
against a dead peer; the loop is then only as deterministic as the peer's
timing.
"""

from __future__ import annotations

import ipaddress
import itertools
import os
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable, Sequence

import can
import canopen

from .errors import CanConfigError, LoopError

__all__ = [
    "CAN_INTERFACES", "DEFAULT_UDP_GROUP", "DEFAULT_UDP_PORT", "BusConfig", "CanFrame", "CanStatistics",
    "SimNetwork", "LoopBus", "frame_bits",
]

#: Same values as ``railcert.harness.catalog.CAN_INTERFACES``.
CAN_INTERFACES = ("virtual", "udp_multicast", "socketcan")
#: Interface-local IPv6 multicast group ("railcert" in the group ID): frames stay on this host.
DEFAULT_UDP_GROUP = "ff11:7261:696c:6365:7274::1"
#: python-can's default port for ``udp_multicast``.
DEFAULT_UDP_PORT = 43113

_channel_counter = itertools.count(1)


def frame_bits(dlc: int) -> int:
    """Bits of a classical CAN data frame with an 11-bit identifier, without stuffing: ``47 + 8 DLC``."""
    return 47 + 8 * int(dlc)


@dataclass(frozen=True)
class BusConfig:
    """Which python-can bus the loop's networks use.

    Attributes
    ----------
    interface : str
        ``"virtual"``, ``"udp_multicast"`` or ``"socketcan"``.
    channel : str or None
        virtual: the channel name (None: a fresh name unique in this process,
        so concurrent loops do not hear each other); udp_multicast: the IPv6
        multicast group (None: :data:`DEFAULT_UDP_GROUP`); socketcan: the
        interface (None: ``"can0"``).
    port : int or None
        udp_multicast only (None: :data:`DEFAULT_UDP_PORT`).
    bitrate : int
        Nominal bitrate in bit/s, for the bus-load statistic (CiA 301 allows
        10 kbit/s .. 1 Mbit/s; the control module's EDS lists 125..1000).
    """

    interface: str = "virtual"
    channel: str | None = None
    port: int | None = None
    bitrate: int = 500_000

    def __post_init__(self):
        if self.interface not in CAN_INTERFACES:
            raise CanConfigError(f"can_interface={self.interface!r}: allowed: {', '.join(CAN_INTERFACES)}")
        if not isinstance(self.bitrate, int) or not 10_000 <= self.bitrate <= 1_000_000:
            raise CanConfigError(f"bitrate={self.bitrate!r}: allowed: an integer from 10000 to 1000000 bit/s")
        channel = self.channel
        if self.interface == "virtual":
            if channel is None:
                channel = f"railcert-loop-{os.getpid()}-{next(_channel_counter)}"
            elif not isinstance(channel, str) or not channel:
                raise CanConfigError(f"channel={channel!r}: a virtual bus channel must be a non-empty string")
            if self.port is not None:
                raise CanConfigError(f"port={self.port!r}: only the udp_multicast interface has a port")
        elif self.interface == "udp_multicast":
            channel = DEFAULT_UDP_GROUP if channel is None else channel
            try:
                address = ipaddress.ip_address(channel)
            except ValueError:
                address = None
            if not isinstance(address, ipaddress.IPv6Address) or not address.is_multicast:
                raise CanConfigError(f"channel={channel!r}: udp_multicast needs an IPv6 multicast group (ff00::/8), "
                                     f"e.g. {DEFAULT_UDP_GROUP} (interface-local scope ff11)")
            port = DEFAULT_UDP_PORT if self.port is None else self.port
            if not isinstance(port, int) or not 1 <= port <= 65535:
                raise CanConfigError(f"port={self.port!r}: allowed: an integer from 1 to 65535")
            object.__setattr__(self, "port", port)
        else:
            channel = "can0" if channel is None else channel
            if not isinstance(channel, str) or not channel:
                raise CanConfigError(f"channel={channel!r}: a SocketCAN interface name such as 'can0'")
            if self.port is not None:
                raise CanConfigError(f"port={self.port!r}: only the udp_multicast interface has a port")
        object.__setattr__(self, "channel", channel)

    @classmethod
    def virtual(cls, channel: str | None = None) -> "BusConfig":
        """In-process virtual bus (the default)."""
        return cls("virtual", channel)

    @classmethod
    def udp_multicast(cls, group: str = DEFAULT_UDP_GROUP, port: int = DEFAULT_UDP_PORT) -> "BusConfig":
        """UDP multicast on an IPv6 group, across processes on this host."""
        return cls("udp_multicast", group, port)

    @classmethod
    def socketcan(cls, channel: str = "can0", *, bitrate: int = 500_000) -> "BusConfig":
        """SocketCAN (real hardware). Not testable in railcert's test environment."""
        return cls("socketcan", channel, None, bitrate)

    @property
    def preserves_timestamps(self) -> bool:
        """Whether received frames keep the sender's timestamp (the virtual bus; others stamp the receive time)."""
        return self.interface == "virtual"

    @property
    def receives_own_frames(self) -> bool:
        """Whether a bus of this kind hands back the frames it sent (UDP multicast loopback does)."""
        return self.interface == "udp_multicast"

    def bus_kwargs(self) -> dict:
        """Keyword arguments for :class:`can.Bus`."""
        if self.interface == "virtual":
            return dict(interface="virtual", channel=self.channel, receive_own_messages=False,
                        preserve_timestamps=True)
        if self.interface == "udp_multicast":
            return dict(interface="udp_multicast", channel=self.channel, port=self.port)
        return dict(interface="socketcan", channel=self.channel)

    def open(self) -> can.BusABC:
        """Open one python-can bus with this configuration."""
        try:
            return can.Bus(**self.bus_kwargs())
        except Exception as exc:
            raise CanConfigError(f"cannot open the {self.interface} bus on channel {self.channel!r}: {exc}") from exc


@dataclass(frozen=True)
class CanFrame:
    """One frame as a network of this process sent it.

    Attributes
    ----------
    time_s : float
        Simulation time when it was sent.
    cob_id : int
    data : bytes
    sender : str
        Name of the sending network (``"control_module"``, ``"autonomy"``, ...).
    """

    time_s: float
    cob_id: int
    data: bytes
    sender: str


@dataclass(frozen=True)
class CanStatistics:
    """CAN traffic of a run.

    Attributes
    ----------
    frames, bytes : int
        Number of frames and payload bytes.
    frames_by_cob_id, bytes_by_cob_id : dict of int to int
    abort_codes : dict of int to int
        SDO abort codes (frames ``0x580 + node`` with command byte 0x80) and how often.
    emcy_codes : dict of int to int
        EMCY error codes (frames ``0x80 + node``; error resets excluded).
    bits : int
        Frame bits without stuffing (:func:`frame_bits`).
    duration_s : float
    bus_load : float
        ``bits / (duration_s * bitrate)`` (nominal, no bit stuffing); 0 for no duration.
    """

    frames: int
    bytes: int
    frames_by_cob_id: dict
    bytes_by_cob_id: dict
    abort_codes: dict
    emcy_codes: dict
    bits: int
    duration_s: float
    bus_load: float

    @classmethod
    def from_frames(cls, frames: Sequence[CanFrame], *, duration_s: float, bitrate: int) -> "CanStatistics":
        """Statistics of a frame log."""
        by_id, bytes_by_id, aborts, emcy = Counter(), Counter(), Counter(), Counter()
        bits = 0
        for frame in frames:
            by_id[frame.cob_id] += 1
            bytes_by_id[frame.cob_id] += len(frame.data)
            bits += frame_bits(len(frame.data))
            if 0x581 <= frame.cob_id <= 0x5FF and len(frame.data) == 8 and frame.data[0] == 0x80:
                aborts[struct.unpack_from("<L", frame.data, 4)[0]] += 1
            elif 0x81 <= frame.cob_id <= 0xFF and len(frame.data) == 8:
                code = struct.unpack_from("<H", frame.data, 0)[0]
                if code & 0xFF00:
                    emcy[code] += 1
        load = bits / (duration_s * bitrate) if duration_s > 0 else 0.0
        return cls(len(frames), sum(bytes_by_id.values()), dict(sorted(by_id.items())),
                   dict(sorted(bytes_by_id.items())), dict(sorted(aborts.items())), dict(sorted(emcy.items())),
                   bits, float(duration_s), load)


class SimNetwork(canopen.Network):
    """A canopen network that logs what it sends and receives only when :class:`LoopBus` delivers.

    Created by :meth:`LoopBus.network`; otherwise an ordinary
    :class:`canopen.Network` (nodes are added with ``add_node`` / ``create_node``),
    but without canopen's ``Notifier`` thread: received frames wait in the
    python-can bus until :meth:`LoopBus.pump` hands them to the nodes.
    """

    def __init__(self, bus: can.BusABC, *, link: "LoopBus", name: str):
        super().__init__(bus)
        self.link = link
        self.name = name
        self.sent = 0
        self.received = 0

    def connect(self, *args: object, **kwargs: object) -> "SimNetwork":
        """Ready to send and to be pumped; unlike canopen's ``connect`` no ``Notifier`` thread is started."""
        if self.bus is None:
            raise LoopError(f"SimNetwork {self.name!r}: connect() without a bus; networks come from LoopBus.network()")
        return self

    def send_message(self, can_id: int, data: bytes | bytearray, remote: bool = False) -> None:
        """Send a frame (as :meth:`canopen.Network.send_message`), logged with the simulation time."""
        if not self.bus:
            raise RuntimeError("Not connected to CAN bus")
        payload = bytes(data)
        now = self.link.time_s
        msg = can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=payload,
                          is_remote_frame=remote, timestamp=now)
        with self.send_lock:
            self.link._sent_one(self, CanFrame(now, can_id, payload, self.name))
            self.bus.send(msg)

    def send_periodic(self, can_id: int, data: bytes | bytearray, period: float, remote: bool = False) -> None:
        """Refused: canopen's periodic tasks are python-can threads timed by the wall clock.

        Raises
        ------
        LoopError
            Always; heartbeats and PDOs are sent at simulation times from the nodes' ``tick``.
        """
        raise LoopError(f"SimNetwork {self.name!r}: send_periodic(can_id=0x{can_id:X}, period={period!r}) refused: a "
                        f"periodic task runs on the wall clock; send the frame from the node's tick(time_s) at "
                        f"simulation times instead")

    def _deliver(self, msg: can.Message) -> None:
        """Hand one received frame to the nodes, as canopen's Notifier thread would (its listeners, in order)."""
        if not self.link.config.preserves_timestamps:
            msg.timestamp = self.link.time_s
        for listener in self.listeners:  # canopen's MessageListener logs a failing callback and goes on
            listener.on_message_received(msg)
        self.received += 1


class LoopBus:
    """The loop's CAN bus: one python-can bus per network, a frame log and :meth:`settle`.

    Parameters
    ----------
    config : BusConfig or None
        Default: a fresh virtual bus.
    settle_timeout_s : float
        Wall-clock guard for :meth:`settle` where frames come from outside
        this process (a peer that never answers); unused on the virtual bus.

    Attributes
    ----------
    time_s : float
        Simulation time stamped on frames sent now; the master sets it each step.
    frames : list of CanFrame
        Every frame sent by a network of this bus, in order.
    """

    #: Longest a wait for frames from outside this process blocks on one socket before it checks again (s).
    POLL_S = 0.005

    def __init__(self, config: BusConfig | None = None, *, settle_timeout_s: float = 5.0):
        self.config = config if config is not None else BusConfig.virtual()
        self.settle_timeout_s = float(settle_timeout_s)
        self.time_s = 0.0
        self.frames: list[CanFrame] = []
        self.networks: list[SimNetwork] = []
        # one thread delivers at a time: a test may send from a second thread while the first waits
        self._lock = threading.RLock()
        self._closed = False

    @property
    def synchronous(self) -> bool:
        """Whether every frame comes from this process (``virtual``): then a pump delivers all there will be."""
        return self.config.interface == "virtual"

    def network(self, name: str) -> SimNetwork:
        """Open a bus and connect a new :class:`SimNetwork` named ``name`` to it."""
        if self._closed:
            raise LoopError("LoopBus: network() after close()")
        if any(n.name == name for n in self.networks):
            raise LoopError(f"LoopBus: a network named {name!r} exists already; names: "
                            f"{', '.join(n.name for n in self.networks)}")
        network = SimNetwork(self.config.open(), link=self, name=name)
        network.connect()
        with self._lock:
            self.networks.append(network)
        return network

    def _sent_one(self, network: SimNetwork, frame: CanFrame) -> None:
        with self._lock:
            network.sent += 1
            self.frames.append(frame)

    def _expected(self, network: SimNetwork) -> int:
        total = sum(n.sent for n in self.networks if n is not network)
        if self.config.receives_own_frames:
            total += network.sent
        return total

    def _settled(self) -> bool:
        return all(n.received >= self._expected(n) for n in self.networks)

    def pump(self) -> int:
        """Deliver every frame waiting at this process's networks, in this thread, until none is left.

        Networks in the order they were created, each one's frames in the
        order they arrived; frames sent by the handlers are delivered in the
        same call.

        Returns
        -------
        int
            Frames delivered.
        """
        delivered = 0
        with self._lock:
            progress = True
            while progress:
                progress = False
                for network in self.networks:
                    while network.bus is not None:
                        msg = network.bus.recv(timeout=0)
                        if msg is None:
                            break
                        network._deliver(msg)
                        delivered += 1
                        progress = True
        return delivered

    def wait_until(self, condition: Callable[[], bool], *, timeout_s: float) -> bool:
        """Deliver frames until ``condition()`` is true; whether it became true.

        Parameters
        ----------
        condition : callable
            ``condition() -> bool``, checked after each delivery round.
        timeout_s : float, keyword-only
            Wall-clock guard, used only where frames come from outside this
            process (not :attr:`synchronous`).  On the virtual bus the answer
            is known after one :meth:`pump`: nothing else can arrive.

        Returns
        -------
        bool
        """
        self.pump()
        if condition():
            return True
        if self.synchronous:
            return False
        deadline = time.monotonic() + float(timeout_s)
        while True:
            with self._lock:
                for network in self.networks:
                    msg = network.bus.recv(timeout=self.POLL_S) if network.bus is not None else None
                    if msg is not None:
                        network._deliver(msg)
            self.pump()
            if condition():
                return True
            if time.monotonic() >= deadline:
                return False

    def settle(self) -> None:
        """Deliver until every frame sent by this process's networks has been handled by all of them.

        Raises
        ------
        LoopError
            Not settled: on the virtual bus at once (a frame was lost: a
            network opened after frames were sent, or a bus closed); on other
            interfaces after :attr:`settle_timeout_s` (wall clock).  The
            message has the counts.
        """
        if self.wait_until(self._settled, timeout_s=self.settle_timeout_s):
            return
        counts = ", ".join(f"{n.name}: sent {n.sent}, received {n.received} of {self._expected(n)}"
                           for n in self.networks)
        within = "" if self.synchronous else f" within settle_timeout_s={self.settle_timeout_s:g} s"
        raise LoopError(f"CAN bus ({self.config.interface}, {self.config.channel}) did not settle{within}: {counts}; "
                        f"every network must exist before the first frame is sent and stay open until the end")

    def statistics(self, *, duration_s: float, since: int = 0) -> CanStatistics:
        """:class:`CanStatistics` of the frames logged from index ``since`` on."""
        with self._lock:
            frames = list(self.frames[since:])
        return CanStatistics.from_frames(frames, duration_s=duration_s, bitrate=self.config.bitrate)

    def close(self) -> None:
        """Disconnect every network (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for network in self.networks:
            try:
                network.disconnect()
            except Exception:  # a network whose bus died still lets the others close
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
