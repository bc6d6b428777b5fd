"""The estimator, tested as statistics: seeded simulations against known truth."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.profiles import resolve_profile
from common.specs import DPH
from drivers.mock.streams import simulate_blocks
from estimator.filter import BiasEstimator
from estimator.kalman import ExtendedKalmanFilter, seed_closed_form
from estimator.report import result_from
from recordings.blocks import TruthSamples
from simbench.estimate import bias_nees, chi2_band, estimate_against_truth, feed, final_biases


def bench_cfg(seed=1, axis="up", error_model="realistic", **base):
    cfg = load_config()
    return replace(
        cfg,
        simulation=replace(cfg.simulation, seed=seed, error_model=error_model),
        base=replace(cfg.base, axis=axis, **base),
    )


def estimate(cfg, profile="carousel", duration=120.0, model="two-sensor", base="still"):
    est = BiasEstimator(cfg, model=model, base=base)
    (res,) = estimate_against_truth(cfg, [est], profile, duration)
    return est, res


def test_seed_closed_form_is_what_the_filter_finds_for_one_flip():
    # eq. (1)-(4): a still 1-D world, sensor b flipped by 180 degrees between epochs
    rng = np.random.default_rng(5)
    for _ in range(20):
        x0, x1, da, db = rng.normal(size=4)
        z = np.array([x0 + da, x0 + db, x1 + da, -x1 + db])
        H = np.array([[1, 0, 1, 0], [1, 0, 0, 1], [0, 1, 1, 0], [0, -1, 0, 1]], dtype=float)
        kf = ExtendedKalmanFilter(np.zeros(4), np.eye(4) * 1e12)  # no prior to speak of
        kf.update(z, H @ kf.x, H, np.eye(4) * 1e-12)
        np.testing.assert_allclose(kf.x, seed_closed_form(*z), atol=1e-6)
        np.testing.assert_allclose(seed_closed_form(*z), [x0, x1, da, db], atol=1e-12)


def test_one_flip_leaves_nothing_unobservable_and_no_flip_leaves_one_direction():
    H_flip = np.array([[1, 0, 1, 0], [1, 0, 0, 1], [0, 1, 1, 0], [0, -1, 0, 1]], dtype=float)
    H_still = H_flip.copy()
    H_still[3, 1] = 1.0  # sensor b not flipped: the seed's rank deficiency
    assert np.linalg.matrix_rank(H_flip) == 4
    assert np.linalg.matrix_rank(H_still) == 3


@pytest.fixture(scope="module")
def default_session():
    cfg = bench_cfg(seed=11)
    return cfg, *estimate(cfg, duration=600.0)


def test_default_bench_gyro_biases_resolved_within_their_sigma(default_session):
    cfg, est, res = default_session
    for role in ("rotor", "stator"):
        s = res.sensors[role]
        sig = s.sigma("gyro")
        err = s.gyro_bias - res.truth[role]["gyro_bias"]
        assert np.all(np.abs(err) < 3.5 * sig), (role, err / DPH, sig / DPH)
    # the rotor gyro reaches the bench's accuracy target
    assert np.all(res.sensors["rotor"].sigma("gyro") < 2.0 * DPH)


def test_default_bench_accel_is_honestly_prior_limited(default_session):
    """Gravity along a vertical axis is not modulated: the filter must say so."""
    cfg, est, res = default_session
    rotor = res.sensors["rotor"]
    err = rotor.accel_bias - res.truth["rotor"]["accel_bias"]
    assert np.all(np.abs(err) < 3.5 * rotor.sigma("accel"))
    assert any(
        u.startswith("rotor accelerometer bias, all directions") and "gravity lies along" in u
        for u in res.unobservable
    )
    assert not any(u.startswith("rotor gyro") for u in res.unobservable)


def test_horizontal_axis_resolves_the_rotor_accelerometer_across_the_axis():
    cfg = bench_cfg(seed=3, axis="north")
    est, res = estimate(cfg, duration=600.0)
    rotor = res.sensors["rotor"]
    axis = cfg.rotor.mount_matrix.T @ [0, 0, 1.0]
    w, V = np.linalg.eigh(rotor.accel_cov)
    # one weak direction, along the (apparent) axis: only |f| = g and the level know it
    assert abs(V[:, 2] @ axis) > 0.99
    assert math.sqrt(w[2]) > 1e-3 * 9.80665
    # across the axis gravity is modulated: resolved to tens of ug (the unknown
    # along-axis specific force times the sensor's geometry errors is what remains),
    # and the errors are within the stated sigma
    err = rotor.accel_bias - res.truth["rotor"]["accel_bias"]
    for k in (0, 1):
        assert math.sqrt(w[k]) < 60e-6 * 9.80665
        assert abs(err @ V[:, k]) < 3.5 * math.sqrt(w[k])
    assert any("rotor accelerometer bias along the turntable axis" in u for u in res.unobservable)


def test_one_direction_profile_leaves_gyro_bias_tied_to_scale_factor():
    cfg = bench_cfg(seed=4)
    cfg = replace(cfg, turntable=replace(cfg.turntable, slip_ring=True))
    est, res = estimate(cfg, profile="constant:rate_rpm=6", duration=120.0)
    assert not est.reversed_direction
    assert any(
        u.startswith("rotor gyro bias along the turntable axis") and "one way only" in u
        for u in res.unobservable
    )


def test_moving_base_leaves_along_axis_biases_unobservable():
    cfg = bench_cfg(seed=6)
    est, res = estimate(cfg, duration=120.0, base="moving")
    assert any(
        "rotor gyro bias along the turntable axis" in u and "moving base" in u
        for u in res.unobservable
    )


def test_single_sensor_model_runs_on_the_rotor_alone():
    cfg = bench_cfg(seed=8)
    est, res = estimate(cfg, duration=120.0, model="single-sensor")
    assert list(res.sensors) == ["rotor"]
    s = res.sensors["rotor"]
    assert np.all(np.abs(s.gyro_bias - res.truth["rotor"]["gyro_bias"]) < 3.5 * s.sigma("gyro"))


def test_nees_is_consistent_over_seeds():
    """Normalised estimation error squared over seeds, against chi-square bounds."""
    nees = {"gyro": [], "accel": []}
    runs = 10
    for seed in range(100, 100 + runs):
        _, res = estimate(bench_cfg(seed=seed), duration=90.0)
        for kind, vals in nees.items():
            vals += [bias_nees(res, kind, [role]) for role in ("rotor", "stator")]
    for kind, vals in nees.items():
        lo, hi = chi2_band(3 * len(vals))  # 3 dof per sensor and seed
        assert lo < sum(vals) < hi, (kind, sum(vals), lo, hi, vals)


def test_window_grid_does_not_depend_on_block_sizes():
    cfg = bench_cfg(seed=2)
    out = []
    for drain in (0.02, 0.1):
        est = BiasEstimator(cfg)
        for b in simulate_blocks(cfg, resolve_profile("carousel"), 30.0, drain_s=drain):
            if not isinstance(b, TruthSamples):
                est(b)
        est.finish()
        out.append(est.bias("rotor", "gyro")[0])
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-12)
    _ = math


def test_axis_up_then_down_resolves_every_accelerometer_axis():
    """Two sessions, gravity along then against the axis: bias and scale separate."""
    cfgs = [bench_cfg(seed=21, axis="up"), bench_cfg(seed=21, axis="down")]
    est = BiasEstimator(cfgs[0])
    feed(cfgs[0], [est], "carousel", 120.0)
    est.next_session(cfgs[1])
    truth = final_biases(cfgs[1], feed(cfgs[1], [est], "carousel", 120.0))
    est.finish()
    res = result_from(est, truth)
    assert res.sessions == 2
    for role in ("rotor", "stator"):
        s = res.sensors[role]
        sig = s.sigma("accel")
        assert np.all(sig < 50e-6 * 9.80665), sig  # from mg (one session) to tens of ug
        err = s.accel_bias - truth[role]["accel_bias"]
        assert float(err @ np.linalg.solve(s.accel_cov, err)) < 16.3  # chi-square(3) 99.9 %
    assert not any("accelerometer" in u for u in res.unobservable)


def test_sessions_of_different_sensors_are_refused():
    cfg = bench_cfg()
    other = replace(cfg, imus=(cfg.imus[0], replace(cfg.imus[1], chip="MPU-6050")))
    est = BiasEstimator(cfg)
    with pytest.raises(ValueError, match="tables differ"):
        est.next_session(other)
