"""python-can bus creation from configuration — the one place a ``can.BusABC`` is opened.

``udp_multicast`` is always opened with ``hop_limit=0``: otherwise its frames leave the machine.
"""

from __future__ import annotations

import socket
import sys
from collections.abc import Sequence

import can

from drivers.codec import FunctionCode
from drivers.errors import BusError
from drivers.settings import BusConfig, BusInterface

SYNC_ID = int(FunctionCode.SYNC)
# udp_multicast: the receive buffer, so that a process the host stalls for a while loses no frame. At 1 kHz a
# socket of the group gets ~6 datagrams a millisecond, each ~1 KiB of buffer: the kernel's default (208 KiB) drops
# them after ~35 ms (seen as an emulator that missed 37 ms of SYNCs). The kernel caps it at net.core.rmem_max, except
# for a process with CAP_NET_ADMIN (SO_RCVBUFFORCE).
UDP_RECEIVE_BUFFER = 4 * 1024 * 1024  # bytes
# Linux's value where Python does not name it (no such option elsewhere)
_SO_RCVBUFFORCE: int | None = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)


def open_bus(cfg: BusConfig, port: int | None = None, can_ids: Sequence[int] = (), sync_echo: bool = False) -> can.BusABC:
    """Open the configured bus.

    Parameters
    ----------
    cfg : BusConfig
        Interface, channel, bitrate.
    port : int, optional
        UDP port for ``udp_multicast`` (overrides ``cfg.port``; one per run so parallel runs cannot hear each other).
    can_ids : sequence of int
        Exact 11-bit identifiers to receive; set as kernel filters where the interface supports them.
    sync_echo : bool
        Also receive the echo of this bus's own SYNC frames, stamped with their time on the wire (``virtual`` and
        ``socketcan``: own messages received, SYNC added to the filters; ``udp_multicast`` loops every datagram
        back to the group's local sockets anyway, with one kernel stamp for all of them).

    Raises
    ------
    BusError
        The interface or channel cannot be opened (e.g. no SocketCAN in this kernel), naming both.
    """
    try:  # a plain "udp_multicast" must get hop_limit=0 as surely as the enum member does
        interface = BusInterface(cfg.interface)
    except ValueError:
        raise BusError(f"unknown CAN interface {cfg.interface!r} (one of {', '.join(BusInterface)})") from None
    ids = (*can_ids, SYNC_ID) if sync_echo and can_ids else tuple(can_ids)
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids] or None
    kwargs: dict[str, object] = {"interface": cfg.interface, "channel": cfg.channel}
    if sync_echo and interface is not BusInterface.UDP_MULTICAST:  # python-can's udp_multicast refuses it
        kwargs["receive_own_messages"] = True
    if interface is BusInterface.UDP_MULTICAST:
        kwargs["port"] = port if port is not None else cfg.port
        kwargs["hop_limit"] = 0
        if not kwargs["port"]:
            raise BusError(f"udp_multicast on {cfg.channel}: no port given (each run needs a port of its own)")
    elif interface is BusInterface.SOCKETCAN:
        kwargs["bitrate"] = int(cfg.bitrate)
    try:
        bus = can.Bus(can_filters=filters, **kwargs)  # type: ignore[arg-type]
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        raise BusError(f"cannot open CAN interface {cfg.interface!r} channel {cfg.channel!r}: {exc}") from exc
    if interface is BusInterface.UDP_MULTICAST:
        # the bus's own socket, through a duplicate of its descriptor (python-can has no option for it)
        with socket.socket(fileno=socket.dup(bus.fileno())) as sock:
            _size_receive_buffer(sock)
    return bus


def _size_receive_buffer(sock: socket.socket) -> None:
    """:data:`UDP_RECEIVE_BUFFER` for ``sock``: forced past net.core.rmem_max where permitted, else as far as it."""
    if _SO_RCVBUFFORCE is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, UDP_RECEIVE_BUFFER)
            return
        except OSError:  # no CAP_NET_ADMIN
            pass
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
