"""A tiny scripted CANopen master for the emulator tests: one process, python-can ``virtual``, explicit time."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from pathlib import Path

import can

from drivers import codec
from drivers.codec import Frame, NmtCommand
from drivers.od import DriveProfile
from hil.config import Config, EmulatorMode, load_config
from hil.config.faults import FaultSpec, parse_fault
from sim_plant.emulator import Emulator

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
_channels = itertools.count()


def paper_config(watchdog_cycles: int | None = None, faults: Sequence[str] = ()) -> Config:
    cfg = load_config(PAPER)
    drives = cfg.drives if watchdog_cycles is None else dataclasses.replace(cfg.drives,
                                                                            watchdog_cycles=watchdog_cycles)
    return dataclasses.replace(cfg, drives=drives,
                               emulator=dataclasses.replace(cfg.emulator, faults=tuple(parse_fault(f) for f in faults)))


class Rig:
    """Master bus + emulator on one virtual channel; every frame is handled synchronously at time ``now``."""

    def __init__(self, cfg: Config | None = None, faults: Sequence[str] = (), truth_log: Path | None = None,
                 mode: EmulatorMode | None = None, profile: DriveProfile | None = None) -> None:
        channel = f"rig-{next(_channels)}"
        self.master = can.Bus(interface="virtual", channel=channel)
        self.emu_bus = can.Bus(interface="virtual", channel=channel)
        specs: tuple[FaultSpec, ...] = tuple(parse_fault(f) for f in faults)
        # clock offset 0: the truth log's log_time is the synthetic time ``now`` of each SYNC (deterministic)
        self.emu = Emulator(cfg or paper_config(), self.emu_bus, mode=mode, truth_log=truth_log, faults=specs,
                            profile=profile, clock_offset_ns=0)
        self.now = 0
        self.other: list[Frame] = []

    def close(self) -> None:
        self.emu.close()
        self.master.shutdown()
        self.emu_bus.shutdown()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def received(self) -> list[Frame]:
        out = []
        while (m := self.master.recv(0)) is not None:
            out.append(Frame(m.arbitration_id, bytes(m.data)))
        return out

    def start(self) -> list[Frame]:
        self.emu.start(self.now)
        return self.received()

    def send(self, *frames: Frame) -> list[Frame]:
        """Send frames, let the emulator handle them, return what it answered."""
        for f in frames:
            self.master.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        while (m := self.emu_bus.recv(0)) is not None:
            self.emu.handle(m, self.now)
        return self.received()

    def advance(self, ns: int) -> list[Frame]:
        """Move the clock and let the emulator send what is due (heartbeats, delayed TPDOs)."""
        self.now += ns
        self.emu.flush(self.now)
        return self.received()

    def sync(self) -> list[Frame]:
        return self.send(codec.make_sync())

    def nmt(self, command: NmtCommand, node: int = 0) -> list[Frame]:
        return self.send(codec.make_nmt(command, node))

    def _sdo(self, node: int, frame: Frame) -> Frame:
        frames = self.send(frame)
        (reply,) = [f for f in frames if f.arbitration_id == 0x580 + node]
        self.other = [f for f in frames if f is not reply]
        return reply

    def write(self, node: int, index: int, sub: int, data: bytes) -> Frame:
        """SDO download; returns the server's reply (other frames it caused are in ``self.other``)."""
        return self._sdo(node, codec.make_sdo_download(node, index, sub, data))

    def read(self, node: int, index: int, sub: int = 0) -> Frame:
        return self._sdo(node, codec.make_sdo_upload_request(node, index, sub))

    def statusword(self, node: int) -> int:
        return int.from_bytes(self.read(node, 0x6041).data[4:6], "little")

    def enable_cst(self, nodes: Sequence[int] = (1, 2)) -> None:
        """Pre-op → CST mode by SDO → operational → enabled by RPDOs (applied on the SYNCs)."""
        for n in nodes:
            assert self.write(n, 0x6060, 0, b"\x0a").data[0] == 0x60
        self.nmt(NmtCommand.START)
        for cw in (0x06, 0x07, 0x0F):
            self.send(*(codec.make_rpdo1(n, cw, 0) for n in nodes))
            self.sync()
        for n in nodes:
            assert self.statusword(n) == 0x0237


def tpdos(frames: Sequence[Frame], node: int) -> list[codec.Tpdo1]:
    return [codec.parse_tpdo1(f.data) for f in frames if f.arbitration_id == 0x180 + node]
