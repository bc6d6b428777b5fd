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
    #: the rows passive is expected to lose, and how its report names each
    heads = {
        "rotor gyro along the spin axis": "rotor gyro bias along the turntable axis",
        "stator gyro across the axis": "stator gyro bias across",
    }
    named = dict.fromkeys(heads, 0)
    beyond3 = 0
    t0 = time.perf_counter()
    default = active_and_passive(base, DURATION_S)[1]  # the default session (its seed)
    for seed in SEEDS:
        cfg = replace(base, simulation=replace(base.simulation, seed=seed))
        a, p = active_and_passive(cfg, DURATION_S)
        A, P = a.sensors, p.sensors
        beyond3 += sum(int(np.sum(np.abs(_z(p, role)) > 3)) for role in P)
        for row, head in heads.items():
            named[row] += any(u.startswith(head) and "passive" in u for u in p.unobservable)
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
    ratios = {}
    for k, v in rows.items():
        act, pas = (float(np.mean(x)) / DPH for x in zip(*v, strict=True))
        ratios[k] = pas / act
        print(f"    {k:34s} active {act:8.2f} deg/h   passive {pas:8.2f} deg/h  ({pas / act:.2f}x)")
    lo, hi = chi2_band(6 * n)
    for kind, v in total.items():
        print(
            f"  passive NEES, {kind} biases of both sensors: {v:.1f} for {6 * n} dof "
            f"(99 % band {lo:.1f}-{hi:.1f})"
        )
    # the done-when, item by item (printed, never asserted)
    zr, zs = _z(default, "rotor"), _z(default, "stator")
    resolved = np.abs(np.r_[zr[:2], zs[:1]])
    held = np.abs(np.r_[zr[2:], zs[1:]])
    ok = bool(np.all(np.r_[resolved, held] < 3))
    print(
        f"  done when (passive): the default session (seed {base.simulation.seed}): gyro biases "
        f"of both sensors within 3 sigma of truth: {'yes' if ok else 'NO'} (|error|/sigma: "
        f"rotor across the spin axis {resolved[0]:.2f}, {resolved[1]:.2f}, stator along "
        f"{resolved[2]:.2f}; at their priors, rotor along {held[0]:.2f}, stator across "
        f"{held[1]:.2f}, {held[2]:.2f}); over the {n} seeds {beyond3} of {6 * n} beyond 3 sigma "
        "(0.27 % expected)"
    )
    within = [k for k, r in ratios.items() if r <= 2.0]
    gaps = [k for k, r in ratios.items() if r > 2.0]
    print(
        "  done when (passive): sigmas within 2x of active: "
        + ", ".join(f"{k} ({ratios[k]:.2f}x)" for k in within)
        + "; the gaps, named unobservable by the filter's own report in "
        + ", ".join(f"{k} ({ratios[k]:.0f}x; in {named.get(k, 0)} of {n} seeds)" for k in gaps)
    )
    nees_ok = all(lo < v < hi for v in total.values())
    print(
        f"  done when (passive): NEES over {n} seeds in the 99 % band: "
        f"{'yes' if nees_ok else 'NO'} (accel and gyro, above)"
    )
    print("  done when (passive): unobservable directions the default session's report names:")
    for u in default.unobservable:
        print(f"    - {u.split(':')[0]}")
    pushed()


def _z(res, role: str) -> np.ndarray:
    """A result's gyro-bias errors over their sigmas in the directions that say what was
    resolved: the rotor's across its weak direction (two) and along it; the stator's
    along the nominal axis and across it (two). The resolved ones first."""
    s = res.sensors[role]
    e = s.gyro_bias - res.truth[role]["gyro_bias"]
    if role == "rotor":
        Q = np.linalg.eigh(s.gyro_cov)[1].T  # rows: across, across, along (the weak one)
    else:
        u = res_axis(res, role)
        Q = np.vstack([u, _across(u)])
    return (Q @ e) / np.sqrt(np.diag(Q @ s.gyro_cov @ Q.T))


def res_axis(res, role: str) -> np.ndarray:
    """The nominal turntable axis in a sensor's axes."""
    return res.sensors[role].mount.T @ np.array([0.0, 0.0, 1.0])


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
