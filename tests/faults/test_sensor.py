"""The accelerometer node in the loop (issue 15, in-process, lockstep): three nodes brought up, its TPDO in every
cycle and in the log, held over once, lost (a safe stop), and replay bit-identical on its counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drivers.units import STANDARD_GRAVITY
from hil.run.loop import StopReason
from tests.faults.harness import ROOT, assert_safe_state, campaign_config, replay_ok, run_in_process, safe_stop_event

ACCEL = ROOT / "configs" / "accelerometer.yaml"


def test_three_nodes_and_the_sensor_in_every_cycle(tmp_path: Path) -> None:
    cfg = campaign_config(1.2, config=ACCEL)
    o = run_in_process(tmp_path, cfg)
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result
    frames = o.frames()
    assert any(not f.rx and f.id == 0x603 for f in frames)  # SDO to node 3 (bring-up)
    assert any(f.rx and f.id == 0x703 for f in frames)  # its heartbeat
    tpdos = [f for f in frames if f.rx and f.id == 0x183]
    assert len(tpdos) >= 1200 and all(f.dlc == 5 for f in tpdos)
    assert any("node 3: accelerometer, device type 0x00020194" in e.message for e in o.events())
    cycles = o.cycles()
    assert len(cycles) == 1200
    scale = 1e-6 * STANDARD_GRAVITY / 0.1  # 1 ug per count at r = 0.1 m
    for c in cycles[::97]:  # acc_l is the sensor's measurement [rad/s^2]
        assert math.isclose(c["acc_l"], c["counts_a"] * scale, rel_tol=1e-14, abs_tol=1e-300)
    # the load encoder's second difference is logged beside it and agrees with the truth to the sensor's noise
    enc = np.array([c["acc_l_encoder"] for c in cycles[200:]])
    acc = np.array([c["acc_l"] for c in cycles[200:]])
    truth = o.truth_records()
    alpha = np.array([r["alpha_l"] for r in truth[200:len(cycles)]])
    assert np.sqrt(np.mean((acc - alpha) ** 2)) < 5 * 0.39 + 0.1 * np.sqrt(np.mean(alpha**2))
    # acc_l_encoder is the load encoder's second difference, recomputed here from the logged theta_l (lockstep:
    # uniform Δt), to the float rounding of θ/Δt² (≈ 1e-9 rad/s²) — a column scaled or shifted by one cycle fails
    theta = np.array([c["theta_l"] for c in cycles])
    dt = 1.0 / cfg.loop.rate
    np.testing.assert_allclose(np.array([c["acc_l_encoder"] for c in cycles])[2:],
                               (theta[2:] - 2.0 * theta[1:-1] + theta[:-2]) / dt**2, rtol=0.0, atol=1e-6)
    # and against the truth it is the encoder's rounding through the second difference, σ_q·√6/Δt² = 0.53 rad/s²
    sigma = 2 * math.pi / 2**23 / math.sqrt(12) * math.sqrt(6) / dt**2
    assert np.sqrt(np.mean((enc - alpha) ** 2)) < 1.5 * sigma + 0.05 * np.sqrt(np.mean(alpha**2))
    assert math.isfinite(cycles[-1]["proposed_theta_l"])
    assert replay_ok(o, tmp_path / "replay") == 0
    import json

    rep = json.loads((tmp_path / "replay" / "report.json").read_text())
    assert all(b["identical"] for b in rep["bit_identity"].values())
    assert rep["configuration"]["acceleration"].startswith("accelerometer (node 3")


def test_a_dropped_sensor_tpdo_is_held_over_and_counted(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.2, config=ACCEL), ["drop_tpdo:node=3,at=0.5,count=1"])
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result
    assert o.result.stats.held_over >= 1
    held = [e.message for e in o.events() if "held over" in e.message]
    assert "cycle 499: accelerometer TPDO missing, held over (1 ms of 5 ms)" in held
    cycles = o.cycles()
    assert cycles[499]["counts_a"] == cycles[498]["counts_a"]  # the last value, held
    assert cycles[499]["gap"] == 4 and cycles[498]["gap"] == 0  # Gap.ACCEL
    assert replay_ok(o, tmp_path / "replay") == 0


def test_a_lost_sensor_is_a_safe_stop(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.5, config=ACCEL), ["drop_tpdo:node=3,at=0.5,count=10"])
    assert o.result is not None and o.result.reason is StopReason.TPDO_LOST and o.exit_code == 1
    ev = safe_stop_event(o, StopReason.TPDO_LOST)
    assert "accelerometer TPDO missing for 6 ms (hold-over 5 ms)" in ev.message
    assert assert_safe_state(o) <= 2
    assert any(not f.rx and f.data == bytes([0x02, 3]) and f.id == 0 for f in o.frames())  # NMT stop to node 3
