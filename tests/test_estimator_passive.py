"""Passive modulation (no encoder), tested as statistics against the simulator's truth.

Active and passive estimators are fed the same blocks of the same seeded sessions, so
what passive loses is measured against the active estimate on the same data. The
sessions are short (60 s over 8 seeds); `make bench` gives the 10-minute figures.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from common.config import DEFAULT_BENCH_TOML, load_config
from common.profiles import resolve_profile
from common.specs import DPH
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World
from estimator.filter import BiasEstimator
from estimator.passive import GyroAngleTrack, PassiveNotApplicableError, whole_turns
from recordings.blocks import ImuSamples, TruthSamples
from simbench.estimate import chi2_band, estimate_against_truth, feed

ROOT = Path(__file__).resolve().parents[1]


def bench_cfg(seed=1, error_model="realistic"):
    cfg = load_config()
    return replace(cfg, simulation=replace(cfg.simulation, seed=seed, error_model=error_model))


def both(cfg, duration=90.0, profile="carousel"):
    """(active result, passive result) of one simulated session, same blocks."""
    return estimate_against_truth(
        cfg, [BiasEstimator(cfg), BiasEstimator(cfg, passive=True)], profile, duration
    )


def sigma_in(cov: np.ndarray, basis: np.ndarray) -> float:
    """The largest 1-sigma of ``cov`` within the span of ``basis``'s rows."""
    Q = np.atleast_2d(basis)
    return math.sqrt(float(np.linalg.eigvalsh(Q @ cov @ Q.T)[-1]))


def across(u: np.ndarray) -> np.ndarray:
    """Two unit vectors across ``u``."""
    h = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    a = np.cross(u, h)
    a /= np.linalg.norm(a)
    return np.vstack([a, np.cross(u, a)])


def test_the_gyro_track_follows_the_plate_and_drifts_by_the_bias_difference():
    for level in ("noise-only", "realistic"):
        cfg = bench_cfg(seed=5, error_model=level)
        track = GyroAngleTrack(cfg.rotor, cfg.stator)
        reads, truth = [], {}
        for b in simulate_blocks(cfg, resolve_profile("carousel"), 60.0):
            if isinstance(b, ImuSamples):
                reads += track.push(b)
            elif isinstance(b, TruthSamples):
                truth.setdefault(b.name, []).append(b)
        t = np.concatenate([r.t_ns for r in reads]) * 1e-9
        angle = np.concatenate([r.angle for r in reads])
        rotor = truth[cfg.rotor.name]
        tt = np.concatenate([b.t_ns for b in rotor]) * 1e-9
        true = np.interp(t, tt, np.concatenate([b.plate_angle for b in rotor]))
        assert np.ptp(true) > 2 * math.pi  # the plate turned
        err = angle - true
        u_r = cfg.rotor.mount_matrix.T @ [0, 0, 1.0]
        u_s = cfg.stator.mount_matrix.T @ [0, 0, 1.0]
        diff = np.concatenate([b.gyro_bias for b in rotor]) @ u_r - np.interp(
            tt,
            np.concatenate([b.t_ns for b in truth[cfg.stator.name]]) * 1e-9,
            np.concatenate([b.gyro_bias for b in truth[cfg.stator.name]]) @ u_s,
        )
        assert np.abs(diff).min() > 100 * DPH  # a test of something
        drift = np.interp(t, tt, np.concatenate([[0.0], np.cumsum(diff[1:] * np.diff(tt))]))
        if level == "noise-only":
            # perfect geometry: the error is the along-axis bias difference, integrated,
            # and the two gyros' angle random walk (hundredths of a degree in a minute)
            assert np.abs(err - drift).max() < math.radians(0.1)
        else:
            # plus the axis scale factor times the angle, which the carousel's reversals
            # keep bounded: the error grows at the bias difference
            slope = np.polyfit(t, err, 1)[0]
            expect = np.polyfit(t, drift, 1)[0]
            assert abs(slope - expect) < 0.05 * abs(expect) + 20 * DPH, (slope, expect)


@pytest.fixture(scope="module")
def seeds():
    return [(seed, *both(bench_cfg(seed=seed), duration=60.0)) for seed in range(300, 308)]


@pytest.mark.slow
def test_passive_is_consistent_over_eight_seeds(seeds):
    """NEES of both sensors' biases in the two-sided 99 % band; every gyro bias within
    4 sigma of the truth (96 axes: 3 sigma would fail one in four such runs by chance)."""
    nees = {"accel": 0.0, "gyro": 0.0}
    n = {"accel": 0, "gyro": 0}
    for _seed, _active, res in seeds:
        assert res.passive
        for role in ("rotor", "stator"):
            s = res.sensors[role]
            for kind in nees:
                e = s.bias(kind) - res.truth[role][f"{kind}_bias"]
                cov = s.accel_cov if kind == "accel" else s.gyro_cov
                nees[kind] += float(e @ np.linalg.solve(cov, e))
                n[kind] += 3
            err = s.gyro_bias - res.truth[role]["gyro_bias"]
            assert np.all(np.abs(err) < 4 * s.sigma("gyro")), (role, err / s.sigma("gyro"))
    for kind in nees:
        lo, hi = chi2_band(n[kind])
        assert lo < nees[kind] < hi, (kind, nees[kind], lo, hi)


def test_passive_against_active_state_by_state(seeds):
    """What passive resolves it resolves within 2x of the active sigma; what it does not
    (the rotor's along-axis gyro bias, the stator's across the axis) its report names."""
    cfg = bench_cfg()
    u_r = cfg.rotor.mount_matrix.T @ [0, 0, 1.0]
    u_s = cfg.stator.mount_matrix.T @ [0, 0, 1.0]
    for _seed, active, passive in seeds:
        a, p = active.sensors, passive.sensors
        # the rotor's gyro across the spin axis (its true direction in the sensor, which
        # the reversals find: the passive estimate's one weak direction) is modulated by
        # the turning alone
        w, V = np.linalg.eigh(p["rotor"].gyro_cov)
        assert abs(V[:, 2] @ u_r) > 0.99
        ra, rp = sigma_in(a["rotor"].gyro_cov, V[:, :2].T), math.sqrt(w[1])
        assert rp < 2 * ra, (ra / DPH, rp / DPH)
        # the report gives that sigma too, and says why its nominal-axis rows are wider
        tilt = math.degrees(math.acos(abs(V[:, 2] @ u_r)))
        note = next(n for n in passive.notes if "across the spin axis as the estimate" in n)
        assert f"known to {rp / DPH:.3g} deg/h" in note and f"{tilt:.2f} deg from" in note
        # the stator's along the axis: Earth rate's vertical part, with or without encoder
        sa, sp = sigma_in(a["stator"].gyro_cov, u_s), sigma_in(p["stator"].gyro_cov, u_s)
        assert sp < 2 * sa, (sa / DPH, sp / DPH)
        # the gaps, named by the filter's own report
        assert sigma_in(p["rotor"].gyro_cov, u_r) > 20 * sigma_in(a["rotor"].gyro_cov, u_r)
        assert any(
            u.startswith("rotor gyro bias along the turntable axis") and "passive" in u
            for u in passive.unobservable
        )
        assert not any(u.startswith("rotor gyro") for u in active.unobservable)
        stator_across = sigma_in(p["stator"].gyro_cov, across(u_s))
        assert stator_across > 2 * sigma_in(a["stator"].gyro_cov, across(u_s))
        named = next(u for u in passive.unobservable if u.startswith("stator gyro bias across"))
        assert f"{stator_across / DPH:.3g} deg/h" in named and "passive" in named
        assert sum(u.startswith("stator gyro") for u in passive.unobservable) == 1  # once
        assert not any(u.startswith("stator gyro") for u in active.unobservable)


def test_the_default_session_passive_gyro_biases_within_three_sigma(seeds):
    _seed, _active, res = seeds[0]
    for role in ("rotor", "stator"):
        s = res.sensors[role]
        err = s.gyro_bias - res.truth[role]["gyro_bias"]
        assert np.all(np.abs(err) < 3 * s.sigma("gyro")), (role, err / s.sigma("gyro"))


def test_passive_is_refused_where_it_is_not_built():
    with pytest.raises(ValueError, match="one-axis benches"):
        BiasEstimator(load_config(two_axis=True), passive=True)
    with pytest.raises(ValueError, match="needs the stator"):
        BiasEstimator(load_config(), model="single-sensor", passive=True)


def test_bench_replay_passive_on_a_recording(tmp_path):
    r = bench("run", "--sim", "--duration", "45", "--out", "x.mcap", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    r = bench("replay", "x.mcap", "--passive", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["passive"] is True and any("passive" in n for n in out["notes"])
    r = bench("replay", "x.mcap", "--json", cwd=tmp_path)
    assert json.loads(r.stdout)["passive"] is False
    r = bench("replay", "x.mcap", "--passive", "--model", "single-sensor", cwd=tmp_path)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(err) == 1 and "needs the stator" in err[0], r.stderr
    # a session too short for the plate to turn whole turns three times is refused
    r = bench("run", "--sim", "--duration", "8", "--out", "short.mcap", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    r = bench("replay", "short.mcap", "--passive", cwd=tmp_path)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(err) == 1 and "whole turn" in err[0], r.stderr


@pytest.mark.slow
def test_the_undriven_benches_pushed_plate_and_spring():
    """A plate pushed by hand now and then: passive works, consistently; a plate on a
    spring only swings: passive is refused, the active estimate (the encoder still
    reads with torque off) works."""
    total, dof = 0.0, 0
    for seed in (41, 42):
        cfg = replace(
            bench_cfg(seed=seed),
            simulation=replace(bench_cfg(seed=seed).simulation, plate="pushed"),
        )
        active, passive = both(cfg, duration=180.0)
        for res in (active, passive):
            for role in ("rotor", "stator"):
                s = res.sensors[role]
                e = s.gyro_bias - res.truth[role]["gyro_bias"]
                assert np.all(np.abs(e) < 4 * s.sigma("gyro")), (role, e / s.sigma("gyro"))
                if res is passive:
                    total += float(e @ np.linalg.solve(s.gyro_cov, e))
                    dof += 3
        w, _ = np.linalg.eigh(passive.sensors["rotor"].gyro_cov)
        assert math.sqrt(w[1]) < 5 * DPH  # across the spin axis: resolved
    lo, hi = chi2_band(dof)
    assert lo < total < hi, (total, lo, hi)
    cfg = replace(
        bench_cfg(seed=44), simulation=replace(bench_cfg(seed=44).simulation, plate="spring")
    )
    est = BiasEstimator(cfg, passive=True)
    active = BiasEstimator(cfg)
    last = feed(cfg, [est, active], "carousel", 60.0)
    with pytest.raises(PassiveNotApplicableError, match="swings"):
        est.finish()
    active.finish()
    for role in ("rotor", "stator"):
        b, cov = active.bias(role, "gyro")
        e = b - last[cfg.imu(role).name].gyro_bias[-1]
        assert np.all(np.abs(e) < 4 * np.sqrt(np.diag(cov)))


def test_whole_turns_counts_one_way_runs_not_swings():
    assert whole_turns([0.5] * 20) == 1  # 10 rad one way
    assert whole_turns([0.5] * 20 + [-0.5] * 40) == 4  # then 20 rad back
    assert whole_turns([2.0, -2.0] * 200) == 0  # a swing of 2 rad, however long


def test_undriven_plates_move_consistently_and_sessions_on_them_are_refused(tmp_path):
    for kind in ("pushed", "spring"):
        cfg = replace(
            bench_cfg(seed=7), simulation=replace(bench_cfg(seed=7).simulation, plate=kind)
        )
        plate = World(cfg).plate
        t = np.arange(0.0, 300.0, 1e-3)
        st = plate.state(t)
        assert np.all(st.angle[t < 2.0] == 0.0)  # still while the sessions fit the clocks
        # the rate integrates to the angle (the gyro sees what the encoder reads)
        ang = np.concatenate([[0.0], np.cumsum(0.5 * (st.rate[1:] + st.rate[:-1]) * 1e-3)])
        assert np.abs(ang - st.angle).max() < 1e-3
        assert np.abs(st.rate).max() < np.radians(450)  # inside the gyro's 500 dps
        if kind == "pushed":
            assert np.mean(st.rate == 0.0) > 0.3 and np.ptp(st.angle) > 4 * np.pi
        else:
            assert 0.6 < np.degrees(np.std(st.angle)) / 45.0 < 1.4 and np.ptp(st.angle) < 2 * np.pi
    # a bench file with a pushed plate and a profile that turns it: check and run refuse
    # it alike (tests/test_session_undriven.py runs sessions on undriven plates)
    f = tmp_path / "b.toml"
    f.write_text(DEFAULT_BENCH_TOML.replace('plate = "driven"', 'plate = "pushed"'))
    said = []
    for args in (
        ("config", "check", str(f)),
        ("run", str(f), "--duration", "5", "--out", "p.mcap"),
    ):
        r = bench(*args, cwd=tmp_path)
        err = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(err) == 1 and "allowed: stationary" in err[0], r.stderr
        said.append(err[0])
    assert said[0] == said[1]
    assert not (tmp_path / "p.mcap").exists()
    f.write_text(DEFAULT_BENCH_TOML.replace('plate = "driven"', 'plate = "wobbly"'))
    r = bench("config", "check", str(f), cwd=tmp_path)
    assert r.returncode == 2 and "simulation.plate" in r.stderr and "pushed" in r.stderr
