"""The two-axis estimator, tested as statistics: seeded simulations against known truth.

Sessions come from the world directly (``drivers.mock.streams``: true sample times,
quantised encoders and ADCs) on the built-in two-axis bench with realistic errors:
the chips' drawn biases, scale factors, cross-axis terms and misalignments, and the
bench's own (tilt axis off horizontal, tilt zero, non-perpendicularity, backlash on
both axes). Errors are judged against the filter's own covariance over seeds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import load_config
from common.profiles import resolve_profile
from drivers.mock.world import World, describe_truth_constants
from estimator.filter import BiasEstimator
from estimator.plan import observability_plan
from estimator.report import result_from
from estimator.truth import truth_linearization, truth_of
from simbench.estimate import chi2_band, feed, final_biases

#: a shorter session of the same scheme (dwells of 45 s through all six tilts)
SCHEME = "two-axis:dwell_s=45"
DURATION = 300.0
SEEDS = range(1, 9)
#: the states whose truth the world knows, per filter (beside the biases)
GEOMETRY = {
    "accel": ("E_r", "E_s", "beta", "lever", "tilt"),
    "gyro": ("E_r", "E_s", "beta", "backlash", "tilt_backlash"),
}


def session(seed: int, crb: bool = False, spec: str = SCHEME, duration: float = DURATION):
    cfg = load_config(two_axis=True)
    cfg = replace(cfg, simulation=replace(cfg.simulation, seed=seed))
    world = World(cfg)
    consts = describe_truth_constants(world)
    est = BiasEstimator(cfg)
    bound = BiasEstimator(cfg, linearize_at=truth_linearization(est, consts)) if crb else None
    last = feed(cfg, [est] if bound is None else [est, bound], spec, duration, world=world)
    est.finish()
    if bound is not None:
        bound.finish()
    biases = final_biases(cfg, last)
    return est, bound, consts, biases


def nees_terms(est, consts, biases) -> dict[str, tuple[float, int]]:
    """Normalised estimation error squared (and its dimension) per group of states."""
    out = {}
    xt = truth_linearization(est, consts)
    for kind in ("accel", "gyro"):
        kf = est.kf[kind]
        for role in est.roles():
            G = est.bias_selector(role, kind)
            e = G @ kf.x - biases[role][f"{kind}_bias"]
            out[f"{kind} bias {role}"] = (float(e @ np.linalg.solve(G @ kf.P @ G.T, e)), 3)
        L = est._models[kind].L
        for name in GEOMETRY[kind]:
            sl = L[name]
            e = kf.x[sl] - xt[kind][sl]
            out[f"{kind} {name}"] = (float(e @ np.linalg.solve(kf.P[sl, sl], e)), e.size)
    return out


#: the seed whose session also runs the filter linearised once at the truth (the
#: Cramer-Rao test: the same blocks, fed beside the session's own filter)
CRB_SEED = 3


@pytest.fixture(scope="module")
def runs():
    return [session(s, crb=s == CRB_SEED) for s in SEEDS]


@pytest.mark.slow
def test_nees_of_every_bias_and_geometry_state_over_seeds(runs):
    total, dof = 0.0, 0
    per: dict[str, list[tuple[float, int]]] = {}
    for est, _, consts, biases in runs:
        for name, (v, k) in nees_terms(est, consts, biases).items():
            total += v
            dof += k
            per.setdefault(name, []).append((v, k))
    lo, hi = chi2_band(dof)
    mean = {n: sum(v for v, _ in t) / sum(k for _, k in t) for n, t in per.items()}
    detail = ", ".join(f"{n} {m:.2f}" for n, m in mean.items())
    assert lo <= total <= hi, (
        f"NEES {total:.0f} for {dof} dof outside [{lo:.0f}, {hi:.0f}]: {detail}"
    )
    # and no group is far off on its own: each within the upper 99 % bound of its own
    # dof, but for the gyros' two backlash states (NEES ~2 per dimension over these
    # seeds): the encoders' rounding at the window edges repeats slowly at a steady
    # rate (4.096 counts a read at 6 rpm), correlated from window to window, and the
    # filter takes it as new each window; the tilt's pattern is the same in every seed.
    # Their looser bound still fails a wrong sign or a missing term (those gave hundreds)
    for name, t in per.items():
        k = sum(k for _, k in t)
        limit = 4.0 if "backlash" in name else chi2_band(k)[1] / k
        assert mean[name] <= limit, f"{name}: NEES per dimension {mean[name]:.2f}: {detail}"


def test_every_bias_within_three_sigma_and_nothing_unobservable(runs):
    for est, _, consts, biases in runs:
        res = result_from(est, truth_of(est, consts, biases))
        # the two-axis bench resolves every bias of both sensors: none is prior-limited
        assert res.unobservable == []
        for role, s in res.sensors.items():
            for kind in ("accel", "gyro"):
                err = (s.bias(kind) - biases[role][f"{kind}_bias"]) / s.sigma(kind)
                assert np.all(np.abs(err) < 3.5), (role, kind, err)


def test_bias_sigmas_are_the_cramer_rao_bound(runs):
    """Each bias sigma is within 1.2x of the filter linearised once at the truth."""
    est, bound, _, _ = runs[list(SEEDS).index(CRB_SEED)]
    for role in est.roles():
        for kind in ("accel", "gyro"):
            s = np.sqrt(np.diag(est.bias(role, kind)[1]))
            b = np.sqrt(np.diag(bound.bias(role, kind)[1]))
            assert np.all(s <= 1.2 * b) and np.all(s >= b / 1.2), (role, kind, s / b)


def test_geometry_is_resolved_where_physics_sees_it(runs):
    est = runs[0][0]
    for kind in ("accel", "gyro"):
        P0 = np.sqrt(np.diag(est.prior[kind][1]))
        P = np.sqrt(np.diag(est.kf[kind].P))
        L = est._models[kind].L
        shrink = (P / np.where(P0 > 0, P0, 1))[L["E_r"]]
        # the rotor is turned about and put along every axis: all 9 terms resolved (the
        # gyros' off the spin axis only by the tilt moves: less in 5 minutes)
        assert shrink.max() < (0.1 if kind == "accel" else 0.5), (kind, shrink)
    L = est.accel.L
    e_s = np.sqrt(np.diag(est.prior["accel"][1]))[L["E_s"]]
    got = np.sqrt(np.diag(est.kf["accel"].P))[L["E_s"]]
    # the stator turns about y only: gravity never lies along its y axis, so how its
    # axes respond to a force along y (E_s[:, 1]) stays at its prior; every other term
    # is resolved
    ratio = got / e_s
    ycol = [1, 4, 7]
    assert ratio[ycol].min() > 0.8 and np.delete(ratio, ycol).max() < 0.1, ratio
    for name in ("beta", "lever"):
        assert np.all(got_shrinks(est, "accel", name) < 0.1), name


def got_shrinks(est, kind, name):
    L = est._models[kind].L
    return (np.sqrt(np.diag(est.kf[kind].P)) / np.sqrt(np.diag(est.prior[kind][1])))[L[name]]


def test_observability_plan_is_what_the_session_reaches(runs):
    """The dry run's plan (nominal motion, no data) predicts the session's sigmas: at
    the session's own linearisation point exactly what it reached, and at the nominal
    point (what the dry run prints) the rotor's, while the stator's accelerometer is
    worse by its unobservable geometry along the tilt axis times the tilt axis's
    angle off level (``estimator.plan``)."""
    cfg = load_config(two_axis=True)
    est = runs[0][0]
    at_est = observability_plan(cfg, resolve_profile(SCHEME), DURATION, linearize_at=est._lin)
    nominal = observability_plan(cfg, resolve_profile(SCHEME), DURATION)
    for role in est.roles():
        for kind in ("accel", "gyro"):
            got = np.sqrt(np.diag(est.bias(role, kind)[1]))
            ratio = got / at_est.bias_sigma[role][kind]
            assert np.all(np.abs(ratio - 1) < 0.1), (role, kind, ratio)
            ratio = got / nominal.bias_sigma[role][kind]
            if role == "stator" and kind == "accel":
                assert np.all(ratio > 0.9), ratio
            else:
                assert np.all(np.abs(ratio - 1) < 0.15), (role, kind, ratio)


def test_a_tilt_axis_off_level_is_named_as_what_limits_the_stator(runs):
    est, _, consts, biases = runs[0]  # seed 1: the tilt axis drawn 0.37 degrees off level
    elev = math.degrees(consts["bench"]["tilt_axis_tilt_rad"])
    res = result_from(est, truth_of(est, consts, biases))
    assert len(res.notes) == 1 and f"{abs(elev):.2f} deg off level" in res.notes[0]
    assert "notes" in res.to_json()


def test_the_calibration_file_carries_the_geometry(runs):
    import tomllib

    est, _, consts, biases = runs[0]
    res = result_from(est, truth_of(est, consts, biases))
    cal = tomllib.loads(res.calibration_toml())
    for role in ("rotor", "stator"):
        for name in ("accel_scale_misalignment", "gyro_scale_misalignment"):
            q = res.sensor_geometry[role][name]
            np.testing.assert_allclose(cal[role][name], q.value, rtol=1e-8, atol=1e-15)
            np.testing.assert_allclose(cal[role][f"{name}_sigma"], q.sigma, rtol=1e-8)
    assert cal["geometry"]["nonperpendicularity_rad"][0] == pytest.approx(
        float(res.bench_geometry["nonperpendicularity"].value[0]), rel=1e-8
    )
    assert cal["notes"] == res.notes
