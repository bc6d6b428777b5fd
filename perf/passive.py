"""`make bench`, passive modulation: the estimate without the encoder against the active
one on the same blocks (docs/estimator-model.md, *Passive modulation*).

Printed, never asserted: per state, the active and passive 1-sigma over 8 seeds of
the default 10-minute one-axis session, and the NEES of the passive biases against
the two-sided 99 % chi-square band (``tests/test_estimator_passive.py`` asserts the
same on shorter sessions).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from common.config import load_config
from common.specs import DPH
from estimator.filter import BiasEstimator
from simbench.estimate import bias_nees, chi2_band, estimate_against_truth

SEEDS = range(300, 308)
DURATION_S = 600.0


def active_and_passive(cfg, duration: float, profile: str = "carousel"):
    """(active, passive) results of one simulated session, fed the same blocks."""
    return estimate_against_truth(
        cfg, [BiasEstimator(cfg), BiasEstimator(cfg, passive=True)], profile, duration
    )


def _sigma(cov: np.ndarray, basis: np.ndarray) -> float:
    Q = np.atleast_2d(basis)
    return math.sqrt(float(np.linalg.eigvalsh(Q @ cov @ Q.T)[-1]))


def _across(u: np.ndarray) -> np.ndarray:
    h = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    a = np.cross(u, h)
    a /= np.linalg.norm(a)
    return np.vstack([a, np.cross(u, a)])


def main() -> None:
    base = load_config()
    u_r = base.rotor.mount_matrix.T @ [0, 0, 1.0]
    u_s = base.stator.mount_matrix.T @ [0, 0, 1.0]
    rows: dict[str, list[tuple[float, float]]] = {}
    total = {"accel": 0.0, "gyro": 0.0}
    t0 = time.perf_counter()
    for seed in SEEDS:
        cfg = replace(base, simulation=replace(base.simulation, seed=seed))
        a, p = active_and_passive(cfg, DURATION_S)
        A, P = a.sensors, p.sensors
        w, V = np.linalg.eigh(P["rotor"].gyro_cov)  # the weak one: the true spin axis
        pairs = {
            "rotor gyro across the spin axis": (
                _sigma(A["rotor"].gyro_cov, V[:, :2].T),
                math.sqrt(w[1]),
            ),
            "rotor gyro along the spin axis": (_sigma(A["rotor"].gyro_cov, u_r), math.sqrt(w[2])),
            "stator gyro along the axis": (
                _sigma(A["stator"].gyro_cov, u_s),
                _sigma(P["stator"].gyro_cov, u_s),
            ),
            "stator gyro across the axis": (
                _sigma(A["stator"].gyro_cov, _across(u_s)),
                _sigma(P["stator"].gyro_cov, _across(u_s)),
            ),
        }
        for k, v in pairs.items():
            rows.setdefault(k, []).append(v)
        for kind in total:
            total[kind] += bias_nees(p, kind)
    from perf.__main__ import the_loop

    wall, loop = time.perf_counter() - t0, the_loop()
    n = len(SEEDS)
    print(
        f"  default one-axis session, {DURATION_S / 60:.0f} min, {n} seeds, the same blocks "
        f"to both (largest 1-sigma in each direction, mean over seeds; {wall:.0f} s wall = "
        f"{wall / loop:.0f} loops, the loop now {loop:.2f} s):"
    )
    for k, v in rows.items():
        act, pas = (float(np.mean(x)) / DPH for x in zip(*v, strict=True))
        print(f"    {k:34s} active {act:8.2f} deg/h   passive {pas:8.2f} deg/h  ({pas / act:.2f}x)")
    lo, hi = chi2_band(6 * n)
    for kind, v in total.items():
        print(
            f"  passive NEES, {kind} biases of both sensors: {v:.1f} for {6 * n} dof "
            f"(99 % band {lo:.1f}-{hi:.1f})"
        )
    pushed()


def pushed(seeds=range(1, 7), duration: float = 300.0) -> None:
    """The free plate pushed by hand now and then: passive against active."""
    base = load_config()
    sig = {"active": [], "passive": []}
    total = {"active": 0.0, "passive": 0.0}
    for seed in seeds:
        cfg = replace(base, simulation=replace(base.simulation, seed=seed, plate="pushed"))
        for name, res in zip(("active", "passive"), active_and_passive(cfg, duration), strict=True):
            w, V = np.linalg.eigh(res.sensors["rotor"].gyro_cov)
            sig[name].append(math.sqrt(w[1]) if name == "passive" else math.sqrt(w[2]))
            total[name] += bias_nees(res, "gyro")
    n = len(seeds)
    lo, hi = chi2_band(6 * n)
    print(
        f"  a free plate pushed by hand ([simulation] plate = pushed), {duration / 60:.0f} min, "
        f"{n} seeds: rotor gyro across the spin axis (largest rotor sigma actively) "
        f"{np.mean(sig['active']) / DPH:.2f} deg/h active, {np.mean(sig['passive']) / DPH:.2f} "
        "passive; gyro NEES of both sensors "
        f"{total['active']:.1f} active, {total['passive']:.1f} passive, for {6 * n} dof "
        f"(99 % band {lo:.1f}-{hi:.1f})"
    )
