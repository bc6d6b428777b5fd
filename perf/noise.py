"""`make bench`: `bench noise`'s analysis on 3-hour simulated stationary records, and
the filter's NEES under flicker drift.

For each chip (ICM-42688-P and MPU-6050 figures on both sensors), a world whose bias
drift is flicker (``[simulation] bias_drift = "flicker"``, no warm-up) is sampled for
3 hours through ``drivers.mock.streams.simulate_blocks`` (the sensing elements,
quantised as the chips' ADCs do, without the wire stack: a 3-hour session through
the emulated I2C and Dynamixel buses takes about 25 minutes here, the blocks about
half a minute), then analysed as ``bench noise`` analyses a recording. Prints, per
sensor, kind, axis and term, the fit, its 95 % interval and the truth, and how many
of the intervals hold the truth (at 95 % and 99 %).

Then the NEES of the bias estimates over 8 seeds of the default 10-minute session
with flicker drift: at the datasheet level with the datasheet default, and at 0.3x
and 3x with the chips' noise profile from a 1-hour stationary record of the same
simulated chips (``simbench.flicker``; ``tests/test_estimator_flicker.py`` asserts the same).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from common.config import load_config
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World, allan_truth
from estimator.noise import CUSTOMARY, analyse_sensor
from recordings.blocks import ImuSamples, concat_imu
from simbench.estimate import chi2_band
from simbench.flicker import SEEDS, SESSION_S, nees_over_seeds, stationary_profile

DURATION_S = 3 * 3600.0
CORE = ("white_noise_density", "bias_instability", "rate_random_walk")


def run_chip(chip: str, duration_s: float = DURATION_S, seed: int = 1) -> dict:
    cfg = load_config()
    cfg = replace(cfg, imus=tuple(replace(i, chip=chip) for i in cfg.imus))
    ov = {"warmup_delta_c": 0.0}
    sim = replace(
        cfg.simulation, seed=seed, bias_drift="flicker", overrides={i.name: ov for i in cfg.imus}
    )
    cfg = replace(cfg, simulation=sim)
    world = World(cfg)
    t0 = time.perf_counter()
    blocks: dict[str, list[ImuSamples]] = {}
    prof = resolve_profile("stationary")
    for b in simulate_blocks(cfg, prof, duration_s, 1.0, truth_every=0, world=world):
        if isinstance(b, ImuSamples):
            blocks.setdefault(b.name, []).append(b)
    t_sim = time.perf_counter() - t0
    out = {"sim_s": t_sim, "fit_s": 0.0, "rows": []}
    for imu in cfg.imus:
        samples = concat_imu(blocks.pop(imu.name))
        t1 = time.perf_counter()
        results = {}
        for level in (0.95, 0.99):
            results[level] = analyse_sensor(imu.role, imu.name, chip, [(samples, None)], level)
        out["fit_s"] += time.perf_counter() - t1
        truth = allan_truth(world.imu(imu.name))
        for kind in ("accel", "gyro"):
            for term in CORE:
                for ax in range(3):
                    f95 = results[0.95].fits[kind][ax]
                    f99 = results[0.99].fits[kind][ax]
                    want = truth[kind][term][ax]
                    out["rows"].append(
                        {
                            "role": imu.role,
                            "kind": kind,
                            "term": term,
                            "axis": "xyz"[ax],
                            "value": f95.coeffs[term],
                            "ci95": f95.ci[term],
                            "ci99": f99.ci[term],
                            "resolved": f95.resolved[term],
                            "truth": want,
                        }
                    )
    return out


def binomial_range(n: int, p: float, level: float = 0.95) -> tuple[int, int]:
    """The central ``level`` range of a binomial(n, p) count (each tail at most half
    of 1 - level)."""
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    tail = (1 - level) / 2
    lo, acc = 0, pmf[0]
    while acc < tail:
        lo += 1
        acc += pmf[lo]
    hi, acc = n, pmf[n]
    while acc < tail:
        hi -= 1
        acc += pmf[hi]
    return lo, hi


def nees_figures() -> None:
    k = 3 * 2 * len(SEEDS)
    lo, hi = chi2_band(k)
    for scale, with_profile in ((1.0, False), (1.0, True), (0.3, True), (3.0, True)):
        t0 = time.perf_counter()
        prof = stationary_profile(scale) if with_profile else None
        nees = nees_over_seeds(scale, prof, SESSION_S)
        how = "noise profile from a 1-hour stationary record" if with_profile else "datasheet"
        cells = ", ".join(
            f"{kind} {v / k:.2f}{'' if lo < v < hi else ' (OUT)'}" for kind, v in nees.items()
        )
        print(
            f"  flicker drift {scale:g}x, {how}: NEES per dof over {len(SEEDS)} seeds x 10 min, "
            f"both sensors: {cells} (99 % band {lo / k:.2f} to {hi / k:.2f}; "
            f"{time.perf_counter() - t0:.0f} s)"
        )


def main() -> None:
    from perf.__main__ import the_loop

    nees_figures()
    for chip in ("ICM-42688-P", "MPU-6050"):
        r = run_chip(chip)
        loop = the_loop()
        print(
            f"  {chip}, 3 h stationary, flicker drift, both sensors: simulated in "
            f"{r['sim_s']:.0f} s ({r['sim_s'] / loop:.0f} loops), analysed at two levels in "
            f"{r['fit_s']:.0f} s ({r['fit_s'] / loop:.0f} loops; loop {loop:.2f} s)"
        )
        in95 = in99 = 0
        for row in r["rows"]:
            unit, f = CUSTOMARY[row["kind"]][row["term"]]
            lo, hi = row["ci95"]
            ok95 = lo <= row["truth"] <= hi
            ok99 = row["ci99"][0] <= row["truth"] <= row["ci99"][1]
            in95 += ok95
            in99 += ok99
            mark = "" if row["resolved"] else " (<=: not resolved)"
            print(
                f"    {row['role']:6s} {row['kind']:5s} {row['term']:20s} {row['axis']} "
                f"{row['value'] * f:9.4g} [{lo * f:9.4g}, {hi * f:9.4g}] {unit:14s} "
                f"truth {row['truth'] * f:9.4g}  {'in' if ok95 else 'OUT'}{mark}"
            )
        n = len(r["rows"])
        lo, hi = binomial_range(n, 0.05)
        print(
            f"    {chip}: truth inside the 95 % interval {in95} of {n}: outside {n - in95}, "
            f"expected {0.05 * n:.1f} ({lo} to {hi} in 95 % of records, were the intervals "
            f"exact); inside the 99 % interval {in99} of {n}: outside {n - in99}, expected "
            f"{0.01 * n:.1f}"
        )
    print(
        "  (how often the intervals hold the truth over many seeds, per term: "
        "python -m perf.noise_coverage; its last figures are in docs/estimator-model.md)"
    )
