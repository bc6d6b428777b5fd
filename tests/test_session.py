"""Sessions end to end: the real drivers on the simulated bench, recorded to MCAP."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from bench.devices import open_bench
from bench.run import plan_session, run_session
from common.config import load_config
from estimator.replay import replay
from recordings.reader import read_recording

BENCH = [sys.executable, "-m", "bench"]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def minute_session(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("minute")
    r = bench("run", "--sim", "--duration", "60", "--out", "x.mcap", "-q", cwd=d)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "stop: completed; turntable: plate stopped, torque off" in r.stdout
    return d / "x.mcap"


def test_a_minute_on_the_simulated_bench_has_every_sample(minute_session):
    r = bench("info", str(minute_session), "--json", cwd=minute_session.parent)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["complete"] is True and info["stop_reason"] == "completed"
    assert info["duration_s"] == pytest.approx(60, abs=0.5)
    for role in ("stator", "rotor"):
        imu = info["imu"][role]
        assert imu["samples"] >= 59_000 and imu["gaps"] == 0
        # the chip's oscillator is off by up to 2 %: the fitted rate shows it
        assert 980 < imu["rate_hz"] < 1020
    assert info["turntable"]["rate_hz"] >= 99.0


def test_recording_carries_config_truth_and_a_stop_record(minute_session):
    rec = read_recording(minute_session)
    cfg = json.loads(rec.metadata["session"]["config"])
    assert cfg["turntable"]["port"] == "sim"
    assert rec.metadata["session_end"]["stop_reason"] == "completed"
    assert json.loads(rec.metadata["session_end"]["plate_stopped"]) is True
    # reconstructed sample times against the simulator's true sample instants
    for name in ("rotor", "stator"):
        b, tr = rec.imu[name], rec.truth[name]
        inside = (tr.t_ns > b.t_ns[0] + 2e9) & (tr.t_ns < b.t_ns[-1])
        j = np.searchsorted(b.t_ns, tr.t_ns[inside])
        j = np.where(
            np.abs(b.t_ns[j] - tr.t_ns[inside]) <= np.abs(b.t_ns[j - 1] - tr.t_ns[inside]), j, j - 1
        )
        err = (b.t_ns[j] - tr.t_ns[inside]) * 1e-9
        assert np.abs(err).max() < 0.3e-3  # within a third of a sample period
    # the encoder saw the plate the world turned
    tt = rec.turntable
    true_angle = np.interp(tt.t_ns, rec.truth["rotor"].t_ns, rec.truth["rotor"].plate_angle)
    assert np.abs(tt.angle - true_angle)[tt.t_ns > tt.t_ns[0] + 1e9].max() < 0.01


def test_replay_gives_the_live_numbers(minute_session):
    rec = read_recording(minute_session)
    live = json.loads(rec.metadata["estimate"]["sensors"])
    again = replay(minute_session).to_json()["sensors"]
    for role in ("rotor", "stator"):
        for key in ("accel_bias", "gyro_bias", "accel_bias_sigma", "gyro_bias_sigma"):
            np.testing.assert_array_equal(live[role][key], again[role][key])


def test_existing_output_is_not_overwritten(minute_session):
    before = minute_session.read_bytes()
    r = bench(
        "run", "--sim", "--duration", "1", "--out", str(minute_session), cwd=minute_session.parent
    )
    assert r.returncode == 2
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "already exists" in err[0] and "Traceback" not in r.stderr
    assert minute_session.read_bytes() == before


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--profile", "constant:rate_rpm=30"], ["max_rate_rpm"]),
        (["--profile", "spin"], ["not a built-in profile"]),
        (["--duration", "ten minutes"], ["--duration"]),
        (["--out", "no/such/folder/x.mcap"], ["does not exist"]),
    ],
)
def test_bad_requests_are_refused_before_anything_moves(tmp_path, args, words):
    r = (
        bench("run", "--sim", "--duration", "5", *args, cwd=tmp_path)
        if "--duration" not in args
        else bench("run", "--sim", *args, cwd=tmp_path)
    )
    assert r.returncode == 2, r.stdout + r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in r.stderr
    for w in words:
        assert w in err[0]
    assert not list(tmp_path.rglob("*.mcap"))  # nothing recorded: nothing ran


def _start_realtime(tmp_path: Path, seconds: int = 60) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "rt.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(
        [
            *BENCH,
            "run",
            "--sim",
            "--realtime",
            "--no-estimate",
            "--duration",
            str(seconds),
            "--out",
            str(out),
            "-q",
        ],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while (not out.exists() or out.stat().st_size < 50_000) and time.monotonic() - t0 < 30:
        time.sleep(0.1)
    time.sleep(2.5)
    return p, out


def test_ctrl_c_stops_the_plate_and_finishes_the_file(tmp_path):
    p, out = _start_realtime(tmp_path)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr
    assert "interrupted (Ctrl-C); turntable: plate stopped, torque off" in stdout
    rec = read_recording(out)
    assert rec.complete and rec.stop_event["message"] == "interrupted (Ctrl-C)"
    assert json.loads(rec.metadata["session_end"]["plate_stopped"]) is True


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_the_plate_too(tmp_path, sig):
    p, out = _start_realtime(tmp_path)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130, stdout + stderr
    rec = read_recording(out)
    assert rec.complete and rec.stop_event["message"] == f"interrupted ({sig.name})"
    assert json.loads(rec.metadata["session_end"]["plate_stopped"]) is True


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    p, out = _start_realtime(tmp_path)
    killed_at_ns = time.monotonic_ns()  # a realtime session stamps on this same clock
    p.kill()
    p.communicate(timeout=30)
    r = bench("info", str(out), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["complete"] is False and info["stop_reason"] is None
    # the session ran from the file's first bytes until the kill; at most ~1 s of it,
    # plus a margin for this machine's stalls, is missing
    assert info["duration_s"] > 2.0
    for role in ("stator", "rotor"):
        assert info["imu"][role]["samples"] >= (info["duration_s"] - 0.1) * 950
    # what was recovered reaches to within a second (plus a stall) of the kill
    rec = read_recording(out)
    last = max(int(b.t_ns[-1]) for b in rec.imu.values())
    assert (killed_at_ns - last) * 1e-9 < 1.5


def test_a_device_lost_mid_session_stops_safely_and_is_recorded(tmp_path):
    cfg = load_config()
    plan = plan_session(
        cfg,
        profile="carousel",
        duration_s=30,
        out=tmp_path / "f.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    devices = open_bench(cfg, sim=True)
    port = devices.turntable.port

    def pull_cable(block):
        if devices.clock.now_ns() > 10e9 and not port.unplugged:
            port.unplug()

    result, est = run_session(plan, devices=devices, extra_subscribers=[pull_cable])
    assert not result.ok and result.stop_reason.startswith("fault:")
    assert est is None
    rec = read_recording(plan.out)
    assert rec.complete
    assert rec.stop_event["message"].startswith("fault:")
    assert any(e["kind"] == "fault" for e in rec.events)
    # the host could not stop the plate (the cable is out); the servo's own Bus
    # Watchdog did, once the host had been silent for watchdog_ms
    assert not result.plate_stopped
    devices.clock.sleep(2.0)
    assert abs(devices.world.plate.state(devices.clock.now_ns() * 1e-9).rate[0]) < 1e-9
    assert port.emulator.register("Bus Watchdog") == -1  # tripped


def test_a_chip_setting_its_driver_refuses_stops_the_run_before_it_starts(tmp_path):
    from common.config import DEFAULT_BENCH_TOML

    cfg = tmp_path / "fast.toml"
    cfg.write_text(DEFAULT_BENCH_TOML.replace("odr_hz = 1000", "odr_hz = 4000", 1))
    r = bench("run", str(cfg), "--duration", "5", "--out", "x.mcap", cwd=tmp_path)
    assert r.returncode == 2
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and str(cfg) in err[0] and "imu[0]" in err[0] and "odr_hz" in err[0]
    assert not (tmp_path / "x.mcap").exists()


def test_dry_run_checks_the_plan_and_moves_nothing(tmp_path):
    r = bench(
        "run",
        "--sim",
        "--dry-run",
        "--profile",
        "flips:angles_deg=0/180",
        "--duration",
        "1m",
        "--out",
        "x.mcap",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "peak rate 10.00 rpm" in r.stdout and "nothing moved" in r.stdout
    assert not (tmp_path / "x.mcap").exists()
    r = bench(
        "run",
        "--sim",
        "--dry-run",
        "--profile",
        "constant:rate_rpm=10",
        "--duration",
        "1m",
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "cable_wrap_turns" in r.stderr


def test_replay_of_two_sessions_up_and_down(tmp_path):
    from common.config import DEFAULT_BENCH_TOML

    down = tmp_path / "down.toml"
    down.write_text(DEFAULT_BENCH_TOML.replace('axis = "up"', 'axis = "down"'))
    assert (
        bench(
            "run",
            "--sim",
            "--duration",
            "40",
            "--out",
            "up.mcap",
            "-q",
            "--no-estimate",
            cwd=tmp_path,
        ).returncode
        == 0
    )
    assert (
        bench(
            "run",
            str(down),
            "--duration",
            "40",
            "--out",
            "down.mcap",
            "-q",
            "--no-estimate",
            cwd=tmp_path,
        ).returncode
        == 0
    )
    r = bench("replay", "up.mcap", "down.mcap", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["sessions"] == 2
    for role in ("rotor", "stator"):
        assert max(out["sensors"][role]["accel_bias_sigma"]) < 2e-3  # well below one session's
    assert not any("accelerometer" in u for u in out["unobservable"])


@pytest.mark.parametrize("second", [signal.SIGINT, signal.SIGHUP, signal.SIGTERM])
def test_a_second_signal_does_not_cut_the_stop_short(tmp_path, second):
    p, out = _start_realtime(tmp_path)
    p.send_signal(signal.SIGINT)
    time.sleep(0.05)
    p.send_signal(second)  # an impatient technician, or the terminal closing
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130, stdout + stderr
    assert "plate stopped, torque off" in stdout
    assert read_recording(out).complete


def test_calibration_may_not_overwrite_the_recording(tmp_path):
    r = bench(
        "run",
        "--sim",
        "--duration",
        "3",
        "--out",
        "same.mcap",
        "--calibration",
        "same.mcap",
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "name of its own" in r.stderr
    assert not (tmp_path / "same.mcap").exists()


def test_replay_refuses_a_file_twice_other_sensors_and_empty_files(tmp_path, minute_session):
    r = bench("replay", str(minute_session), str(minute_session), cwd=tmp_path)
    assert r.returncode == 2 and "given twice" in r.stderr
    assert (
        bench(
            "run",
            "--sim",
            "--duration",
            "5",
            "--seed",
            "7",
            "--out",
            "s7.mcap",
            "-q",
            "--no-estimate",
            cwd=tmp_path,
        ).returncode
        == 0
    )
    r = bench("replay", str(minute_session), "s7.mcap", cwd=tmp_path)
    assert r.returncode == 2 and "different simulated sensors" in r.stderr
    (tmp_path / "head.mcap").write_bytes(minute_session.read_bytes()[:5000])
    r = bench("replay", "head.mcap", "--calibration", "cal.toml", cwd=tmp_path)
    assert r.returncode == 2 and "no IMU samples" in r.stderr
    assert not (tmp_path / "cal.toml").exists()


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda t: t.encode() + b"\xff\xfe", "not a text file"),
        (lambda t: t.replace('output_dir = "sessions"', 'output_dir = "afile"'), "not a folder"),
        (
            lambda t: t.replace(
                "seed = 1", "seed = 1\n[simulation.imu.rotor]\nbias_correlation_s = 0"
            ),
            "bias_correlation_s",
        ),
    ],
)
def test_more_bad_bench_files_are_refused(tmp_path, edit, words):
    from common.config import DEFAULT_BENCH_TOML

    (tmp_path / "afile").write_text("x")
    cfg = tmp_path / "b.toml"
    new = edit(DEFAULT_BENCH_TOML)
    cfg.write_bytes(new if isinstance(new, bytes) else new.encode())
    r = bench("run", str(cfg), "--duration", "2", cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert words in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("dur", ["0", "", "1e9", "8d", "٣", "1h1h", "30s1m"])
def test_durations_out_of_range_or_malformed(tmp_path, dur):
    r = bench("run", "--sim", "--duration", dur, "--out", "x.mcap", cwd=tmp_path)
    assert r.returncode == 2 and "--duration" in r.stderr


def test_a_stator_only_bench_needs_no_estimate_and_a_pole_is_fine(tmp_path):
    from common.config import DEFAULT_BENCH_TOML

    stator_only = DEFAULT_BENCH_TOML.split('[[imu]]\nname = "rotor"')[0] + (
        "[session]\n" + DEFAULT_BENCH_TOML.split("[session]\n")[1]
    )
    cfg = tmp_path / "s.toml"
    cfg.write_text(stator_only)
    r = bench("run", str(cfg), "--duration", "2", "--out", "a.mcap", cwd=tmp_path)
    assert r.returncode == 2 and "--no-estimate" in r.stderr and not (tmp_path / "a.mcap").exists()
    r = bench("run", str(cfg), "--duration", "2", "--out", "a.mcap", "--no-estimate", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    pole = tmp_path / "pole.toml"
    pole.write_text(DEFAULT_BENCH_TOML.replace("latitude_deg = 52.2", "latitude_deg = 90"))
    r = bench("run", str(pole), "--duration", "20", "--out", "p.mcap", cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_gyro_errors_through_the_whole_stack_are_consistent_with_sigma(tmp_path):
    """NEES of the rotor gyro bias over seeds, through drivers, timebase and recorder.

    The estimator's own tests feed it ideal blocks; this runs the real drivers on
    the emulated devices, reconstructed sample times, and the encoder as read.
    """
    total, k = 0.0, 0
    for seed in range(30, 36):
        plan = plan_session(
            load_config(),
            profile=None,
            duration_s=20.0,
            out=tmp_path / f"s{seed}.mcap",
            seed=seed,
            sim=True,
            realtime=False,
            force=False,
        )
        result, est = run_session(plan)
        assert result.ok
        s = est.sensors["rotor"]
        e = s.gyro_bias - est.truth["rotor"]["gyro_bias"]
        total += float(e @ np.linalg.solve(s.gyro_cov, e))
        k += 3
    # chi-square(18): two-sided 99 % is 6.26 .. 37.2
    assert 6.26 < total < 37.2, total


def test_outputs_never_replace_the_inputs_even_with_force(tmp_path):
    from common.config import DEFAULT_BENCH_TOML

    cfg = tmp_path / "bench.toml"
    cfg.write_text(DEFAULT_BENCH_TOML)
    for extra in (["--out", "bench.toml"], ["--out", "x.mcap", "--calibration", "bench.toml"]):
        r = bench("run", "bench.toml", "--duration", "2", "--force", *extra, cwd=tmp_path)
        assert r.returncode == 2, r.stdout + r.stderr
        assert "bench.toml" in r.stderr and ("input" in r.stderr or "of its own" in r.stderr)
        assert cfg.read_text() == DEFAULT_BENCH_TOML


def test_replay_of_a_stator_only_recording_is_a_clean_refusal(tmp_path):
    from common.config import DEFAULT_BENCH_TOML

    stator_only = DEFAULT_BENCH_TOML.split('[[imu]]\nname = "rotor"')[0] + (
        "[session]\n" + DEFAULT_BENCH_TOML.split("[session]\n")[1]
    )
    (tmp_path / "s.toml").write_text(stator_only)
    assert (
        bench(
            "run",
            "s.toml",
            "--duration",
            "2",
            "--out",
            "so.mcap",
            "--no-estimate",
            "-q",
            cwd=tmp_path,
        ).returncode
        == 0
    )
    r = bench("replay", "so.mcap", cwd=tmp_path)
    assert r.returncode == 2 and "rotor" in r.stderr and "Traceback" not in r.stderr
