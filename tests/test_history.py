"""The calibration history: changes in sigmas, stale and out-of-family flags, several
processes writing one store at once, and `bench run --calibration` recording into it."""

from __future__ import annotations

import json
import multiprocessing as mp
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from bench import history
from estimator.report import EstimateResult, SensorResult

ROOT = Path(__file__).resolve().parents[1]
UG, DPH = 9.80665e-6, np.pi / 180 / 3600


def result(serial: str, accel_ug: float, gyro_dph: float, sigma_ug=20.0, sigma_dph=1.5):
    """A fully resolved two-sensor result (the rotor carries ``serial``)."""
    sensors = {}
    for role, sn in (("rotor", serial), ("stator", f"{serial}-S")):
        sensors[role] = SensorResult(
            role,
            np.full(3, accel_ug * UG),
            np.eye(3) * (sigma_ug * UG) ** 2,
            np.full(3, gyro_dph * DPH),
            np.eye(3) * (sigma_dph * DPH) ** 2,
            25.0,
            name=role,
            serial=sn,
            chip="ICM-42688-P",
            accel_prior_cov=np.eye(3) * (0.01) ** 2,
            gyro_prior_cov=np.eye(3) * (0.005) ** 2,
        )
    return EstimateResult("two-sensor", "still", 10, sensors, [], session="a.mcap, b.mcap")


def test_changes_in_sigmas_and_the_flags(tmp_path):
    db = tmp_path / "h.sqlite"
    old = (datetime.now(UTC) - timedelta(days=400)).isoformat(timespec="seconds")
    mid = (datetime.now(UTC) - timedelta(days=300)).isoformat(timespec="seconds")
    history.record(db, result("SN1", 100, 50), calibration_file="c1.toml", simulated=True,
                   created_utc=old)  # fmt: skip
    # 10 ug later, sigma 20 ug each: 10 / (20 sqrt 2) = 0.35 sigma; gyro 1.5 deg/h: 0.71
    history.record(db, result("SN1", 110, 51.5), calibration_file="c2.toml", simulated=True,
                   created_utc=mid)  # fmt: skip
    es = history.entries(db, "SN1")
    assert [Path(e.calibration_file).name for e in es] == ["c1.toml", "c2.toml"]
    assert all(Path(e.calibration_file).is_absolute() for e in es)  # a shared store
    assert es[0].change_sigma == {"accel": None, "gyro": None}
    assert es[1].change_sigma["accel"] == pytest.approx(10 / (20 * 2**0.5), rel=1e-9)
    assert es[1].change_sigma["gyro"] == pytest.approx(1.5 / (1.5 * 2**0.5), rel=1e-9)
    assert not any(e.out_of_family for e in es)
    assert history.stale(es[-1], 180) and not history.stale(es[-1], 400)
    # a jump far beyond both sigmas: out of family, today: not stale
    history.record(db, result("SN1", 400, 51.5), calibration_file="c3.toml", simulated=True)
    es = history.entries(db, "SN1")
    assert es[-1].out_of_family and es[-1].change_sigma["accel"] > 10
    assert not history.stale(es[-1], 180)
    # the stator is its own sensor, keyed by its own serial
    assert len(history.entries(db, "SN1-S")) == 3 and len(history.entries(db)) == 6


def test_a_simulated_sensor_is_not_the_real_one_of_its_name(tmp_path):
    """A simulated "SN1" and a real one share a name, not a trend: each change is
    against the same kind's previous calibration; asking for the name lists both."""
    db = tmp_path / "h.sqlite"
    history.record(db, result("SN1", 100, 50), calibration_file="real1.toml", simulated=False)
    history.record(db, result("SN1", 900, 50), calibration_file="sim.toml", simulated=True)
    history.record(db, result("SN1", 110, 50), calibration_file="real2.toml", simulated=False)
    es = history.entries(db, "SN1")
    assert sorted(Path(e.calibration_file).name for e in es) == [
        "real1.toml",
        "real2.toml",
        "sim.toml",
    ]
    real2 = next(e for e in es if Path(e.calibration_file).name == "real2.toml")
    sim = next(e for e in es if e.simulated)
    assert real2.change_sigma["accel"] == pytest.approx(10 / (20 * 2**0.5), rel=1e-9)
    assert not real2.out_of_family  # not judged against the simulated 900 ug
    assert sim.change_sigma == {"accel": None, "gyro": None}  # the first simulated one
    assert history.sensor_key("SN1", "rotor", simulated=True) == "sim:SN1"
    assert history.sensor_key(None, "rotor", simulated=True) == "sim:name:rotor"


def test_prior_limited_axes_do_not_count_as_change(tmp_path):
    db = tmp_path / "h.sqlite"
    a, b = result("SN2", 100, 50), result("SN2", 5000, 50)
    b.sensors["rotor"].accel_unresolved = np.array([[0.0, 0.0, 1.0]])
    b.sensors["rotor"].accel_cov = np.diag([20.0, 20.0, 5000.0]) ** 2 * UG**2
    for r in (a, b):
        history.record(db, r, calibration_file=None, simulated=False)
    last = history.entries(db, "SN2")[-1]
    assert last.data["accel"]["status"] == ["resolved", "resolved", "prior-limited"]
    # x and y changed by 4900 ug: far beyond; z (prior-limited) is not compared
    assert last.out_of_family


def _writer(args) -> int:
    db, k, n = args
    for i in range(n):
        history.record(
            Path(db), result(f"P{k}", 100 + i, 50), calibration_file=f"{k}-{i}", simulated=True
        )
    return k


def test_several_processes_writing_at_once_do_not_corrupt_the_store(tmp_path):
    db = tmp_path / "shared.sqlite"
    procs, per = 4, 15
    ctx = mp.get_context("spawn")
    with ctx.Pool(procs) as pool:
        done = pool.map(_writer, [(str(db), k, per) for k in range(procs)])
    assert sorted(done) == list(range(procs))
    assert history.integrity_ok(db)
    es = history.entries(db)
    assert len(es) == procs * per * 2  # every calibration, both sensors, none lost
    assert len({e.id for e in es}) == len(es)
    for k in range(procs):  # each writer's own order kept
        files = [Path(e.calibration_file).name for e in history.entries(db, f"P{k}")]
        assert sorted(files, key=lambda f: int(f.split("-")[1])) == files
        assert len(files) == per


def test_bench_run_records_and_bench_history_lists(tmp_path):
    db = tmp_path / "store.sqlite"
    cfg = tmp_path / "b.toml"
    r = bench("config", "default", "--out", str(cfg), cwd=tmp_path)
    assert r.returncode == 0
    text = cfg.read_text().replace('name = "rotor"\n', 'name = "rotor"\nserial = "R-77"\n', 1)
    cfg.write_text(text)
    env = {"MODBENCH_HISTORY": str(db)}
    for k in (1, 2):
        r = bench("run", "b.toml", "--duration", "3", "--out", f"s{k}.mcap", "--calibration",
                  f"c{k}.toml", "-q", cwd=tmp_path, env_extra=env)  # fmt: skip
        assert r.returncode == 0, r.stderr
    r = bench("history", "R-77", "--json", cwd=tmp_path, env_extra=env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    cals = out["sensors"]["sim:R-77"]["calibrations"]  # simulated: its own key
    assert [Path(c["calibration_file"]).name for c in cals] == ["c1.toml", "c2.toml"]
    assert all(Path(c["calibration_file"]).is_absolute() for c in cals)
    assert cals[0]["simulated"] and set(cals[1]["change_sigma"]) == {"accel", "gyro"}
    assert out["sensors"]["sim:R-77"]["stale"] is False
    r = bench("history", "--db", str(db), cwd=tmp_path)
    assert r.returncode == 0 and "sim:R-77 (rotor, ICM-42688-P)" in r.stdout
    assert "sim:name:stator" in r.stdout  # a sensor without a serial: keyed by its name


def test_bench_history_refuses_in_one_line(tmp_path):
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    for args, words in [
        (["--db", "none.sqlite"], "no calibration history yet"),
        (["--db", "junk.sqlite"], "not a calibration history"),
    ]:
        r = bench("history", *args, cwd=tmp_path)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
    history.record(tmp_path / "h.sqlite", result("A", 1, 1), calibration_file=None, simulated=True)
    r = bench("history", "nobody", "--db", "h.sqlite", cwd=tmp_path)
    assert r.returncode == 2 and "no calibration of sensor 'nobody'" in r.stderr
