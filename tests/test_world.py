"""The simulated world, checked statistically against what it was configured to be."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.site import earth_rate_enu, normal_gravity
from common.specs import DPH, G0, GM_ADEV_PEAK, ICM_42688_P, gm_allan_variance
from drivers.mock.world import World


def make_world(error_model="realistic", overrides=None, seed=1, axis="up", **base):
    cfg = load_config()
    sim = replace(cfg.simulation, seed=seed, error_model=error_model, overrides=overrides or {})
    cfg = replace(cfg, simulation=sim, base=replace(cfg.base, axis=axis, **base))
    return World(cfg)


def adev(x: np.ndarray, dt: float, m: int) -> float:
    """Overlapping Allan deviation at tau = m dt of a rate-like series x."""
    c = np.concatenate([[0.0], np.cumsum(x)]) * dt
    d = c[2 * m :] - 2 * c[m:-m] + c[: -2 * m]
    return math.sqrt(np.mean(d**2) / (2 * (m * dt) ** 2))


QUIET = {
    "accel_bias_instability_ug": 0,
    "gyro_bias_instability_dph": 0,
    "accel_random_walk_ug_rts": 0,
    "gyro_random_walk_dph_rts": 0,
    "warmup_delta_c": 0,
}


@pytest.mark.parametrize(
    ("lat", "expected"),
    # WGS-84 equatorial and polar normal gravity (NIMA TR8350.2); the mid latitudes
    # from Somigliana's closed form in a and b, an independent arrangement of the
    # same formula (a=6378137, b=6356752.3142)
    [(0.0, 9.7803253359), (90.0, 9.8321849378), (45.0, 9.8061977693), (-30.0, 9.7932472692)],
)
def test_normal_gravity_matches_published(lat, expected):
    assert normal_gravity(lat) == pytest.approx(expected, abs=2e-7)


def test_gravity_falls_with_height_at_free_air_rate():
    # free-air gradient about 0.3086 mGal/m = 3.086e-6 s^-2
    dg = normal_gravity(45.0, 0.0) - normal_gravity(45.0, 1000.0)
    assert dg == pytest.approx(3.086e-3, rel=2e-3)


def test_white_noise_density_matches_datasheet():
    w = make_world(overrides={"stator": QUIET})
    imu = w.imu("stator")
    fs = 1000.0
    t = np.arange(200_000) / fs
    r = imu.read(t)
    tr = imu.pop_truth()
    ideal = tr.specific_force @ imu.params.accel_scale.T + tr.accel_bias
    e = r.accel - ideal
    g = r.gyro - (tr.rate @ imu.params.gyro_scale.T + tr.gyro_bias)

    # one-sided PSD of the noise, averaged over 20..400 Hz, equals ND^2
    def density(x):
        X = np.fft.rfft(x, axis=0)
        psd = 2 * np.abs(X) ** 2 / (fs * x.shape[0])
        f = np.fft.rfftfreq(x.shape[0], 1 / fs)
        band = (f > 20) & (f < 400)
        return np.sqrt(psd[band].mean(axis=0))

    nd_a = ICM_42688_P.accel_noise_density_ug * 1e-6 * G0
    nd_g = ICM_42688_P.gyro_noise_density_mdps * 1e-3 * math.pi / 180
    np.testing.assert_allclose(density(e), nd_a, rtol=0.03)
    np.testing.assert_allclose(density(g), nd_g, rtol=0.03)
    # and the Allan deviation of white noise: ND / sqrt(2 tau)
    for m in (10, 100):
        assert adev(e[:, 0], 1 / fs, m) == pytest.approx(nd_a / math.sqrt(2 * m / fs), rel=0.08)


def test_bias_instability_follows_gauss_markov_allan_curve():
    corr = 20.0
    b_ug, b_dph = 30.0, 3.0
    ov = dict(
        QUIET,
        accel_bias_instability_ug=b_ug,
        gyro_bias_instability_dph=b_dph,
        bias_correlation_s=corr,
    )
    dt = 0.5
    t = np.arange(0, 8000, dt)
    ratios = []
    for seed in range(4):
        imu = make_world(overrides={"stator": ov}, seed=seed).imu("stator")
        ab, gb, _ = imu.biases(t)
        for tau in (5.0, 1.89 * corr, 100.0):
            m = int(tau / dt)
            sig = b_ug * 1e-6 * G0 / GM_ADEV_PEAK
            want = math.sqrt(gm_allan_variance(np.array([m * dt]), sig, corr)[0])
            ratios.append(np.mean([adev(ab[:, k], dt, m) for k in range(3)]) / want)
            sig_g = b_dph * DPH / GM_ADEV_PEAK
            want_g = math.sqrt(gm_allan_variance(np.array([m * dt]), sig_g, corr)[0])
            ratios.append(np.mean([adev(gb[:, k], dt, m) for k in range(3)]) / want_g)
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.08)
    assert np.all(np.abs(np.array(ratios) - 1) < 0.35)
    # the configured figure is the Allan-deviation peak of the process
    x = np.logspace(0, 3, 2000)
    peak = np.sqrt(gm_allan_variance(x, b_ug / GM_ADEV_PEAK, corr).max())
    assert peak == pytest.approx(b_ug, rel=1e-3)


def test_bias_random_walk_grows_as_sqrt_time():
    k_ug = 2.0
    ov = dict(QUIET, accel_random_walk_ug_rts=k_ug)
    t = np.array([0.0, 400.0])
    ends = []
    for seed in range(60):
        ab, _, _ = make_world(overrides={"stator": ov}, seed=seed).imu("stator").biases(t)
        ends.append(ab[1] - ab[0])
    spread = np.std(np.concatenate(ends))
    want = k_ug * 1e-6 * G0 * math.sqrt(400.0)
    assert spread == pytest.approx(want, rel=0.15)


def test_still_sensor_mean_is_truth_plus_bias():
    w = make_world()
    imu = w.imu("stator")
    t = np.arange(60_000) / 1000.0
    r = imu.read(t)
    tr = imu.pop_truth()
    # still base: the true specific force is gravity's reaction, |f| = g
    np.testing.assert_allclose(np.linalg.norm(tr.specific_force, axis=1), w.gravity, rtol=1e-12)
    expect = tr.specific_force @ imu.params.accel_scale.T + tr.accel_bias
    se = imu.params.accel_noise_sigma / math.sqrt(t.size)
    assert np.all(np.abs((r.accel - expect).mean(axis=0)) < 4 * se)
    # and the bias is really there: the mean differs from the truth by it
    diff = (r.accel - tr.specific_force @ imu.params.accel_scale.T).mean(axis=0)
    np.testing.assert_allclose(diff, tr.accel_bias.mean(axis=0), atol=4 * se)
    assert np.linalg.norm(tr.accel_bias[0]) > 1e-4  # turn-on bias of mg order was drawn


def test_still_gyro_sees_earth_rate():
    w = make_world("ideal")
    imu = w.imu("stator")
    tr = imu.truth(np.array([0.0, 10.0]))
    np.testing.assert_allclose(
        np.linalg.norm(tr.rate, axis=1), np.linalg.norm(earth_rate_enu(52.2)), rtol=1e-12
    )
    assert tr.rate[0, 2] == pytest.approx(earth_rate_enu(52.2)[2])  # axis up: vertical part


def test_rotor_sees_gravity_turn_at_plate_rate_in_plane_normal_to_axis():
    w = make_world("ideal", axis="north")  # horizontal axis: gravity lies in the plate plane
    rate = 2 * math.pi * 6 / 60  # 6 rpm
    w.plate.command_velocity(0.0, rate, 10.0)
    imu = w.imu("rotor")
    t = np.arange(2000, 22000) / 1000.0  # after the ramp
    r = imu.read(t)
    axis_s = imu.mount_true.T @ np.array([0, 0, 1.0])  # (1,1,1)/sqrt(3) for this mount
    np.testing.assert_allclose(axis_s, np.ones(3) / math.sqrt(3), atol=1e-12)
    along = r.accel @ axis_s
    assert np.abs(along).max() < 1e-9  # nothing along the axis
    inplane = r.accel - along[:, None] * axis_s
    e1 = imu.mount_true.T @ np.array([1.0, 0, 0])
    e2 = imu.mount_true.T @ np.array([0, 1.0, 0])
    ang = np.unwrap(np.arctan2(inplane @ e2, inplane @ e1))
    slope = np.polyfit(t, ang, 1)[0]
    assert slope == pytest.approx(-rate, rel=1e-4)  # gravity turns backwards in the plate
    lever = rate**2 * 0.02
    np.testing.assert_allclose(np.linalg.norm(inplane, axis=1), w.gravity, atol=lever * 1.01)


def test_same_seed_same_world_other_seed_other_world():
    def sample(seed):
        imu = make_world(seed=seed).imu("rotor")
        return imu.read(np.arange(100) / 1000.0).accel

    np.testing.assert_array_equal(sample(3), sample(3))
    assert not np.allclose(sample(3), sample(4))
