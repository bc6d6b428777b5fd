"""Environment and command-line traps: each ends in a clear line, never a traceback."""

from __future__ import annotations

import pwd
import subprocess
import sys

import pytest
from click.testing import CliRunner

from bench.cli import main
from recordings.reader import read_recording

RUN = ["run", "--sim", "--duration", "2", "--no-estimate", "-q"]


def test_no_passwd_entry_for_the_user(tmp_path, monkeypatch):
    def no_entry(uid):
        raise KeyError(f"getpwuid(): uid not found: {uid}")

    for name in ("LOGNAME", "USER", "LNAME", "USERNAME"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(pwd, "getpwuid", no_entry)
    out = tmp_path / "s.mcap"
    r = CliRunner().invoke(main, [*RUN, "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "turntable: plate stopped, torque off" in r.output
    rec = read_recording(out)
    assert rec.complete and rec.metadata["session"]["user"].startswith("uid ")
    assert rec.stop_event["data"]["plate_stopped"] is True


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--seed", "-1"], "--seed"),
        (["--seed", str(2**63)], "--seed"),
        (["--out", "x" * 300 + ".mcap"], "too long"),
        (["--out", "sub/" + "y" * 256 + ".mcap"], "cannot be used as an output file"),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    r = CliRunner().invoke(main, [*RUN, *args])
    assert r.exit_code == 2, r.output
    assert words in r.output and r.exception is None or isinstance(r.exception, SystemExit)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]  # nothing was made


def test_devices_baud_is_checked():
    r = CliRunner().invoke(main, ["devices", "--baud", "-1"])
    assert r.exit_code == 2 and "--baud" in r.output


def test_a_reader_that_stops_reading_is_not_an_error():
    # `bench profiles | head -1`: the pipe closes under the writer
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; sys.argv=['bench','profiles']; from bench.cli import main; main()",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert p.stdout is not None
    p.stdout.close()  # (before the command has written anything: it takes a while to start)
    assert p.wait(timeout=60) == 0
    assert b"Traceback" not in p.stderr.read()


def test_goto_takes_a_negative_angle_as_the_help_shows():
    for args in (["-90", "--port", "sim"], ["--port", "sim", "--", "-90"]):
        r = CliRunner().invoke(main, ["turntable", "goto", *args])
        assert r.exit_code == 0, r.output
        assert "at -90.00 deg: plate stopped, torque off" in r.output


@pytest.mark.parametrize(("sig", "said"), [("SIGINT", "Ctrl-C"), ("SIGTERM", "SIGTERM")])
def test_ctrl_c_during_spin_says_the_plate_stopped(sig, said):
    import signal

    p = subprocess.Popen(
        [sys.executable, "-m", "bench", "turntable", "spin", "--rpm", "5", "--seconds", "30"]
        + ["--port", "sim"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    line = p.stdout.readline()
    assert "spinning" in line, line
    p.send_signal(getattr(signal, sig))
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, (out, err)
    assert f"interrupted ({said})" in err and "plate stopped, torque off" in err, err
    assert "Aborted" not in err and "Traceback" not in err


@pytest.mark.parametrize(
    "text, seconds",
    [("90", 90.0), ("90s", 90.0), ("10m", 600.0), ("1h30m", 5400.0), ("7d", 7 * 86400.0),
     ("1d12h", 1.5 * 86400.0), ("0.5d", 43200.0), ("1d2h3m4s", 93784.0), (" 2D ", 172800.0)],
)  # fmt: skip
def test_durations_take_days_up_to_the_seven_the_range_allows(text, seconds):
    from bench.cli import parse_duration

    assert parse_duration(text) == seconds


@pytest.mark.parametrize(
    "text, words",
    [("8d", "out of range; allowed: 0.1 s to 7 days"), ("7d1s", "out of range"),
     ("1h1d", "expected seconds or a value like 90s, 10m, 1h30m, 1d12h"), ("d", "expected")],
)  # fmt: skip
def test_durations_refused_say_why(text, words):
    from bench.cli import parse_duration
    from bench.user_errors import UserError

    with pytest.raises(UserError, match=words):
        parse_duration(text)
