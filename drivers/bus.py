"""python-can bus creation from configuration — the one place a ``can.BusABC`` is opened.

``udp_multicast`` is always opened with ``hop_limit=0`` (otherwise its frames leave the machine), as a
:class:`UdpWireBus`: filtered frame by frame, and stamped with the emulated wire's time.
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Sequence

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import unpack_message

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
        Exact 11-bit identifiers to receive; set as kernel filters where the interface supports them
        (``socketcan``), applied to every queued frame on ``udp_multicast`` (:class:`UdpWireBus`).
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
        raise BusError(f"unknown CAN interface {str(cfg.interface)!r} (one of {', '.join(BusInterface)})") from None
    ids = (*can_ids, SYNC_ID) if sync_echo and can_ids else tuple(can_ids)
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids] or None
    kwargs: dict[str, object] = {"interface": cfg.interface, "channel": cfg.channel}
    if sync_echo and interface is not BusInterface.UDP_MULTICAST:  # python-can's udp_multicast refuses it
        kwargs["receive_own_messages"] = True
    udp_port = port if port is not None else cfg.port
    if interface is BusInterface.UDP_MULTICAST and not udp_port:
        raise BusError(f"udp_multicast on {cfg.channel}: no port given (each run needs a port of its own)")
    if interface is BusInterface.SOCKETCAN:
        kwargs["bitrate"] = int(cfg.bitrate)
    try:
        bus: can.BusABC
        if interface is BusInterface.UDP_MULTICAST:
            bus = UdpWireBus(cfg.channel, udp_port, hop_limit=0, can_filters=filters)
        else:
            bus = can.Bus(can_filters=filters, **kwargs)  # type: ignore[arg-type]
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        # the interface as a user types it ('socketcan'), not the enum's repr
        raise BusError(f"cannot open CAN interface {str(interface)!r} channel {cfg.channel!r}: {exc}") from exc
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


class UdpWireBus(UdpMulticastBus):
    r"""python-can's ``udp_multicast`` as an emulated CAN wire: its filters applied to every frame already queued,
    and each frame stamped no later than its sender says it was on the wire.

    **Filters.** python-can filters a ``udp_multicast`` frame in ``BusABC.recv``, after ``_recv_internal`` has read
    it, and with ``timeout=0`` returns None at the first frame the filters refuse — though frames they pass may be
    queued behind it. A master's own RPDOs come back to its socket (the group loops every datagram back), ahead of
    the next SYNC's echo and answers: a master preempted past its window then found a refused RPDO at its one look
    at the queue and took the cycle for a gap, with the echo and both answers, stamped in time, queued behind it.
    Here ``recv(0)`` returns the first queued frame that passes, or None when none is queued; ``recv(t)`` waits at
    most ``t`` in all.

    **Wire time.** A frame's bus timestamp is

    .. math:: t_{bus} = \min(t_{rx},\ t_{wire})\ \text{ for } t_{wire} > 0, \qquad t_{bus} = t_{rx} \text{ otherwise,}

    :math:`t_{rx}` the kernel's receive stamp of the datagram (python-can's own choice, the same for every socket of
    the group), :math:`t_{wire}` the ``Message.timestamp`` its sender packed into it [s, ``time.time()``'s clock]: 0
    for a frame built without one, as the master's are. The emulated drives put there the instant a drive, which is
    hardware, would have had its answer on the wire (``emulator.reply_time`` after the SYNC): an answer this
    machine got round to sending in time keeps the kernel's stamp, one it sent after a stall of the emulator's
    process is stamped when the real one would have been on the bus — as a master that was itself stalled finds a
    drive's answer stamped by the kernel when it came.
    """

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        left = timeout
        while True:
            result = self._multicast.recv(left)
            if not result:
                return None, False
            data, _, stamp = result
            try:
                msg = unpack_message(data, check=True)
            except Exception as exc:  # as python-can's own receive: whatever msgpack or Message raise
                raise can.CanOperationError("could not unpack received message") from exc
            if not 0.0 < msg.timestamp < stamp:
                msg.timestamp = stamp
            # error frames pass whatever the filters, as SocketCAN delivers them (CAN_RAW_ERR_FILTER, not the id's)
            if ((msg.is_error_frame or self._matches_filters(msg))
                    and (self._can_protocol is can.CanProtocol.CAN_FD or not msg.is_fd)):
                return msg, True
            if end is not None:
                left = max(0.0, end - time.monotonic())
