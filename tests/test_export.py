"""Exports: Kalibr and OpenVINS YAML, imucal (checked with the real imucal package),
and a recording as ROS 2 sensor_msgs/msg/Imu (read back with the mcap library's ROS 2
decoder)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from bench.export import export_calibration, rq
from common.calibration import CalibrationError, load_calibration
from common.specs import CHIP_SPECS
from recordings.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]
yaml = pytest.importorskip("yaml")


def two_axis_like(tmp_path: Path) -> Path:
    """A format-2 file with a full E per triad, as a two-axis bench writes."""
    rng = np.random.default_rng(4)

    def m(a):
        return "[" + ", ".join("[" + ", ".join(f"{x:.12g}" for x in r) + "]" for r in a) + "]"

    Ea, Eg = rng.normal(size=(3, 3)) * 2e-3, rng.normal(size=(3, 3)) * 2e-3
    text = f"""format = 2
software = "modbench test"
created_utc = "2026-12-15T00:00:00+00:00"
sessions = ["x.mcap"]
[rotor]
name = "rotor"
serial = "SN-7"
chip = "MPU-6050"
odr_hz = 500
accel_bias_mps2 = [0.1, -0.05, 0.2]
accel_bias_sigma_mps2 = [1e-4, 1e-4, 1e-4]
gyro_bias_rad_s = [0.05, -0.02, 0.01]
gyro_bias_sigma_rad_s = [1e-6, 1e-6, 1e-6]
accel_scale_misalignment = {m(Ea)}
gyro_scale_misalignment = {m(Eg)}

[rotor.noise]
gyro_noise_density = 1.1e-4
"""
    p = tmp_path / "cal2.toml"
    p.write_text(text)
    return p


def test_imucal_loads_and_applies_the_export_as_modbench_does(tmp_path):
    management = pytest.importorskip("imucal.management")
    cal_path = two_axis_like(tmp_path)
    r = bench("export", str(cal_path), "--format", "imucal", "--out", "ic.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    info = management.load_calibration_info(tmp_path / "ic.json")
    assert type(info).__name__ == "TurntableCalibrationInfo"
    s = load_calibration(cal_path).sensor("SN-7")
    rng = np.random.default_rng(0)
    acc = rng.normal(size=(200, 3)) * 9.8
    gyr = rng.normal(size=(200, 3)) * 0.5
    a_ref, g_ref = s.apply(acc, gyr)
    a_ic, g_ic = info.calibrate(acc, np.degrees(gyr), "m/s^2", "deg/s")
    np.testing.assert_allclose(a_ic, a_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.radians(g_ic), g_ref, rtol=1e-10, atol=1e-14)
    assert np.max(np.abs(a_ref - acc)) > 0.01  # the calibration did something
    # imucal refuses data in another unit: the export says what it expects
    with pytest.raises(ValueError, match="unit"):
        info.calibrate(acc, gyr, "m/s^2", "rad/s")


def test_kalibr_yaml_has_the_noise_in_kalibr_units_and_says_where_from(tmp_path):
    cal_path = two_axis_like(tmp_path)
    text, _ = export_calibration(cal_path, "kalibr")
    doc = yaml.safe_load(text)
    si = CHIP_SPECS["MPU-6050"].si()
    assert doc["update_rate"] == 500 and doc["rostopic"] == "/rotor/imu/data_raw"
    assert doc["gyroscope_noise_density"] == pytest.approx(1.1e-4, rel=1e-5)  # measured
    # Kalibr's continuous-time density is the datasheet's one-sided ND / sqrt(2)
    nd = si["accel_noise_density"] / math.sqrt(2)
    assert doc["accelerometer_noise_density"] == pytest.approx(nd, rel=1e-5)
    assert doc["accelerometer_random_walk"] == pytest.approx(si["accel_random_walk"], rel=1e-5)
    assert doc["gyroscope_random_walk"] == pytest.approx(si["gyro_random_walk"], rel=1e-5)
    lines = {ln.split(":")[0]: ln for ln in text.splitlines() if not ln.startswith("#")}
    assert "measured" in lines["gyroscope_noise_density"]
    assert "datasheet default (MPU-6050" in lines["accelerometer_noise_density"]
    assert "m/s^3/sqrt(Hz)" in lines["accelerometer_random_walk"]


def test_openvins_intrinsics_are_upper_triangular_times_a_rotation(tmp_path):
    cal_path = two_axis_like(tmp_path)
    text, s = export_calibration(cal_path, "openvins")
    assert text.startswith("%YAML:1.0\n")  # OpenCV's FileStorage header
    imu = yaml.safe_load(text.split("\n", 1)[1])["imu0"]
    assert imu["model"] == "kalibr"
    for kind, T, R in (("gyro", "Tw", "R_IMUtoGYRO"), ("accel", "Ta", "R_IMUtoACC")):
        Tm, Rm = np.array(imu[T]), np.array(imu[R])
        assert np.allclose(np.tril(Tm, -1), 0) and np.all(np.diag(Tm) > 0)
        np.testing.assert_allclose(Rm @ Rm.T, np.eye(3), atol=1e-10)
        np.testing.assert_allclose(Tm @ Rm, np.eye(3) + s.triad(kind).E, atol=1e-10)
    assert np.array(imu["Tg"]).shape == (3, 3) and np.array(imu["T_i_b"]).shape == (4, 4)


def test_rq_of_random_matrices():
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = np.eye(3) + rng.normal(size=(3, 3)) * 0.05
        T, R = rq(A)
        np.testing.assert_allclose(T @ R, A, atol=1e-12)
        assert np.linalg.det(R) > 0


@pytest.fixture(scope="module")
def short_session(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ros2")
    r = bench(
        "run", "--sim", "--duration", "3", "--out", "s.mcap", "--calibration", "s.toml", "-q",
        cwd=d,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return d


def test_ros2_export_reads_back_with_the_mcap_ros2_decoder(short_session):
    pytest.importorskip("mcap_ros2")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    d = short_session
    r = bench("export", "s.mcap", "--ros2", "--out", "ros.mcap", cwd=d)
    assert r.returncode == 0, r.stderr
    rec = read_recording(d / "s.mcap", truth=False)
    got: dict[str, list] = {}
    with open(d / "ros.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _msg, m in reader.iter_decoded_messages():
            assert schema.name == "sensor_msgs/msg/Imu" and schema.encoding == "ros2msg"
            got.setdefault(channel.topic, []).append(m)
    assert set(got) == {f"/{n}/imu/data_raw" for n in rec.imu}
    wall0 = int(rec.metadata["session"]["wall_time_ns"])
    for name, imu in rec.imu.items():
        ms = got[f"/{name}/imu/data_raw"]
        assert len(ms) == imu.n
        g = np.array(
            [[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in ms]
        )
        a = np.array(
            [
                [m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                for m in ms
            ]
        )  # noqa: E501
        np.testing.assert_allclose(g, imu.gyro, rtol=1e-12)
        np.testing.assert_allclose(a, imu.accel, rtol=1e-12)
        assert all(m.header.frame_id == name for m in ms)
        assert all(m.orientation_covariance[0] == -1 for m in ms)
        stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in ms])
        np.testing.assert_array_equal(np.diff(stamps), np.diff(imu.t_ns))
        assert abs(stamps[0] - wall0) < 10e9  # wall clock, not the session's clock
        nd = CHIP_SPECS["ICM-42688-P"].si()["gyro_noise_density"]
        cov = np.array(ms[0].angular_velocity_covariance).reshape(3, 3)
        np.testing.assert_allclose(cov, np.eye(3) * nd**2 * 1000 / 2, rtol=1e-12)
        assert math.isclose(float(np.mean(a[:, 2]) if name == "stator" else 9.8), 9.8, rel_tol=0.02)


def test_ros2_export_with_a_calibration_carries_the_corrected_samples(short_session):
    from recordings.derived import DerivedWriter  # noqa: F401 - the writer under test
    from recordings.reader import Recording, iter_records
    from recordings.ros2_imu import decode_imu

    d = short_session
    r = bench("export", "s.mcap", "--ros2", "--calibration", "s.toml", "--out", "rc.mcap", cwd=d)
    assert r.returncode == 0, r.stderr
    s = load_calibration(d / "s.toml").sensor("rotor")
    imu = read_recording(d / "s.mcap", truth=False).imu["rotor"]
    a_ref, g_ref = s.apply(imu.accel, imu.gyro)
    msgs = [decode_imu(raw) for t, raw in iter_records(d / "rc.mcap", Recording(d / "rc.mcap"))
            if t == "/rotor/imu/data_raw"]  # fmt: skip
    g = np.array([m["angular_velocity"] for m in msgs])
    np.testing.assert_allclose(g, g_ref, rtol=1e-12)
    meta = read_recording(d / "rc.mcap", truth=False).metadata["modbench_export"]
    assert json.loads(meta["corrected"]) is True


def test_export_refuses_bad_requests_in_one_line(short_session):
    d = short_session
    for args, words in [
        (["s.toml"], "give --format FORMAT"),
        (["s.toml", "--format", "kalibr", "--ros2"], "give --format FORMAT"),
        (["s.mcap", "--ros2"], "--ros2 needs --out"),
        (["s.toml", "--format", "kalibr", "--sensor", "nobody"], "no sensor 'nobody'"),
        (["s.mcap", "--format", "kalibr"], "not a calibration file"),
        (["s.toml", "--ros2", "--out", "x.mcap"], "not an MCAP file"),
        (["s.mcap", "--ros2", "--out", "s.mcap"], "is also s.mcap"),
    ]:
        r = bench("export", *args, cwd=d)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert words in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    assert not (d / "x.mcap").exists()


CHECKER = ROOT / "tools" / "mcap-check"


@pytest.mark.skipif(
    shutil.which("node") is None or not (CHECKER / "node_modules").is_dir(),
    reason="node or tools/mcap-check/node_modules absent (npm ci --prefix tools/mcap-check)",
)
def test_foxglove_s_own_decoder_reads_the_ros2_export(short_session):
    d = short_session
    if not (d / "ros.mcap").exists():
        assert bench("export", "s.mcap", "--ros2", "--out", "ros.mcap", cwd=d).returncode == 0
    r = subprocess.run(
        [shutil.which("node"), str(CHECKER / "check.mjs"), str(d / "ros.mcap")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    import re

    for name in ("rotor", "stator"):
        m = re.search(
            rf"/{name}/imu/data_raw\s+sensor_msgs/msg/Imu\s+ros2msg/cdr\s+(\d+)\s+(\d+) ok",
            r.stdout,
        )
        assert m and m.group(1) == m.group(2) and int(m.group(1)) > 1000, r.stdout
    assert "FAILED" not in r.stdout


def test_measured_noise_from_bench_noise_json_where_resolved(tmp_path):
    cal_path = two_axis_like(tmp_path)
    profile = {
        "format": "modbench noise 1",
        "sensors": {
            "rotor": {
                "name": "rotor",
                "gyro": {
                    "white_noise_density": [3.0e-5, 3.2e-5, 9.9e-5],
                    "white_noise_density_resolved": [True, True, False],
                    "rate_random_walk": [1e-7, 2e-7, 3e-7],
                    "rate_random_walk_resolved": [False, False, False],
                },
            }
        },
    }
    (tmp_path / "noise.json").write_text(json.dumps(profile))
    text, _ = export_calibration(cal_path, "kalibr", noise=tmp_path / "noise.json")
    doc = yaml.safe_load(text)
    assert doc["gyroscope_noise_density"] == pytest.approx(3.2e-5)  # largest resolved axis
    lines = {ln.split(":")[0]: ln for ln in text.splitlines() if not ln.startswith("#")}
    assert "measured (bench noise" in lines["gyroscope_noise_density"]
    # not resolved by the profile: the calibration's own, then the datasheet
    assert "datasheet default" in lines["gyroscope_random_walk"]
    assert "datasheet default" in lines["accelerometer_noise_density"]
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(CalibrationError, match="bad.json: format: 'other' is not allowed"):
        export_calibration(cal_path, "kalibr", noise=tmp_path / "bad.json")


def test_the_noise_profile_the_estimate_used_is_the_export_s_default(tmp_path):
    cal_path = two_axis_like(tmp_path)
    profile = {
        "format": "modbench noise 1",
        "sensors": {"rotor": {"accel": {"white_noise_density": [4e-4] * 3,
                                        "white_noise_density_resolved": [True] * 3}}},
    }  # fmt: skip
    (tmp_path / "used.json").write_text(json.dumps(profile))
    text = cal_path.read_text().replace("[rotor]\n", 'noise_profile = "used.json"\n\n[rotor]\n', 1)
    cal_path.write_text(text)
    out, _ = export_calibration(cal_path, "kalibr")
    assert yaml.safe_load(out)["accelerometer_noise_density"] == pytest.approx(4e-4)
    assert "measured (bench noise" in out
    (tmp_path / "used.json").unlink()
    with pytest.raises(CalibrationError, match="noise_profile: 'used.json' is neither there"):
        export_calibration(cal_path, "kalibr")
