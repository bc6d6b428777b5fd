"""`make bench`, what modulation buys a navigator: free-inertial dead reckoning on a cart.

The seed's headline claim, measured: the built-in 5-minute cart trajectory
(``common.trajectory``) carrying the default one-axis carousel bench; a strapdown
navigator (level frame, known gravity and Earth rate, started at the true position,
velocity and attitude) integrates three inputs over the same run:

* the raw stator (its samples through its nominal mount);
* the raw rotor, turned back into the base by the encoder (the turning averages its
  own bias across the axis: classic carouseling);
* the modulation-corrected base motion: the stator's samples less the moving-base
  estimator's biases and geometry (its final estimate), i.e. the IMU-rate form of
  the base motion the estimator outputs per window (``/base/specific_force``,
  ``/base/rate``);
* single-sensor modulation (the seed's section 4): the rotor alone, corrected by its
  own single-sensor estimate, turned back by the encoder, its lever arm's terms out.

Printed, never asserted: horizontal position, vertical position and heading error
against time, with the truth, and the 60 s horizontal ratio raw stator / corrected.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from common.config import load_config
from common.specs import DPH, G0
from common.trajectory import CartTrajectory
from drivers.mock.world import World
from estimator.filter import BiasEstimator
from estimator.navigation import (
    CORRECTED,
    RAW_ROTOR,
    RAW_STATOR,
    REPORT_AT_S,
    START_S,
    base_inputs,
    dead_reckon,
    increments,
    nav_grid,
    state_blocks,
    stator_fix_of,
    turned_to_base,
)
from estimator.report import result_from
from recordings.blocks import ImuSamples, TurntableSamples, concat_imu
from simbench.estimate import chi2_band, feed, final_biases

DURATION_S = 300.0


def single_sensor_estimate(cfg, imu, enc_t, enc_a) -> BiasEstimator:
    """The rotor alone on the moving base (the same blocks, the stator's left out)."""
    est = BiasEstimator(cfg, model="single-sensor", base="moving")
    blocks = [b for b in imu[cfg.rotor.name]]
    n = enc_t.size
    reads = TurntableSamples(
        t_ns=enc_t,
        latency_ns=np.zeros(n, np.int32),
        position=np.zeros(n, np.int32),
        angle=enc_a,
        velocity=np.zeros(n, np.float32),
        current=np.zeros(n, np.float32),
        voltage=np.zeros(n, np.float32),
        temperature=np.zeros(n, np.float32),
        hardware_error=np.zeros(n, np.uint8),
    )
    step = int(1e9)  # feed a second at a time, in time order
    k = 0
    for t_end in range(int(blocks[0].t_ns[0]) + step, int(blocks[-1].t_ns[-1]) + 2 * step, step):
        sel = (reads.t_ns >= t_end - step) & (reads.t_ns < t_end)
        est(
            TurntableSamples(
                **{f: getattr(reads, f)[sel] for f in ("t_ns", "latency_ns", "position", "angle")},
                **{
                    f: getattr(reads, f)[sel]
                    for f in ("velocity", "current", "voltage", "temperature", "hardware_error")
                },
            )
        )
        while k < len(blocks) and blocks[k].t_ns[-1] < t_end:
            est(blocks[k])
            k += 1
    est.finish()
    return est


def main(seed: int = 1) -> None:
    wall0 = time.perf_counter()
    base = load_config()
    cfg = replace(
        base,
        base=replace(base.base, motion="cart", trajectory=CartTrajectory.builtin(0.0)),
        simulation=replace(base.simulation, seed=seed),
    )
    world = World(cfg)
    est = BiasEstimator(cfg, base="moving")
    imu: dict[str, list[ImuSamples]] = {cfg.stator.name: [], cfg.rotor.name: []}
    enc_t, enc_a = [], []

    def keep(b) -> None:
        if isinstance(b, ImuSamples):
            imu[b.name].append(b)
        elif isinstance(b, TurntableSamples):
            enc_t.append(b.t_ns)
            enc_a.append(b.angle)

    last = feed(cfg, [est], "carousel", DURATION_S, world=world, also=keep)
    est.finish()
    enc_t, enc_a = np.concatenate(enc_t), np.concatenate(enc_a)
    s, r = concat_imu(imu[cfg.stator.name]), concat_imu(imu[cfg.rotor.name])
    grid = nav_grid(0, int(DURATION_S * 1e9))
    fix = stator_fix_of({k: state_blocks(est.state_names(k), est.kf[k].x) for k in est.kf})
    inputs = base_inputs(cfg, s, r, enc_t, enc_a, fix, grid)
    Mr = cfg.rotor.mount_matrix
    pr = float(np.median(np.diff(r.t_ns))) * 1e-9
    th = np.interp(r.t_ns, enc_t, enc_a)
    # single-sensor modulation (the seed's section 4): the rotor alone, corrected by its
    # own single-sensor moving-base estimate, turned back by the encoder, its lever arm's
    # terms taken out with the encoder's rate
    ss = single_sensor_estimate(cfg, imu, enc_t, enc_a)
    La1, Lg1 = ss.accel.L, ss.gyro.L
    xa1, xg1 = ss.kf["accel"].x, ss.kf["gyro"].x
    Ea1, Eg1 = xa1[La1["E_r"]].reshape(3, 3), xg1[Lg1["E_r"]].reshape(3, 3)
    fr = np.linalg.solve(np.eye(3) + Ea1, (r.accel - ss.accel.bias_value(xa1, "r")).T).T @ Mr.T
    gr = np.linalg.solve(np.eye(3) + Eg1, (r.gyro - ss.gyro.bias_value(xg1, "r")).T).T @ Mr.T
    te = enc_t * 1e-9
    rate_e = np.gradient(enc_a, te)
    rate = np.interp(r.t_ns * 1e-9, te, rate_e)
    acc = np.interp(r.t_ns * 1e-9, te, np.gradient(rate_e, te))
    rx, ry = xa1[La1["lever"]]
    fr[:, 0] -= -acc * ry - rate * rate * rx
    fr[:, 1] -= acc * rx - rate * rate * ry
    dv1, dw1 = increments(r.t_ns, turned_to_base(fr, th), turned_to_base(gr, th), pr, grid)
    enc = np.interp(grid, enc_t, enc_a)
    dw1[:, 2] -= np.diff(enc, prepend=enc[:1])
    inputs["single-sensor corrected rotor"] = (dv1, dw1)
    dr = dead_reckon(cfg, inputs, grid, world.gravity, world.base.t0_s)
    print(
        f"  built-in cart, {DURATION_S / 60:.0f} min, one-axis carousel (axis up), seed {seed}; "
        f"the navigator starts at {START_S:.0f} s at the true state"
    )
    print(
        "    input                          "
        + "  ".join(f"{a:>5.0f}s horiz/vert m, head deg" for a in REPORT_AT_S[:3])
    )
    at60 = {}
    for name in inputs:
        at60[name] = dr.at(name, 60.0)[0]
        cells = "  ".join("{:9.2f} {:8.2f} {:6.2f}   ".format(*dr.at(name, a)) for a in REPORT_AT_S)
        print(f"    {name:30s} {cells}")
    print(f"    (columns: {', '.join(f'{a:.0f}' for a in REPORT_AT_S)} s after the start)")
    ratio = at60[RAW_STATOR] / at60[CORRECTED]
    print(
        f"  horizontal error after 60 s: raw stator {at60[RAW_STATOR]:.1f} m, raw rotor "
        f"{at60[RAW_ROTOR]:.1f} m, modulation-corrected "
        f"{at60[CORRECTED]:.2f} m: {ratio:.0f}x smaller than the raw stator"
    )
    bm = est.base_motion.arrays()
    sf = np.median(bm["specific_force_sigma"], axis=0)
    sw = np.median(bm["rate_sigma"], axis=0)
    print(
        "  why: across the axis the modulation separates the base's motion from both "
        "sensors' biases (the corrected output's own sigma per 1 s window, median: "
        f"{sf[0] / (1e-6 * G0):.0f}, {sf[1] / (1e-6 * G0):.0f} ug and {sw[0] / DPH:.1f}, "
        f"{sw[1] / DPH:.1f} deg/h in B's x, y; the raw stator is off by its turn-on bias, up "
        "to 20 mg and 0.5 deg/s, and its horizontal gyro bias tilts the navigator so gravity "
        "leaks in); along the axis (vertical here) only the two sensors' bias difference is "
        f"seen, so the vertical specific force ({sf[2] / (1e-3 * G0):.1f} mg) and the yaw rate "
        f"({sw[2] / DPH:.0f} deg/h) keep the bias prior: the heading drifts as much as with "
        "the raw stator (that drift is most of what is left of the corrected horizontal "
        "error after a minute), and the vertical channel, unstable in any free-inertial "
        "navigator, grows from its accelerometer bias"
    )
    bm1 = ss.base_motion.arrays()
    sf1 = np.median(bm1["specific_force_sigma"], axis=0)
    sw1 = np.median(bm1["rate_sigma"], axis=0)
    print(
        f"  single-sensor modulation (the rotor alone): horizontal error after 60 s "
        f"{at60['single-sensor corrected rotor']:.1f} m (the raw rotor's 307 m are mostly its "
        "scale and axis errors times the plate's rate, which its estimate takes out; the "
        "turning averages its own bias in the navigator), but per window its corrected base "
        f"motion keeps the prior's sigma across the axis ({sf1[0] / (1e-3 * G0):.1f} mg, "
        f"{sw1[0] / DPH:.0f} deg/h): one sensor sees its bias and the base's motion in one "
        "reading, and the cart's motion model (horizontal acceleration steps of 3 m/s^2 a "
        "second, roll and pitch rates 0.5 deg/s) lets the motion absorb the bias"
    )
    windows_chi2(est, world, s.t_ns)
    print(
        f"  done when (moving base): horizontal error after 60 s at least 5x smaller than the "
        f"raw stator's: {'yes' if ratio >= 5 else 'NO'} ({ratio:.0f}x; the vertical channel and "
        "the along-axis terms: see 'why' above)"
    )
    res = result_from(est, final_biases(cfg, last))
    print("  done when (moving base): unobservable directions its report names:")
    for u in res.unobservable:
        print(f"    - {u.split(':')[0]}")
    from perf.__main__ import the_loop

    wall, loop = time.perf_counter() - wall0, the_loop()
    print(f"  ({wall:.0f} s wall = {wall / loop:.0f} loops; the loop now {loop:.2f} s)")


def windows_chi2(est: BiasEstimator, world: World, stator_t_ns: np.ndarray) -> None:
    """The corrected base motion against the truth window by window: each component's
    mean normalised square over the run (tests/test_moving_base.py asserts the same over
    3 seeds). The windows share the biases' error, so the mean is at most as spread as
    one chi-square(1) draw: the 6 components' sum against chi-square(6)'s 99 % band."""
    f, w = world.base.state(stator_t_ns * 1e-9)
    bm = est.base_motion.arrays()
    lo, hi = np.searchsorted(stator_t_ns, bm["t0_ns"]), np.searchsorted(stator_t_ns, bm["t1_ns"])
    true = {
        "specific_force": np.array([f[i:j].mean(axis=0) for i, j in zip(lo, hi, strict=True)]),
        "rate": np.array([w[i:j].mean(axis=0) for i, j in zip(lo, hi, strict=True)]),
    }
    parts, worst = [], 0.0
    for key in ("specific_force", "rate"):
        z = (bm[key] - true[key]) / bm[f"{key}_sigma"]
        parts.append((z**2).mean(axis=0))
        worst = max(worst, float(np.abs(z).max()))
    total = float(np.sum(parts))
    b_lo, b_hi = chi2_band(6)
    ok = b_lo < total < b_hi
    print(
        f"  done when (moving base): the corrected base motion within its sigmas over the "
        f"{len(bm['t0_ns'])} windows: {'yes' if ok else 'NO'}: the mean normalised square per "
        f"component, f {', '.join(f'{v:.2f}' for v in parts[0])}, w "
        f"{', '.join(f'{v:.2f}' for v in parts[1])}: sum {total:.2f} for 6 (99 % band "
        f"{b_lo:.2f}-{b_hi:.2f}); the largest window |error|/sigma {worst:.1f} (along the "
        "axis, z, the sigmas are the prior's, far above the error: resolved across only)"
    )
