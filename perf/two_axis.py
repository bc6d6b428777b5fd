"""`make bench`, the two-axis bench: one unattended calibration, its accuracy and speed.

Printed, never asserted (the tests assert correctness). Every figure comes from a
run made here, now; wall times are also given in loops (perf/__main__.py).

* the default scheme chosen by the Cramer-Rao bound: candidate schemes' planned
  sigmas (the observability plan: the filter's covariance on the nominal motion);
* one 10-minute `bench calibrate --two-axis --sim` through the whole driver stack:
  every bias of both sensors with its error, sigma, the target and sigma / CRB, the
  scale factors and misalignments, the bench geometry;
* NEES over 8 seeds of 10-minute sessions (from the world directly) for every bias
  and geometry state;
* wall time of the two-axis session against a one-axis one, and of its replay.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from common.config import load_config
from common.profiles import resolve_profile
from common.specs import DPH, G0
from estimator.plan import observability_plan

UG = 1e-6 * G0
TARGET = {"accel": (25.0, UG, "ug"), "gyro": (1.5, DPH, "deg/h")}
CANDIDATES = (
    "two-axis",
    "two-axis:dwell_s=60",
    "two-axis:dwell_s=45",
    "two-axis:spin_through_moves=0",
    "two-axis:tilts_deg=0/180",
    "two-axis:tilts_deg=0/90/180/-90",
    "two-axis:rate_rpm=10",
)


def _loop() -> float:
    from perf.__main__ import the_loop

    return the_loop()


def schemes(duration: float = 600.0) -> None:
    cfg = load_config(two_axis=True)
    print(f"  candidate schemes, {duration / 60:.0f} minutes, planned (Cramer-Rao) sigmas:")
    print(
        f"    {'profile':34s} {'accel bias':>10s} {'gyro bias':>9s}  rotor 3x3 resolved"
        "  (worst axis of both sensors, ug and deg/h)"
    )
    for spec in CANDIDATES:
        p = observability_plan(cfg, resolve_profile(spec), duration)
        a = max(p.bias_sigma[r]["accel"].max() for r in p.bias_sigma) / UG
        g = max(p.bias_sigma[r]["gyro"].max() for r in p.bias_sigma) / DPH
        est = p.estimator
        worst = []
        for kind in ("accel", "gyro"):
            sl = est._models[kind].L["E_r"]
            worst.append(float((p.sigma[kind][sl] / p.prior_sigma[kind][sl]).max()))
        print(
            f"    {spec:34s} {a:10.1f} {g:9.2f}  accel {worst[0]:.2f}, gyro {worst[1]:.2f} of prior"
        )


def calibrate_once(loop: float) -> None:
    from click.testing import CliRunner

    from bench.cli import main

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "cal"
        t0 = time.perf_counter()
        r = CliRunner().invoke(
            main, ["calibrate", "--two-axis", "--sim", "--out", str(out), "-q", "--json"]
        )
        wall = time.perf_counter() - t0
        if r.exit_code != 0:
            print(f"  bench calibrate --two-axis failed: {r.output[-300:]}")
            return
        import json

        res = json.loads(r.stdout)
        print(
            f"  bench calibrate --two-axis --sim (one 10-minute session through the driver "
            f"stack, then the estimate): {wall:.1f} s wall = {wall / loop:.0f} loops"
        )
        head = f"{'sensor':6s} {'kind':5s} axis {'error':>8s} {'sigma':>7s} {'err/sig':>7s}"
        print(f"    {head}  target")
        for role, s in res["sensors"].items():
            truth = res["truth"][role]
            for kind in ("accel", "gyro"):
                tgt, scale, unit = TARGET[kind]
                b = np.array(s[f"{kind}_bias"])
                sg = np.array(s[f"{kind}_bias_sigma"])
                t = np.array(truth[f"{kind}_bias"])
                for i, ax in enumerate("xyz"):
                    met = "met" if sg[i] / scale <= tgt else "MISSED"
                    print(
                        f"    {role:6s} {kind:5s} {ax:4s} {(b[i] - t[i]) / scale:8.2f}"
                        f" {sg[i] / scale:7.2f} {(b[i] - t[i]) / sg[i]:7.2f}  {tgt:g} {unit} {met}"
                    )
        for role, s in res["sensors"].items():
            for name in ("accel_scale_misalignment", "gyro_scale_misalignment"):
                q = s.get(name)
                if not q:
                    continue
                v, sg, t = (np.array(q[k]) for k in ("value", "sigma", "truth"))
                z = (v - t) / sg
                resolved = sg < 1e-3  # the priors are 0.3-1 %: resolved means < 1000 ppm
                print(
                    f"    {role:6s} {name}: {int(resolved.sum())} of 9 terms resolved "
                    f"(sigma {sg[resolved].min() * 1e6:.0f}-{sg[resolved].max() * 1e6:.0f} ppm),"
                    f" errors {np.abs(z).max():.1f} sigma at most"
                )
        for name, q in res.get("geometry", {}).items():
            v, sg = np.array(q["value"]), np.array(q["sigma"])
            t = np.array(q["truth"]) if "truth" in q else None
            unit = q["unit"]
            k = 180 / math.pi if unit == "rad" else (1e3 if unit in ("m", "s") else 1.0)
            shown = {"rad": "deg", "m": "mm", "s": "ms"}.get(unit, unit)
            cells = ", ".join(
                f"{a * k:.4g} +- {b * k:.2g}" + ("" if t is None else f" (true {c * k:.4g})")
                for a, b, c in zip(v, sg, t if t is not None else v, strict=True)
            )
            print(f"    {name:28s} {cells} {shown}")
        rec = next(out.glob("*.mcap"))
        from estimator.replay import replay

        t0 = time.perf_counter()
        replay([rec])
        rt = time.perf_counter() - t0
        print(f"  bench replay of that recording: {rt:.1f} s wall = {rt / loop:.0f} loops")


def one_axis_calibrate(loop: float) -> None:
    """bench calibrate on the one-axis bench: two 10-minute sessions, turned over."""
    import json

    from click.testing import CliRunner

    from bench.cli import main
    from estimator.replay import replay

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "cal1"
        t0 = time.perf_counter()
        r = CliRunner().invoke(main, ["calibrate", "--sim", "--out", str(out), "-q", "--json"])
        wall = time.perf_counter() - t0
        if r.exit_code != 0:
            print(f"  bench calibrate (one-axis) failed: {r.output[-300:]}")
            return
        res = json.loads(r.stdout)
        files = sorted(out.glob("*.mcap"))
        same = replay(files).to_json()["sensors"] == res["sensors"]
        worst = max(max(s["accel_bias_sigma"]) for s in res["sensors"].values()) / UG
        errs = max(
            max(
                abs(b - t) / sg
                for b, t, sg in zip(
                    s["accel_bias"],
                    res["truth"][role]["accel_bias"],
                    s["accel_bias_sigma"],
                    strict=True,
                )
            )
            for role, s in res["sensors"].items()
        )
        print(
            f"  bench calibrate --sim on the one-axis bench (two 10-minute sessions, turned over "
            f"between, sensors drifting through the pause): {wall:.1f} s = {wall / loop:.0f} loops;"
            f" every accelerometer axis of both sensors at {worst:.0f} ug or better, errors within"
            f" {errs:.1f} sigma; the same numbers as bench replay of its two files: {same}"
        )


def session_walls(loop: float) -> None:
    from perf.session import _session

    with tempfile.TemporaryDirectory() as d:
        walls = {
            label: _session(Path(d) / f"{label}.mcap", 600.0, True, cfg)
            for label, cfg in (
                ("one-axis", load_config()),
                ("two-axis", load_config(two_axis=True)),
            )
        }
        print(
            "  10-minute simulated session with the live estimator, whole driver stack: "
            + ", ".join(f"{k} {w:.1f} s = {w / loop:.0f} loops" for k, w in walls.items())
        )


def nees(seeds: range = range(1, 9), duration: float = 600.0) -> None:
    from estimator.truth import truth_linearization
    from simbench.estimate import estimate_with_bound

    groups = {
        "accel": ("E_r", "E_s", "beta", "lever", "tilt"),
        "gyro": ("E_r", "E_s", "beta", "backlash", "tilt_backlash"),
    }
    per: dict[str, list[float]] = {}
    dims: dict[str, int] = {}
    ratio_max = 0.0
    for seed in seeds:
        cfg = load_config(two_axis=True)
        cfg = replace(cfg, simulation=replace(cfg.simulation, seed=seed))
        est, crb, consts, last = estimate_with_bound(cfg, "two-axis", duration)
        xt = truth_linearization(est, consts)
        for kind in ("accel", "gyro"):
            kf = est.kf[kind]
            for role in est.roles():
                G = est.bias_selector(role, kind)
                tr = last[cfg.imu(role).name]
                e = G @ kf.x - (tr.accel_bias if kind == "accel" else tr.gyro_bias)[-1]
                Pb = G @ kf.P @ G.T
                key = f"{kind} bias {role}"
                per.setdefault(key, []).append(float(e @ np.linalg.solve(Pb, e)))
                dims[key] = 3
                s_c = np.sqrt(np.diag(G @ crb.kf[kind].P @ G.T))
                ratio_max = max(ratio_max, float((np.sqrt(np.diag(Pb)) / s_c).max()))
            L = est._models[kind].L
            for name in groups[kind]:
                sl = L[name]
                e = kf.x[sl] - xt[kind][sl]
                key = f"{kind} {name}"
                per.setdefault(key, []).append(float(e @ np.linalg.solve(kf.P[sl, sl], e)))
                dims[key] = e.size
    total = sum(sum(v) for v in per.values())
    dof = sum(dims[k] * len(v) for k, v in per.items())
    a = 2.0 / (9.0 * dof)
    lo, hi = (dof * (1 - a + s * 2.5758 * math.sqrt(a)) ** 3 for s in (-1, 1))
    print(
        f"  NEES over {len(seeds)} seeds of 10-minute two-axis sessions, every bias and geometry "
        f"state with known truth: {total:.0f} for {dof} dof (99 % band {lo:.0f} to {hi:.0f}: "
        + ("inside" if lo <= total <= hi else "OUTSIDE")
        + f"); largest bias sigma / CRB {ratio_max:.3f}"
    )
    print(
        "    per group (NEES per dimension): "
        + ", ".join(f"{k} {sum(v) / (dims[k] * len(v)):.2f}" for k, v in per.items())
    )


def main() -> None:
    loop = _loop()
    print(f"  (the loop now: {loop:.3f} s)")
    schemes()
    calibrate_once(loop)
    one_axis_calibrate(loop)
    session_walls(loop)
    nees()


if __name__ == "__main__":
    main()
