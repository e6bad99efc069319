"""Across a motor gap the PID takes the motor position extrapolated at its last velocity, not the held one.

A held position reads as a stop: the derivative term kicks the torque by kd·ω (1.6 N m at 3.2 rad/s here), and
again when the sample returns — the plant is disturbed by the loss of a frame. In-process against the emulator
(lockstep, ``virtual``), two motor TPDO1 and one load TPDO1 dropped at full speed; checked in the truth log.
"""

from __future__ import annotations

from pathlib import Path

from hil.run.loop import StopReason
from tests.faults.harness import campaign_config, run_in_process


def test_a_motor_gap_does_not_kick_the_torque_or_the_plant(tmp_path: Path) -> None:
    cfg = campaign_config(1.3)
    o = run_in_process(tmp_path, cfg, ["drop_tpdo:node=1,at=1.0,count=2", "drop_tpdo:node=2,at=1.2,count=1"])
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result and o.result.message
    cycles, truth = o.cycles(), o.truth_records()
    motor_gaps = [c["cycle"] for c in cycles if int(c["gap"]) & 1]
    load_gaps = [c["cycle"] for c in cycles if int(c["gap"]) & 2]
    assert len(motor_gaps) == 2 and motor_gaps[1] == motor_gaps[0] + 1 and len(load_gaps) == 1
    k0 = motor_gaps[0]
    kick = cfg.controller.kd * abs(truth[k0]["omega_m"])
    assert kick > 1.2  # what a held position would cost: the scale of the check below
    for k in (k0, k0 + 1, k0 + 2, load_gaps[0], load_gaps[0] + 1):  # the gap's cycles and the return of the sample
        assert abs(cycles[k]["tau_cmd"] - cycles[k - 1]["tau_cmd"]) <= 0.01, (k, cycles[k]["tau_cmd"])
    # the plant's motor speed goes on smoothly (a kick of 1.6 N m on 1.03e-3 kg m² changes it by 0.8 rad/s a period)
    for k in range(k0 - 1, k0 + 4):
        assert abs(truth[k + 1]["omega_m"] - truth[k]["omega_m"]) < 0.01, k
