"""Lateness, FIFO fill and gaps: measured per device, the same in the session's summary,
its live line, the file and `bench info`.

A host stall is made on the simulated bench by a subscriber that sleeps on the
session's (virtual) clock inside the loop: the chips go on sampling meanwhile, as
real ones do while the host is busy elsewhere."""

from __future__ import annotations

import json

import pytest

from bench.devices import open_bench
from bench.run import plan_session, run_session
from common.config import load_config
from recordings.info import summarize
from recordings.reader import read_recording
from recordings.timing import NEAR_FULL, count_gaps


def _run(tmp_path, stall_s: float, at_s: float = 4.0, seconds: float = 8.0):
    cfg = load_config()
    plan = plan_session(
        cfg,
        profile="carousel",
        duration_s=seconds,
        out=tmp_path / f"stall-{stall_s}.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
        estimate=False,
    )
    devices = open_bench(cfg, sim=True)
    done = []

    def stall(block) -> None:
        if not done and devices.clock.now_ns() > at_s * 1e9:
            done.append(devices.clock.now_ns())
            devices.clock.sleep(stall_s)  # the host is busy elsewhere

    statuses = []
    result, _ = run_session(
        plan, estimate=False, devices=devices, extra_subscribers=[stall], on_status=statuses.append
    )
    assert result.ok, result.stop_reason
    return plan.out, result, statuses


def test_a_stall_without_sample_loss_is_late_and_near_full_but_no_gap(tmp_path):
    # 60 ms: the FIFO drained second (both chips share one 400 kHz bus, and the first
    # one's drain of ~80 samples takes ~30 ms of it) fills to ~110 of its 128 samples,
    # short of an overflow but within 25 % of one
    out, result, statuses = _run(tmp_path, 0.060)
    near = set()
    for name, st in result.imu.items():
        t = result.timing[name]
        assert st.overflows == 0 and st.gaps == 0, name
        assert t["late_max_ms"] >= 60.0 - 25.0  # (the stall, less a drain period at most)
        assert t["worst_fill"] < t["capacity"]
        if t["worst_fill"] >= NEAR_FULL * t["capacity"]:
            near.add(name)
            assert t["near_full"] >= 1
    assert near
    assert result.timing["turntable"]["late_max_ms"] >= 50.0
    rec = read_recording(out)
    warned = [
        e for e in rec.events if e["kind"] == "warning" and "% full at a drain" in e["message"]
    ]
    assert {e["data"]["imu"] for e in warned} == near
    # the file says the same: the summary of the session, the timing channel, bench info
    info = summarize(rec)
    end = {k: json.loads(v) for k, v in rec.metadata["session_end"].items() if k == "timing"}
    for name in result.imu:
        role = next(r for r, d in info["imu"].items() if d["name"] == name)
        assert info["imu"][role]["gaps"] == 0
        assert info["timing"][name] == result.timing[name] == end["timing"][name]
    # the live line over the stall's second showed it
    assert max(s.late_max_ms for s in statuses) >= 50.0
    assert max(s.fill_max_pct for s in statuses) >= 100 * NEAR_FULL
    assert all(s.gaps == 0 for s in statuses)


def test_a_stall_that_overflows_a_fifo_is_a_gap_counted_alike_everywhere(tmp_path):
    import numpy as np

    out, result, statuses = _run(tmp_path, 0.300)
    rec = read_recording(out)
    info = summarize(rec)
    for name, st in result.imu.items():
        assert st.overflows == 1 and st.gaps == 1, name
        # counted from the chip's FIFO timestamps: the samples the chip took over the
        # span of the file (its true period, from the simulator's truth) that are not in it
        b, tr = rec.imu[name], rec.truth[name]
        true_period = np.median(np.diff(tr.t_ns)) / 10  # (truth: every 10th sample)
        taken = round((b.t_ns[-1] - b.t_ns[0]) / true_period) + 1
        assert st.samples_lost == taken - b.n > 100
        role = next(r for r, d in info["imu"].items() if d["name"] == name)
        assert info["imu"][role]["gaps"] == st.gaps
        assert info["imu"][role]["overflows"] == st.overflows
    assert statuses[-1].gaps == sum(st.gaps for st in result.imu.values())


@pytest.mark.parametrize(
    ("t", "period", "before", "gaps"),
    [
        ([0, 10, 20, 30], 10.0, None, 0),
        ([0, 10, 26, 30], 10.0, None, 1),  # 16 > 15
        ([0, 10, 25, 30], 10.0, None, 0),  # exactly 1.5 periods: not a gap
        ([40, 50], 10.0, 20, 1),  # the step from the sample before
        ([0, 10, 20, 50, 60], None, None, 1),  # the median step as the period
    ],
)
def test_gap_rule(t, period, before, gaps):
    import numpy as np

    assert count_gaps(np.array(t), period, before) == gaps


def test_after_an_overflow_the_times_go_on_as_good_as_before(tmp_path):
    """The ICM-42688-P's FIFO timestamps carry the count across the FIFO reset: the
    samples after it are stamped as accurately as those before (no new segment)."""
    import numpy as np

    out, result, _ = _run(tmp_path, 0.300)
    rec = read_recording(out)
    for name in result.imu:
        b, tr = rec.imu[name], rec.truth[name]
        # right after the gap (the truth also holds the instants of samples the full
        # FIFO dropped: those have no stamp)
        resumed = b.t_ns[int(np.argmax(np.diff(b.t_ns))) + 1]
        after = (tr.t_ns >= resumed) & (tr.t_ns < b.t_ns[-1])
        j = np.searchsorted(b.t_ns, tr.t_ns[after])
        j = np.where(
            np.abs(b.t_ns[j] - tr.t_ns[after]) <= np.abs(b.t_ns[j - 1] - tr.t_ns[after]), j, j - 1
        )
        err = (b.t_ns[j] - tr.t_ns[after]) * 1e-9
        assert np.abs(err).max() < 0.3e-3, name  # within a third of a sample period
