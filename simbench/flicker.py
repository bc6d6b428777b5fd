"""The filter's NEES under flicker (1/f) bias drift over 8 seeds of the default
one-axis session, with the datasheet's figures or a chip's noise profile made by `bench
noise`'s analysis of a stationary record of the same simulated chips. The suite asserts
it (tests/test_estimator_flicker.py); `make bench` prints it at 10 minutes (perf/noise.py).
"""

from __future__ import annotations

from dataclasses import replace

from common.config import BenchConfig, load_config
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World
from estimator.filter import BiasEstimator
from estimator.noise import analyse_sensor, noise_result
from estimator.noise_profile import NoiseProfile, parse_noise_profile
from recordings.blocks import ImuSamples, concat_imu
from simbench.estimate import bias_nees, estimate_against_truth

SEEDS = range(300, 308)  # 8 seeds
#: the default session's length
SESSION_S = 600.0


def flicker_cfg(seed: int, scale: float = 1.0) -> BenchConfig:
    """The default bench whose chips drift as flicker at ``scale`` x the datasheet."""
    cfg = load_config()
    sim = replace(cfg.simulation, seed=seed, bias_drift="flicker", drift_scale=scale)
    return replace(cfg, simulation=sim)


def nees_over_seeds(
    scale: float, profile: NoiseProfile | None = None, duration_s: float = SESSION_S
) -> dict[str, float]:
    """Per kind, the NEES of both sensors' biases summed over SEEDS (6 dof a seed)."""
    nees = {"accel": 0.0, "gyro": 0.0}
    for seed in SEEDS:
        cfg = flicker_cfg(seed, scale)
        (res,) = estimate_against_truth(
            cfg, [BiasEstimator(cfg, noise=profile)], "carousel", duration_s, drain_s=0.5
        )
        for kind in nees:
            nees[kind] += bias_nees(res, kind, ("rotor", "stator"))
    return nees


def stationary_profile(scale: float, duration_s: float = 3600.0) -> NoiseProfile:
    """`bench noise`'s analysis of a stationary record of the same simulated chips
    (another seed: another chip of the same kind), as the profile `--noise` reads."""
    return profile_of_stationary(flicker_cfg(999, scale), duration_s, flicker_cfg(SEEDS[0], scale))


def profile_of_stationary(
    cfg: BenchConfig,
    duration_s: float,
    for_cfg: BenchConfig,
    source: str = "<simulated stationary record>",
) -> NoiseProfile:
    """`bench noise`'s analysis of ``duration_s`` of ``cfg``'s simulated chips standing
    still, read as `--noise` reads a profile for the bench ``for_cfg``."""
    blocks: dict[str, list] = {}
    prof = resolve_profile("stationary")
    for b in simulate_blocks(cfg, prof, duration_s, 1.0, truth_every=0, world=World(cfg)):
        if isinstance(b, ImuSamples):
            blocks.setdefault(b.name, []).append(b)
    sensors = {
        imu.role: analyse_sensor(
            imu.role, imu.name, imu.chip, [(concat_imu(blocks[imu.name]), None)]
        )
        for imu in cfg.imus
    }
    doc = noise_result(sensors, {}, [], [source], with_curves=False)
    return parse_noise_profile(doc, source, for_cfg)
