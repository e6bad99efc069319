"""The emulator's truth log: the true plant state at every SYNC, as MCAP (zstd chunks, JSON with a JSON Schema).

Topic ``/plant/truth``; one message per SYNC with ``t`` (plant time), ``theta_l``, ``omega_l``, ``theta_m``,
``omega_m`` (state at that SYNC), ``tau_m``, ``tau_l`` (torques applied from that SYNC to the next) and
``alpha_l``, the true link acceleration at that SYNC with the load torque of the interval it ends (what an
accelerometer then senses), SI units.
``log_time`` and ``publish_time`` are the run's clock (:class:`hil.timing.RunClock`, ns since the Unix epoch) when
the emulator handled the SYNC; after a ``hil run``, :func:`hil.log.truthsync.align_truth` moves each record that
belongs to a cycle to that cycle's ``log_time`` and adds ``/plant/observer_err``. Encoding and writing run in a
writer process (``hil.log.truthproc``) fed through a pipe: JSON and MCAP work on the emulator's GIL delayed its
TPDOs (at 1.5 kHz wall-clock: the first 150 of 240 cycles held over, then a safe stop).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from hil.log import wire as logwire
from hil.log.pipe import PIPE_MAX, RecordPipe

TOPIC = "/plant/truth"
TOPIC_COLUMNS = "/plant/truth_columns"  # the same records, 100 a message as base64 columns (hil.log.columns)
FIELDS = ("t", "theta_l", "omega_l", "theta_m", "omega_m", "tau_m", "tau_l", "alpha_l")
# How a /plant/truth message writes a key before its value (json.dumps's default separators): the truth writer's
# template and the alignment's reading of θl (hil.log.truthsync) both go by it.
JSON_KEY = '"{}": '

UNITS = {"t": "s", "theta_l": "rad", "omega_l": "rad/s", "theta_m": "rad", "omega_m": "rad/s", "tau_m": "N*m",
         "tau_l": "N*m", "alpha_l": "rad/s^2"}
DESCRIPTIONS = {
    "t": "plant time at the SYNC, SYNC index / rate in lockstep [s]",
    "t_ns": "plant time at the SYNC [ns]",
    "theta_l": "true link angle at the SYNC [rad]", "omega_l": "true link speed at the SYNC [rad/s]",
    "theta_m": "true motor angle at the SYNC [rad]", "omega_m": "true motor speed at the SYNC [rad/s]",
    "tau_m": "motor torque applied from this SYNC to the next [N*m]",
    "tau_l": "load torque applied from this SYNC to the next [N*m]",
    "alpha_l": "true link acceleration at the SYNC, with the load torque of the interval it ends [rad/s^2]",
}
SCHEMA = {
    "title": "plant_truth",
    "description": "the emulated plant's true state at one SYNC (the SYNC index is the record's index)",
    "type": "object",
    "properties": {k: {"type": "number", "description": DESCRIPTIONS[k]} for k in FIELDS},
    "required": list(FIELDS),
}


class TruthSink(Protocol):
    """Where the emulator puts one truth record per SYNC: a :class:`TruthLog`, or memory when it runs in process."""

    def write(self, t_ns: int, publish_ns: int, values: tuple[float, ...]) -> None: ...

    def close(self) -> None: ...


class TruthLog:
    """Hands truth records to its writer process (``hil.log.truthproc``) without blocking the emulator's loop;
    :meth:`close` (idempotent) waits for the file to be finished. Records the pipe cannot take are counted
    (metadata ``truth.dropped_records``) — never waited for, except ``lossless`` (a lockstep emulator: the plant
    waits for the SYNCs anyway). ``split_cycles`` > 0: the writer writes parts of that
    many SYNCs (``hil.log.split``), ``path`` naming the run."""

    def __init__(self, path: Path, clock_offset_ns: int, chunk_size: int = 64 * 1024,
                 flush_interval: float = 0.5, *, split_cycles: int = 0, run_id: str = "", lossless: bool = False) -> None:
        self.path = Path(path)
        self.dropped = 0
        header = {"path": str(self.path.absolute()), "clock_offset_ns": int(clock_offset_ns),
                  "chunk_size": int(chunk_size), "flush_interval": float(flush_interval), "metadata": {},
                  "split": {"cycles": int(split_cycles), "run_id": str(run_id)}}
        self._pipe = RecordPipe("hil.log.truthproc", header, PIPE_MAX, lossless=lossless)

    def write(self, t_ns: int, publish_ns: int, values: tuple[float, ...]) -> None:
        """Log one record: plant time ``t_ns``, the run's monotonic clock ``publish_ns``, ``values`` = (t, θl, ωl,
        θm, ωm, τm, τl, α_l)."""
        if not self._pipe.add(logwire.make_truth(t_ns, publish_ns, values)):
            self.dropped += 1
        self._pipe.handover()

    def close(self) -> None:
        self._pipe.close(logwire.make_close({"records": self.dropped}))
