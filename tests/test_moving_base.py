"""A moving base: a cart's trajectory in the world, and the estimator's bias-corrected
base motion checked against the simulator's truth window by window."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import ConfigError, load_config, parse_config
from common.specs import DPH, G0
from common.trajectory import CartTrajectory, TrajectoryError
from drivers.mock.world import World
from estimator.filter import BiasEstimator
from estimator.report import result_from
from recordings.blocks import ImuSamples
from simbench.estimate import chi2_band, feed, final_biases


def cart_cfg(seed: int):
    cfg = load_config()
    return replace(
        cfg,
        base=replace(cfg.base, motion="cart", trajectory=CartTrajectory.builtin(0.0)),
        simulation=replace(cfg.simulation, seed=seed),
    )


def cart_session(seed: int, duration: float = 300.0):
    """(estimator, its result, per window: true mean f and w over the stator's samples)."""
    cfg = cart_cfg(seed)
    world = World(cfg)
    est = BiasEstimator(cfg, base="moving")
    times = []

    def keep(b) -> None:
        if isinstance(b, ImuSamples) and b.name == cfg.stator.name:
            times.append(b.t_ns)

    truth = final_biases(cfg, feed(cfg, [est], "carousel", duration, world=world, also=keep))
    est.finish()
    t = np.concatenate(times)
    f, w = world.base.state(t * 1e-9)
    bm = est.base_motion.arrays()
    lo, hi = np.searchsorted(t, bm["t0_ns"]), np.searchsorted(t, bm["t1_ns"])
    true = {
        "specific_force": np.array([f[i:j].mean(axis=0) for i, j in zip(lo, hi, strict=True)]),
        "rate": np.array([w[i:j].mean(axis=0) for i, j in zip(lo, hi, strict=True)]),
    }
    return est, result_from(est, truth), bm, true


def test_the_cart_moves_as_its_rows_say():
    c = CartTrajectory.builtin(30.0)
    t = np.arange(0.0, c.duration_s + 20, 1e-3)
    acc, vel = c.horizontal_accel(t), c.velocity(t)
    # velocity is the integral of the acceleration, position of the velocity
    np.testing.assert_allclose(np.cumsum(acc, axis=0) * 1e-3, vel, atol=0.02)
    pos = c.position(t[::1000])
    np.testing.assert_allclose((np.cumsum(vel, axis=0) * 1e-3)[::1000], pos, atol=0.02)
    speed = np.hypot(*vel.T)
    assert 0.1 <= np.abs(c.accel).max() <= 3 and speed.max() > 4 and speed[-1] == 0
    assert np.hypot(*acc.T).max() <= 3.0  # the 0.1-3 m/s^2
    # it starts facing heading_deg (30 degrees east of north)
    k = np.argmax(speed > 0.5)
    assert math.degrees(math.atan2(vel[k, 0], vel[k, 1])) == pytest.approx(30.0, abs=0.1)


def test_a_trajectory_file_is_read_checked_and_recorded(tmp_path):
    f = tmp_path / "path.csv"
    f.write_text(
        "# a short run\nt_s,accel_mps2,yaw_rate_dps\n0,0,0\n2,1.5,0\n4,0,10\n8,-1,0\n11,0,0\n"
    )
    doc = {
        "site": {"latitude_deg": 52.0},
        "base": {"motion": "cart", "trajectory_file": "path.csv"},
        "imu": [{"role": "rotor", "chip": "ICM-42688-P", "bus": 1, "address": 0x69}],
    }
    cfg = parse_config(doc, str(tmp_path / "bench.toml"))
    assert cfg.base.trajectory.duration_s == 11.0
    # the recorded config carries the rows, not the file's name: a recording rides its path
    assert cfg.raw["base"]["trajectory_rows"][1] == [2.0, 1.5, 0.0]
    again = parse_config(cfg.raw, "recorded")
    np.testing.assert_array_equal(again.base.trajectory.t, cfg.base.trajectory.t)
    for text, words in (
        ("t_s,accel_mps2,yaw_rate_dps\n0,0,0\n2,-1,0\n", "negative"),
        ("t_s,accel_mps2,yaw_rate_dps\n0,9,0\n", "out of range"),
        ("t,a,r\n0,0,0\n", "header"),
        ("t_s,accel_mps2,yaw_rate_dps\n0,0,0\n0,0,0\n", "increase"),
        ("t_s,accel_mps2,yaw_rate_dps\n0,x,0\n", "numbers"),
    ):
        f.write_text(text)
        with pytest.raises(ConfigError, match=words) as e:
            parse_config(doc, str(tmp_path / "bench.toml"))
        assert "path.csv" in str(e.value)
    with pytest.raises(TrajectoryError, match="no such"):
        CartTrajectory.from_file(tmp_path / "none.csv")
    bad = dict(doc, base={"motion": "still", "trajectory_file": "path.csv"})
    with pytest.raises(ConfigError, match="cart"):
        parse_config(bad, "b.toml")


@pytest.fixture(scope="module")
def carts():
    return [cart_session(seed) for seed in (1, 2, 3)]


@pytest.mark.slow
def test_corrected_base_motion_is_within_its_sigma_window_by_window(carts):
    """Chi-square over windows and seeds: each component's mean normalised square over a
    session's 300 windows. The windows' errors share the biases' error (they are not
    independent), so a session's mean is at most as spread as one chi-square(1) draw:
    their sum over 3 seeds and 6 components lies in chi-square(18)'s 99 % band."""
    total, k = 0.0, 0
    for _est, _res, bm, true in carts:
        for key in ("specific_force", "rate"):
            z = (bm[key] - true[key]) / bm[f"{key}_sigma"]
            assert np.abs(z).max() < 5.0, (key, np.abs(z).max(axis=0))
            total += float((z**2).mean(axis=0).sum())
            k += 3
    lo, hi = chi2_band(k)
    assert lo < total < hi, (total, lo, hi)


@pytest.mark.slow
def test_across_the_axis_the_base_motion_is_resolved_along_it_not(carts):
    for est, res, bm, _true in carts:
        f_sig, w_sig = (
            np.median(bm["specific_force_sigma"], axis=0),
            np.median(bm["rate_sigma"], axis=0),
        )
        # across the (vertical) turntable axis: tens of micro-g, a few deg/h per window,
        # against the stator's raw 20 mg and 0.5 deg/s turn-on bounds
        assert np.all(f_sig[:2] < 0.2e-3 * G0) and np.all(w_sig[:2] < 10 * DPH)
        # along it only the sensors' bias difference is seen: the prior's sigma stays
        assert f_sig[2] > 3e-3 * G0 and w_sig[2] > 300 * DPH
        assert any(
            "gyro bias along the turntable axis" in u and "moving" in u for u in res.unobservable
        )
        assert res.base_motion is not None and len(res.base_motion["rate"]) == est.windows
        assert (
            sum("along the turntable axis keeps the sensors' bias prior" in n for n in res.notes)
            == 2
        )


def test_a_cart_session_records_the_corrected_base_motion(tmp_path):
    """Through the whole stack: the live estimator's corrected base motion is recorded
    (/base/specific_force, /base/rate, one value per window) and replay gives it too."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from common.config import DEFAULT_BENCH_TOML
    from recordings.reader import read_recording

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "cart.toml").write_text(
        DEFAULT_BENCH_TOML.replace('motion = "still"  ', 'motion = "cart"   ')
    )
    env = dict(os.environ, PYTHONPATH=str(root))

    def bench(*args):
        return subprocess.run(
            [sys.executable, "-m", "bench", *args],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )

    r = bench("run", "cart.toml", "--sim", "--duration", "20", "--out", "c.mcap", "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    rec = read_recording(tmp_path / "c.mcap")
    assert set(rec.base_motion) == {"specific_force", "rate"}
    live = rec.base_motion["specific_force"]
    n = live["value"].shape[0]
    assert n >= 18 and live["sigma"].shape == (n, 3) and np.all(live["t1_ns"] > live["t0_ns"])
    # the live values are the base's: gravity up, within 3 sigma (the vertical is the
    # along-axis component: its sigma is the bias prior's, mg)
    g = 9.8128  # normal gravity at the default site
    assert np.all(np.abs(live["value"][:, 2] - g) < 3 * live["sigma"][:, 2])
    assert np.all(live["sigma"][-5:, :2] < 1e-3 * 9.81)  # across the axis: resolved
    r = bench("replay", "c.mcap", "--json")
    out = json.loads(r.stdout)
    assert out["base"] == "moving" and len(out["base_motion"]["rate"]) == n


def test_single_sensor_modulation_on_the_cart_is_honest():
    """The rotor alone (the seed's section 4): its corrected base motion stays within its
    sigma, and that sigma says what one sensor cannot do here: across the axis it keeps
    the prior (the cart's motion model lets the motion absorb the bias)."""
    cfg = cart_cfg(5)
    world = World(cfg)
    est = BiasEstimator(cfg, base="moving", model="single-sensor")
    times = []

    def keep(b) -> None:
        if isinstance(b, ImuSamples) and b.name == cfg.rotor.name:
            times.append(b.t_ns)

    feed(cfg, [est], "carousel", 120.0, world=world, also=keep)
    est.finish()
    t = np.concatenate(times)
    truth = dict(zip(("specific_force", "rate"), world.base.state(t * 1e-9), strict=True))
    bm = est.base_motion.arrays()
    lo, hi = np.searchsorted(t, bm["t0_ns"]), np.searchsorted(t, bm["t1_ns"])
    for key, v in truth.items():
        mean = np.array([v[i:j].mean(axis=0) for i, j in zip(lo, hi, strict=True)])
        z = (bm[key] - mean) / bm[f"{key}_sigma"]
        assert np.abs(z).max() < 5 and np.all((z**2).mean(axis=0) < 4), (key, (z**2).mean(axis=0))
    assert np.all(np.median(bm["specific_force_sigma"][:, :2], axis=0) > 3e-3 * G0)
