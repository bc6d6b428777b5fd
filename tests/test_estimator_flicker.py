"""The filter's sigmas under flicker (1/f) bias drift: NEES over 8 seeds of the
session, with the datasheet's figures and with a chip's noise profile made by
`bench noise`'s analysis of a stationary record of the same simulated chip.

The suite runs 3-minute sessions where they suffice (the datasheet level, and 0.3x
drift) and the default 10-minute session for 3x drift (in 3-minute sessions the
filter's 1-second windows, which take the bias as constant within a window, make the
gyro NEES at 3x flicker 1.61 per degree of freedom, just over the band's 1.60);
``MODBENCH_LONG_TESTS=1`` runs every case at 10 minutes, as `make bench` prints
them (perf/noise.py)."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World
from estimator.filter import BiasEstimator
from estimator.noise import analyse_sensor, noise_result
from estimator.noise_profile import parse_noise_profile
from estimator.report import result_from
from recordings.blocks import ImuSamples, TruthSamples, concat_imu

SEEDS = range(300, 308)  # 8 seeds
#: the default session is 10 minutes; the suite's is shorter where that suffices
LONG_S = 600.0
DURATION_S = LONG_S if os.environ.get("MODBENCH_LONG_TESTS") else 180.0


def flicker_cfg(seed: int, scale: float = 1.0):
    cfg = load_config()
    sim = replace(cfg.simulation, seed=seed, bias_drift="flicker", drift_scale=scale)
    return replace(cfg, simulation=sim)


def nees_band(k: int) -> tuple[float, float]:
    """Two-sided 99 % band of chi-square(k) (Wilson-Hilferty)."""
    z = 2.576
    a = 2 / (9 * k)
    return k * (1 - a - z * math.sqrt(a)) ** 3, k * (1 - a + z * math.sqrt(a)) ** 3


def nees_over_seeds(scale: float, profile=None, duration_s: float | None = None) -> dict:
    duration_s = DURATION_S if duration_s is None else duration_s
    nees = {"accel": 0.0, "gyro": 0.0}
    for seed in SEEDS:
        cfg = flicker_cfg(seed, scale)
        est = BiasEstimator(cfg, noise=profile)
        last: dict[str, TruthSamples] = {}
        for b in simulate_blocks(cfg, resolve_profile(cfg.session.profile), duration_s, 0.5):
            if isinstance(b, TruthSamples):
                last[b.name] = b
            else:
                est(b)
        est.finish()
        truth = {
            cfg.imu(n).role: {"accel_bias": t.accel_bias[-1], "gyro_bias": t.gyro_bias[-1]}
            for n, t in last.items()
        }
        res = result_from(est, truth)
        for kind in nees:
            for role in ("rotor", "stator"):
                s = res.sensors[role]
                e = s.bias(kind) - res.truth[role][f"{kind}_bias"]
                cov = s.accel_cov if kind == "accel" else s.gyro_cov
                nees[kind] += float(e @ np.linalg.solve(cov, e))
    return nees


def stationary_profile(scale: float, duration_s: float = 3600.0):
    """`bench noise`'s analysis of a stationary record of the same simulated chips
    (another seed: another chip of the same kind), as the profile `--noise` reads."""
    cfg = flicker_cfg(999, scale)
    world = World(cfg)
    blocks: dict[str, list] = {}
    prof = resolve_profile("stationary")
    for b in simulate_blocks(cfg, prof, duration_s, 1.0, truth_every=0, world=world):
        if isinstance(b, ImuSamples):
            blocks.setdefault(b.name, []).append(b)
    sensors = {
        imu.role: analyse_sensor(
            imu.role, imu.name, imu.chip, [(concat_imu(blocks[imu.name]), None)]
        )
        for imu in cfg.imus
    }
    doc = noise_result(sensors, {}, [], ["<simulated stationary record>"], with_curves=False)
    return parse_noise_profile(doc, "<simulated stationary record>", flicker_cfg(SEEDS[0], scale))


@pytest.mark.slow
def test_nees_under_flicker_drift_with_datasheet_figures():
    # the bench file says its chips drift as flicker: the filter's datasheet default
    # is then the flicker bank at the chip's figure
    k = 3 * 2 * len(SEEDS)
    lo, hi = nees_band(k)
    for kind, total in nees_over_seeds(1.0).items():
        assert lo < total < hi, (kind, total / k, lo / k, hi / k)


@pytest.mark.slow
@pytest.mark.parametrize(("scale", "duration_s"), [(0.3, DURATION_S), (3.0, LONG_S)])
def test_nees_with_the_chips_noise_profile_when_drift_differs_from_datasheet(scale, duration_s):
    # the chips drift 0.3x or 3x what the datasheet says; the filter is given their
    # noise profile from an hour's stationary record, and stays consistent
    profile = stationary_profile(scale)
    k = 3 * 2 * len(SEEDS)
    lo, hi = nees_band(k)
    for kind, total in nees_over_seeds(scale, profile, duration_s).items():
        assert lo < total < hi, (kind, scale, total / k, lo / k, hi / k)
