"""Sample-time reconstruction from drains, against known true sample instants."""

from __future__ import annotations

import numpy as np

from bench.timebase import SampleClock


def simulate(odr_err: float, seconds: float, stall_every: int = 0, seed: int = 0):
    rng = np.random.default_rng(seed)
    T = 1e9 / (1000.0 * (1 + odr_err))  # true period, ns
    t0 = 123_456_789.0
    clock = SampleClock(1000.0)
    errs, taken, t = [], 0, 0.0
    for i in range(int(seconds / 0.05)):
        t += 0.05e9 + rng.normal(0, 2e6)  # drains every ~50 ms, jittered
        drain = t0 + t + rng.uniform(20e3, 80e3)  # bus latency
        if stall_every and i % stall_every == 7:
            drain += 80e6  # the host stalled 80 ms before stamping
        n_avail = int((t0 + t - t0) // T) + 1 - taken
        stamps = clock.stamp(n_avail, int(drain))
        truth = t0 + T * np.arange(taken, taken + n_avail)
        taken += n_avail
        errs.append(stamps - truth)
    return clock, np.concatenate(errs)


def test_fitted_odr_and_sample_times_converge():
    clock, err = simulate(odr_err=0.017, seconds=120)
    assert clock.fitted
    assert clock.odr_hz == np.float64(clock.odr_hz)
    assert abs(clock.odr_hz / 1017.0 - 1) < 2e-5
    late = err[-60_000:]
    # after convergence: within the bus latency (< 0.1 ms), never ahead of the truth
    assert np.abs(late).max() < 100e3
    assert late.min() > -5e3


def test_stalls_do_not_pull_the_times():
    _, err = simulate(odr_err=-0.012, seconds=120, stall_every=20)
    assert np.abs(err[-60_000:]).max() < 150e3


def test_restart_starts_a_new_count():
    c = SampleClock(1000.0)
    c.stamp(50, 50_000_000)
    c.restart()
    s = c.stamp(10, 500_000_000)
    assert s[-1] <= 500_000_000 and s[-1] - s[0] == 9 * 1_000_000


def busy_host(clock: SampleClock, seconds: float, seed: int = 1):
    """Drains of a busy host: every 25 ms, each late by 0.05 to 4 ms (heavy-tailed),
    some by 80 ms (a stall); the chip loses no sample. Returns stamps and truth."""
    rng = np.random.default_rng(seed)
    T = 1e9 / 1013.0
    stamps, truth, taken, drain = [], [], 0, 0.0
    for i in range(int(seconds / 0.025)):
        t = (i + 1) * 25e6
        late = 50e3 + rng.exponential(0.8e6)
        late += 80e6 if i % 97 == 50 else 0.0
        drain = max(drain, t + late)  # (the drain after a stall runs late too)
        n = int(drain // T) + 1 - taken
        stamps.append(clock.stamp(n, int(drain)))
        truth.append(T * np.arange(taken, taken + n))
        taken += n
    return np.concatenate(stamps), np.concatenate(truth), T


def test_a_busy_host_makes_no_false_gaps_and_no_steps_back():
    clock = SampleClock(1000.0)
    stamps, truth, T = busy_host(clock, 60.0)
    steps = np.diff(stamps)
    # every step within the slew of the period: no gap, nothing backwards
    assert steps.min() > 0.9 * T and steps.max() < 1.1 * T
    err = (stamps - truth)[10_000:]
    assert err.min() > -0.1e6 and err.max() < 1.0e6  # within a millisecond of the truth
