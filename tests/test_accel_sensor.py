"""The emulated accelerometer (issue 15): its low-pass against Radau, its noise statistics against its configuration,
range and converter, and the node on the bus (CiA 301 PDO rules, TPDO bytes)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from drivers import pdo
from drivers.codec import NmtCommand, SdoAbort, make_nmt, make_sdo_download, make_sdo_upload_request, parse_sdo
from drivers.od import Direction, Obj
from drivers.pdo import PdoState
from drivers.sensor_codec import (
    AI_PV,
    AI_STATUS,
    SENSOR_PDOS,
    AccelerometerConfig,
    AccelMeasures,
    AiStatus,
    make_sensor_tpdo,
    parse_sensor_tpdo,
)
from drivers.units import STANDARD_GRAVITY, lowpass_noise_std
from hil.config import load_config
from hil.config.faults import parse_faults
from sim_plant.accel_model import AccelerometerModel
from sim_plant.faults import NodeFaults
from sim_plant.plant import Plant
from sim_plant.sensor import AccelerometerNode
from tests.reference import rhs

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
G = STANDARD_GRAVITY


def _cfg(**kw: object) -> AccelerometerConfig:
    base = load_config(CONFIGS / "accelerometer.yaml").sensors.accelerometer
    assert base is not None
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


# --- the low-pass carried with the plant ------------------------------------------------------------------------


@pytest.mark.parametrize("config, bandwidth, tol", [("paper.yaml", 1000.0, 1e-5), ("paper.yaml", 100.0, 1e-6),
                                                    ("soft_shaft.yaml", 1000.0, 1e-6)])
@pytest.mark.parametrize("split", [False, True], ids=["period", "look-ahead+rest"])
def test_plant_low_pass_matches_radau(config: str, bandwidth: float, tol: float, split: bool) -> None:
    """Five torque steps: the plant's filter state against the 5-state Radau integration (relative to |y|); also
    with each period integrated as the wall-clock emulator does (0.9 ms after the step, then the rest as a
    continuation: ``SENSOR_TAIL_SUBSTEPS`` sub-intervals)."""
    p = load_config(CONFIGS / config).plant
    tf = 1.0 / (2.0 * math.pi * bandwidth)
    plant = Plant(p, sensor_time_constant=tf)
    z = np.zeros(5)
    for tau in (3.0, -2.0, 5.0, 0.5, -4.0):
        f, _jac = rhs(p, tau, 0.0)

        def g(t: float, s: np.ndarray, f=f) -> np.ndarray:  # type: ignore[no-untyped-def]
            d = f(t, s[:4])
            return np.array([*d, (d[1] - s[4]) / tf])

        z = solve_ivp(g, (0.0, 1e-3), z, method="Radau", rtol=1e-11, atol=1e-13).y[:, -1]
        if split:
            plant.advance(0.9e-3, tau, 0.0)
            plant.advance(0.1e-3, tau, 0.0, continues=True)
        else:
            plant.advance(1e-3, tau, 0.0)
        assert abs(plant.filtered_acceleration - z[4]) < tol * (1.0 + abs(z[4])), (tau, plant.filtered_acceleration, z[4])
        np.testing.assert_allclose(np.array(plant.state)[[0, 2]], z[[0, 2]], rtol=0, atol=1e-9)  # plant tolerances
        np.testing.assert_allclose(np.array(plant.state)[[1, 3]], z[[1, 3]], rtol=0, atol=1e-6)


def test_snapshot_restores_the_low_pass() -> None:
    p = load_config(CONFIGS / "paper.yaml").plant
    plant = Plant(p, sensor_time_constant=1e-4)
    plant.advance(1e-3, 2.0, 0.0)
    snap = plant.snapshot()
    plant.advance(1e-3, -2.0, 0.0)
    y1 = plant.filtered_acceleration
    plant.restore(snap)
    plant.advance(1e-3, -2.0, 0.0)
    assert plant.filtered_acceleration == y1


# --- noise, bias, range, converter against the configuration --------------------------------------------------


@pytest.mark.parametrize("bandwidth", [1000.0, 100.0])
def test_noise_statistics_match_the_configuration(bandwidth: float) -> None:
    """At rest: mean = bias, σ = n_d √(π f_b/2), lag-one correlation exp(−2π f_b Δt), white in between; 40 000
    samples at 1 kHz (bounds: ≥ 5 standard errors of each estimate)."""
    cfg = _cfg(bandwidth=bandwidth, bias=2e-3 * G, resolution=0.0, scale=1e-7 * G)
    model = AccelerometerModel(cfg, np.random.default_rng(11))
    n, dt = 40_000, 1e-3
    a = np.array([model.sample(0.0, dt)[0] for _ in range(n)]) * cfg.scale  # sensor unit, m/s^2
    sigma = lowpass_noise_std(cfg.noise_density, bandwidth)
    rho = math.exp(-2.0 * math.pi * bandwidth * dt)
    n_eff = n * (1.0 - rho) / (1.0 + rho)  # independent samples' worth of an AR(1) sequence
    assert abs(a.mean() - cfg.bias) < 5.0 * sigma / math.sqrt(n_eff)
    assert abs(a.std() / sigma - 1.0) < 5.0 / math.sqrt(2.0 * n_eff)
    c1 = np.corrcoef(a[1:], a[:-1])[0, 1]
    assert abs(c1 - rho) < 5.0 / math.sqrt(n)
    print(f"\n{bandwidth:g} Hz: sigma {a.std():.4g} (configured {sigma:.4g}) m/s^2, lag-1 {c1:.4f} (exp {rho:.4f})")


def test_the_configured_sensor_in_numbers() -> None:
    """100 µg/√Hz behind 1 kHz: 3.96 mg per sample, 0.389 rad/s² at r = 0.1 m."""
    cfg = _cfg()
    assert math.isclose(lowpass_noise_std(cfg.noise_density, cfg.bandwidth) / G, 3.963e-3, rel_tol=1e-3)
    assert math.isclose(lowpass_noise_std(cfg.noise_density, cfg.bandwidth) / cfg.radius, 0.3887, rel_tol=1e-3)


def test_range_and_converter() -> None:
    cfg = _cfg(noise_density=0.0)
    model = AccelerometerModel(cfg, np.random.default_rng(1))
    counts, status = model.sample(1e5, 1e-3)  # rad/s^2 · 0.1 m = 1e4 m/s^2 ≫ 16 g
    assert status is AiStatus.POSITIVE_OVERLOAD and counts == round(cfg.range / cfg.scale)
    counts, status = model.sample(-1e5, 1e-3)
    assert status is AiStatus.NEGATIVE_OVERLOAD and counts == -round(cfg.range / cfg.scale)
    for alpha in (0.0, 1.234, -56.7, 300.0):
        counts, status = model.sample(alpha, 1e-3)
        value = counts * cfg.scale
        steps = value / cfg.resolution
        # a whole number of converter steps, to the i32's own rounding at the scale
        assert status is AiStatus.OK and abs(steps - round(steps)) <= 0.5 * cfg.scale / cfg.resolution + 1e-9
        assert abs(value - alpha * cfg.radius) <= 0.5 * cfg.resolution + cfg.scale


def test_direction_and_angular_sensor() -> None:
    cfg = _cfg(noise_density=0.0, resolution=0.0, direction=-1)
    assert AccelerometerModel(cfg, np.random.default_rng(1)).sample(10.0, 1e-3)[0] == round(-1.0 / cfg.scale)
    ang = _cfg(measures=AccelMeasures.ANGULAR, radius=1.0, scale=1e-3, range=1e4, resolution=0.0, noise_density=0.0)
    assert AccelerometerModel(ang, np.random.default_rng(1)).sample(12.5, 1e-3)[0] == 12500


# --- the node on the bus ----------------------------------------------------------------------------------------


def _node(faults: str = "") -> AccelerometerNode:
    cfg = _cfg(noise_density=0.0, resolution=0.0)
    specs = parse_faults([faults]) if faults else ()
    return AccelerometerNode(3, AccelerometerModel(cfg, np.random.default_rng(1)),
                             NodeFaults(specs, np.random.default_rng(2)))


def _sdo(node: AccelerometerNode, index: int, sub: int, data: bytes | None) -> tuple[str, int]:
    f = make_sdo_upload_request(3, index, sub) if data is None else make_sdo_download(3, index, sub, data)
    out = node.handle(f.arbitration_id, f.data, 0)
    ans = parse_sdo(out[0].data, server=False)
    return ans.kind.name, ans.abort_code if ans.kind.name == "ABORT" else int.from_bytes(ans.data, "little")


def test_tpdo_bytes() -> None:
    f = make_sensor_tpdo(3, -1234567, AiStatus.POSITIVE_OVERLOAD)
    assert (f.arbitration_id, f.data.hex()) == (0x183, "7929edff02")
    assert parse_sensor_tpdo(f.data).value == -1234567
    with pytest.raises(ValueError, match="5 bytes"):
        parse_sensor_tpdo(b"\x00" * 4)


def test_factory_default_sends_nothing_on_sync_until_configured() -> None:
    node = _node()
    assert node.boot(0)[0].data == b"\x00"  # boot-up
    start = make_nmt(NmtCommand.START, 3)
    node.handle(start.arbitration_id, start.data, 0)
    assert node.sync(5.0, 0.0, 1e-3, 0) == []  # asynchronous TPDO1 (0xFF): nothing on SYNC
    pre = make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 3)
    node.handle(pre.arbitration_id, pre.data, 0)
    # the master's plan (the drives' PDO code) from what the node has, executed against the node's CiA 301 rules
    found = {(d, n): None for d in Direction for n in range(1, 5)}
    found[(Direction.TX, 1)] = PdoState(_sdo(node, 0x1800, 1, None)[1], _sdo(node, 0x1800, 2, None)[1],
                                        (_sdo(node, 0x1A00, 1, None)[1],))
    writes, lines, problems = pdo.plan(SENSOR_PDOS, 3, found)
    assert problems == [] and lines == ["map TPDO1 = ai_process_value + ai_status on 0x183, every SYNC "
                                        "(was ai_process_value on 0x183, event-driven (0xFF))"]
    assert [(w.index, w.subindex, w.value) for w in writes] == [
        (0x1800, 1, 0x8000_0183), (0x1A00, 0, 0), (0x1A00, 1, AI_PV), (0x1A00, 2, AI_STATUS), (0x1A00, 0, 2),
        (0x1800, 2, 1), (0x1800, 1, 0x183)]
    assert (AI_PV, AI_STATUS) == (0x9130_0120, 0x6150_0108)
    for w in writes:
        assert _sdo(node, w.index, w.subindex, w.dtype.encode(w.value))[0] == "DOWNLOAD_RESPONSE", w.step
    node.handle(start.arbitration_id, start.data, 0)
    out = node.sync(5.0, 0.0, 1e-3, 0)
    expected = make_sensor_tpdo(3, round(0.5 / (1e-6 * G)), 0)
    assert [(o.frame.arbitration_id, o.frame.data) for o in out] == [(expected.arbitration_id, expected.data)]


@pytest.mark.parametrize("steps, abort", [
    ([((Obj.TPDO1_MAPPING, 0), b"\x00")], SdoAbort.INCOMPATIBLE),  # mapping of a valid PDO
    ([((Obj.TPDO1_COMM, 1), (0x8000_0183).to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 1), b"\x00" * 4)],
     SdoAbort.INCOMPATIBLE),  # entries while the count is not 0
    ([((Obj.TPDO1_COMM, 1), (0x8000_0183).to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 0), b"\x00"),
      ((Obj.TPDO1_MAPPING, 1), (0x60640020).to_bytes(4, "little"))], SdoAbort.NO_OBJECT),  # a drive's object
    ([((Obj.TPDO1_COMM, 1), (0x8000_0183).to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 0), b"\x00"),
      ((Obj.TPDO1_MAPPING, 1), (0x61500120).to_bytes(4, "little"))], SdoAbort.NOT_MAPPABLE),  # u8 mapped as 32 bits
    ([((Obj.TPDO1_COMM, 1), (0x8000_0183).to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 0), b"\x00"),
      ((Obj.TPDO1_MAPPING, 1), AI_PV.to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 2), AI_PV.to_bytes(4, "little")),
      ((Obj.TPDO1_MAPPING, 3), AI_PV.to_bytes(4, "little")), ((Obj.TPDO1_MAPPING, 0), b"\x03")], SdoAbort.PDO_TOO_LONG),
    ([((Obj.TPDO1_COMM, 2), b"\xf5")], SdoAbort.OUT_OF_RANGE),
])
def test_pdo_rules_of_cia301(steps: list[tuple[tuple[int, int], bytes]], abort: SdoAbort) -> None:
    node = _node()
    node.boot(0)
    for i, ((index, sub), data) in enumerate(steps):
        kind, value = _sdo(node, index, sub, data)
        if i < len(steps) - 1:
            assert kind == "DOWNLOAD_RESPONSE"
    assert (kind, value) == ("ABORT", int(abort))


def test_sdo_identity_and_silent_fault() -> None:
    node = _node("silent:node=3,at=0.5")
    node.boot(0)
    assert _sdo(node, Obj.DEVICE_TYPE, 0, None) == ("UPLOAD_RESPONSE", 0x00020194)
    assert _sdo(node, Obj.IDENTITY, 2, None) == ("UPLOAD_RESPONSE", 0x404)
    assert node.sync(0.0, 0.6, 1e-3, 0) == [] and node.handle(0x603, bytes(8), 0) == []
