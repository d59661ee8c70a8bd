"""The CAN traffic of a closed-loop case as a Vector ASC log (python-can's :class:`can.ASCWriter`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import can

from .recording_format import SIMULATION_EPOCH, temporary_path

__all__ = ["write_can_asc"]


class _AscWriter:
    """python-can's ASCWriter with simulation-time stamps and no wall-clock date (see :func:`write_can_asc`)."""

    @staticmethod
    def make(path: Path) -> can.ASCWriter:
        class SimulationTimeASCWriter(can.ASCWriter):
            def _format_header_datetime(self, dt):  # the date lines: the simulation epoch, never the wall clock
                return SIMULATION_EPOCH

            def log_event(self, message: Any, timestamp: float | None = None) -> None:
                if not self.header_written:  # the measurement starts at simulation time 0, not at the first frame
                    self.file.write(f"Begin Triggerblock {SIMULATION_EPOCH}\n")
                    self.header_written = True
                    self.started = self.last_timestamp = 0.0
                    super().log_event("Start of measurement", 0.0)
                super().log_event(message, timestamp)

        return SimulationTimeASCWriter(path, channel=1)


def write_can_asc(path: str | Path, frames: Sequence[Any]) -> Path:
    """Write CAN frames as a Vector ASC log with python-can (:class:`can.ASCWriter`).

    Parameters
    ----------
    path : path-like
    frames : sequence of railcert.harness.loop.canbus.CanFrame
        In bus order.

    Returns
    -------
    Path

    Notes
    -----
    Timestamps are simulation time in seconds (microsecond resolution, the
    ASC format's), from the simulation's t = 0 (``can.LogReader`` reads them
    back unchanged with its default relative timestamps).  The ``date`` and
    ``Begin Triggerblock`` lines name the simulation epoch
    (:data:`SIMULATION_EPOCH`), not the wall clock, so the file is a function
    of the frames.  All frames are on channel 1 as received (``Rx``); the
    sending node is only in the MCAP ``/can`` topic.
    """
    path = Path(path)
    tmp = temporary_path(path)
    writer = _AscWriter.make(tmp)
    try:
        for frame in frames:
            writer.on_message_received(can.Message(timestamp=float(frame.time_s), arbitration_id=int(frame.cob_id),
                                                   is_extended_id=int(frame.cob_id) > 0x7FF, data=bytes(frame.data),
                                                   is_rx=True))
    finally:
        writer.stop()
    os.replace(tmp, path)
    return path


