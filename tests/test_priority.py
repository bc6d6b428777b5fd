"""--rt: real-time priority for the acquisition loop where the OS allows it, a plain
line where it does not, and the session runs either way."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bench.priority import request_realtime
from recordings.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def _may_rt() -> bool:
    """Whether this process may take SCHED_FIFO (tried on a thread of its own)."""
    out = []

    def probe() -> None:
        p = request_realtime(1)
        out.append(p.granted)
        p.restore()

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return out[0]


def test_what_is_granted_is_the_calling_threads_and_is_put_back():
    seen = {}

    def loop() -> None:
        before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
        p = request_realtime(5)
        seen["msg"] = p.message
        seen["during"] = (os.sched_getscheduler(0), os.sched_getaffinity(0))
        seen["other"] = os.sched_getscheduler(os.getpid())  # (the main thread: untouched)
        p.restore()
        seen["after"] = (os.sched_getscheduler(0), os.sched_getaffinity(0))
        seen["before"] = before
        seen["granted"] = p.granted

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    assert seen["msg"].startswith("real-time: ")
    if seen["granted"]:
        assert seen["during"][0] == os.SCHED_FIFO and "SCHED_FIFO priority 5" in seen["msg"]
    else:
        assert "not permitted" in seen["msg"] and seen["during"][0] == seen["before"][0]
    if len(seen["before"][1]) > 1:
        assert len(seen["during"][1]) == 1 and "pinned to CPU" in seen["msg"]
    assert seen["other"] == os.SCHED_OTHER
    assert seen["after"] == seen["before"]


def _run(tmp_path: Path, *prefix: str) -> subprocess.CompletedProcess:
    cmd = [*prefix, sys.executable, "-m", "bench", "run", "--sim", "--realtime", "--rt"]
    cmd += ["--duration", "2", "--out", "rt.mcap", "-q", "--no-estimate"]
    return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, env=ENV, timeout=60)


def test_rt_session_says_what_it_got_and_records_it(tmp_path):
    r = _run(tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("real-time: "))
    assert ("SCHED_FIFO priority 40" in line) == _may_rt()
    rec = read_recording(tmp_path / "rt.mcap")
    ev = next(e for e in rec.events if e["kind"] == "realtime")
    assert ev["message"] == line and rec.stop_event["message"] == "completed"


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs setpriv (util-linux)")
def test_rt_not_permitted_is_said_plainly_and_the_session_runs(tmp_path):
    # without CAP_SYS_NICE (and with the default rtprio limit 0) SCHED_FIFO is refused
    r = _run(tmp_path, "setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", "--")
    if r.returncode != 0 and "setpriv" in r.stderr:
        pytest.skip(f"setpriv cannot drop capabilities here: {r.stderr.strip()}")
    assert r.returncode == 0, r.stdout + r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("real-time: "))
    assert "SCHED_FIFO not permitted" in line and "README" in line
    assert "stop: completed" in r.stdout


def test_rt_on_the_virtual_clock_is_refused_in_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "bench", "run", "--sim", "--rt", "--duration", "2", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "add --realtime" in err[0]
