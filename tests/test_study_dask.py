"""``hil study`` on Dask: a small study on a LocalCluster, the same study on a separately started ``dask scheduler``
and ``dask worker`` (127.0.0.1, ports of their own) interrupted by SIGINT and completed by ``--resume``, and a grid
case against ``hil run --emulate --lockstep`` (the emulator as a process over udp_multicast) to the last bit."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.cli.main import main
from hil.study.results import PARQUET, RESULTS, read_results
from hil.study.worker import Row

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
OBSERVERS = ("proposed", "conventional", "rigid", "luenberger")
DURATION = 1.2  # s: errors count after 1 s, so 0.2 s of scored cycles
SPEC = f"""
duration: {DURATION} s
grid:
  loop.rate: [500 Hz, 1000 Hz]
  encoder.resolution: [65536 counts/rev]
  safety.following_error: [0.5 rad, 1 urad]   # 1 urad: a safe stop in the first cycles (a failed case)
random:
  samples: 3
  seed: 1
  plant.k1: {{scale: [0.8, 1.2]}}
  plant.f_c: {{scale: [0.5, 1.5]}}
"""
N_CASES = 4 + 3
RUN_COLUMNS = ("seconds", "worker")  # what differs between two runs of the same case


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def study(tmp: Path, *extra: str) -> int:
    """``hil study`` in this process with ``tmp/spec.yaml`` (written from SPEC unless there)."""
    spec = tmp / "spec.yaml"
    if not spec.exists():
        spec.write_text(SPEC, encoding="utf-8")
    return main(["study", "--config", str(PAPER), "--spec", str(spec), *extra])


def by_case(rows: list[Row]) -> dict[str, Row]:
    return {str(r["case"]): {k: v for k, v in r.items() if k not in RUN_COLUMNS} for r in rows}


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Row]]:
    tmp = tmp_path_factory.mktemp("local")
    assert study(tmp, "--out", str(tmp / "out"), "--workers", "2") == 0
    _, rows = read_results(tmp / "out" / RESULTS)
    return tmp / "out", rows


def test_local_cluster_workers_without_dask_housekeeping() -> None:
    """The workers of a study's LocalCluster run no statistical profiler and tick and monitor rarely (they took the
    GIL from the case: 0.77-0.87x its plain speed); the client's own Dask configuration is left as it was."""
    import dask.config
    import distributed  # noqa: F401  (its defaults join Dask's configuration on import)

    from hil.study.runner import QUIET_WORKERS, Cluster

    def housekeeping(dask_worker: Any) -> tuple[bool, float, float]:
        pc = dask_worker.periodic_callbacks
        return "profile" in pc, pc["tick"].callback_time, pc["monitor"].callback_time

    before = {k: dask.config.get(k) for k in QUIET_WORKERS}
    with Cluster(None, 1) as cluster:
        (profile, tick_ms, monitor_ms), = cluster.client.run(housekeeping).values()
    assert not profile
    assert tick_ms == 1000.0 and monitor_ms == 10000.0
    assert {k: dask.config.get(k) for k in QUIET_WORKERS} == before
    assert before["distributed.worker.profile.enabled"] is True  # Dask's default, untouched here


def test_local_cluster_study_rows(local: tuple[Path, list[Row]]) -> None:
    _, rows = local
    assert len(rows) == N_CASES and len({r["case"] for r in rows}) == N_CASES
    assert set(rows[0]) == {"case", "loop.rate", "encoder.resolution", "safety.following_error", "plant.k1",
                            "plant.f_c", *(f"{n}_rmse_{m}" for n in OBSERVERS for m in ("enc", "true")),
                            "certified", "seconds", "worker", "error"}
    cases = by_case(rows)
    for name, r in cases.items():
        grid = name.startswith("grid-")
        assert (r["loop.rate"] is not None) is grid and (r["plant.k1"] is not None) is not grid  # the other kind: empty
        failed = grid and r["safety.following_error"] == 1e-6
        if failed:
            assert str(r["error"]).startswith("FOLLOWING_ERROR: following error"), r["error"]
            assert all(r[f"{n}_rmse_true"] is None for n in OBSERVERS)
        else:
            assert r["error"] == "", r["error"]
            for n in OBSERVERS:
                for m in ("enc", "true"):
                    v = r[f"{n}_rmse_{m}"]
                    assert isinstance(v, float) and math.isfinite(v) and v >= 0.0, (name, n, m, v)
        assert isinstance(r["certified"], bool)
    assert cases["grid-0001"]["certified"] is True  # Table 2's gain on Table 1's plant
    assert all(str(r["worker"]).startswith("tcp://127.0.0.1:") and float(r["seconds"]) > 0 for r in rows)
    # the conventional observer is off by the friction it ignores (the paper's metric shows it at any resolution)
    ok = [r for r in rows if not r["error"]]
    assert all(float(r["proposed_rmse_enc"]) < float(r["conventional_rmse_enc"]) for r in ok)


def test_parquet_and_report(local: tuple[Path, list[Row]]) -> None:
    import pyarrow.parquet as pq

    out, rows = local
    table = pq.read_table(out / PARQUET).to_pylist()
    assert [r["case"] for r in table] == [r["case"] for r in rows]
    assert table == rows  # numbers as float64, certified as bool, empty numbers as nulls
    report = (out / "report.md").read_text(encoding="utf-8")
    for heading in ("## Headline", "## Grid", "### RMSE against `loop.rate`", "## Monte Carlo", "### Distribution",
                    "### Sensitivity", "Spearman", "## Failed cases", "FOLLOWING_ERROR"):
        assert heading in report, heading
    for png in ("grid_loop_rate.png", "grid_encoder_resolution.png", "grid_safety_following_error.png",
                "mc_distribution.png", "mc_plant_k1.png", "mc_plant_f_c.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        assert f"]({png})" in report


def test_a_second_study_into_the_same_dir_or_a_changed_spec_is_refused(local: tuple[Path, list[Row]],
                                                                       tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out, _ = local
    before = (out / RESULTS).read_bytes()
    (tmp_path / "spec.yaml").write_text(SPEC, encoding="utf-8")
    assert study(tmp_path, "--out", str(out)) == 2
    assert "holds a study already" in capsys.readouterr().err
    (tmp_path / "spec.yaml").write_text(SPEC.replace("samples: 3", "samples: 4"), encoding="utf-8")
    assert study(tmp_path, "--out", str(out), "--resume") == 2
    assert "--resume: the spec changed since the study in" in capsys.readouterr().err
    assert (out / RESULTS).read_bytes() == before


def test_grid_case_equals_hil_run_emulate_lockstep(local: tuple[Path, list[Row]], tmp_path: Path) -> None:
    """grid-0001 (500 Hz, 65536 counts/rev) against ``hil run --rate 500`` on the same configuration file."""
    _, rows = local
    row = next(r for r in rows if r["case"] == "grid-0001")
    assert (row["loop.rate"], row["encoder.resolution"], row["safety.following_error"]) == (500.0, 65536.0, 0.5)
    text = PAPER.read_text(encoding="utf-8")
    cfg = tmp_path / "coarse.yaml"
    cfg.write_text(text.replace("resolution: 8388608 counts/rev", "resolution: 65536 counts/rev"), encoding="utf-8")
    summary = tmp_path / "summary.json"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(cfg), "--emulate", "--lockstep",
                        "--rate", "500", "--duration", str(DURATION), "--log", str(tmp_path / "run.mcap"),
                        "--summary-json", str(summary)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    errors = json.loads(summary.read_text(encoding="utf-8"))["errors"]
    for n in OBSERVERS:
        assert row[f"{n}_rmse_enc"] == errors["vs_load_encoder"][n]["rmse_rad"], n
        assert row[f"{n}_rmse_true"] == errors["vs_true_link_angle"][n]["rmse_rad"], n


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """``dask scheduler`` and one single-threaded ``dask worker`` on 127.0.0.1, ports of their own; torn down."""
    port, worker_port = free_tcp_port(), free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = Path(sys.executable).with_name("dask")
    log = open(tmp_path / "dask.log", "wb")  # noqa: SIM115 - closed below
    http = ("--no-dashboard", "--dashboard-address", "127.0.0.1:0")  # their HTTP servers too: loopback, a free port
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port), *http],
                              stdout=log, stderr=subprocess.STDOUT)]
    try:
        procs.append(subprocess.Popen([str(dask), "worker", address, "--host", "127.0.0.1", "--worker-port",
                                       str(worker_port), "--nthreads", "1", "--nworkers", "1", "--no-nanny", *http],
                                      stdout=log, stderr=subprocess.STDOUT, cwd=ROOT))
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(1, timeout=60)
        yield address, f"tcp://127.0.0.1:{worker_port}"
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


def test_study_on_a_separate_scheduler_interrupted_then_resumed(dask_cluster: tuple[str, str],
                                                                 local: tuple[Path, list[Row]],
                                                                 tmp_path: Path) -> None:
    address, worker = dask_cluster
    (tmp_path / "spec.yaml").write_text(SPEC, encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "study", "--config", str(PAPER), "--spec",
                             str(tmp_path / "spec.yaml"), "--out", str(out), "--scheduler", address],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 180
    while time.monotonic() < end and proc.poll() is None:  # SIGINT once the first row is on disk
        if (out / RESULTS).exists() and (out / RESULTS).read_text(encoding="utf-8").count("\n") >= 2:
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.01)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "stopped by SIGINT" in err and "--resume runs the rest" in err
    _, first = read_results(out / RESULTS)
    assert 1 <= len(first) < N_CASES
    assert not (out / "report.md").exists()
    assert main(["study", "--config", str(PAPER), "--spec", str(tmp_path / "spec.yaml"), "--out", str(out),
                 "--scheduler", address, "--resume"]) == 0
    _, rows = read_results(out / RESULTS)
    assert [r["case"] for r in rows[:len(first)]] == [r["case"] for r in first]  # kept, then the rest appended
    assert len(rows) == N_CASES and {r["worker"] for r in rows} == {worker}
    assert by_case(rows) == by_case(local[1])  # the same results on either cluster, interrupted or not
    assert (out / "report.md").exists()
    assert (out / PARQUET).exists()
