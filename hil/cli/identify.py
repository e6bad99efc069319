"""``hil identify``: run the identification experiments on the rig (or the emulated rig), fit the plant, and write
``identified.yaml``, ``report.md`` and ``report.json`` into ``--out``.

Experiments, in order: ``friction`` (constant-velocity plateaus), ``frf`` (a multisine torque), ``validation`` (a
record no fit uses). ``--experiment fit`` runs none and fits the logs of ``--from`` (default: those in ``--out``).
Each experiment is a session of ``hil run``'s own, logged to ``--out/<experiment>.mcap``; a real rig moves only
after the same confirmation as ``hil run``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivers.bus import open_bus
from drivers.master import Master, master_can_ids
from drivers.settings import BusInterface
from hil.cli.busopts import add_bus_options, bus_from_args
from hil.cli.commands import help_of
from hil.cli.confirm import confirm
from hil.cli.exitcodes import EXIT_CODES
from hil.config import Config, differing_keys, emulated_plant, load_config
from hil.identify.design import ExperimentKind, design
from hil.identify.record import read_records
from hil.identify.runner import Outcome, rig_seconds, run_experiments
from hil.run.loop import StopReason
from hil.run.signals import SignalGuard
from observer.errors import ConfigError, ObserverDesignError

CHOICES = ("friction", "frf", "validation", "fit", "all")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help=help_of("identify"),
                       description=__doc__)
    p.add_argument("--config", required=True, type=Path, help="YAML configuration (its plant: is the starting guess)")
    p.add_argument("--emulate", action="store_true", help="identify the emulated rig (emulator.plant: its plant)")
    p.add_argument("--experiment", choices=CHOICES, default="all",
                   help="one experiment, fit (the logs of --from), or all (default): the three, then the fit")
    p.add_argument("--from", dest="logs", nargs="+", type=Path, metavar="LOG.mcap",
                   help="fit these experiment logs instead of running experiments")
    p.add_argument("--out", required=True, type=Path, help="output directory (logs, identified.yaml, reports)")
    add_bus_options(p)
    p.add_argument("-y", "--yes", action="store_true", help="without --emulate: start without asking")
    p.set_defaults(func=run)


def _kinds(choice: str) -> tuple[ExperimentKind, ...]:
    if choice == "all":
        return tuple(ExperimentKind)
    if choice == "fit":
        return ()
    return (ExperimentKind[choice.upper()],)


def _say(line: str) -> None:
    print(f"hil identify: {line}", file=sys.stderr, flush=True)


def describe(cfg: Config, kinds: tuple[ExperimentKind, ...]) -> list[str]:
    """What the experiments will do to the rig, before the question."""
    i = cfg.identify
    lines = [f"about to identify a real rig: {', '.join(k.label for k in kinds)}, {rig_seconds(cfg, kinds):.0f} s "
             f"of motion at {cfg.loop.rate:g} Hz on {cfg.bus.interface} {cfg.bus.channel}",
             f"  the motor stays within {i.window:g} rad of where it starts; torque limit {i.torque_limit:g} N*m "
             "(a demand that reaches it stops the experiment safely)"]
    if ExperimentKind.FRICTION in kinds:
        lines.append(f"  friction: plateaus at {i.friction.speed_min:g} to {i.friction.speed_max:g} rad/s both ways")
    if ExperimentKind.FRF in kinds:
        lines.append(f"  frf: a {i.frf.amplitude:g} N*m RMS multisine, {i.frf.band_low:g}-{i.frf.band_high:g} Hz, "
                     f"on legs at ±{i.frf.drift:g} rad/s")
    if ExperimentKind.VALIDATION in kinds:
        lines.append(f"  validation: sines of up to {i.validation.amplitude:g} rad for {i.validation.duration:g} s")
    lines.append(f"  following-error stop at {cfg.safety.following_error:g} rad")
    return lines


def run(args: argparse.Namespace) -> int:
    cfg = bus_from_args(load_config(args.config), args)
    kinds = () if args.logs else _kinds(args.experiment)
    if args.logs and args.experiment not in ("fit", "all"):
        raise ConfigError(f"--from: fits logs, not with --experiment {args.experiment}")
    if args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out: {args.out} is not a directory")
    for k in kinds:  # a design that cannot run (window, band) is refused before anything moves
        design(cfg, k)
    if kinds and not args.emulate:
        _check_real(cfg, args)
    args.out.mkdir(parents=True, exist_ok=True)
    yaml_text = args.config.read_text(encoding="utf-8")
    if kinds:
        if args.emulate:
            differ = differing_keys(cfg.plant, emulated_plant(cfg))
            _say("the emulated rig's plant differs from plant: in " + (", ".join(differ) if differ else "no key")
                 + " (emulator.plant)")
        outcomes = _experiments(cfg, kinds, args, yaml_text)
        for o in outcomes:
            _say(f"{o.kind.label}: {o.result.reason.name.lower()}, {o.result.stats.cycles} cycles, log {o.log}")
        last = outcomes[-1]
        if last.result.reason is not StopReason.COMPLETED or last.result.log_error:
            _say(f"safe stop: {last.result.reason.name}: {last.result.message or last.result.log_error}; "
                 f"the log is kept ({last.log})")
            return EXIT_CODES.get(last.result.reason, 1) or 1
        if args.experiment not in ("all", "fit"):
            return 0
    logs = args.logs or sorted(p for p in (args.out / f"{k.label}.mcap" for k in ExperimentKind) if p.exists())
    if not logs:
        raise ConfigError(f"--experiment fit: no experiment log in {args.out} (and no --from)")
    return _fit(cfg, logs, args)


def _check_real(cfg: Config, args: argparse.Namespace) -> None:
    b = cfg.bus
    if b.interface is BusInterface.VIRTUAL or (b.interface is BusInterface.UDP_MULTICAST and not b.port):
        raise ConfigError("bus: the emulator's private bus, and nothing else is on it: did you mean --emulate? "
                          "(or give --port of a running sim-plant)")
    if not args.yes and not sys.stdin.isatty():
        raise ConfigError("refusing to move a real rig without confirmation: no terminal (give --yes)")


def _experiments(cfg: Config, kinds: tuple[ExperimentKind, ...], args: argparse.Namespace,
                 yaml_text: str) -> list[Outcome]:
    if args.emulate:
        return run_experiments(cfg, kinds, args.out, yaml_text, announce=_say)
    ids = master_can_ids(cfg.drives, cfg.sensors.accelerometer)
    bus = open_bus(cfg.bus, cfg.bus.port if cfg.bus.interface is BusInterface.UDP_MULTICAST else None, ids,
                   sync_echo=True)
    try:
        with SignalGuard() as guard:
            guard.raising = True
            try:
                identities = Master(bus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, cfg.loop.tpdo_deadline,
                                    lockstep=False).prepare()
                confirm([*describe(cfg, kinds), *(f"  {i.describe()}" for i in identities)], assume_yes=args.yes,
                        interactive=sys.stdin.isatty(), show=lambda line: print(line, file=sys.stderr, flush=True),
                        ask=input)
            finally:
                guard.raising = False
            return run_experiments(cfg, kinds, args.out, yaml_text, bus=bus, guard=guard, announce=_say)
    finally:
        bus.shutdown()


def _fit(cfg: Config, logs: list[Path], args: argparse.Namespace) -> int:
    from hil.identify import report
    from hil.identify.pipeline import FitError, identify
    from observer.design import DesignMethod
    from observer.design import design as design_gain

    records = read_records(list(logs), cfg)
    _say(f"fitting {', '.join(str(p) for p in logs)}")
    try:
        res = identify(cfg, records)
    except FitError as exc:
        _say(str(exc))
        (args.out / "identified.yaml").unlink(missing_ok=True)  # an earlier run's is not this one's answer
        return 1
    extra: dict[str, object] = {"config": str(args.config), "logs": [str(p) for p in logs],
                                "rig_seconds": {r.kind.label: r.theta_m.shape[0] * r.dt for r in records.values()}}
    try:
        d = design_gain(res.identified, DesignMethod.STRUCTURED, epsilon=cfg.observer.epsilon, rate=cfg.loop.rate)
        extra["design"] = {"certified": d.certificate.certified, "gain": list(d.gain), "margin": d.certificate.margin}
    except ObserverDesignError as exc:
        extra["design"] = {"certified": False, "reason": str(exc)}
    paths = report.write(res, args.out, str(args.config), [str(p) for p in logs], extra)
    for key, e in res.written.items():
        print(f"{key:8s} {e.value:<12.6g} ±{100 * e.relative:.2g} % (95 %)")
    for key, why in res.kept.items():
        print(f"{key:8s} kept at the configured {getattr(cfg.plant, key):.6g}: {why}")
    if res.validation is not None:
        print(f"validation fit: motor {res.validation.fit_motor:.2f} %, load {res.validation.fit_load:.2f} % "
              f"(configured plant: {res.validation.prior_fit_motor:.2f} %, {res.validation.prior_fit_load:.2f} %; "
              f"{1e3 * res.validation.horizon:.0f} ms segments)")
    dd = extra["design"]
    assert isinstance(dd, dict)
    print("design (structured): " + (f"certified, L = {', '.join(f'{g:.5g}' for g in dd['gain'])}" if dd["certified"]
                                     else f"not certified: {dd.get('reason', '')}"))
    print(f"fit: {res.cpu_s:.1f} s CPU")
    for p in paths:
        print(f"wrote {p}")
    return 0


__all__ = ["add_parser", "run"]
