"""PDOs on SYNC: actuation delay, torque gating and saturation, encoder counts, RPDO watchdog, EMCY."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import codec
from drivers.codec import Frame, NmtCommand
from drivers.units import AxisScale, wrap_int32
from sim_plant.encoder import Encoder
from tests.drive_master import Rig, paper_config, tpdos


def test_one_period_actuation_delay_and_torque_actual() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        rig.send(codec.make_rpdo1(1, 0x0F, 250), codec.make_rpdo1(2, 0x0F, -100))  # after SYNC k
        assert rig.emu.tau == (0.0, 0.0)
        frames = rig.sync()  # SYNC k+1: activated now, for [k+1, k+2)
        assert [t.torque for t in tpdos(frames, 1) + tpdos(frames, 2)] == [0, 0]  # actual over [k, k+1)
        assert rig.emu.tau == (0.5, -0.2)  # 250 permille and -100 permille of 2 N m
        state = rig.emu.state
        assert state == (0.0, 0.0, 0.0, 0.0)  # nothing has moved yet
        rig.send(codec.make_rpdo1(1, 0x0F, 250), codec.make_rpdo1(2, 0x0F, -100))
        frames = rig.sync()
        assert [t.torque for t in tpdos(frames, 1) + tpdos(frames, 2)] == [250, -100]
        assert rig.emu.state[3] > 0.0  # the motor accelerates over [k+1, k+2)


def test_torque_only_in_operation_enabled_and_cst() -> None:
    with Rig() as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        for cw in (0x06, 0x07, 0x0F):  # enabled, but mode 0
            rig.send(codec.make_rpdo1(1, cw, 500))
            rig.sync()
        assert rig.statusword(1) == 0x0237 and rig.emu.tau == (0.0, 0.0)
        rig.write(1, 0x6040, 0, b"\x07\x00")
        rig.write(1, 0x6060, 0, b"\x0a")
        rig.send(codec.make_rpdo1(1, 0x07, 500))  # CST, switched on: no torque
        rig.sync()
        assert rig.emu.tau == (0.0, 0.0)
        rig.send(codec.make_rpdo1(1, 0x0F, 500))
        rig.sync()
        assert rig.emu.tau == (1.0, 0.0)
        rig.send(codec.make_rpdo1(1, 0x02, 500))  # quick stop: zero torque
        rig.sync()
        assert rig.statusword(1) == 0x0217 and rig.emu.tau == (0.0, 0.0)


def test_target_torque_saturates_at_max_torque() -> None:
    with Rig() as rig:
        rig.start()
        rig.write(2, 0x6072, 0, (300).to_bytes(2, "little"))
        rig.enable_cst()
        rig.send(codec.make_rpdo1(1, 0x0F, 32767), codec.make_rpdo1(2, 0x0F, -32768))
        rig.sync()
        assert rig.emu.tau == (10.0, -0.6)  # 5000 permille from the config's 10 N m; 300 permille
        frames = rig.sync()
        assert [t.torque for t in tpdos(frames, 1) + tpdos(frames, 2)] == [5000, -300]


def test_direction_sign_applies_to_torque_and_position() -> None:
    cfg = paper_config()
    load = dataclasses.replace(cfg.drives.load, direction=-1)
    cfg = dataclasses.replace(cfg, drives=dataclasses.replace(cfg.drives, load=load))
    with Rig(cfg) as rig:
        rig.start()
        rig.enable_cst()
        for _ in range(20):
            rig.send(codec.make_rpdo1(1, 0x0F, 0), codec.make_rpdo1(2, 0x0F, 100))
            frames = rig.sync()
        assert rig.emu.tau == (0.0, -0.2)
        th_l = rig.emu.state[0]
        assert th_l < 0
        assert tpdos(frames, 2)[0].position == round(-th_l * 2**23 / (2 * math.pi))
        assert tpdos(frames, 1)[0].position == round(rig.emu.state[2] * 2**23 / (2 * math.pi))


def test_rpdo_watchdog_faults_with_emcy_and_zero_torque() -> None:
    with Rig(paper_config(watchdog_cycles=3)) as rig:
        rig.start()
        rig.enable_cst()
        rig.send(codec.make_rpdo1(1, 0x0F, 100), codec.make_rpdo1(2, 0x0F, 100))
        rig.sync()
        assert rig.emu.tau == (0.2, 0.2)
        rig.send(codec.make_rpdo1(2, 0x0F, 100))  # node 1 goes quiet
        rig.sync()  # 1 period without RPDO
        rig.send(codec.make_rpdo1(2, 0x0F, 100))
        assert all(f.arbitration_id != 0x081 for f in rig.sync())  # 2 periods
        rig.send(codec.make_rpdo1(2, 0x0F, 100))
        frames = rig.sync()  # 3 periods: fault
        assert [f for f in frames if f.arbitration_id == 0x081] == [
            Frame(0x081, bytes.fromhex("5082110000000000"))]  # RPDO timeout, communication + generic
        assert rig.emu.tau == (0.0, 0.2)  # zero from this SYNC on; the load drive continues
        assert tpdos(rig.sync(), 1)[0].statusword == 0x021F  # fault reaction shown once, then fault
        assert rig.statusword(1) == 0x0208


def test_watchdog_only_while_enabled() -> None:
    with Rig(paper_config(watchdog_cycles=1)) as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        for _ in range(5):
            assert all(f.arbitration_id != 0x081 for f in rig.sync())
        assert rig.statusword(1) == 0x0240


def test_rpdo_wrong_length_sends_emcy_and_is_ignored() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        frames = rig.send(Frame(0x201, b"\x0f\x00\x10"))
        assert frames == [Frame(0x081, bytes.fromhex("1082110000000000"))]
        rig.sync()
        assert rig.emu.tau == (0.0, 0.0)


def test_rpdo_ignored_unless_operational() -> None:
    with Rig() as rig:
        rig.start()
        rig.send(codec.make_rpdo1(1, 0x06, 0))
        rig.nmt(NmtCommand.START)
        rig.sync()
        assert rig.statusword(1) == 0x0240


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e5, 1e5, allow_nan=False), st.sampled_from([1, -1]), st.floats(-10.0, 10.0))
def test_encoder_quantises_and_wraps(theta: float, sign: int, offset: float) -> None:
    scale = AxisScale(2**23, 2.0, 10.0, sign, offset)
    counts = Encoder(scale, 0.0, np.random.default_rng(0)).sample(theta)
    exact = sign * (theta - offset) * 2**23 / (2 * math.pi)
    assert -(2**31) <= counts < 2**31
    assert (counts - round(exact)) % 2**32 == 0
    assert counts == wrap_int32(round(exact))


def test_encoder_noise_and_glitch() -> None:
    scale = AxisScale(2**23, 2.0, 10.0)
    enc = Encoder(scale, 3.0, np.random.default_rng(7))
    samples = np.array([enc.sample(0.0) for _ in range(20000)])
    assert abs(samples.mean()) < 0.1 and abs(samples.std() - 3.0) < 0.1
    quiet = Encoder(scale, 0.0, np.random.default_rng(7))
    quiet.glitch(1000)
    assert [quiet.sample(0.0), quiet.sample(0.0)] == [1000, 0]
    assert Encoder(scale, 0.0, np.random.default_rng(7)).sample(2**31 * 2 * math.pi / 2**23) == -(2**31)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x8F, 0x1F]),
                          st.integers(-32768, 32767), st.sampled_from([0, 10]), st.booleans()),
                min_size=1, max_size=25))
def test_torque_law_over_random_command_sequences(steps: list[tuple[int, int, int, bool]]) -> None:
    """Whatever the master does: torque ≠ 0 only in operation enabled with CST, saturated, sign and rated torque
    as configured, and the statusword always decodes to the drive's state."""
    with Rig(paper_config(watchdog_cycles=3)) as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        drive = rig.emu.motor
        for cw, target, mode, send in steps:
            if drive.state is not codec.Cia402State.OPERATION_ENABLED:
                rig.write(1, 0x6060, 0, bytes([mode]))
            if send:
                rig.send(codec.make_rpdo1(1, cw, target))
            rig.sync()
            permille = rig.emu.tau[0] * 1000 / 2.0
            if rig.emu.tau[0] != 0.0:
                assert drive.state is codec.Cia402State.OPERATION_ENABLED
                assert drive.values[(0x6060, 0)] == 10
                assert permille == pytest.approx(max(-5000, min(5000, drive.values[(0x6071, 0)])), abs=1e-9)
            assert codec.decode_statusword(drive.values[(0x6041, 0)]) is drive.state
