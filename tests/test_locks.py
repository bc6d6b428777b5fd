"""Exclusive devices and files, between real processes.

A second process on the same serial port (turntable commands, a session) or the
same recording (``--force``) is refused with the holder's PID, and what the first
one is doing is not disturbed; ``--force`` replaces an old file only once the new
session has recorded.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from bench.cli import main
from common.clock import WallClock
from common.config import default_bench_toml
from common.locks import LockedError, acquire, check_free
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoEmulator
from drivers.mock.servo_pty import PtyServoServer
from recordings.reader import read_recording

BENCH = [sys.executable, "-m", "bench"]


@pytest.fixture(autouse=True)
def lock_dir(tmp_path, monkeypatch):
    d = tmp_path / "locks"
    monkeypatch.setenv("MODBENCH_LOCK_DIR", str(d))  # (inherited by the subprocesses)
    return d


def _holder(resource: str | Path) -> subprocess.Popen:
    """Another process that takes the lock of ``resource`` and keeps it until killed."""
    code = (
        "import sys; from common.locks import acquire\n"
        f"lk = acquire({str(resource)!r}, 'serial port', 'a test holder')\n"
        "print('held', flush=True); sys.stdin.read()\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def _wait_locked(resource: Path, kind: str, timeout_s: float = 60.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            check_free(resource, kind)
        except LockedError as e:
            assert e.pid is not None
            return e.pid
        time.sleep(0.05)
    raise AssertionError(f"{resource} was never locked")


def test_a_held_lock_names_its_holder_and_goes_with_it(tmp_path):
    dev = tmp_path / "ttyUSB0"
    dev.write_text("")
    link = tmp_path / "by-id-link"
    link.symlink_to(dev)
    p = _holder(dev)
    try:
        with pytest.raises(LockedError, match=rf"in use by process {p.pid} \(a test holder\)"):
            acquire(link, "serial port", "me")  # the same port under another name
        with pytest.raises(LockedError) as info:
            check_free(dev, "serial port")
        assert info.value.pid == p.pid
    finally:
        p.kill()
        p.wait()
    # the kernel dropped it with its process: no stale lock
    with acquire(dev, "serial port", "me") as lk:
        assert lk.fd is not None
    check_free(dev, "serial port")
    assert not list((tmp_path / "locks").iterdir())  # released locks leave no file


@pytest.fixture
def pty_servo():
    clock = WallClock()
    servo = ServoEmulator(
        PlatePlant(t0_s=clock.now_s()), clock, "XM430-W350", 1, 1_000_000
    )  # the default bench baud
    with PtyServoServer(servo, clock) as srv:
        yield srv, servo
    assert srv.error is None


def test_two_turntable_commands_on_one_port(pty_servo):
    srv, servo = pty_servo
    spin = subprocess.Popen(
        # (2.5 turns: within the built-in bench's cable_wrap_turns = 3)
        [*BENCH, "turntable", "spin", "--rpm", "5", "--seconds", "30", "--port", srv.path],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        pid = _wait_locked(Path(srv.path), "serial port")
        assert pid == spin.pid
        t0 = time.monotonic()
        while servo.plant.state(time.monotonic()).rate[0] < 0.3 and time.monotonic() - t0 < 30:
            time.sleep(0.05)  # until the plate turns
        for args in (["stop"], ["spin", "--rpm", "-10", "--seconds", "5"], ["status"]):
            r = CliRunner().invoke(main, ["turntable", *args, "--port", srv.path])
            assert r.exit_code == 2, r.output
            assert f"in use by process {spin.pid}" in r.output and "Traceback" not in r.output
        # the first one was not disturbed: its plate still turns, its way
        assert servo.torque and servo.plant.state(time.monotonic()).rate[0] > 0.3
    finally:
        spin.send_signal(signal.SIGINT)
        out, err = spin.communicate(timeout=60)
    assert not servo.torque, (out, err)  # stopped, torque off, by its own command
    # free again: the next command goes through
    r = CliRunner().invoke(main, ["turntable", "stop", "--port", srv.path])
    assert r.exit_code == 0, r.output


def test_a_session_on_a_port_in_use_is_refused_before_anything(tmp_path, pty_servo):
    srv, servo = pty_servo
    cfg = tmp_path / "bench.toml"
    cfg.write_text(default_bench_toml().replace('port = "sim"', f'port = "{srv.path}"'))
    holder = _holder(srv.path)
    try:
        out = tmp_path / "s.mcap"
        r = CliRunner().invoke(main, ["run", str(cfg), "--out", str(out), "-q"])
        assert r.exit_code == 2, r.output
        assert f"in use by process {holder.pid}" in r.output
        assert not out.exists() and servo.packets_received == 0
    finally:
        holder.kill()
        holder.wait()


def test_force_onto_a_recording_in_progress_is_refused(tmp_path):
    out = tmp_path / "s.mcap"
    first = subprocess.Popen(
        [*BENCH, "run", "--sim", "--realtime", "--duration", "60", "--no-estimate", "-q"]
        + ["--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        pid = _wait_locked(out, "recording")
        assert pid == first.pid
        r = CliRunner().invoke(
            main, ["run", "--sim", "--duration", "3", "--force", "--out", str(out), "-q"]
        )
        assert r.exit_code == 2, r.output
        assert f"being recorded by process {first.pid}" in r.output
        assert "never replaced" in r.output
    finally:
        time.sleep(1.5)  # (a chunk or two on the disk)
        first.send_signal(signal.SIGTERM)
        stdout, stderr = first.communicate(timeout=60)
    assert first.returncode == 130, (stdout, stderr)
    rec = read_recording(out)  # the first session's file, finished by its own process
    assert rec.complete and rec.stop_event["message"].startswith("interrupted")
    assert rec.stop_event["data"]["plate_stopped"] is True  # its servo stopped, torque off
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_force_replaces_an_old_recording_once_the_new_one_records(tmp_path):
    out = tmp_path / "s.mcap"
    args = ["run", "--sim", "--duration", "3", "--no-estimate", "-q", "--out", str(out)]
    assert CliRunner().invoke(main, [*args, "--seed", "1"]).exit_code == 0
    old = read_recording(out).metadata["session"]["seed"]
    r = CliRunner().invoke(main, [*args, "--seed", "2", "--force"])
    assert r.exit_code == 0, r.output
    assert read_recording(out).metadata["session"]["seed"] != old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["locks", "s.mcap"]
    assert os.access(out, os.R_OK)
