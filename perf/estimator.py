"""`make bench`, estimator: accuracy against the targets and the Cramer-Rao bound, speed.

Printed, never asserted (the tests assert correctness; this reports figures):

* the default 10-minute simulated session: each rotor bias, its sigma, the truth and
  the error in sigmas, against the bench targets (accel <= 20 ug, gyro <= 2 deg/h);
* the ratio of each sigma to the Cramer-Rao bound of the same session (the same
  filter linearised at the simulator's true parameters, which for this Gaussian
  model is the bound);
* replay speed of a one-hour session of two IMUs at 1 kHz, against a straightforward
  per-sample filterpy KalmanFilter on the same model and data, run in this process.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from common.config import load_config
from common.profiles import resolve_profile
from common.specs import DPH, G0
from drivers.mock.streams import simulate_blocks
from estimator.filter import BiasEstimator
from estimator.replay import replay
from estimator.report import result_from
from estimator.windows import SensorWindow
from recordings.blocks import ImuSamples, TurntableSamples
from recordings.writer import SessionRecorder
from simbench.estimate import estimate_with_bound, feed, final_biases

UG = 1e-6 * G0


def accuracy(duration: float = 600.0) -> None:
    cfg = load_config()
    est, crb, _consts, last = estimate_with_bound(cfg, "carousel", duration)
    truth = final_biases(cfg, last)
    res = result_from(est, truth)
    print(
        f"  default bench, {duration / 60:.0f}-minute carousel session (seed "
        f"{cfg.simulation.seed}, realistic errors), rotor sensor:"
    )
    print(
        f"    {'':6s} {'axis':4s} {'error':>9s} {'sigma':>9s} {'err/sig':>8s} {'target':>8s}"
        f" {'sigma/CRB':>9s}"
    )
    for kind, unit, scale, target in (("accel", "ug", UG, 20.0), ("gyro", "deg/h", DPH, 2.0)):
        b, P = est.bias("rotor", kind)
        _, Pc = crb.bias("rotor", kind)
        t = truth["rotor"][f"{kind}_bias"]
        sig, sig_c = np.sqrt(np.diag(P)), np.sqrt(np.diag(Pc))
        for i, ax in enumerate("xyz"):
            met = "met" if sig[i] / scale <= target else "MISSED"
            print(
                f"    {kind:6s} {ax:4s} {(b[i] - t[i]) / scale:9.2f} {sig[i] / scale:9.2f}"
                f" {(b[i] - t[i]) / sig[i]:8.2f} {target:5.0f} {met:6s}"
                f" {sig[i] / sig_c[i]:6.2f}  ({unit})"
            )
    for u in res.unobservable:
        print(f"    unobservable: {u[:150]}{'...' if len(u) > 150 else ''}")


def two_sessions(duration: float = 600.0) -> None:
    """Axis up, then down: the accelerometer separation one session cannot give."""
    from dataclasses import replace

    base = load_config()
    cfgs = [replace(base, base=replace(base.base, axis=a)) for a in ("up", "down")]
    est = BiasEstimator(cfgs[0])
    feed(cfgs[0], [est], "carousel", duration)
    est.next_session(cfgs[1])
    last = feed(cfgs[1], [est], "carousel", duration)
    est.finish()
    print(f"  two {duration / 60:.0f}-minute sessions, axis up then down (bench replay UP DOWN):")
    for role in ("rotor", "stator"):
        b, P = est.bias(role, "accel")
        t = last[cfgs[1].imu(role).name].accel_bias[-1]
        sig = np.sqrt(np.diag(P)) / UG
        err = (b - t) / np.sqrt(np.diag(P))
        print(
            f"    {role} accel sigma {np.array2string(sig, precision=1)} ug, "
            f"error/sigma {np.array2string(err, precision=2)} (target 20 ug)"
        )


def _write_hour(path: Path, seconds: float) -> float:
    cfg = load_config()
    t0 = time.perf_counter()
    rec = SessionRecorder(path)
    rec.metadata("session", {"config": cfg.raw})
    for b in simulate_blocks(cfg, resolve_profile("carousel"), seconds, drain_s=0.05):
        rec(b)
    rec.close("completed", int(seconds * 1e9))
    return time.perf_counter() - t0


def filterpy_baseline(seconds: float = 10.0) -> float:
    """Seconds per IMU-sample pair of a per-sample filterpy KF on the accel model."""
    from filterpy.kalman import KalmanFilter

    cfg = load_config()
    est = BiasEstimator(cfg)
    model = est.accel
    x0, P0 = est.prior["accel"]
    n = model.L.size

    # the model is linear in the plate regressors: H(theta) = H0 + cos Hc + sin Hs
    def jac(c: float, s: float) -> np.ndarray:
        w = SensorWindow(
            n=1,
            t_mid_ns=0,
            span_s=1e-3,
            accel_mean=np.zeros(3),
            gyro_integral=np.zeros(3),
            temperature=25.0,
            cos_mean=c,
            sin_mean=s,
            rate2_mean=0.0,
            accel_mean_plate=0.0,
            dtheta=0.0,
        )
        rows = []
        for r in ("r", "s"):

            def h(x, r=r, w=w):
                return model.predict_sensor(x, r, w)

            J = np.zeros((3, n))
            for i in range(n):
                e = np.zeros(n)
                e[i] = 1e-6 * max(1.0, abs(x0[i]))
                J[:, i] = (h(x0 + e) - h(x0 - e)) / (2 * e[i])
            rows.append(J)
        return np.vstack(rows)

    H1, Hc1, Hs1 = jac(0, 0), jac(1, 0), jac(0, 1)
    Hc, Hs = Hc1 - H1, Hs1 - H1
    H0 = H1
    kf = KalmanFilter(dim_x=n, dim_z=6)
    kf.x, kf.P = x0.copy(), P0.copy()
    kf.F = np.eye(n)
    kf.Q = np.diag(model.process_noise(1e-3))
    sig = 70e-6 * G0 * math.sqrt(500)
    kf.R = np.eye(6) * sig**2
    blocks = [
        b
        for b in simulate_blocks(cfg, resolve_profile("carousel"), seconds)
        if isinstance(b, ImuSamples | TurntableSamples)
    ]
    imu = {}
    for b in blocks:
        if isinstance(b, ImuSamples):
            imu.setdefault(b.name, []).append(b)
    rot = np.concatenate([b.accel for b in imu["rotor"]])
    sta = np.concatenate([b.accel for b in imu["stator"]])
    tt = [b for b in blocks if isinstance(b, TurntableSamples)]
    t_enc = np.concatenate([b.t_ns for b in tt])
    ang = np.concatenate([b.angle for b in tt])
    t_rot = np.concatenate([b.t_ns for b in imu["rotor"]])
    th = np.interp(t_rot, t_enc, ang)
    m = min(rot.shape[0], sta.shape[0])
    t0 = time.perf_counter()
    for k in range(m):
        H = H0 + math.cos(th[k]) * Hc + math.sin(th[k]) * Hs
        kf.predict()
        kf.update(np.concatenate([rot[k], sta[k]]), H=H)
    return (time.perf_counter() - t0) / m


def speed(hour_s: float = 3600.0) -> None:
    from perf.__main__ import the_loop

    loop = the_loop()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "hour.mcap"
        gen = _write_hour(p, hour_s)
        print(
            f"  one-hour session (2 IMUs at 1 kHz, 100 Hz encoder) simulated and written in "
            f"{gen:.1f} s ({p.stat().st_size / 1e6:.0f} MB)"
        )
        walls = []
        for _ in range(2):  # best of two (the machine is shared)
            t0 = time.perf_counter()
            res = replay(p)
            walls.append(time.perf_counter() - t0)
        wall = min(walls)
        print(
            f"  replay of that hour (read + estimate, both passes; best of 2): {wall:.1f} s = "
            f"{wall / loop:.1f} loops (target: 10 loops; the loop now {loop:.2f} s), "
            f"{hour_s / wall:.0f}x real time; {res.windows} windows"
        )
    try:
        per_pair = filterpy_baseline()
    except ImportError:
        print("  filterpy baseline: filterpy not installed (make bench installs it)")
        return
    # accel and gyro filters of the same size: twice the accel filter's cost
    base_hour = per_pair * 2 * hour_s * 1000
    print(
        f"  per-sample filterpy KalmanFilter on the same model: {per_pair * 1e6:.0f} us per "
        f"sample pair (accel), so ~{base_hour:,.0f} s for the hour (accel + gyro), "
        f"timed on 10 s of data"
    )
    print(
        f"  ratio: the window filter replays {base_hour / wall:,.0f}x faster than the "
        "per-sample baseline"
    )


def main() -> None:
    accuracy()
    two_sessions()
    speed()


if __name__ == "__main__":
    main()
