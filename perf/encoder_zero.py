"""`make bench`: the encoder zero on a horizontal axis, 20 degrees from what the bench
file says (issue 10, done-when 3).

Eight seeds of the default 10-minute carousel on a north-pointing axis, simulated
blocks (``drivers.mock.streams``): the bench file says the zero is 0 and trusts it to
5 degrees, the simulated bench's is 20 (``[simulation] encoder_zero_deg``). Prints per
seed the estimated zero, its sigma and error, the passes the filter took, the largest
bias error in sigmas, and over the seeds the NEES of every bias (both sensors, both
kinds) and of the zero against chi-square's two-sided 99 % band. The same with the
zero missing from the file (unknown: 180 degrees).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from common.config import load_config
from drivers.mock.world import World, describe_truth_constants
from estimator.filter import BiasEstimator
from estimator.report import result_from
from estimator.truth import truth_of
from simbench.estimate import bias_nees, chi2_band, feed, final_biases

SEEDS = range(500, 508)
DURATION_S = 600.0
OFF_DEG = 20.0


def session(seed: int, zero_sigma_deg: float, duration_s: float = DURATION_S):
    cfg = load_config()
    cfg = replace(
        cfg,
        base=replace(
            cfg.base, axis="north", encoder_zero_deg=0.0, encoder_zero_sigma_deg=zero_sigma_deg
        ),
        simulation=replace(cfg.simulation, seed=seed, encoder_zero_deg=OFF_DEG),
    )
    world = World(cfg)
    est = BiasEstimator(cfg)
    last = feed(cfg, [est], "carousel", duration_s, drain_s=0.5, world=world)
    est.finish()
    biases = final_biases(cfg, last)
    return est, result_from(est, truth_of(est, describe_truth_constants(world), biases))


def figures(zero_sigma_deg: float, loop: float) -> None:
    nees_b, nees_z, dof, worst = 0.0, 0.0, 0, 0.0
    t0 = time.perf_counter()
    print(
        f"  bench file: zero 0 +- {zero_sigma_deg:g} deg; true zero {OFF_DEG:g} deg; "
        f"{len(SEEDS)} seeds x {DURATION_S:g} s"
    )
    print("  seed  zero (deg)  sigma   err/sigma  passes  worst bias |err|/sigma  note")
    for seed in SEEDS:
        est, res = session(seed, zero_sigma_deg)
        q = res.bench_geometry["encoder_zero"]
        err = float(q.value[0] - q.truth[0]) / float(q.sigma[0])
        nees_z += err**2
        w = 0.0
        for role, s in res.sensors.items():
            for kind in ("accel", "gyro"):
                e = s.bias(kind) - res.truth[role][f"{kind}_bias"]
                dof += 3
                w = max(w, float(np.max(np.abs(e) / s.sigma(kind))))
        nees_b += bias_nees(res, "accel") + bias_nees(res, "gyro")
        worst = max(worst, w)
        noted = any(n.startswith("the encoder's zero") for n in res.notes)
        print(
            f"  {seed:4d}  {math.degrees(q.value[0]):10.3f}  {math.degrees(q.sigma[0]):5.2f}"
            f"  {err:+9.2f}  {est.passes:6d}  {w:22.2f}  {'reported' if noted else 'MISSING'}"
        )
    lo, hi = chi2_band(dof)
    zlo, zhi = chi2_band(len(SEEDS))
    print(
        f"  NEES of the biases {nees_b:.1f} for {dof} dof (99 % band {lo:.1f}-{hi:.1f}): "
        f"{'inside' if lo < nees_b < hi else 'OUTSIDE'}; worst |err|/sigma {worst:.2f}"
        f" ({'every bias within 3 sigma' if worst < 3 else 'NOT every bias within 3 sigma'})"
    )
    print(
        f"  NEES of the zero {nees_z:.2f} for {len(SEEDS)} dof (99 % band {zlo:.2f}-{zhi:.2f}):"
        f" {'inside' if zlo < nees_z < zhi else 'OUTSIDE'}"
        f"  ({(t := time.perf_counter() - t0):.0f} s, {t / loop:.0f} loops)"
    )


def main() -> None:
    from perf.__main__ import the_loop

    loop = the_loop()
    print(f"  the loop: {loop:.3f} s")
    figures(5.0, loop)
    figures(180.0, loop)


if __name__ == "__main__":
    main()
