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
from importlib import metadata as importlib_metadata

from hil.config import Config

TOPIC_CYCLE = "/hil/cycle"
TOPIC_FRAMES = "/can/frames"
TOPIC_EVENTS = "/hil/events"
TOPICS = (TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_EVENTS)

# Metadata record names written by the log itself (the caller adds its own, e.g. "config", "observer").
META_LOG = "log"
META_VERSIONS = "versions"
META_HOST = "host"
META_SUMMARY = "summary"


class EventKind(enum.IntEnum):
    """What a ``/hil/events`` message reports; its ``code`` field is this value, ``kind`` its name."""

    START = 0
    STOP = 1
    STATE = 2  # a drive or loop state transition
    FAULT = 3  # drive fault, EMCY, following error, missing TPDO …
    OVERRUN = 4  # a cycle missed its deadline
    SAFE_STOP = 5
    DROPPED = 6  # the log queue was full; the message says how many were dropped so far
    INFO = 7
    SUMMARY = 8  # the last event, written at close: the message counts
    WARNING = 9  # something the run works around (e.g. an optional object a drive lacks)


# The fixed part of a /hil/cycle record, in order; the observer fields follow, then late_us, compute_us,
# then any extra fields given at open.
CYCLE_HEAD = ("cycle", "t", "counts_m", "counts_l", "theta_m", "theta_l", "acc_l", "reference", "tau_cmd",
              "tau_actual")
CYCLE_TAIL = ("late_us", "compute_us")
OBSERVER_SUFFIXES = ("theta_l", "omega_l", "theta_m", "omega_m")
INTEGER_FIELDS = frozenset({"cycle", "counts_m", "counts_l", "t_ns", "gap"})

_DESCRIPTIONS = {
    "cycle": "cycle index k", "t": "time since the run's start [s]", "t_ns": "log time [ns, monotonic]",
    "counts_m": "motor encoder [counts]", "counts_l": "load encoder [counts]",
    "theta_m": "motor position [rad]", "theta_l": "load encoder position [rad]",
    "acc_l": "link acceleration from the load encoder [rad/s^2]", "reference": "motor position reference [rad]",
    "tau_cmd": "commanded motor torque [N m]", "tau_actual": "motor torque actual [N m]",
    "late_us": "wake lateness after the deadline [us]", "compute_us": "compute time of the cycle [us]",
    "sync_wire": "the SYNC's wire time: bus timestamp of its echo [s, the bus clock; null without an echo]",
    "wire_late_us": "the SYNC's wire time after the cycle's deadline (lockstep: after the wake-up) [us]",
    "h": "interval from the previous cycle's sample instant, the step of the estimation [s]",
    "gap": "samples this cycle lacks (TPDO missing or late): 1 motor, 2 load, 3 both",
}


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
    for n in names:
        if not n.isidentifier():
            raise ValueError(f"cycle field {n!r} is not an identifier")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"cycle fields repeat: {', '.join(dup)}")
    return tuple(names)


def field_schema(name: str) -> dict[str, object]:
    """JSON Schema of one numeric /hil/cycle field (integer, or number-or-null), with its description."""
    prop: dict[str, object] = {"type": "integer" if name in INTEGER_FIELDS else ["number", "null"]}
    if name in _DESCRIPTIONS:
        prop["description"] = _DESCRIPTIONS[name]
    elif name.endswith(OBSERVER_SUFFIXES) and "_" in name:
        prop["description"] = f"observer {name.rsplit('_', 2)[0]}: estimate of {name.split('_', 1)[1]}"
    return prop


def object_schema(title: str, props: dict[str, dict[str, object]]) -> bytes:
    """A closed JSON Schema (draft 2020-12) of an object with these properties, all required."""
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
           "properties": props, "required": list(props), "additionalProperties": False}
    return json.dumps(doc, separators=(",", ":")).encode()


def cycle_schema(fields: Sequence[str]) -> bytes:
    """JSON Schema of a /hil/cycle message with these fields (plus the integer ``t_ns``)."""
    return object_schema("hil.Cycle", {"t_ns": field_schema("t_ns"), **{f: field_schema(f) for f in fields}})


FRAME_FIELDS = ("t", "t_ns", "bus_timestamp", "id", "dlc", "data", "rx")
FRAME_SCHEMA = object_schema("hil.CanFrame", {
    "t": {"type": "number", "description": "time since the run's start [s]"},
    "t_ns": {"type": "integer", "description": "log time [ns, monotonic]"},
    "bus_timestamp": {"type": "number", "description": "python-can timestamp [s]"},
    "id": {"type": "integer", "description": "arbitration ID"},
    "dlc": {"type": "integer"},
    "data": {"type": "string", "description": "payload, lower-case hex"},
    "rx": {"type": "boolean", "description": "true: received, false: sent"},
})

EVENT_FIELDS = ("t", "t_ns", "kind", "code", "message")
EVENT_SCHEMA = object_schema("hil.Event", {
    "t": {"type": "number", "description": "time since the run's start [s]"},
    "t_ns": {"type": "integer", "description": "log time [ns, monotonic]"},
    "kind": {"type": "string", "enum": [k.name for k in EventKind]},
    "code": {"type": "integer", "description": "EventKind value"},
    "message": {"type": "string"},
})


# ---------------------------------------------------------------- metadata records


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def versions() -> dict[str, str]:
    """Versions of Python and of the libraries that shape the run (a metadata record)."""
    out = {"python": sys.version.split()[0], "implementation": platform.python_implementation()}
    for dist in ("elastic-joint-hil", "numpy", "scipy", "numba", "python-can", "mcap", "zstandard", "cvxpy",
                 "clarabel"):
        out[dist] = _version(dist)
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
