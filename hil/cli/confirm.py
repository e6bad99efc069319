"""``hil run`` without ``--emulate``: what is about to move, and the operator's go-ahead.

The text names the bus, each drive (node ID and the identity it answered with), the torque limits and the
trajectory's reach, so that a wrong node ID, bus or configuration is seen before anything moves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from drivers.identity import DriveIdentity
from hil.config import Config, TrajectoryConfig, TrajectoryKind
from observer.errors import ConfigError

ANSWER = "yes"


def peak(t: TrajectoryConfig) -> float:
    """The largest excursion of a trajectory from zero (rad, or N*m for a load torque)."""
    if t.kind is TrajectoryKind.NONE:
        return abs(t.offset)
    if t.kind is TrajectoryKind.STEPS:
        return max(abs(t.offset + v) for v in t.levels)
    if t.kind is TrajectoryKind.TRAPEZOID:
        return abs(t.offset) + abs(t.distance)
    return abs(t.offset) + sum(abs(a) for a in t.amplitudes)


def reach(t: TrajectoryConfig, unit: str) -> str:
    """A trajectory in words, with its peak."""
    if t.kind is TrajectoryKind.NONE:
        what = "none"
    elif t.kind in (TrajectoryKind.SINE, TrajectoryKind.MULTISINE):
        what = (f"{t.kind.name.lower()} amplitude {' + '.join(f'{a:g}' for a in t.amplitudes)} {unit} at "
                f"{', '.join(f'{f:g}' for f in t.frequencies)} Hz")
    elif t.kind is TrajectoryKind.STEPS:
        what = f"steps {', '.join(f'{v:g}' for v in t.levels)} {unit}"
    else:
        what = f"trapezoid moves of {t.distance:g} {unit} at {t.v_max:g} rad/s"
    p = peak(t)
    degrees = f" = {math.degrees(p):.1f} deg" if unit == "rad" else ""
    return f"{what}, offset {t.offset:g} {unit} (peak {p:g} {unit}{degrees})"


def describe(cfg: Config, identities: Sequence[DriveIdentity]) -> list[str]:
    """The lines shown before the question."""
    b = cfg.bus
    bus = f"{b.interface} {b.channel}" + (f" port {b.port}" if b.interface == "udp_multicast" else "")
    lines = [f"about to move a real rig: bus {bus} at {b.bitrate:.0f} bit/s, loop {cfg.loop.rate:g} Hz for "
             f"{cfg.loop.duration:g} s"]
    for role, drive, ident in (("motor", cfg.drives.motor, identities[0]), ("load", cfg.drives.load, identities[1])):
        lines.append(f"  {role}: {ident.describe()}")
        lines.append(f"         torque limit {drive.torque_limit:g} N*m (rated {drive.rated_torque:g} N*m configured), "
                     f"direction {drive.direction:+d}")
    c = cfg.controller
    lines.append(f"  controller torque limit {c.torque_limit:g} N*m; motor trajectory {reach(c.trajectory, 'rad')}")
    if c.load_torque.kind is not TrajectoryKind.NONE:
        lines.append(f"  load torque {reach(c.load_torque, 'N*m')}")
    lines.append(f"  following-error stop at {cfg.safety.following_error:g} rad")
    return lines


def confirm(lines: Sequence[str], *, assume_yes: bool, interactive: bool, show: Callable[[str], None],
            ask: Callable[[str], str]) -> None:
    """Show ``lines``; unless ``assume_yes``, ask on the terminal. Raises :class:`ConfigError` when not confirmed."""
    for line in lines:
        show(line)
    if assume_yes:
        show("confirmed by --yes")
        return
    if not interactive:
        raise ConfigError("refusing to move a real rig without confirmation: no terminal (give --yes)")
    try:
        answer = ask(f"type {ANSWER!r} to start: ")
    except EOFError:
        answer = ""
    if answer.strip().lower() != ANSWER:
        raise ConfigError("not confirmed: nothing was started")
