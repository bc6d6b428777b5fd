"""Honest outputs of replay --json: the joint covariance of the reported biases,
unobservable directions as data, and the time the estimate holds at."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from common.calibration import parse_calibration
from common.config import load_config
from estimator.filter import BiasEstimator
from estimator.report import HEADING_PRIOR, UNITS, result_from, table_status
from simbench.estimate import estimate_against_truth, feed


def run(axis: str, duration: float = 120.0, seed: int = 3):
    cfg = load_config()
    cfg = replace(
        cfg,
        simulation=replace(cfg.simulation, seed=seed),
        base=replace(cfg.base, axis=axis),
    )
    est = BiasEstimator(cfg)
    feed(cfg, [est], "carousel", duration, drain_s=0.5, truth_every=0)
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


def _table_status(res, role, kind):
    rows = [r.split() for r in res.table().splitlines() if r.startswith(role)]
    return [r[6] for r in rows if r[1] == kind and r[3] in "xyz"]


def test_a_stationary_session_says_which_gyro_axes_the_heading_prior_limits():
    """The plate never turns: every gyro direction but the stator's vertical is known
    only through Earth rate's horizontal part, which rests on the heading prior. The
    unobservable report names those directions, and the table says so on the rows that
    lean on them (neither "resolved" nor "prior-limited": measured and applied, to the
    Earth-rate prior's ~10 deg/h against a 1,000 deg/h turn-on bound)."""
    cfg = load_config()
    cfg = replace(cfg, simulation=replace(cfg.simulation, seed=4))
    (res,) = estimate_against_truth(cfg, [BiasEstimator(cfg)], "stationary", 60.0, drain_s=0.5)
    entries = [e for e in res.unobservable_entries if e["kind"] == "gyro"]
    assert {e["sensor"] for e in entries} == {"rotor", "stator"}
    rotor = [e for e in entries if e["sensor"] == "rotor"]
    assert all("heading prior" in e["reason"] for e in rotor)
    assert _table_status(res, "rotor", "gyro") == [HEADING_PRIOR] * 3
    # the stator's vertical axis is Earth rate's vertical part (the latitude): resolved
    assert _table_status(res, "stator", "gyro") == [HEADING_PRIOR, HEADING_PRIOR, "resolved"]
    assert "heading-prior: measured and applied" in res.table()
    # the calibration still applies them, with their sigma
    cal = parse_calibration(tomllib.loads(res.calibration_toml()), "<test>")
    for role in ("rotor", "stator"):
        assert cal.sensors[role].gyro.status == ("resolved",) * 3
    for s in res.sensors.values():
        assert table_status(s, "accel") == s.resolution("accel").status  # untouched


def test_the_text_and_the_entries_give_one_sigma(horizontal):
    """The prose's sigma of a prior-limited direction, or its "sigma up to" for all
    three, is the entries' (one computation)."""
    cfg = load_config()
    cfg = replace(cfg, simulation=replace(cfg.simulation, seed=4))
    (still,) = estimate_against_truth(cfg, [BiasEstimator(cfg)], "stationary", 30.0, drain_s=0.5)
    for res in (horizontal[2], still):
        for line in res.unobservable:
            role, what = line.split()[:2]
            kind = "accel" if what.startswith("acc") else "gyro"
            sig = [
                e["sigma"]
                for e in res.unobservable_entries
                if (e["sensor"], e["kind"]) == (role, kind)
            ]
            scale, unit = UNITS[kind]
            if "all directions" in line:
                assert len(sig) == 3 and f"sigma up to {max(sig) / scale:.3g} {unit}" in line
            elif "sigma up to" in line:  # the two across the axis, one reason
                across = [
                    e["sigma"]
                    for e in res.unobservable_entries
                    if (e["sensor"], e["kind"]) == (role, kind) and not e["along_turntable_axis"]
                ]
                assert len(across) == 2 and f"sigma up to {max(across) / scale:.3g} {unit}" in line
            else:
                assert any(f"sigma {x / scale:.3g} {unit}" in line for x in sig), line
