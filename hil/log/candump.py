"""Raw frames of a run in the candump log format (``(ts) can0 181#...``), for can-utils, cantools and SavvyCAN.

Written from the run log's ``/can/frames`` after the run, so nothing touches the control loop. One clock: every
frame, sent or received, is stamped with the run's epoch time of the moment the master sent or received it
(``t_ns + clock_offset_ns``, the ``log_time`` of its /can/frames message), so the trace lines up with the run log
and the truth log, and it is written in that order: time never steps back (canplayer, SavvyCAN). The interface's
own receive timestamps stay in /can/frames as ``bus_timestamp``. Timestamps are written from integer ns
(truncated to µs, as candump does), not through a float: at epoch magnitude a double is only good to 0.24 µs.

The channel is the bus's real channel name when it is one a candump line can carry (``can0``, ``vcan0``), else
``emulated`` (a run on the emulated rig's multicast bus).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from hil.log.errors import LogError
from hil.log.parts import open_run
from hil.log.read import FrameRow
from hil.log.schemas import META_LOG

EMULATED = "emulated"
CAN_ERR_FLAG = 0x20000000  # linux/can.h: the identifier of an error frame carries this flag
_INTERFACE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,14}")  # what can-utils and cantools read as an interface name


def channel_name(interface: str, channel: str) -> str:
    """The candump channel of a bus: SocketCAN's own interface name, else ``emulated``."""
    return channel if interface == "socketcan" and _INTERFACE.fullmatch(channel) else EMULATED


def candump_line(epoch_ns: int, channel: str, f: FrameRow) -> str:
    """One ``candump -l`` line (with python-can's trailing R/T for the direction, which candump readers skip)."""
    if f.is_error:
        ident = f"{CAN_ERR_FLAG | f.id:08X}"
    elif f.is_extended:
        ident = f"{f.id:08X}"
    else:
        ident = f"{f.id:03X}"
    return f"({epoch_ns // 1_000_000_000}.{epoch_ns % 1_000_000_000 // 1000:06d}) {channel} {ident}#{f.data.hex().upper()}" \
           f" {'R' if f.rx else 'T'}\n"


def export_candump(log: Path, out: Path, channel: str | None = None) -> int:
    """Write every frame of ``log`` to ``out`` (candump ``-l`` format) in time order; returns the number of frames.

    ``channel`` defaults to the log's (the ``can_channel`` of its ``log`` metadata, format 3), else ``emulated``.
    A log of format 1 or 2 has no clock offset: it is taken from the first received frame (bus timestamp minus
    receive time), and the whole trace is stamped with it, in the same order.
    """
    reader = open_run(log)  # every part of a split run
    meta = reader.metadata().get(META_LOG, {})
    channel = channel or meta.get("can_channel") or EMULATED
    frames = sorted(reader.frames(), key=lambda r: r.t_ns)  # already in order; sorted() makes it a guarantee
    offset = reader.clock_offset_ns()
    if offset is None:
        first = next((r for r in frames if r.rx and r.bus_timestamp > 0.0), None)
        offset = 0 if first is None else round(first.bus_timestamp * 1e9) - first.t_ns
    tmp = out.with_name(out.name + ".part")
    try:
        with open(tmp, "w", encoding="ascii") as fh:
            for r in frames:
                fh.write(candump_line(r.t_ns + offset, channel, r))
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise LogError(f"{out}: cannot write the candump trace: {exc.strerror or exc}") from None
    return len(frames)
