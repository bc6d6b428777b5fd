"""Honest outputs of replay --json: the joint covariance of the reported biases,
unobservable directions as data, and the time the estimate holds at."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from estimator.filter import BiasEstimator
from estimator.report import result_from


def run(axis: str, duration: float = 120.0, seed: int = 3):
    cfg = load_config()
    cfg = replace(
        cfg,
        simulation=replace(cfg.simulation, seed=seed),
        base=replace(cfg.base, axis=axis),
    )
    est = BiasEstimator(cfg)
    for b in simulate_blocks(cfg, resolve_profile("carousel"), duration, 0.5, truth_every=0):
        est(b)
    est.finish()
    return cfg, est, result_from(est)


@pytest.fixture(scope="module")
def horizontal():
    return run("north")


def test_horizontal_axis_reports_the_gyro_along_the_axis_unobservable(horizontal):
    cfg, est, res = horizontal
    j = res.to_json()
    gyro = [e for e in j["unobservable_entries"] if e["kind"] == "gyro"]
    assert {e["sensor"] for e in gyro} == {"rotor", "stator"}
    for e in gyro:
        assert e["along_turntable_axis"]
        # the direction is the turntable axis in the sensor's axes (mount^T z)
        axis_s = cfg.imu(e["sensor"]).mount_matrix.T @ np.array([0.0, 0.0, 1.0])
        assert abs(float(np.dot(e["direction"], axis_s))) > 0.99
        # its sigma is the heading-dependent Earth rate's: about 10 deg/h at 45 deg
        sig_dph = e["sigma"] * 180 / math.pi * 3600
        assert 3 < sig_dph < 30
        assert "heading" in e["reason"]
    # the prose keeps saying it for people
    assert any("gyro bias along the turntable axis" in u for u in j["unobservable"])


def test_vertical_axis_leaves_no_gyro_direction_unobservable():
    _, _, res = run("up", duration=90.0)
    assert not [e for e in res.to_json()["unobservable_entries"] if e["kind"] == "gyro"]


def test_joint_bias_covariance_and_time_of_validity(horizontal):
    _, est, res = horizontal
    j = res.to_json()
    for kind in ("accel", "gyro"):
        c = j["bias_covariance"][kind]
        assert c["order"] == [f"{r} {a}" for r in ("rotor", "stator") for a in "xyz"]
        m = np.array(c["matrix"])
        assert np.allclose(m, m.T)
        assert np.all(np.linalg.eigvalsh(m) > 0)
        key = f"{kind}_bias_cov"
        assert np.allclose(m[:3, :3], j["sensors"]["rotor"][key])
        assert np.allclose(m[3:, 3:], j["sensors"]["stator"][key])
        # rotor and stator are measured against each other: correlated
        corr = m[:3, 3:] / np.sqrt(np.outer(np.diag(m[:3, :3]), np.diag(m[3:, 3:])))
        assert np.max(np.abs(corr)) > 0.3
    assert j["valid_at_ns"] == est.last_t_ns
    assert 119e9 <= j["valid_at_ns"] <= 120e9
