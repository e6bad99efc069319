"""``hil doctor --config FILE [-i -c -b --port] [--scan]``: a read-only check of a rig before its first run.

It opens the bus and, by SDO uploads only (no NMT command, no SYNC, no PDO, no SDO download: it changes nothing),
reads each configured drive and the accelerometer, if there is one (:mod:`drivers.doctor`); prints a table per
node, the bus load of the configured cycle and the plan bring-up would carry out. Exit 0 when bring-up would
succeed, 1 with the list of problems, 2 for bad input. ``--scan`` also lists every node ID 1–127 that answers an SDO
read of 0x1000.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import can

from drivers import doctor
from drivers.budget import budget
from drivers.bus import open_bus
from drivers.monitor import Monitor, Port
from drivers.od import comm_index
from drivers.pdo import label
from drivers.sdo_client import SdoClient
from drivers.sensor_codec import SENSOR_TPDO1_FORMAT
from drivers.units import seconds_to_ns
from hil.cli.busopts import add_bus_options, bus_from_args
from hil.cli.commands import help_of
from hil.cli.exitcodes import FAULT, OK
from hil.config import Config, load_config
from observer.errors import ConfigError

WIDTH = 24  # of the label column


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help=help_of("doctor"))
    p.add_argument("--config", required=True, type=Path, help="YAML configuration")
    add_bus_options(p)
    p.add_argument("--scan", action="store_true", help="also list every node ID 1-127 answering an SDO read of 0x1000")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = bus_from_args(load_config(args.config), args)
    b = cfg.bus
    if b.interface == "udp_multicast" and not b.port:
        raise ConfigError("--port: udp_multicast needs the port the rig (sim-plant) is on (bus.port is 0)")
    sensor_tpdos = (SENSOR_TPDO1_FORMAT.size,) if cfg.sensors.accelerometer is not None else ()
    load = budget(cfg.loop.rate, b.bitrate, cfg.drives.pdo, sensor_tpdos)  # before any bus I/O: bad input
    bus = open_bus(b, b.port if b.interface == "udp_multicast" else None)
    try:
        reports, found = _inspect(cfg, bus, args.scan)
    finally:
        bus.shutdown()
    print(f"bus {b.interface} {b.channel}" + (f" port {b.port}" if b.interface == "udp_multicast" else "")
          + f" at {b.bitrate:.0f} bit/s")
    if found is not None:
        print(f"nodes answering an SDO read of 0x1000: {', '.join(map(str, found)) or 'none'}")
    for r in reports:
        _print_node(r)
    print(f"bus load of the configured cycle: {load.describe()}")
    problems = [p for r in reports for p in r.problems]
    if load.load > 1.0:
        problems.append(f"bus budget exceeded: {load.describe()}")
    warnings = [w for r in reports for w in r.warnings]
    for w in warnings:
        print(f"warning: {w}")
    if problems:
        print(f"bring-up would fail ({len(problems)} problem{'s' if len(problems) > 1 else ''}):")
        for p in problems:
            print(f"  - {p}")
        return FAULT
    print("bring-up would succeed")
    return OK


def _inspect(cfg: Config, bus: can.BusABC, scan: bool) -> tuple[list[doctor.NodeReport], list[int] | None]:
    d, acc = cfg.drives, cfg.sensors.accelerometer
    port = Port(bus, time.monotonic_ns, None)
    nodes = (d.motor.node_id, d.load.node_id, *(() if acc is None else (acc.node_id,)))
    monitor = Monitor(nodes, seconds_to_ns(d.heartbeat_timeout))
    found = doctor.scan(port, monitor.dispatch) if scan else None
    reports = []
    for role, drive in (("motor", d.motor), ("load", d.load)):
        sdo = SdoClient(port, drive.node_id, d.sdo_timeout, monitor.dispatch)
        reports.append(doctor.inspect(sdo, monitor, drive, role, d, cfg.encoder.resolution, cfg.loop.rate))
    if acc is not None:
        reports.append(doctor.inspect_sensor(SdoClient(port, acc.node_id, d.sdo_timeout, monitor.dispatch), monitor,
                                             acc, d))
    doctor.listen(port, monitor, reports)
    for r in reports:
        if r.answered:
            r.plan.insert(0, "would send NMT enter pre-operational" if monitor.watch[r.node].heard else
                          "would send NMT reset communication (no boot-up or heartbeat heard), then pre-operational")
            r.plan.append("would send NMT start" if r.role == "accelerometer" else
                          "would send NMT start, then shutdown -> switch on -> enable operation by SDO"
                          + (" (after a fault reset)" if r.in_fault else ""))
    return reports, found


def _row(name: str, value: str) -> None:
    print(f"  {name:<{WIDTH}} {value}")


def _print_node(r: doctor.NodeReport) -> None:
    print(f"{'sensor' if r.role == 'accelerometer' else 'drive'} {r.role}, node {r.node}")
    if not r.answered:
        _row("SDO", "no answer")
        return
    _row("NMT state", r.nmt.name if r.nmt is not None else "unknown (no heartbeat heard)")
    ident = r.identity
    if ident is not None:
        for name, value in (("device type (0x1000)", ident.device_type), ("vendor id (0x1018:1)", ident.vendor_id),
                            ("product code (0x1018:2)", ident.product_code), ("revision (0x1018:3)", ident.revision),
                            ("serial (0x1018:4)", ident.serial)):
            _row(name, "absent" if value is None else f"0x{value:08X}")
        for name, text in (("name (0x1008)", ident.name), ("hardware (0x1009)", ident.hardware),
                           ("software (0x100A)", ident.software)):
            _row(name, "absent" if text is None else f'"{text}"')
    for name, shown in r.values.items():
        _row(name, shown)
    for key, state in r.pdos.items():
        _row(f"{label(key)} (0x{comm_index(*key):04X})", "absent" if state is None else state.describe())
    for line in r.plan:
        print(f"  {line}")
