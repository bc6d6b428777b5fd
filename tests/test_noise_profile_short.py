"""A noise profile from a short still record (5 minutes: `bench noise` resolves no
drift term) given to the filter: its unresolved bias instability and random walk are
not taken as "no drift" (estimator.noise_profile), so the biases' NEES over seeds of
the default 10-minute carousel session stays in the 99 % band (before: the profile's
near-0 flicker made the gyro NEES 135 for 24 dof, band 9.8-45.6)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from common.config import BenchConfig, load_config
from estimator.filter import BiasEstimator
from estimator.noise_profile import NoiseProfile
from simbench.estimate import bias_nees, chi2_band, estimate_against_truth
from simbench.flicker import profile_of_stationary

SEEDS = range(300, 304)


def _cfg(seed: int) -> BenchConfig:
    cfg = load_config()  # the default bench: its chips drift as the datasheet's Gauss-Markov
    return replace(cfg, simulation=replace(cfg.simulation, seed=seed))


def short_profile(still_s: float = 300.0) -> NoiseProfile:
    """`bench noise`'s analysis of a short stationary record of the default bench's
    simulated chips (another seed), as `--noise` reads it."""
    return profile_of_stationary(_cfg(999), still_s, _cfg(SEEDS[0]), "short.json")


def test_a_short_records_unresolved_drift_terms_are_said_and_not_taken_as_none():
    p = short_profile()
    lines = [w for w in p.warnings if "rotor.gyro.bias_instability" in w]
    assert len(lines) == 1, p.warnings
    assert "not resolved on axis" in lines[0] and "by 300 s of still data" in lines[0]
    assert "datasheet" in lines[0]
    assert p.sensors["rotor"]["gyro"].drift_from_datasheet
    # no random walk left at 0 on any axis
    for d in p.sensors.values():
        for k in d.values():
            assert (k.random_walk > 0).all()


@pytest.mark.slow
def test_nees_with_a_short_records_profile_is_in_band():
    profile = short_profile()
    k = 3 * 2 * len(SEEDS)
    lo, hi = chi2_band(k)
    nees = {"accel": 0.0, "gyro": 0.0}
    for seed in SEEDS:
        cfg = _cfg(seed)
        (res,) = estimate_against_truth(
            cfg, [BiasEstimator(cfg, noise=profile)], "carousel", 600.0, drain_s=0.5
        )
        for kind in nees:
            nees[kind] += bias_nees(res, kind, ("rotor", "stator"))
    for kind, total in nees.items():
        assert lo < total < hi, (kind, total, lo, hi)
