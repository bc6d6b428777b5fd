"""Signals in every window of a session's life, in a real process.

``MODBENCH_SIGNAL_AT`` (a fault-injection hook of ``bench.run``) makes the process
send itself ``MODBENCH_SIGNAL`` at a named point: right after the output file is
created, just before the session takes over the signals, after it has stopped the
plate, and while the file is being closed. In each the outcome is the same: exit
130, one line on stderr, no traceback, and a finished file with a stop record.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from recordings.reader import read_recording

POINTS = ["recorder-created", "session-starting", "session-ended", "file-closed"]


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT", "SIGHUP"])
def test_a_signal_in_any_window_ends_cleanly(tmp_path, point, sig):
    if sig == "SIGHUP" and point in ("session-ended", "file-closed"):
        pytest.skip("(SIGHUP takes the SIGTERM path; two of its windows are enough)")
    out = tmp_path / "s.mcap"
    env = dict(os.environ, MODBENCH_SIGNAL_AT=point, MODBENCH_SIGNAL=sig)
    r = subprocess.run(
        [sys.executable, "-m", "bench", "run", "--sim", "--duration", "3", "--no-estimate"]
        + ["-q", "--out", str(out), "--no-report"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 130, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Aborted" not in r.stderr, r.stderr
    rec = read_recording(out)
    assert rec.complete, rec.error
    stop = rec.stop_event
    assert stop is not None
    # every servo ends stopped: the stop record says so once the session has reached it;
    # before it connects, nothing was sent to the servo, and the record says that
    data = stop["data"]
    if point not in ("recorder-created", "session-starting"):
        assert data["plate_stopped"] is True, stop
        assert data["stop_report"] == "plate stopped, torque off", stop
    else:
        assert data["commands"] == 0 and data["turntable_reads"] == 0, stop
        assert data["stop_report"].startswith("sim is not open: nothing sent to id 1"), stop
    if point in ("recorder-created", "session-starting"):
        # before anything moved: the session ends at once, saying why
        name = "Ctrl-C" if sig == "SIGINT" else sig
        assert stop["message"] == f"interrupted ({name})", stop
        assert "interrupted" in r.stdout + r.stderr
    else:
        # the plate was already at rest: the session completed, the signal is reported
        assert stop["message"] == "completed", stop
        assert sig in r.stderr and "already stopped" in r.stderr, r.stderr
