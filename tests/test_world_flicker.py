"""The simulated world's flicker (1/f) bias drift, checked against its configuration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.noise_model import FLICKER_FLOOR, flicker_bank, gm_avar
from common.specs import DPH, G0
from drivers.mock.world import World, allan_truth

QUIET = {
    "accel_bias_instability_ug": 0,
    "gyro_bias_instability_dph": 0,
    "accel_random_walk_ug_rts": 0,
    "gyro_random_walk_dph_rts": 0,
    "warmup_delta_c": 0,
}


def make_world(seed=1, bias_drift="flicker", overrides=None, drift_scale=1.0):
    cfg = load_config()
    sim = replace(
        cfg.simulation,
        seed=seed,
        overrides=overrides or {},
        bias_drift=bias_drift,
        drift_scale=drift_scale,
    )
    return World(replace(cfg, simulation=sim))


def adev(x: np.ndarray, dt: float, m: int) -> float:
    """Overlapping Allan deviation at tau = m dt of a rate-like series x."""
    c = np.concatenate([[0.0], np.cumsum(x)]) * dt
    d = c[2 * m :] - 2 * c[m:-m] + c[: -2 * m]
    return math.sqrt(np.mean(d**2) / (2 * (m * dt) ** 2))


def test_flicker_bank_allan_deviation_is_flat_at_the_floor():
    taus, sig = flicker_bank(1.0, 0.5, 1e6, 3)
    for lo, hi, tol in ((5.0, 3e5, 0.05), (50.0, 3e4, 0.01)):
        tau = np.geomspace(lo, hi, 40)
        ad = np.sqrt(sum(gm_avar(tau, s, t) for s, t in zip(sig, taus, strict=True)))
        assert np.all(np.abs(ad / FLICKER_FLOOR - 1) < tol)


def test_flicker_drift_allan_deviation_matches_configured_b():
    # the readings of a still stator with no white noise: flicker on top of constants
    b_ug, b_dph = 40.0, 4.0
    ov = dict(
        QUIET,
        accel_flicker_ug=b_ug,
        gyro_flicker_dph=b_dph,
        accel_noise_density_ug=0.0,
        gyro_noise_density_mdps=0.0,
    )
    dt = 0.01
    t = np.arange(0, 3000, dt)
    ratios = {0.1: [], 1.0: [], 10.0: [], 300.0: []}
    truth_fast = []
    for seed in range(4):
        imu = make_world(seed, overrides={"stator": ov}).imu("stator")
        r = imu.read(t)
        ab, gb, _ = imu.biases(t)
        for tau, rs in ratios.items():
            m = int(round(tau / dt))
            for k in range(3):
                rs.append(adev(r.accel[:, k], dt, m) / (FLICKER_FLOOR * b_ug * 1e-6 * G0))
                rs.append(adev(r.gyro[:, k], dt, m) / (FLICKER_FLOOR * b_dph * DPH))
        # the truth's bias leaves out the flicker that changes within a window
        truth_fast.append(adev(gb[:, 0], dt, 1) / (FLICKER_FLOOR * b_dph * DPH))
    for tau, rs in ratios.items():
        # 24 independent axes: their mean is within a few percent of 1 (the Allan
        # deviation of flicker at 300 s from 3000 s has about 25 % scatter each); the
        # bank is flat to 5 % down to 0.05 s
        assert np.mean(rs) == pytest.approx(1.0, abs=0.1 if tau > 1 else 0.07), tau
    assert np.mean(truth_fast) < 0.5


def test_drift_scale_scales_flicker_and_random_walk():
    ov = {"warmup_delta_c": 0.0}  # no temperature term: the bias is turn-on plus drift
    ovs = {"stator": ov, "rotor": ov}
    w1 = make_world(3, overrides=ovs, drift_scale=1.0)
    w3 = make_world(3, overrides=ovs, drift_scale=3.0)
    for name in ("stator", "rotor"):
        a1, a3 = allan_truth(w1.imu(name)), allan_truth(w3.imu(name))
        for k in ("accel", "gyro"):
            for term in ("bias_instability", "rate_random_walk"):
                assert np.allclose(np.array(a3[k][term]), 3 * np.array(a1[k][term]))
                assert a1[k][term][0] > 0
            assert a3[k]["white_noise_density"] == a1[k]["white_noise_density"]
    t = np.arange(0, 200, 0.5)
    b1 = w1.imu("stator").biases(t)[1] - w1.imu("stator").params.gyro_turn_on
    b3 = w3.imu("stator").biases(t)[1] - w3.imu("stator").params.gyro_turn_on
    assert np.allclose(b3, 3 * b1, rtol=1e-6, atol=1e-12)  # the same draws, scaled


def test_a_world_without_flicker_draws_what_it_drew_before():
    # "both" with the flicker figures at 0 is the Gauss-Markov world draw for draw:
    # the flicker bank's own random stream leaves the others alone
    ov = {"accel_flicker_ug": 0.0, "gyro_flicker_dph": 0.0}
    gm = make_world(5, bias_drift="gauss-markov")
    both = make_world(5, bias_drift="both", overrides={"stator": ov, "rotor": ov})
    t = np.arange(0, 100, 0.01)
    for name in ("stator", "rotor"):
        r_gm, r_both = gm.imu(name).read(t), both.imu(name).read(t)
        assert np.array_equal(r_gm.accel, r_both.accel)
        assert np.array_equal(r_gm.gyro, r_both.gyro)
    assert allan_truth(gm.imu("rotor"))["gyro"]["bias_instability"] == [0.0] * 3


def test_allan_truth_white_noise_includes_the_adc_rounding():
    w = make_world(2)
    imu = w.imu("rotor")
    tr = allan_truth(imu)
    p, cfg = imu.params, imu.cfg
    lsb = cfg.gyro_range_dps * math.pi / 180 / 32768
    nd = tr["gyro"]["white_noise_density"][0]
    odr = cfg.odr_hz * (1 + p.odr_error)
    assert nd**2 * odr == pytest.approx(p.gyro_noise_sigma**2 + lsb**2 / 12, rel=1e-12)
    assert tr["gyro"]["bias_instability"][0] == pytest.approx(p.gyro_flicker)
