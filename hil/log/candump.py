"""Raw frames of a run in the candump log format (``(ts) can0 181#...``), for can-utils and other CAN tools.

Written from the run log's ``/can/frames`` after the run, with python-can's own writer, so nothing touches the
control loop. Received frames carry the bus timestamp, sent frames the master's clock mapped onto the same epoch.
"""

from __future__ import annotations

import os
from pathlib import Path

import can

from hil.log.errors import LogError
from hil.log.read import RunLogReader


def export_candump(log: Path, out: Path, channel: str = "can0") -> int:
    """Write every frame of ``log`` to ``out`` (candump ``-l`` format); returns the number of frames.

    The epoch: for received frames the interface's timestamp; sent frames get the monotonic send time shifted by
    the offset seen on the first received frame (one clock for the whole trace, in send/receive order).
    """
    rows = RunLogReader(log).frames()
    tmp = out.with_name(out.name + ".part")
    n = 0
    offset: float | None = None
    pending: list[tuple[float, can.Message]] = []
    try:
        with can.CanutilsLogWriter(tmp, channel=channel) as writer:
            for r in rows:
                t_mono = r.t_ns * 1e-9
                if r.rx and offset is None:
                    offset = r.bus_timestamp - t_mono
                    for t, m in pending:  # frames sent before the first reception
                        m.timestamp = t + offset
                        writer.on_message_received(m)
                    pending.clear()
                msg = can.Message(arbitration_id=r.id, data=r.data, dlc=r.dlc, is_extended_id=False,
                                  is_rx=r.rx, channel=channel)
                if r.rx:
                    msg.timestamp = r.bus_timestamp
                elif offset is None:
                    pending.append((t_mono, msg))
                    n += 1
                    continue
                else:
                    msg.timestamp = t_mono + offset
                writer.on_message_received(msg)
                n += 1
            for t, m in pending:
                m.timestamp = t
                writer.on_message_received(m)
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise LogError(f"{out}: cannot write the candump trace: {exc.strerror or exc}") from None
    return n
