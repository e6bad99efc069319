"""Topics, event kinds, JSON Schemas and metadata records of the run log, shared by its writer (``hil.log.runlog``) and reader.

Every message is a flat JSON object of numbers (plus a few strings/booleans) so that Foxglove plots each
numeric field directly. Non-finite floats are written as ``null`` (JSON has no NaN), hence the
``["number", "null"]`` types; the reader turns ``null`` back into NaN.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import os
import platform
import socket
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from drivers.dbc import FrameSpec
from hil.log.dist import DISTRIBUTION, dist_version

if TYPE_CHECKING:  # the writer processes import this module: not hil.config (numba, through its sensors), 0.3 s
    from hil.config import Config

TOPIC_CYCLE = "/hil/cycle"
TOPIC_FRAMES = "/can/frames"
TOPIC_EVENTS = "/hil/events"
TOPICS = (TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_EVENTS)
TOPIC_DECODED = "/can/decoded/"  # + the frame's DBC name (drivers.dbc): its signals in SI units (format 3)

# Metadata record names written by the log itself (the caller adds its own, e.g. "config", "observer").
META_LOG = "log"
META_VERSIONS = "versions"
META_HOST = "host"
META_SUMMARY = "summary"


class EventKind(enum.IntEnum):
    """What a ``/hil/events`` message reports; its ``kind`` field is this name (format 1 and 2: also ``code``)."""

    START = 0
    STOP = 1
    STATE = 2  # a drive or loop state transition
    FAULT = 3  # drive fault, EMCY, following error, frames ignored …
    OVERRUN = 4  # a cycle missed its deadline
    SAFE_STOP = 5
    DROPPED = 6  # the log queue was full; the message says how many were dropped so far
    INFO = 7
    SUMMARY = 8  # the last event, written at close: the message counts
    WARNING = 9  # something the run works around (e.g. an optional object a drive lacks)
    HELD_OVER = 10  # a TPDO missing in its window, replaced by the last one (format 3; before: FAULT)


class LogLevel(enum.IntEnum):
    """``foxglove.Log`` levels, as Foxglove numbers them."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


EVENT_LEVEL = {
    EventKind.START: LogLevel.INFO, EventKind.STOP: LogLevel.INFO, EventKind.STATE: LogLevel.INFO,
    EventKind.INFO: LogLevel.INFO, EventKind.SUMMARY: LogLevel.INFO,
    EventKind.OVERRUN: LogLevel.WARNING, EventKind.HELD_OVER: LogLevel.WARNING, EventKind.DROPPED: LogLevel.WARNING,
    EventKind.WARNING: LogLevel.WARNING,
    EventKind.FAULT: LogLevel.ERROR, EventKind.SAFE_STOP: LogLevel.ERROR,
}


# The fixed part of a /hil/cycle record, in order; the observer fields follow, then late_us, compute_us,
# then any extra fields given at open.
CYCLE_HEAD = ("cycle", "t", "counts_m", "counts_l", "theta_m", "theta_l", "acc_l", "reference", "tau_cmd",
              "tau_actual")
CYCLE_TAIL = ("late_us", "compute_us")
OBSERVER_SUFFIXES = ("theta_l", "omega_l", "theta_m", "omega_m")
ERR_SUFFIX = "err"  # /hil/cycle <observer>_err = <observer>_theta_l − theta_l, added by the writer (format 3)
INTEGER_FIELDS = frozenset({"cycle", "counts_m", "counts_l", "counts_a", "t_ns", "gap"})

T_NS = ("monotonic clock [ns] (the loop's); log_time = t_ns + clock_offset_ns of the 'log' metadata record, "
        "ns since the Unix epoch")
_DESCRIPTIONS = {
    "cycle": "cycle index k (= the SYNC index)", "t": "time since the run's start, k/rate [s]",
    "t_ns": f"SYNC of the cycle on the {T_NS}",
    "counts_m": "motor encoder, unwrapped [counts]", "counts_l": "load encoder, unwrapped [counts]",
    "theta_m": "motor position [rad]", "theta_l": "load encoder position [rad]",
    "acc_l": "link acceleration y2 the observers take: the load encoder's, or the accelerometer's measurement "
             "[rad/s^2]",
    "acc_l_encoder": "the load encoder's second difference, beside an accelerometer's acc_l [rad/s^2]",
    "counts_a": "accelerometer process value [counts of its scale]",
    "reference": "motor position reference [rad]",
    "tau_cmd": "commanded motor torque, as sent [N m]", "tau_actual": "motor torque actual [N m]",
    "late_us": "wake lateness after the deadline [us]", "compute_us": "compute time of the cycle [us]",
    "sync_wire": "the SYNC's wire time: bus timestamp of its echo [s, the bus clock; null without an echo]",
    "wire_late_us": "the SYNC's wire time after the cycle's deadline (lockstep: after the wake-up) [us]",
    "h": "interval from the previous cycle's sample instant, the step of the estimation [s]",
    "gap": "samples this cycle lacks (TPDO missing or late): 1 motor, 2 load, 3 both",
}
_ESTIMATES = {"theta_l": "link angle [rad]", "omega_l": "link speed [rad/s]", "theta_m": "motor angle [rad]",
              "omega_m": "motor speed [rad/s]"}


def cycle_fields(observers: Sequence[str], extra: Sequence[str] = ()) -> tuple[str, ...]:
    """Field names of a /hil/cycle record, in the order :meth:`RunLog.cycle` takes its values.

    ``CYCLE_HEAD`` + ``<obs>_theta_l, <obs>_omega_l, <obs>_theta_m, <obs>_omega_m`` for each observer +
    ``CYCLE_TAIL`` + ``extra``. Raises ValueError for a duplicate or non-identifier name.
    """
    names = [*CYCLE_HEAD]
    for obs in observers:
        names.extend(f"{obs}_{s}" for s in OBSERVER_SUFFIXES)
    names.extend(CYCLE_TAIL)
    names.extend(extra)
    every = [*names, *err_fields(observers)]  # the writer adds these to each message: no extra field may take them
    for n in every:
        if not n.isidentifier():
            raise ValueError(f"cycle field {n!r} is not an identifier")
    if len(set(every)) != len(every):
        dup = sorted({n for n in every if every.count(n) > 1})
        raise ValueError(f"cycle fields repeat: {', '.join(dup)}")
    return tuple(names)


def err_fields(observers: Sequence[str]) -> tuple[str, ...]:
    """``<obs>_err`` for each observer: estimate − load encoder [rad] on /hil/cycle, − true θl in the truth log."""
    return tuple(f"{obs}_{ERR_SUFFIX}" for obs in observers)


def field_schema(name: str, observers: Sequence[str] = ()) -> dict[str, object]:
    """JSON Schema of one numeric /hil/cycle field (integer, or number-or-null), with its description."""
    prop: dict[str, object] = {"type": "integer" if name in INTEGER_FIELDS else ["number", "null"]}
    if name in _DESCRIPTIONS:
        prop["description"] = _DESCRIPTIONS[name]
    for obs in observers:
        if name == f"{obs}_{ERR_SUFFIX}":
            prop["description"] = f"observer {obs}: estimate - load encoder, {obs}_theta_l - theta_l [rad]"
        for sfx, what in _ESTIMATES.items():
            if name == f"{obs}_{sfx}":
                prop["description"] = f"observer {obs}: estimated {what}"
    return prop


def object_schema(title: str, props: dict[str, dict[str, object]], description: str = "",
                  required: Sequence[str] | None = None) -> bytes:
    """A closed JSON Schema (draft 2020-12) of an object with these properties (default: all required)."""
    doc: dict[str, object] = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title}
    if description:
        doc["description"] = description
    doc.update({"type": "object", "properties": props, "required": list(props if required is None else required),
                "additionalProperties": False})
    return json.dumps(doc, separators=(",", ":")).encode()


def cycle_schema(fields: Sequence[str], observers: Sequence[str] = ()) -> bytes:
    """JSON Schema of a /hil/cycle message: ``t_ns``, these fields, then ``<obs>_err`` for each observer."""
    names = ("t_ns", *fields, *err_fields(observers))
    return object_schema("hil.Cycle", {f: field_schema(f, observers) for f in names},
                         "one control cycle: encoders, estimates, torques, timing (log_time: the cycle's SYNC)")


FRAME_FIELDS = ("t", "t_ns", "bus_timestamp", "id", "dlc", "data", "is_rx", "is_extended", "is_error")
FRAME_SCHEMA = object_schema("hil.CanFrame", {
    "t": {"type": "number", "description": "time since the log was opened [s]"},
    "t_ns": {"type": "integer", "description": f"sent / received on the {T_NS}"},
    "bus_timestamp": {"type": "number", "description": "the interface's receive timestamp [s] (0 for frames sent)"},
    "id": {"type": "integer", "description": "arbitration ID"},
    "dlc": {"type": "integer", "description": "data length code"},
    "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
             "description": "payload bytes"},
    "is_rx": {"type": "boolean", "description": "true: received by the master, false: sent"},
    "is_extended": {"type": "boolean", "description": "29-bit identifier"},
    "is_error": {"type": "boolean", "description": "error frame"},
}, "one CAN frame as the master saw it (log_time: when it was sent or received)")

# foxglove.Log as Foxglove publishes it (schemas/jsonschema/Log.json of foxglove-sdk), plus two fields of ours that
# the Log panel ignores: the event kind and the monotonic time.
EVENT_SCHEMA_NAME = "foxglove.Log"
EVENT_SCHEMA = json.dumps({
    "title": EVENT_SCHEMA_NAME, "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {
            "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "description": "Timestamp of log message"},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": lv.name, "const": int(lv), "description": f"{lv.name.capitalize()} log level"}
                            for lv in LogLevel]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
        "kind": {"type": "string", "enum": [k.name for k in EventKind], "description": "hil event kind"},
        "t_ns": {"type": "integer", "description": f"the event on the {T_NS}"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}, separators=(",", ":")).encode()


def decoded_schema(frame: FrameSpec) -> bytes:
    """JSON Schema of a /can/decoded/<frame> message: the frame's signals, scaled as the DBC says."""
    props: dict[str, dict[str, object]] = {}
    for sig in frame.signals:
        unit = f" [{sig.unit}]" if sig.unit else ""
        props[sig.name] = {"type": "number" if sig.scaled else "integer", "description": f"{sig.comment}{unit}"}
    return object_schema(f"hil.decoded.{frame.name}", props,
                         f"{frame.comment}: 0x{frame.can_id:03X} decoded with the run's DBC (hil export dbc)")


def event_doc(epoch_ns: int, t_ns: int, kind: EventKind, message: str, name: str, file: str, line: int) -> dict[str, object]:
    """A /hil/events message (``foxglove.Log``) of an event at ``epoch_ns`` (= its log_time)."""
    return {"timestamp": {"sec": epoch_ns // 1_000_000_000, "nsec": epoch_ns % 1_000_000_000},
            "level": int(EVENT_LEVEL[kind]), "message": message, "name": name, "file": file, "line": line,
            "kind": kind.name, "t_ns": t_ns}


# ---------------------------------------------------------------- metadata records


def versions() -> dict[str, str]:
    """Versions of Python and of the libraries that shape the run (a metadata record)."""
    out = {"python": sys.version.split()[0], "implementation": platform.python_implementation()}
    for dist in (DISTRIBUTION, "numpy", "scipy", "numba", "python-can", "mcap", "zstandard", "cvxpy",
                 "clarabel"):
        out[dist] = dist_version(dist)
    return out


def host() -> dict[str, str]:
    """The machine the run was made on (a metadata record)."""
    return {"hostname": socket.gethostname(), "platform": platform.platform(), "machine": platform.machine(),
            "cpus": str(os.cpu_count()), "pid": str(os.getpid())}


def _plain(obj: object) -> object:
    if isinstance(obj, enum.Enum):
        return obj.name.lower()
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def config_metadata(cfg: Config) -> dict[str, str]:
    """The resolved configuration as a metadata record: ``source`` and ``json`` (SI units, enum names)."""
    return {"source": cfg.source, "json": json.dumps(_plain(dataclasses.asdict(cfg)), sort_keys=True)}
