"""``sensors.accelerometer`` in the configuration (units, one-line errors) and the noise design
(``hil design --noise``, :mod:`observer.lmi_noise`) of issue 15."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.units import STANDARD_GRAVITY, parse_sensor_quantity
from hil.cli.main import main
from hil.config import AccelFilter, load_config, parse_config
from hil.config.sensors import observer_noise_std
from observer.errors import ConfigError
from observer.lmi_noise import design_structured_noise, vertex_hinf_norms

ROOT = Path(__file__).resolve().parent.parent
ACCEL = ROOT / "configs" / "accelerometer.yaml"


def _doc() -> dict:  # type: ignore[type-arg]
    return yaml.safe_load(ACCEL.read_text(encoding="utf-8"))


def test_the_configured_sensor_in_si() -> None:
    cfg = load_config(ACCEL)
    a = cfg.sensors.accelerometer
    assert a is not None and cfg.observer.acceleration is AccelFilter.ACCELEROMETER
    assert (a.node_id, a.radius, a.bandwidth) == (3, 0.1, 1000.0)
    assert math.isclose(a.range, 16 * STANDARD_GRAVITY) and math.isclose(a.noise_density, 1e-4 * STANDARD_GRAVITY)
    sigma_y, sigma_a = observer_noise_std(a, cfg.loop.rate)
    assert math.isclose(sigma_y, 0.3887, rel_tol=1e-3) and sigma_y < sigma_a < 1.01 * sigma_y
    assert load_config(ROOT / "configs" / "paper.yaml").sensors.accelerometer is None


@pytest.mark.parametrize("text, value, dim", [("16 g", 16 * STANDARD_GRAVITY, "linear_acceleration"),
                                              ("100 ug/rtHz", 1e-4 * STANDARD_GRAVITY, "linear_acceleration_density"),
                                              ("2.5 m/s^2", 2.5, "linear_acceleration"),
                                              ("3 rad/s^2/rtHz", 3.0, "acceleration_density")])
def test_sensor_units(text: str, value: float, dim: str) -> None:
    si, got = parse_sensor_quantity(text)
    assert math.isclose(si, value) and got == dim


@pytest.mark.parametrize("edit, message", [
    (lambda a: a.update(range="16 rad/s^2"), "sensors.accelerometer.range: unit of '16 rad/s^2' is a acceleration"),
    (lambda a: a.update(noise_density="100 ug"), "sensors.accelerometer.noise_density: unit of '100 ug'"),
    (lambda a: a.update(node_id=2), "sensors.accelerometer.node_id: 2 is a drive's node ID"),
    (lambda a: a.update(scale="1 ng"), "scale: unit of '1 ng' is a kg, expected a linear_acceleration"),  # nanogram
    (lambda a: a.update(scale="1 furlong"), "unknown unit"),
    (lambda a: a.update(scale="1e-9 g"), "beyond the i32 process value"),
    (lambda a: a.update(measures="angular"), "an angular accelerometer has no radius"),
    (lambda a: a.update(bandwith="1 kHz"), "sensors.accelerometer.bandwith: unknown key (did you mean 'bandwidth'?)"),
    (lambda a: a.update(bias="20 g"), "sensors.accelerometer.bias: must lie inside the range"),
])
def test_bad_sensor_config_is_one_line(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = _doc()
    edit(doc["sensors"]["accelerometer"])
    with pytest.raises(ConfigError) as exc:
        parse_config(doc, "acc.yaml")
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_accelerometer_source_needs_the_sensor() -> None:
    doc = _doc()
    del doc["sensors"]
    with pytest.raises(ConfigError, match=r"observer\.acceleration: accelerometer needs a sensors\.accelerometer"):
        parse_config(doc, "acc.yaml")


def test_noise_design_is_certified_and_bounds_the_exact_norms() -> None:
    """γ ≥ every vertex's exact H∞ norm; the noise gain passes ≈ 1000× less noise than Table 2's."""
    cfg = load_config(ACCEL)
    res, cert = design_structured_noise(cfg.plant, rate=cfg.loop.rate)
    assert cert.certified and res.certificate.certified and res.certificate.margin >= 9.9
    assert all(n <= cert.bound for n in cert.vertex_norms) and max(cert.lmi_max_eigenvalues) < 0
    assert cert.bound < 3.0 * max(cert.vertex_norms)  # not wildly conservative on Table 1
    h = 1.0 / cfg.loop.rate
    assert np.linalg.norm(np.array(res.gain) * [h, h * h, h, h * h]) <= 1.0 + 1e-6  # per-sample correction bound
    table2 = vertex_hinf_norms(cfg.plant, np.array([324.77, 302.86, 160.21, 667.88]))
    assert min(table2) > 2.9e-3 and max(cert.vertex_norms) < 2e-3 * min(table2)  # REFERENCE: 3.1 mrad per rad/s^2


def test_hil_design_noise_prints_the_bound(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", str(ACCEL), "--method", "structured", "--noise", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["certified"] and obj["noise_bound"] > 0 and math.isclose(obj["noise_sigma"], 0.3896, rel_tol=1e-3)
    assert all(n <= obj["noise_bound"] for n in obj["noise_vertex_norms"])
    assert main(["design", "--config", str(ACCEL), "--method", "structured", "--noise"]) == 0
    out = capsys.readouterr().out
    assert "noise bound gamma = " in out and "RMS link-angle error from that noise <= gamma*sigma_a" in out
    assert main(["design", "--config", str(ACCEL), "--method", "hinf", "--noise"]) == 1
    err = capsys.readouterr().err.strip()
    assert "LMI (15) is infeasible" in err and "sigma_a = 0.3896 rad/s^2" in err and len(err.splitlines()) == 1


def test_the_bus_budget_counts_the_sensor_tpdo() -> None:
    """SYNC + 2 × (8-byte TPDO + 4-byte RPDO) + the accelerometer's 5-byte TPDO: 515 + 105 = 620 bits a cycle."""
    from drivers.budget import budget, frame_bits
    from drivers.sensor_codec import SENSOR_TPDO1_FORMAT

    assert frame_bits(SENSOR_TPDO1_FORMAT.size) == 105
    b = budget(1000.0, 1e6, sensor_tpdos=(SENSOR_TPDO1_FORMAT.size,))
    assert b.bits_per_cycle == 620 and math.isclose(b.load, 0.62) and round(b.max_rate) == 1613
    assert budget(1000.0, 1e6).bits_per_cycle == 515
