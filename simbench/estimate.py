"""Feed one simulated session's blocks to one or several estimators, keep the world's
last truth per sensor, and judge the estimates against it (NEES, chi-square bands)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from common.config import BenchConfig
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World, describe_truth_constants
from estimator.filter import BiasEstimator
from estimator.report import EstimateResult, result_from
from estimator.truth import truth_linearization
from recordings.blocks import TruthSamples

#: the simulated blocks' length (s): 10x a session's FIFO drain, for speed (each drain
#: costs a call per IMU). The world's samples and the estimate do not depend on it
#: (tests/test_estimator.py, ``test_window_grid_does_not_depend_on_block_sizes``): a
#: two-axis session is estimated bit for bit the same, 2.3x faster than at 50 ms
DRAIN_S = 0.5

#: a sensor's true biases at the session's end, by role (what ``result_from`` takes)
Biases = dict[str, dict[str, np.ndarray]]


def feed(
    cfg: BenchConfig,
    estimators: Sequence[BiasEstimator],
    profile: str = "carousel",
    duration_s: float = 120.0,
    *,
    drain_s: float = DRAIN_S,
    truth_every: int = 10,
    world: World | None = None,
    also: Callable[[object], None] | None = None,
) -> dict[str, TruthSamples]:
    """Play ``profile`` for ``duration_s`` on the simulated world of ``cfg`` and hand
    every sample block (``drain_s`` long) to each estimator (not finished), and to
    ``also`` when given (what a caller keeps: samples, times); the last truth block per
    sensor name."""
    last: dict[str, TruthSamples] = {}
    blocks = simulate_blocks(
        cfg, resolve_profile(profile), duration_s, drain_s, truth_every=truth_every, world=world
    )
    for b in blocks:
        if isinstance(b, TruthSamples):
            last[b.name] = b
        else:
            for e in estimators:
                e(b)
            if also is not None:
                also(b)
    return last


def final_biases(cfg: BenchConfig, last: dict[str, TruthSamples]) -> Biases:
    """The true biases at the last truth sample, by role."""
    return {
        cfg.imu(n).role: {"accel_bias": t.accel_bias[-1], "gyro_bias": t.gyro_bias[-1]}
        for n, t in last.items()
    }


def estimate_against_truth(
    cfg: BenchConfig,
    estimators: Sequence[BiasEstimator],
    profile: str = "carousel",
    duration_s: float = 120.0,
    **kw,
) -> list[EstimateResult]:
    """One simulated session fed to every estimator (the same blocks), each finished,
    and its result with the world's truth beside it."""
    truth = final_biases(cfg, feed(cfg, estimators, profile, duration_s, **kw))
    out = []
    for e in estimators:
        e.finish()
        out.append(result_from(e, truth))
    return out


def bias_nees(res: EstimateResult, kind: str, roles: Sequence[str] | None = None) -> float:
    """Normalised estimation error squared of the ``kind`` biases ("accel" or "gyro"),
    summed over ``roles`` (every sensor of the result by default): 3 dof each."""
    out = 0.0
    for role in res.sensors if roles is None else roles:
        s = res.sensors[role]
        e = s.bias(kind) - res.truth[role][f"{kind}_bias"]
        out += float(e @ np.linalg.solve(s.accel_cov if kind == "accel" else s.gyro_cov, e))
    return out


def chi2_band(k: int, z: float = 2.5758) -> tuple[float, float]:
    """Two-sided bounds of chi-square(k), 99 % by default (Wilson-Hilferty)."""
    a = 2.0 / (9.0 * k)
    return k * (1 - a - z * math.sqrt(a)) ** 3, k * (1 - a + z * math.sqrt(a)) ** 3


def estimate_with_bound(
    cfg: BenchConfig, profile: str, duration_s: float, world: World | None = None
) -> tuple[BiasEstimator, BiasEstimator, dict, dict[str, TruthSamples]]:
    """The estimator and its Cramer-Rao bound (the same filter linearised once at the
    simulator's truth) fed the same blocks of one session, both finished; the world's
    truth constants and the last truth block per sensor name."""
    world = world if world is not None else World(cfg)
    consts = describe_truth_constants(world)
    est = BiasEstimator(cfg)
    crb = BiasEstimator(cfg, linearize_at=truth_linearization(est, consts))
    last = feed(cfg, [est, crb], profile, duration_s, world=world)
    est.finish()
    crb.finish()
    return est, crb, consts, last
