"""The two-axis window model against per-sample physics written out independently.

Samples are made from ``common.frames`` directly (the true plate attitude and rates,
the lever arm's accelerations by numerical differentiation), averaged by the real
``WindowBuilder``, and compared with what the estimator's model predicts from the
window's regressors for the same states.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import load_config
from common.frames import plate_attitude, plate_rate, rot_y
from estimator.filter import models_for, window_builder
from recordings.blocks import ImuSamples, TurntableSamples

ODR = 1000.0
ENC_HZ = 100.0


def _tt(t_s, angle, axis):
    n = t_s.size
    z = np.zeros(n, np.float32)
    return TurntableSamples(
        t_ns=np.round(t_s * 1e9).astype(np.int64),
        latency_ns=np.zeros(n, np.int32),
        position=np.zeros(n, np.int32),
        angle=angle,
        velocity=z,
        current=z,
        voltage=z,
        temperature=z,
        hardware_error=np.zeros(n, np.uint8),
        axis=axis,
    )


def _imu(name, t_s, accel, gyro):
    n = t_s.size
    return ImuSamples(
        name=name,
        t_ns=np.round(t_s * 1e9).astype(np.int64),
        raw_accel=accel,  # float "counts" of 1 SI unit: no ADC rounding in this test
        raw_gyro=gyro,
        accel_lsb=1.0,
        gyro_lsb=1.0,
        temperature=np.full(n, 25.0, np.float32),
        drain_t_ns=int(round(t_s[-1] * 1e9)),
        overflow=False,
    )


def _trajectories(t):
    """Encoder angles: the spin turns and reverses; the tilt dwells, moves, dwells."""
    theta = 1.2 * np.sin(0.35 * t) + 0.3 * t
    phi = np.where(t < 6, 0.2, np.where(t < 9, 0.2 + 0.5 * (1 - np.cos(np.pi * (t - 6) / 3)), 1.2))
    return theta, phi


def _states(model, rng):
    x, P = model.prior()
    return x + rng.standard_normal(x.size) * np.sqrt(np.diag(P)) * 0.7


@pytest.mark.parametrize("seed", [0, 1])
def test_window_model_matches_per_sample_physics(seed):
    cfg = load_config(two_axis=True)
    accel_m, gyro_m = models_for(cfg, "still", False)
    rng = np.random.default_rng(seed)
    xa, xg = _states(accel_m, rng), _states(gyro_m, rng)
    La, Lg = accel_m.L, gyro_m.L
    # the same physical bench in both filters
    for name in ("beta", "backlash", "dphi"):
        xg[Lg[name]] = xa[La[name]]
    beta, h, dphi = (float(xa[La[n]][0]) for n in ("beta", "backlash", "dphi"))
    h = abs(h)
    xa[La["backlash"]] = xg[Lg["backlash"]] = h
    xg[Lg["e"]] = 0.0
    xg[Lg["dt_enc"]] = 0.0
    f_b = accel_m.specific_force(xa)
    w_b = xg[Lg["w"]]
    r = np.array([*xa[La["lever"]], xa[La["lever_z"]][0]])

    dur = 14.0
    t = np.arange(0.0, dur, 1 / ODR) + 0.5e-3
    te = np.arange(0.0, dur + 0.2, 1 / ENC_HZ)
    level = cfg.tilt.level
    th_e, ph_e = _trajectories(te)
    # the true motion: the plate lags its horn by the backlash in the direction of its
    # last motion; the tilt is off its reading by dphi (one dwell only: before 6 s)
    th_enc, ph_enc = _trajectories(t)
    rate = np.gradient(th_enc, t)
    sg = np.sign(rate)
    th = th_enc - h * sg
    ph = ph_enc + dphi
    thd, phd = np.gradient(th, t), np.gradient(ph, t)
    C = plate_attitude(ph, th, beta)
    w_t = plate_rate(phd, th, thd, beta)
    a_t = np.gradient(w_t, t, axis=0)
    f_t = np.einsum("nji,j->ni", C, f_b) + np.cross(a_t, r) + np.cross(w_t, np.cross(w_t, r))
    g_t = np.einsum("nji,j->ni", C, w_b) + w_t
    Er = xa[La["E_r"]].reshape(3, 3)
    Egr = xg[Lg["E_r"]].reshape(3, 3)
    M_r = cfg.rotor.mount_matrix
    acc_r = (f_t @ M_r) @ (np.eye(3) + Er).T + accel_m.bias_value(xa, "r")
    gyr_r = (g_t @ M_r) @ (np.eye(3) + Egr).T + gyro_m.bias_value(xg, "r")
    F = rot_y(ph)
    f_s = np.einsum("nji,j->ni", F, f_b)
    g_s = np.einsum("nji,j->ni", F, w_b) + np.outer(phd, [0.0, 1.0, 0.0])
    M_s = cfg.stator.mount_matrix
    Es, Egs = xa[La["E_s"]].reshape(3, 3), xg[Lg["E_s"]].reshape(3, 3)
    acc_s = (f_s @ M_s) @ (np.eye(3) + Es).T + accel_m.bias_value(xa, "s")
    gyr_s = (g_s @ M_s) @ (np.eye(3) + Egs).T + gyro_m.bias_value(xg, "s")

    wb = window_builder(cfg, 1.0, {"rotor", "stator"})
    wins = []
    wins += wb.push(_tt(te, th_e, "spin"))
    wins += wb.push(_tt(te, ph_e + level, "tilt"))
    wins += wb.push(_imu("rotor", t, acc_r, gyr_r))
    wins += wb.push(_imu("stator", t, acc_s, gyr_s))
    wins += wb.finish()
    assert len(wins) >= 12
    moved = [w.index for w in wins if w.sensors["rotor"].tilt_moved]
    assert moved and min(moved) >= 5 and max(moved) <= 9
    checked = 0
    for win in wins[1:-1]:  # the edges lack the encoder's smoothing span
        rw, sw = win.sensors["rotor"], win.sensors["stator"]
        if rw.tilt_moved or abs(win.t0_ns * 1e-9 - 6) < 1.1:
            continue  # dphi is this test's first dwell's; after the move it differs
        if win.t0_ns * 1e-9 > 6:
            break
        za = accel_m.predict_sensor(xa, "r", rw)
        zs = accel_m.predict_sensor(xa, "s", sw)
        # 1e-4 m/s^2 (10 ug): the numerical rates of the lever-arm terms
        np.testing.assert_allclose(za, rw.accel_mean, atol=1e-4)
        np.testing.assert_allclose(zs, sw.accel_mean, atol=1e-6)
        zg = gyro_m.predict_sensor(xg, "r", rw, 0.0, dphi)
        zgs = gyro_m.predict_sensor(xg, "s", sw, 0.0, dphi)
        # the backlash is crossed within one sample at a reversal: 2 h at most
        np.testing.assert_allclose(zg, rw.gyro_integral, atol=2e-6 + 2 * h * (rw.gyro_reg[20] != 0))
        np.testing.assert_allclose(zgs, sw.gyro_integral, atol=2e-6)
        checked += 1
    assert checked >= 3


def test_tilt_move_turns_the_gyros_by_the_encoder_angle():
    """A pure tilt move with the spin parked: the gyro integrals are the read turn
    about the tilt axis, in each sensor's axes."""
    cfg = load_config(two_axis=True)
    accel_m, gyro_m = models_for(cfg, "still", False)
    xg, _ = gyro_m.prior()
    xg[gyro_m.L["w"]] = 0.0
    t = np.arange(0.0, 8.0, 1 / ODR) + 0.5e-3
    te = np.arange(0.0, 8.2, 1 / ENC_HZ)

    def phi_of(tt):
        return np.where(tt < 3, 0.0, np.where(tt < 5, 0.5 * math.pi * (tt - 3) / 2, math.pi / 2))

    park = 0.7
    phd = np.gradient(phi_of(t), t)
    w_t = plate_rate(phd, np.full(t.size, park), np.zeros(t.size))
    M_r, M_s = cfg.rotor.mount_matrix, cfg.stator.mount_matrix
    wb = window_builder(cfg, 1.0, {"rotor", "stator"})
    wins = wb.push(_tt(te, np.full(te.size, park), "spin"))
    wins += wb.push(_tt(te, phi_of(te) + cfg.tilt.level, "tilt"))
    wins += wb.push(_imu("rotor", t, np.zeros((t.size, 3)), w_t @ M_r))
    wins += wb.push(_imu("stator", t, np.zeros((t.size, 3)), np.outer(phd, [0, 1.0, 0]) @ M_s))
    wins += wb.finish()
    total_r = sum(w.sensors["rotor"].gyro_integral for w in wins)
    pred_r = sum(gyro_m.predict_sensor(xg, "r", w.sensors["rotor"], 0.0, 0.0) for w in wins)
    pred_s = sum(gyro_m.predict_sensor(xg, "s", w.sensors["stator"], 0.0, 0.0) for w in wins)
    np.testing.assert_allclose(pred_r, total_r, atol=2e-4)
    expect_r = M_r.T @ (math.pi / 2 * np.array([math.sin(park), math.cos(park), 0.0]))
    np.testing.assert_allclose(total_r, expect_r, atol=2e-4)
    np.testing.assert_allclose(pred_s, M_s.T @ np.array([0, math.pi / 2, 0]), atol=2e-4)
