"""`bench calibrate`: the whole workflow on the simulated bench, its checks and its ways out."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from bench import calibrate as cal
from bench.devices import open_bench
from common.config import default_bench_toml, load_config
from common.specs import CHIP_SPECS, G0
from estimator.replay import _gap_s, replay
from recordings.blocks import TruthSamples
from recordings.reader import Recording, iter_blocks, iter_records, read_recording

ROOT = Path(__file__).resolve().parents[1]
UG = 1e-6 * G0
#: a bench at 115200 baud: the simulated servo's factory Return Delay Time (500 us)
#: makes its state read too slow for the session's 10 ms reads
SLOW_BAUD = default_bench_toml().replace("baud = 1000000", "baud = 115200", 1)


def _write(d: Path, text: str) -> Path:
    p = d / "b.toml"
    p.write_text(text)
    return p


def truth_of(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's recorded truth of one sensor: (accel bias (n, 3), temperature)."""
    blocks = [b for b in iter_blocks(path) if isinstance(b, TruthSamples) and b.name == name]
    return (
        np.concatenate([b.accel_bias for b in blocks]),
        np.concatenate([b.temperature for b in blocks]),
    )


def metadata(path: Path) -> dict[str, dict[str, str]]:
    state = Recording(path)
    for _ in iter_records(path, state, ("/",)):  # metadata only: skip every channel
        pass
    return state.metadata


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> tuple[Path, dict]:
    """One simulated one-axis calibration: two 60-s sessions, axis up then down."""
    d = tmp_path_factory.mktemp("calibrate")
    r = bench("calibrate", "--sim", "--duration", "60", "--out", "cal", "--json", "-q", cwd=d)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "simulation: turned the simulated bench over (axis up -> down)" in r.stderr
    assert "orientation checked: the axis points down" in r.stderr
    # the level default bench reads a degree or two off: the chip's errors, said so
    checked = [ln for ln in r.stderr.splitlines() if "orientation checked" in ln]
    assert len(checked) == 2 and all("the base stands as configured" in ln for ln in checked)
    return d, json.loads(r.stdout)


def test_one_axis_calibration_resolves_every_accelerometer_axis(calibrated):
    d, out = calibrated
    assert out["sessions"] == 2
    assert not any("accelerometer" in u for u in out["unobservable"])
    # one session alone (axis up) leaves the accelerometers at their mg-level prior
    one = replay([d / "cal" / "1-up.mcap"])
    # the simulator's recorded truth: the last truth sample of the last session
    cfg = load_config()
    for role in ("rotor", "stator"):
        s = out["sensors"][role]
        sig = np.array(s["accel_bias_sigma"])
        assert sig.max() < 50 * UG, sig / UG  # tens of micro-g
        assert one.sensors[role].sigma("accel").max() > 1e-3 * G0  # from milli-g
        truth = truth_of(d / "cal" / "2-down.mcap", cfg.imu(role).name)[0][-1]
        np.testing.assert_allclose(out["truth"][role]["accel_bias"], truth)
        err = np.array(s["accel_bias"]) - truth
        assert np.all(np.abs(err) < 3 * sig), err / sig


def test_the_estimate_is_what_replay_gives_on_the_two_files(calibrated):
    d, out = calibrated
    r = bench("replay", "cal/1-up.mcap", "cal/2-down.mcap", "--json", cwd=d)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == out  # the same object, the same keys, the same numbers
    res = replay([d / "cal" / "1-up.mcap", d / "cal" / "2-down.mcap"])
    for role in ("rotor", "stator"):
        np.testing.assert_array_equal(
            res.sensors[role].accel_bias, out["sensors"][role]["accel_bias"]
        )


def test_the_folder_holds_recordings_calibration_summary_and_state(calibrated):
    d, out = calibrated
    folder = d / "cal"
    names = {p.name for p in folder.iterdir()}
    assert names == {
        "1-up.mcap",
        "2-down.mcap",
        "calibration.toml",
        "summary.json",
        "calibrate.json",
    }
    calib = tomllib.loads((folder / "calibration.toml").read_text())
    for role in ("rotor", "stator"):
        np.testing.assert_allclose(
            calib[role]["accel_bias_mps2"], out["sensors"][role]["accel_bias"], rtol=1e-8
        )
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["estimate"] == out
    assert [s["axis"] for s in summary["sessions"]] == ["up", "down"]
    assert all(s["stop_reason"] == "completed" for s in summary["sessions"])
    assert all(s["orientation_check"]["ok"] for s in summary["sessions"])
    state = json.loads((folder / "calibrate.json").read_text())
    assert state["estimated"] is True and all(s["done"] for s in state["steps"])
    # the second session's recorded bench is the first turned over
    m1, m2 = metadata(folder / "1-up.mcap"), metadata(folder / "2-down.mcap")
    assert json.loads(m1["session"]["config"])["base"]["axis"] == "up"
    assert json.loads(m2["session"]["config"])["base"]["axis"] == "down"


def test_the_sensors_drift_on_through_the_recorded_pause(calibrated):
    d, _ = calibrated
    folder = d / "cal"
    m2 = metadata(folder / "2-down.mcap")
    assert json.loads(m2["session"]["pause_before_s"]) == cal.SIM_PAUSE_S
    # the second world goes on from the first one's end plus the pause
    elapsed = json.loads(m2["session"]["world_elapsed_s"])
    assert 60 + cal.SIM_PAUSE_S < elapsed < 65 + cal.SIM_PAUSE_S
    a, b = Recording(folder / "1-up.mcap"), Recording(folder / "2-down.mcap")
    a.metadata, b.metadata = metadata(folder / "1-up.mcap"), m2
    assert _gap_s(a, b) == (cal.SIM_PAUSE_S, "recorded")
    (b1, temp1), (b2, temp2) = (
        truth_of(folder / "1-up.mcap", "rotor"),
        truth_of(folder / "2-down.mcap", "rotor"),
    )
    # not the same bias path again from the start, but where the first left off
    assert np.abs(b2[0] - b1[0]).max() > 0 and np.abs(b2[0] - b1[-1]).max() < 1e-3 * G0
    assert temp2[0] > temp1[0]  # the chip stayed warm


# -- the orientation check on the technician's path (real drivers, simulated devices) ---------
class Script(cal.Io):
    """A technician who presses Enter (or ends the input) at each prompt."""

    def __init__(self, answers: list[str | None]) -> None:
        self.said: list[str] = []
        self.asked: list[str] = []
        self.answers = list(answers)
        super().__init__(say=self.said.append, ask=self._ask)

    def _ask(self, prompt: str) -> str:
        self.asked.append(prompt)
        a = self.answers.pop(0)
        if a is None:
            raise EOFError
        return a


def bench_with_axis(axis: str, seed: int = 1):
    raw = default_bench_toml().replace('axis = "up"', f'axis = "{axis}"')
    from common.config import parse_config

    return parse_config(tomllib.loads(raw), f"<{axis} bench>")


def test_a_bench_not_turned_over_is_refused_and_asked_again():
    up = bench_with_axis("up")
    steps = cal._steps(up)
    benches = iter([bench_with_axis("up"), bench_with_axis("down")])  # then turned over

    def devices_for(cfg, sim, elapsed_s):
        assert not sim  # the technician's path: a real bench's prompts
        return open_bench(next(benches), sim=True)

    io = Script(["\n", "\n"])
    check = cal.wait_for_orientation(steps[1], steps[0], io, devices_for, sim=False)
    assert io.asked[0].startswith(
        "Turn the bench over so the turntable axis points down, then press Enter"
    )
    assert io.asked[1] == "the axis points up, not down: turn the bench over and press Enter"
    assert check.ok and check.found == "down" and check.error_deg < 3
    assert io.said == [check.message] and "the axis points down" in check.message


def test_end_of_input_at_the_prompt_stops_the_calibration():
    steps = cal._steps(bench_with_axis("up"))
    io = Script([None])
    with pytest.raises(cal.CalibrationInterruptedError, match="end of input"):
        cal.wait_for_orientation(
            steps[1], steps[0], io, lambda *a: pytest.fail("no check without Enter"), sim=False
        )


@pytest.mark.parametrize(
    "planned, standing, words",
    [
        ("north", "up", "the axis points up, not horizontal (north): lay the bench on its side"),
        ("up", "south", "the axis points horizontal, not up: stand the bench"),
        ("south", "north", None),  # gravity cannot tell north from south: accepted
    ],
)
def test_the_check_reads_gravity_from_the_stator(planned, standing, words):
    dev = open_bench(bench_with_axis(standing), sim=True)
    check = cal.check_orientation(bench_with_axis(planned), dev)
    if words is None:
        assert check.ok, check.message
    else:
        assert not check.ok and check.message.startswith(words), check.message


# -- interrupted and resumed ----------------------------------------------------------------
def ctrl_c_while_turning(line: str) -> None:
    if line.startswith("simulation: turned"):
        raise KeyboardInterrupt  # Ctrl-C while the simulated bench is turned over


def test_resume_after_an_interruption_between_sessions(tmp_path):
    plan = cal.plan_calibration(
        load_config(),
        config_path=None,
        sim=True,
        duration_s=20,
        out=tmp_path / "c",
        seed=7,
        force=False,
    )

    with pytest.raises(cal.CalibrationInterruptedError):
        cal.run_calibration(plan, cal.Io(say=ctrl_c_while_turning, ask=lambda p: ""))
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["1-up.mcap", "calibrate.json"]

    def plan_again():
        cal.plan_calibration(
            load_config(), config_path=None, sim=True, duration_s=20, out=tmp_path / "c",
            seed=7, force=False,
        )  # fmt: skip

    # a new calibration into the unfinished one's folder: refused, --resume suggested
    with pytest.raises(cal.CalibrateError, match=r"or go on with it: bench calibrate --resume "):
        plan_again()
    first = (tmp_path / "c" / "1-up.mcap").read_bytes()
    again = cal.resume_calibration(tmp_path / "c")
    assert [s.done for s in again.steps] == [True, False] and again.seed == 7
    io = Script([])
    outcome = cal.run_calibration(again, io)
    # once complete, --resume would refuse it: not suggested
    with pytest.raises(cal.CalibrateError) as refused:
        plan_again()
    assert str(refused.value).endswith(
        "exists and is not empty; it holds a complete calibration; use --force to replace it "
        "or choose another --out"
    )
    assert "--resume" not in str(refused.value)
    with pytest.raises(cal.CalibrateError, match="this calibration is complete"):
        cal.resume_calibration(tmp_path / "c")
    assert "session 1 (axis up): done before -> 1-up.mcap" in io.said
    assert (tmp_path / "c" / "1-up.mcap").read_bytes() == first  # kept, not run again
    assert outcome.estimate.sessions == 2
    direct = replay([tmp_path / "c" / "1-up.mcap", tmp_path / "c" / "2-down.mcap"])
    np.testing.assert_array_equal(
        outcome.estimate.sensors["stator"].accel_bias, direct.sensors["stator"].accel_bias
    )


def test_resume_after_an_interruption_during_a_session_keeps_its_recording(tmp_path):
    plan = cal.plan_calibration(
        load_config(),
        config_path=None,
        sim=True,
        duration_s=20,
        out=tmp_path / "c",
        seed=None,
        force=False,
    )
    ends = []

    def status(st) -> None:
        if ends and st.elapsed_s > 5:
            raise KeyboardInterrupt  # Ctrl-C 5 s into the second session

    with pytest.raises(cal.CalibrationInterruptedError, match="session 2 interrupted"):
        cal.run_calibration(
            plan,
            Script([]),
            on_status=status,
            on_session_end=lambda step, result: ends.append(result),
        )
    part = read_recording(tmp_path / "c" / "2-down.mcap", truth=False)
    assert part.complete and part.stop_event["message"] == "interrupted (Ctrl-C)"
    again = cal.resume_calibration(tmp_path / "c")
    assert again.steps[1].file == "2-down-try2.mcap"
    assert again.steps[1].attempts == ["2-down.mcap"]
    ends.clear()
    cal.run_calibration(again, Script([]))
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["estimate"]["session"].endswith("2-down-try2.mcap")
    assert summary["sessions"][1]["earlier_attempts"] == ["2-down.mcap"]


def test_a_resumed_folder_must_be_ours_and_unchanged(tmp_path):
    plan = cal.plan_calibration(
        load_config(),
        config_path=None,
        sim=True,
        duration_s=5,
        out=tmp_path / "c",
        seed=None,
        force=False,
    )
    with pytest.raises(cal.CalibrationInterruptedError):
        cal.run_calibration(plan, cal.Io(say=ctrl_c_while_turning, ask=lambda p: ""))
    with open(tmp_path / "c" / "1-up.mcap", "ab") as f:
        f.write(b"x")
    with pytest.raises(cal.CalibrateError, match="1-up.mcap has changed"):
        cal.resume_calibration(tmp_path / "c")


@pytest.mark.parametrize(
    "setup, args, words",
    [
        (
            lambda d: (d / "out").mkdir() or (d / "out" / "x.txt").write_text("x"),
            ["--sim", "--out", "out"],
            "--out out: exists and is not empty; use --force",
        ),
        (None, ["--sim", "--duration", "10 minutes"], "--duration '10 minutes': expected"),
        (None, ["--sim", "--duration", "0"], "out of range"),
        (None, ["--sim", "--duration", "8d"], "'8d': out of range; allowed: 0.1 s to 7 days"),
        (lambda d: (d / "f").mkdir(), ["--resume", "f"], "not a calibration folder"),
        (
            lambda d: (d / "f").mkdir() or (d / "f" / "calibrate.json").write_text("{"),
            ["--resume", "f"],
            "calibrate.json is damaged",
        ),
        (
            lambda d: (d / "f").mkdir() or (d / "f" / "calibrate.json").write_text('{"format": 1}'),
            ["--resume", "f"],
            "is not a `bench calibrate` state",
        ),
        (None, ["--resume", "nowhere"], "--resume nowhere: no such folder"),
        (None, [], "give a bench CONFIG file, or --sim"),
        (
            lambda d: (d / "b.toml").write_text(default_bench_toml()),
            ["b.toml", "--two-axis"],
            "--two-axis: b.toml has no [tilt] table",
        ),
        (  # what bench run refuses, calibrate refuses before its first session
            lambda d: (d / "b.toml").write_text(SLOW_BAUD),
            ["b.toml", "--sim"],
            "factory Return Delay Time = 250 (wanted 243)",
        ),
    ],
)
def test_refusals_are_one_line_and_move_nothing(tmp_path, setup, args, words):
    if setup is not None:
        setup(tmp_path)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    r = bench("calibrate", *args, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith("Error: ") and words in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_fix_servo_settings_lets_the_plan_through(tmp_path):
    cfg = load_config(_write(tmp_path, SLOW_BAUD))
    with pytest.raises(Exception, match="Return Delay Time"):
        cal.plan_calibration(
            cfg, config_path=None, sim=True, duration_s=20, out=tmp_path / "o", seed=1, force=False
        )
    plan = cal.plan_calibration(
        cfg,
        config_path=None,
        sim=True,
        duration_s=20,
        out=tmp_path / "o",
        seed=1,
        force=False,
        fix_servo_settings=True,
    )
    assert plan.fix_servo_settings and not (tmp_path / "o").exists()


def test_resume_refuses_another_bench_or_duration(tmp_path):
    plan = cal.plan_calibration(
        load_config(),
        config_path=None,
        sim=True,
        duration_s=5,
        out=tmp_path / "c",
        seed=3,
        force=False,
    )
    cal.make_folder(plan)
    cal.write_state(plan)
    down = tmp_path / "down.toml"
    down.write_text(default_bench_toml().replace('axis = "up"', 'axis = "down"'))
    r = bench("calibrate", str(down), "--resume", "c", cwd=tmp_path)
    assert r.returncode == 2 and "is not the bench this calibration started with" in r.stderr
    r = bench("calibrate", "--sim", "--duration", "9", "--resume", "c", cwd=tmp_path)
    assert r.returncode == 2 and "--duration 9 s differs" in r.stderr
    r = bench("calibrate", "--sim", "--seed", "4", "--resume", "c", cwd=tmp_path)
    assert r.returncode == 2 and "--seed 4 differs" in r.stderr


def test_config_default_two_axis(tmp_path):
    r = bench("config", "default", "--two-axis", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout == default_bench_toml(True)
    assert "[tilt]" in r.stdout and 'profile = "two-axis"' in r.stdout
    r = bench("config", "default", "--two-axis", "--out", "two.toml", cwd=tmp_path)
    assert r.returncode == 0 and (tmp_path / "two.toml").read_text() == default_bench_toml(True)
    assert load_config(tmp_path / "two.toml").tilt is not None
    r = bench("config", "default", "--two-axis", "--out", "two.toml", cwd=tmp_path)
    assert r.returncode == 2 and "already exists; use --force" in r.stderr
    r = bench("config", "default", "--two-axis", "--out", "two.toml", "--force", cwd=tmp_path)
    assert r.returncode == 0


def test_a_two_axis_bench_plans_one_session_of_its_scheme(tmp_path):
    plan = cal.plan_calibration(
        load_config(None, two_axis=True),
        config_path=None,
        sim=False,
        duration_s=None,
        out=tmp_path / "c",
        seed=None,
        force=False,
    )
    assert plan.two_axis and plan.sim  # port "sim"
    assert [(s.name, s.file, s.axis) for s in plan.steps] == [("two-axis", "1-two-axis.mcap", "up")]
    assert plan.duration_s == load_config(None, two_axis=True).session.duration_s
    assert not (tmp_path / "c").exists()  # planning writes nothing


def test_sigterm_in_the_second_session_keeps_the_first_and_says_how_to_go_on(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(
        [sys.executable, "-m", "bench", "calibrate", "--sim", "--duration", "90", "--out", "c"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    state = tmp_path / "c" / "calibrate.json"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
        try:
            if json.loads(state.read_text())["steps"][0]["done"]:
                break
        except (OSError, ValueError):
            pass
    time.sleep(0.5)  # into the second session
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == (
        "Stopped: session 2 interrupted (SIGTERM); finished recordings kept in c: 1-up.mcap; "
        "to go on: bench calibrate --resume c"
    )
    assert "session 2: interrupted (SIGTERM)" in stdout and "plate stopped, torque off" in stdout
    steps = json.loads(state.read_text())["steps"]
    assert [s["done"] for s in steps] == [True, False]
    assert read_recording(tmp_path / "c" / "2-down.mcap", truth=False).complete


@pytest.mark.parametrize("chip", sorted(CHIP_SPECS))
def test_the_orientation_tolerance_holds_a_chip_at_its_offset_bounds(chip):
    """A chip within its datasheet's zero-g bounds (every axis at its own bound, the
    MPU-6050's Z wider than X and Y), on a level base, with gravity along any axis,
    reads gravity within the angle the orientation check allows for the offset."""
    bound = np.array(CHIP_SPECS[chip].per_axis("accel_turn_on_mg")) * 1e-3
    worst = 0.0
    for axis in range(3):
        for sign in (1.0, -1.0):
            g = np.zeros(3)
            g[axis] = sign
            for corner in np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).T.reshape(-1, 3):
                read = g + corner * bound
                cos = read @ g / np.linalg.norm(read)
                worst = max(worst, math.degrees(math.acos(min(1.0, cos))))
    assert worst <= cal.offset_tilt_deg(chip) + 1e-9, (worst, cal.offset_tilt_deg(chip))
