"""The calibration file as a product: its model, loading it, applying it to a recording.

Two round trips: a one-axis session (below) and a two-axis one (slow: the whole model,
E included, against the true specific force and rate).

The one-axis round trip: a simulated session (axis north, so the rotor's accelerometer is
resolved across the axis and prior-limited along it) writes its calibration; `bench
apply` corrects the recording's raw counts with it; the corrected stream's residual
bias, against the simulation's true bias, is within the file's own sigma.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from common.calibration import CalibrationError, load_calibration, parse_calibration
from common.config import DEFAULT_BENCH_TOML
from recordings.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]


def north_bench(seed: int = 3) -> str:
    text = DEFAULT_BENCH_TOML.replace('axis = "up"', 'axis = "north"', 1)
    text = text.replace("seed = 1", f"seed = {seed}", 1)
    text = text.replace('name = "stator"\n', 'name = "stator"\nserial = "SN-S-0001"\n', 1)
    return text.replace('name = "rotor"\n', 'name = "rotor"\nserial = "SN-R-0002"\n', 1)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("apply")
    (d / "bench.toml").write_text(north_bench())
    r = bench(
        "run", "bench.toml", "--sim", "--duration", "60", "--out", "s.mcap",
        "--calibration", "cal.toml", "-q", cwd=d,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return d


def test_the_file_names_the_sensor_its_sessions_and_software(calibrated):
    cal = load_calibration(calibrated / "cal.toml")
    assert cal.format == 2 and cal.software.startswith("modbench ")
    assert cal.sessions == ("s.mcap",)
    assert cal.sensor("SN-R-0002").role == "rotor"
    assert cal.sensor("stator").serial == "SN-S-0001"
    rec = read_recording(calibrated / "s.mcap", truth=False)
    assert '"serial": "SN-R-0002"' in rec.metadata["sensors"]["rotor"]


def test_a_prior_limited_direction_is_not_written_as_measured(calibrated):
    doc = tomllib.loads((calibrated / "cal.toml").read_text())
    rotor = doc["rotor"]
    # the rotor's accelerometer along the (horizontal) turntable axis: prior-limited
    U = np.array(rotor["accel_bias_unresolved_directions"])
    assert U.shape == (1, 3)
    axis_in_sensor = np.array(rotor["mount"]).T @ [0, 0, 1]
    assert abs(U[0] @ axis_in_sensor) > 0.9
    b = np.array(rotor["accel_bias_mps2"])
    est = np.array(rotor["accel_bias_estimate_mps2"])
    assert abs(b @ U[0]) < 1e-8 < 1e-4 < abs(est @ U[0])  # the applied bias has none of it
    # the gyros are resolved: applied = estimate, small posterior/prior ratios
    assert rotor["gyro_bias_status"] == ["resolved"] * 3
    assert max(rotor["gyro_bias_sigma_ratio"]) < 0.1


def test_apply_leaves_residual_biases_within_sigma_of_the_truth(calibrated):
    d = calibrated
    r = bench("apply", "cal.toml", "s.mcap", "--out", "c.mcap", cwd=d)
    assert r.returncode == 0, r.stdout + r.stderr
    cal = load_calibration(d / "cal.toml")
    raw = read_recording(d / "s.mcap")
    out = read_recording(d / "c.mcap", truth=False)
    assert out.complete and set(out.metadata) >= {"corrected"}
    corrected = _corrected_arrays(d / "c.mcap")
    checked = 0
    for name, imu in raw.imu.items():
        s = cal.sensor(name)
        tr = raw.truth[name]
        t = imu.t_ns
        last = t > t[-1] - 5e9  # the calibration is the bias at the session's end
        a, g = corrected[name]
        assert a.shape == imu.accel.shape
        for kind, z, c in (("accel", imu.accel, a), ("gyro", imu.gyro, g)):
            tri = s.triad(kind)
            true_b = np.column_stack(
                [np.interp(t, tr.t_ns, getattr(tr, f"{kind}_bias")[:, i]) for i in range(3)]
            )
            # what a perfectly corrected stream would read: the same samples less the truth
            ideal = tri.correct(z - true_b + tri.bias)
            resid = (c[last] - ideal[last]).mean(axis=0)
            ratio = np.abs(resid) / tri.sigma
            assert np.all(ratio < 4.0), (name, kind, resid, tri.sigma)
            if name == "rotor" and kind == "accel":  # across the axis: resolved, tens of ug
                rb, cb = s.mount @ resid, s.mount @ tri.cov @ s.mount.T
                sb = np.sqrt(np.diag(cb))[:2]
                assert np.all(np.abs(rb[:2]) < 4 * sb) and np.all(sb < 2e-3), (rb, sb)
            if kind == "gyro":  # and it did correct: hundreds of deg/h gone
                assert np.all(np.abs(resid) < 0.02 * np.abs(true_b[last].mean(axis=0)))
            checked += 1
    assert checked == 4


def test_apply_to_csv_matches_the_mcap(calibrated):
    d = calibrated
    r = bench("apply", "cal.toml", "s.mcap", "--out", "c.csv", "--csv", cwd=d)
    assert r.returncode == 0, r.stderr
    rows = (d / "c.csv").read_text().splitlines()
    assert rows[0].startswith("sensor,t_ns,accel_x_mps2")
    first = rows[1].split(",")
    corrected = _corrected_arrays(d / "c.mcap") if (d / "c.mcap").exists() else None
    if corrected is not None:
        a, g = corrected[first[0]]
        np.testing.assert_allclose([float(x) for x in first[2:5]], a[0], rtol=1e-8)
    r = bench("apply", "cal.toml", "s.mcap", "--out", "c.csv", "--csv", cwd=d)
    assert r.returncode == 2 and "already exists" in r.stderr and "Traceback" not in r.stderr


def _corrected_arrays(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from recordings.reader import Recording, iter_records
    from recordings.schemas import IMU_CORRECTED_BLOCK

    parts: dict[str, list] = {}
    for topic, data in iter_records(path, Recording(path)):
        if topic.startswith("/corrected/"):
            m = IMU_CORRECTED_BLOCK.decode(data)
            parts.setdefault(topic.split("/")[2], []).append(m)
    return {
        k: (
            np.concatenate([m["accel"] for m in v]).reshape(-1, 3),
            np.concatenate([m["gyro"] for m in v]).reshape(-1, 3),
        )
        for k, v in parts.items()
    }


def test_correct_inverts_the_sensor_model():
    rng = np.random.default_rng(2)
    doc = {
        "format": 2,
        "rotor": {
            "accel_bias_mps2": [0.1, -0.2, 0.05],
            "accel_bias_sigma_mps2": [1e-3] * 3,
            "gyro_bias_rad_s": [0.01, 0.0, -0.02],
            "gyro_bias_sigma_rad_s": [1e-5] * 3,
            "accel_scale_misalignment": (rng.normal(size=(3, 3)) * 1e-3).tolist(),
            "gyro_scale_misalignment": (rng.normal(size=(3, 3)) * 1e-3).tolist(),
        },
    }
    s = parse_calibration(doc, "<test>").sensor("rotor")
    v = rng.normal(size=(50, 3))
    for kind in ("accel", "gyro"):
        tri = s.triad(kind)
        np.testing.assert_allclose(tri.correct(tri.distort(v)), v, atol=1e-12)
    mount = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    doc["rotor"]["mount"] = mount.tolist()
    s = parse_calibration(doc, "<test>").sensor("rotor")
    a, g = s.apply(s.accel.distort(v), s.gyro.distort(v), frame="bench")
    np.testing.assert_allclose(a, v @ mount.T, atol=1e-12)


def test_a_format_1_file_still_loads():
    text = """\
# modbench calibration (SI units: m/s^2, rad/s; each sensor's own axes)
created_utc = "2026-01-01T00:00:00+00:00"
session = "a.mcap, b.mcap"
model = "two-sensor"
base = "still"
unobservable = []

[rotor]
accel_bias_mps2 = [0.01, 0.02, 0.03]
accel_bias_sigma_mps2 = [0.001, 0.001, 0.001]
gyro_bias_rad_s = [0.001, 0.002, 0.003]
gyro_bias_sigma_rad_s = [1e-05, 1e-05, 1e-05]
temperature_c = 27.9
"""
    cal = parse_calibration(tomllib.loads(text), "old.toml")
    assert cal.format == 1 and cal.sessions == ("a.mcap", "b.mcap")
    s = cal.sensor("rotor")
    np.testing.assert_allclose(s.accel.correct([[0.01, 0.02, 0.03]]), [[0, 0, 0]], atol=1e-15)
    assert s.accel.cov[0, 0] == pytest.approx(1e-6)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda d: d.update(format=9), "format: 9 is not allowed; allowed: 1, 2"),
        (lambda d: d["rotor"].update(accel_bias_mps2=[1, 2]), "rotor.accel_bias_mps2: expected"),
        (lambda d: d["rotor"].update(gyro_bias_rad_s=[1, "x", 2]), "rotor.gyro_bias_rad_s"),
        (lambda d: d["rotor"].update(accel_bias_sigma_mps2=[1, float("nan"), 2]), "finite"),
        (lambda d: d.pop("rotor"), "not a modbench calibration file"),
        (lambda d: d["rotor"].update(gyro_scale_misalignment=np.eye(3).tolist()), "below 0.5"),
        (
            lambda d: d["rotor"].update(noise={"gyro_noise": 1e-4}),
            "rotor.noise.gyro_noise: unknown",
        ),
        (lambda d: d["rotor"].update(noise={"gyro_noise_density": -1}), "above 0"),
    ],
)
def test_bad_calibration_files_are_refused_naming_file_and_key(edit, words):
    doc = {
        "format": 2,
        "rotor": {
            "accel_bias_mps2": [0.0] * 3,
            "accel_bias_sigma_mps2": [1e-3] * 3,
            "gyro_bias_rad_s": [0.0] * 3,
            "gyro_bias_sigma_rad_s": [1e-5] * 3,
        },
    }
    edit(doc)
    with pytest.raises(CalibrationError, match="bad.toml") as e:
        parse_calibration(doc, "bad.toml")
    assert words in str(e.value)


def test_apply_refuses_bad_input_in_one_line(tmp_path, calibrated):
    (tmp_path / "junk.toml").write_text("this is = = not toml")
    (tmp_path / "other.toml").write_text(
        (calibrated / "cal.toml").read_text().replace("SN-R-0002", "SN-R-9999")
    )
    rec = str(calibrated / "s.mcap")
    for args, words in [
        (["junk.toml", rec, "--out", "x.mcap"], "junk.toml: not a calibration file"),
        (["nope.toml", rec, "--out", "x.mcap"], "nope.toml: no such calibration file"),
        (["other.toml", rec, "--out", "x.mcap"], "another sensor's calibration"),
        ([str(calibrated / "cal.toml"), "junk.toml", "--out", "x.mcap"], "not an MCAP file"),
    ]:
        r = bench("apply", *args, cwd=tmp_path)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert words in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "x.mcap").exists()
        assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_the_table_marks_status_picks_units_by_size_and_adds_bench_rows():
    from estimator.report import EstimateResult, SensorResult

    ug, dph = 9.80665e-6, np.pi / 180 / 3600
    c = np.sqrt(1 / 3)
    mount = np.array([[c * np.sqrt(1.5), -c * np.sqrt(1.5), 0], [c / np.sqrt(2), c / np.sqrt(2),
                      -np.sqrt(2 / 3)], [c, c, c]])  # fmt: skip
    s = SensorResult(
        "rotor",
        np.array([300.0, -200.0, 100.0]) * ug,  # below 1 mg: micro-g
        np.eye(3) * (30 * ug) ** 2,
        np.array([7.0, 0.0, 0.0]) * 3600 * dph,  # 7 deg/s: an MPU-6050's offset, deg/s
        np.eye(3) * (2 * dph) ** 2,
        25.0,
        mount=mount,
        accel_prior_cov=np.eye(3) * (0.05) ** 2,
        gyro_prior_cov=np.eye(3) * (0.1) ** 2,
        accel_unresolved=np.array([mount[2]]),  # along the turntable axis
    )
    res = EstimateResult("two-sensor", "still", 10, {"rotor": s}, [])
    rows = res.table().splitlines()
    accel = [r for r in rows if r.startswith("rotor   accel")]
    assert all("(ug)" in r for r in accel) and len(accel) == 6  # sensor axes, then x_T..z_T
    assert [r.split()[3] for r in accel[3:]] == ["x_T", "y_T", "z_T"]
    assert [r.split()[6] for r in accel[3:]] == ["resolved", "resolved", "prior-limited"]
    assert all(r.split()[6] == "prior-limited" for r in accel[:3])  # the axis leans on each
    gyro = [r for r in rows if r.startswith("rotor   gyro")]
    assert all("(deg/s)" in r and "resolved" in r for r in gyro)
    # the digits follow the sigma's size: 2 deg/h is 0.000556 deg/s, three digits of it
    assert [r.split()[4:6] for r in gyro] == [["7.000000", "0.000556"]] + [
        ["0.000000", "0.000556"]
    ] * 2
    assert [r.split()[5] for r in accel[:3]] == ["30.000"] * 3  # 30 ug: three decimals
    forced = res.table({"accel": "mg", "gyro": "deg/h"})
    assert "accel (mg)" in forced and "gyro (deg/h)" in forced and "(ug)" not in forced


@pytest.mark.slow
def test_a_two_axis_calibration_applied_leaves_its_own_sigma_against_the_truth(tmp_path):
    """The whole model, E included: the corrected stream against the true specific force
    and rate turned into the nominal sensor axes (M^T M_true), over the last 30 s."""
    import json

    r = bench("calibrate", "--two-axis", "--duration", "3m", "--out", "c", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    cal = load_calibration(tmp_path / "c" / "calibration.toml")
    rec = read_recording(tmp_path / "c" / "1-two-axis.mcap")
    consts = {k: json.loads(v) for k, v in rec.metadata["truth"].items()}
    for name, imu in rec.imu.items():
        s = cal.sensor(name)
        assert np.any(s.accel.E) and np.any(s.gyro.E)  # a two-axis file carries E
        tr = rec.truth[name]
        R = s.mount.T @ np.array(consts[name]["mount_true"])
        idx = np.searchsorted(imu.t_ns, tr.t_ns)
        ok = idx < imu.n
        a, g = s.apply(imu.accel[idx[ok]], imu.gyro[idx[ok]])
        last = tr.t_ns[ok] > tr.t_ns[-1] - 30e9
        for kind, c, truth in (("accel", a, tr.specific_force), ("gyro", g, tr.rate)):
            tri = s.triad(kind)
            ref = truth[ok] @ R.T
            resid = (c - ref)[last].mean(axis=0)
            # the bias's sigma and E's, each term as if independent, at this window's v
            sig = np.sqrt(tri.sigma**2 + tri.E_sigma**2 @ (ref[last] ** 2).mean(axis=0))
            assert np.all(np.abs(resid) < 4 * sig), (name, kind, resid / sig)
            if name == "rotor":  # and it corrected: uncorrected, bias and E v are far larger
                z = (imu.accel if kind == "accel" else imu.gyro)[idx[ok]]
                before = (z - ref)[last].mean(axis=0)
                assert np.linalg.norm(resid) < 0.2 * np.linalg.norm(before), (resid, before)
