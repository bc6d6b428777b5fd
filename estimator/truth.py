"""The simulator's truth in the estimator's terms (for reports, tests and bounds).

A simulated recording carries the world's fixed truth as metadata (``truth``: what
``drivers.mock.world.describe_truth_constants`` writes): the sensors' true mounts
and scale matrices, gravity, Earth rate, and on a two-axis bench the bench's own
errors. This module maps them onto the filters' states, from that plain data alone
(the estimator never imports the simulator).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from estimator.filter import BiasEstimator


def sensor_e(est: BiasEstimator, role: str, kind: str, consts: dict[str, Any]) -> np.ndarray | None:
    """The true ``E`` of one sensor: ``I + E = S A^T`` with ``A`` its mount misalignment."""
    imu = est.cfg.imu(role)
    c = consts.get(imu.name)
    if not isinstance(c, dict) or "mount_true" not in c:
        return None
    scale = np.asarray(c[f"{kind}_scale"], dtype=float)
    misalignment = imu.mount_matrix.T @ np.asarray(c["mount_true"], dtype=float)
    return scale @ misalignment.T - np.eye(3)


def _base_rotation(consts: dict[str, Any]) -> np.ndarray:
    """The true ``B``'s axes in the nominal one (identity on a one-axis bench)."""
    bench = consts.get("bench") or {}
    if "base_rotation" in bench:
        return np.asarray(bench["base_rotation"], dtype=float)
    return np.eye(3)


def gravity_tilt(est: BiasEstimator, consts: dict[str, Any]) -> np.ndarray:
    """The true base tilt states: gravity's direction in the true ``B`` off nominal."""
    f = _base_rotation(consts).T @ est.accel.f0_dir
    return est.accel.tilt_dirs @ f


def truth_of(
    est: BiasEstimator, consts: dict[str, Any], biases: dict[str, dict[str, np.ndarray]]
) -> dict[str, dict[str, Any]]:
    """``result_from``'s truth: the biases given (at the end), the sensors' E, the bench."""
    out: dict[str, dict[str, Any]] = {}
    for role in est.roles():
        out[role] = dict(biases.get(role, {}))
        for kind in ("accel", "gyro"):
            e = sensor_e(est, role, kind, consts)
            if e is not None:
                out[role][f"{kind}_E"] = e
    if est.cfg.tilt is not None:
        bench = consts.get("bench") or {}
        lever = np.asarray(est.cfg.rotor.lever_arm_m, dtype=float)
        b: dict[str, Any] = {
            "lever_arm_xy": lever[:2],
            "lever_arm_z": lever[2:],
        }
        if "non_perpendicularity_rad" in bench:
            b["nonperpendicularity"] = bench["non_perpendicularity_rad"]
            b["spin_backlash_half_play"] = bench["spin_lag_rad"]
            b["tilt_backlash_half_play"] = bench["tilt_lag_rad"]
            # spin_lag_while_turning has no truth here: the encoders' latency on the
            # emulated bus is not a parameter of the world (it is how the bytes fall)
        if "tilt" in est.accel.L:
            b["gravity_direction_in_base"] = gravity_tilt(est, consts)
        out["bench"] = b
    elif "zero" in est.accel.L and "encoder_zero_rad" in consts:
        out["bench"] = {"encoder_zero": consts["encoder_zero_rad"]}
    return out


def truth_linearization(est: BiasEstimator, consts: dict[str, Any]) -> dict[str, np.ndarray]:
    """Both filters' states at the simulator's true parameters (for a Cramer-Rao bound:
    the filter linearised there once). Biases enter linearly: their point is the prior's."""
    out = {}
    bench = consts.get("bench") or {}
    for kind, model in (("accel", est.accel), ("gyro", est.gyro)):
        x = est.prior[kind][0].copy()
        L = model.L
        for r, imu in model.sensors():
            e = sensor_e(est, imu.role, kind, consts)
            if e is not None:
                x[L[f"E_{r}"]] = e.ravel()
        if "non_perpendicularity_rad" in bench and "beta" in L:
            x[L["beta"]] = bench["non_perpendicularity_rad"]
            x[L["backlash"]] = bench["spin_lag_rad"]
            if "tilt_backlash" in L:
                x[L["tilt_backlash"]] = bench["tilt_lag_rad"]
        if kind == "accel":
            if "zero" in L and "encoder_zero_rad" in consts:
                x[L["zero"]] = consts["encoder_zero_rad"]
            if "tilt" in L:
                x[L["tilt"]] = gravity_tilt(est, consts)
                if "gravity_mps2" in consts:
                    x[L["g"]] = consts["gravity_mps2"]
        elif "earth_rate_b" in consts:
            x[L["w"]] = np.asarray(consts["earth_rate_b"], dtype=float)
        out[kind] = x
    return out
