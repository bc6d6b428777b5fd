"""A disk that fills up or fails while recording: the session stops safely, the file
stays readable up to what reached the disk, and the reason is in it where it fits.

The faults are injected at the file (``recordings.faulty_file``: a real file whose
writes fail like a full or failing disk) or by the OS itself (RLIMIT_FSIZE in a
child process: the kernel refuses writes past the limit with EFBIG)."""

from __future__ import annotations

import errno
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_recording import imu_block

from recordings.background import BackgroundRecorder
from recordings.faulty_file import FaultyFile
from recordings.reader import read_recording
from recordings.writer import RecordingFailedError, SessionRecorder

ROOT = Path(__file__).resolve().parents[1]


def _fill(rec: SessionRecorder, blocks: int) -> int:
    """Blocks 0.. until the recorder fails; returns how many went in."""
    for k in range(blocks):
        rec.event(k * 50_000_000, "tick", f"block {k}")
        rec.imu(imu_block(k))
        if k % 20 == 19:
            rec.flush()
    return blocks


@pytest.mark.parametrize(("err", "words"), [(errno.ENOSPC, "disk full"), (errno.EIO, "I/O error")])
def test_a_failing_disk_stops_the_recorder_and_the_file_stays_readable(tmp_path, err, words):
    path = tmp_path / "f.mcap"
    rec = SessionRecorder(
        path, wrap_file=lambda f: FaultyFile(f, fail_after=60_000, fail_errno=err)
    )
    with pytest.raises(RecordingFailedError) as e:
        _fill(rec, 400)
    assert str(e.value).startswith(f"{words} writing {path} after ")
    assert rec.failed is e.value
    with pytest.raises(RecordingFailedError):  # it takes nothing more
        rec.imu(imu_block(999))
    held = rec.durable_s()
    rec.close("fault: " + str(e.value), 123)  # salvages; does not raise
    r = read_recording(path)
    assert not r.complete  # no footer: the file ends after its last good chunk
    assert r.stop_event is not None and words in r.stop_event["message"]
    end = r.metadata["session_end"]
    assert words in end["stop_reason"] and json.loads(end["file_holds_s"]) == pytest.approx(held)
    # every sample that reached the disk is there, in order, none after it
    b = r.imu["rotor"]
    assert b.n > 0 and b.n % 50 == 0
    assert np.array_equal(b.t_ns, np.arange(b.n) * 1_000_000)
    assert (b.t_ns[-1] - b.t_ns[0]) * 1e-9 <= held + 0.05 + 1e-9


def test_nothing_reached_the_disk_still_a_readable_file_with_the_reason(tmp_path):
    path = tmp_path / "f.mcap"
    rec = SessionRecorder(path, wrap_file=lambda f: FaultyFile(f, fail_after=200))
    with pytest.raises(RecordingFailedError):
        _fill(rec, 400)
    assert rec.durable_s() == 0.0
    rec.close("fault: disk full", 1)
    r = read_recording(path)
    assert r.imu == {} and r.stop_event["message"] == "fault: disk full"


def test_a_disk_full_mid_session_stops_the_plate_and_keeps_the_file(sim_session):
    s = sim_session(
        60, wrap_file=lambda f: FaultyFile(f, fail_after=1_500_000, fail_errno=errno.ENOSPC)
    )
    plan, result, est = s.plan, s.result, s.estimate
    assert not result.ok and est is None
    assert result.recording_error.startswith(f"disk full writing {plan.out} after ")
    assert result.stop_reason == f"fault: {result.recording_error}"
    assert result.plate_stopped  # the servo confirmed torque off
    assert 0 < result.file_holds_s < result.elapsed_s < 60
    r = read_recording(plan.out)
    assert r.stop_event["message"] == result.stop_reason
    for b in r.imu.values():  # what the file holds is whole: no gaps in it
        assert (b.t_ns[-1] - b.t_ns[0]) * 1e-9 == pytest.approx(result.file_holds_s, abs=0.5)
        d = np.diff(b.t_ns)
        assert d.max() < 1.5 * np.median(d)


def test_the_writer_falling_behind_a_realtime_session_stops_it_without_dropping(tmp_path):
    """A recorder whose disk stalls for longer than the backlog allows: the loop is
    told at its next block; what was queued is written all the same."""
    path = tmp_path / "b.mcap"
    rec = SessionRecorder(
        path, wrap_file=lambda f: FaultyFile(f, write_stall_s=0.3, write_stall_p=1)
    )
    bg = BackgroundRecorder(rec, max_backlog_s=1.0, wait_when_full=False)
    handed = 0
    with pytest.raises(Exception, match="the disk cannot keep up") as e:
        for k in range(2000):  # 50 ms of session time each, far faster than the disk
            handed += 1
            bg(imu_block(k))  # (the one that is told is queued all the same)
    assert "fell" in str(e.value) and "limit 1 s" in str(e.value)
    bg.close("fault: " + str(e.value), handed * 50_000_000)
    r = read_recording(path)
    assert r.complete and r.imu["rotor"].n == 50 * handed  # every block handed in


def test_the_cli_says_it_in_one_line_when_the_file_size_limit_is_hit(tmp_path):
    """The kernel refuses the writes (RLIMIT_FSIZE): one line, exit 1, a readable file."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))

    r = subprocess.run(
        [sys.executable, "-m", "bench", "run", "--sim", "--duration", "60", "--out", "x.mcap"]
        + ["-q", "--no-estimate"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        preexec_fn=limit,
        timeout=120,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert err[0].startswith("Error: file size limit reached writing x.mcap after ")
    assert "; plate stopped; the file holds " in err[0]
    info = subprocess.run(
        [sys.executable, "-m", "bench", "info", "x.mcap", "--json"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    s = json.loads(info.stdout)
    assert s["complete"] is False and "file size limit reached" in s["stop_reason"]
    assert s["imu"]["rotor"]["samples"] > 1000 and s["imu"]["rotor"]["gaps"] == 0
