"""Real-time sessions on the simulated bench (wall clock) with the host misbehaving:
a recorder whose fsync blocks 500 ms once a second, an estimator step that takes
300 ms, writes that stall 125 ms at random. The drains must not notice: zero
overflows, zero gaps, the file complete. A few seconds of real time each."""

from __future__ import annotations

import errno
import json
import time

import numpy as np
import pytest

from recordings.faulty_file import FaultyFile
from recordings.info import summarize
from recordings.reader import read_recording

SECONDS = 4.0


def _realtime(sim_session, **kw):
    r = sim_session(SECONDS, realtime=True, name="rt.mcap", **kw)
    return r.out, r.result, r.estimate


def _whole(out, result) -> None:
    assert result.ok, result.stop_reason
    r = read_recording(out)
    assert r.complete and r.stop_event["message"] == "completed"
    info = summarize(r)
    for name, st in result.imu.items():
        assert st.overflows == 0 and st.gaps == 0, (name, result.timing[name])
        b = r.imu[name]
        assert b.n == st.samples  # every sample drained is in the file
        assert b.n >= (SECONDS - 0.1) * 950  # the whole session (the chips run at 1 kHz +-2 %)
        d = np.diff(b.t_ns)
        assert d.max() < 1.5 * np.median(d)
        role = next(k for k, v in info["imu"].items() if v["name"] == name)
        assert info["imu"][role]["gaps"] == 0 and info["imu"][role]["overflows"] == 0
        assert result.timing[name]["worst_fill"] < result.timing[name]["capacity"]


def test_an_fsync_that_blocks_500_ms_once_a_second(sim_session):
    files: list[FaultyFile] = []

    def slow_disk(f):
        files.append(FaultyFile(f, fsync_stall_s=0.5, fsync_every_s=1.0))
        return files[0]

    out, result, _ = _realtime(sim_session, wrap_file=slow_disk)
    assert files[0].stalls >= 3  # it really blocked, several times
    _whole(out, result)
    assert result.writer_max_lag_s >= 0.3  # the writer fell behind; the drains did not


def test_an_estimator_step_that_takes_300_ms(sim_session):
    slow: list[float] = []

    def slow_estimator(estimate):
        last = [time.monotonic()]

        def step(block) -> None:
            if time.monotonic() - last[0] >= 1.0:
                last[0] = time.monotonic()
                slow.append(last[0])
                time.sleep(0.3)  # (the GIL is let go, as numpy's long steps do)
            estimate(block)

        return step

    out, result, est = _realtime(sim_session, wrap_estimator=slow_estimator)
    assert len(slow) >= 2
    _whole(out, result)
    assert est is not None and result.estimate_error is None  # it caught up
    assert result.estimator_max_lag_s >= 0.2


def test_random_125_ms_stalls_of_the_writer(sim_session):
    files: list[FaultyFile] = []

    def stalling(f):
        files.append(FaultyFile(f, write_stall_s=0.125, write_stall_p=0.5, seed=3))
        return files[0]

    out, result, _ = _realtime(sim_session, wrap_file=stalling)
    assert files[0].stalls >= 2
    _whole(out, result)


@pytest.mark.parametrize("stall_s", [0.5])
def test_the_same_stall_in_the_loop_would_overflow(sim_session, stall_s):
    """The control: a 500 ms stall where the writer used to be, in the loop itself,
    overflows both FIFOs (so the tests above would see it if the loop waited)."""
    done: list[int] = []

    def in_loop(block) -> None:
        if not done and time.monotonic() > t0 + 2.0:
            done.append(1)
            time.sleep(stall_s)

    t0 = time.monotonic()
    result = sim_session(
        SECONDS, realtime=True, name="loop.mcap", estimate=False, extra_subscribers=[in_loop]
    ).result
    assert done and result.ok
    assert all(st.overflows == 1 and st.gaps >= 1 for st in result.imu.values())


def test_a_disk_full_in_real_time_is_raised_in_the_loop_and_stops_the_plate(sim_session):
    """The writer's thread hits ENOSPC; the loop learns it at its next block."""
    out, result, est = _realtime(
        sim_session, wrap_file=lambda f: FaultyFile(f, fail_after=60_000, fail_errno=errno.ENOSPC)
    )
    assert not result.ok and est is None
    assert result.recording_error.startswith(f"disk full writing {out} after ")
    assert result.plate_stopped and result.elapsed_s < SECONDS
    r = read_recording(out)
    assert not r.complete and r.stop_event["message"] == result.stop_reason
    assert json.loads(r.metadata["session_end"]["file_holds_s"]) == pytest.approx(
        result.file_holds_s, abs=1e-3
    )


def test_a_disk_that_hangs_longer_than_the_backlog_stops_the_session_losing_nothing(
    sim_session, monkeypatch
):
    """The writer falls more than the backlog behind: the session stops (plate stopped,
    one clear reason); everything the loop handed it is still written, the file complete."""
    import bench.run

    monkeypatch.setattr(bench.run, "WRITER_BACKLOG_S", 1.0)
    files: list[FaultyFile] = []

    def hanging(f):
        files.append(FaultyFile(f, hang_s=2.5, hang_after=50_000))
        return files[0]

    out, result, est = _realtime(sim_session, wrap_file=hanging)
    assert files[0].stalls == 1
    assert not result.ok and est is None and result.plate_stopped
    assert result.stop_reason.startswith("fault: the disk cannot keep up: writing ")
    assert "limit 1 s" in result.stop_reason
    r = read_recording(out)
    assert r.complete and r.stop_event["message"] == result.stop_reason
    for name, st in result.imu.items():
        assert r.imu[name].n == st.samples and st.gaps == 0 and st.overflows == 0
