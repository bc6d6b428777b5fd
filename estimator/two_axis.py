"""Measurement models of a two-axis bench (a tilt servo carrying the turntable).

Frames (``common.frames``): the plate's attitude in the base is
``C = Ry(phi) Rx(beta) Rz(theta)``; the rotor rides the plate, the stator the tilt
frame ``Ry(phi)``. Every sensor is turned through many attitudes against gravity and
rotated about several axes, so biases, scale factors and cross-axis terms of both
sensors become observable in one session (docs/estimator-model.md).

The bench's own errors are states:

* ``beta``: the two axes' non-perpendicularity (rad);
* ``backlash``: half the spin axis's play between the horn (which the encoder reads)
  and the plate: the plate lags by it in the direction of its last motion,
  ``theta = theta_enc - backlash * sigma``;
* ``dphi``: the tilt reading's error while the tilt dwells (quantisation and play:
  the true tilt is ``phi_enc + dphi``); it starts afresh after every tilt move;
* the lever arm in three dimensions (``lever``: x, y; ``lever_z``);
* (gyros) ``dt_enc``, how late the encoders' stamps are (both servos answer one
  Sync Read), and the spin encoder's boundary error ``e`` as on one axis.

The tilt axis's direction off horizontal and the tilt encoder's zero are gravity's
direction in ``B`` (the base tilt, two angles); the spin encoder's zero is the rotor's
misalignment about the spin axis (its ``E``): they are the same thing to the data.

Each sensor's window model is linear in the per-window regressors that
``estimator.windows.two_axis_regressors`` computes (for fixed states), as the
one-axis model is; the entries are named below.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import BenchConfig
from estimator.models import ENCODER_SIGMA, LEVER_SIGMA, AccelModel, GyroModel, _window
from estimator.noise_profile import NoiseProfile
from estimator.windows import SensorWindow, Window

#: the regressors' meaning, in the order ``two_axis_regressors`` gives them
_U = ("1", "cos(th)", "sin(th)", "sg*cos(th)", "sg*sin(th)")  # sg: last spin direction
_V = ("1", "cos(phi)", "sin(phi)")
PRODUCTS = tuple(f"mean {u}*{v}" for u in _U for v in _V)
ROTOR_ACCEL_REG = PRODUCTS + tuple(f"mean K[{i}{j}]" for i in range(3) for j in range(3))
ROTOR_GYRO_REG = tuple(f"span*{p}" for p in PRODUCTS) + (
    "dphi",  # tilt turn over the gyro span (encoder)
    "int dphi cos(th)",
    "int dphi sin(th)",
    "dtheta",  # spin turn over the gyro span (encoder)
    "dtheta_dot",  # spin rate change over the span (the encoders' time offset)
    "dsigma",  # change of the spin direction (backlash crossed)
    "moved",  # 1 if the tilt moved in the window
    "moved*cos(th_start)",  # the spin angle where its motion started in the window
    "moved*sin(th_start)",
    "moved*cos(th_end)",  # ... and where it ended
    "moved*sin(th_end)",
    "tilt_dir*(cos(th_end) - cos(th_start))",  # its play, crossed where it started
    "tilt_dir*(sin(th_end) - sin(th_start))",
    "dphi_dot",  # tilt rate change over the span (the encoders' time offset)
    "[dphi_dot cos(th)] lo..hi",
    "[dphi_dot sin(th)] lo..hi",
    "1",  # the spin encoder's boundary errors
    "int dphi sg*cos(th)",  # the tilt's turn, where the plate lags its horn (backlash)
    "int dphi sg*sin(th)",
)
STATOR_ACCEL_REG = ("1", "mean cos(phi)", "mean sin(phi)")
STATOR_GYRO_REG = ("span", "span*cos(phi)", "span*sin(phi)", "dphi", "moved", "moved*dphi_dot")

#: non-perpendicularity of the two axes (machined or printed brackets), rad
BETA_SIGMA = math.radians(0.2)
#: half the spin axis's play between horn and plate, rad
BACKLASH_SIGMA = math.radians(0.05)
#: the tilt reading's error while dwelling: quantisation (4096 a turn) and play, rad
DPHI_SIGMA = math.hypot(2 * math.pi / 4096 / math.sqrt(12), math.radians(0.03))

# Rz(theta)^T = P0 + cos P_C + sin P_S;  Ry(phi)^T = Q0 + cos Q_C + sin Q_S
P0 = np.diag([0.0, 0.0, 1.0])
P_C = np.diag([1.0, 1.0, 0.0])
P_S = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
Q0 = np.diag([0.0, 1.0, 0.0])
Q_C = np.diag([1.0, 0.0, 1.0])
Q_S = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])


def _rx_t(beta: float) -> np.ndarray:
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _u_terms(backlash: float) -> list[np.ndarray]:
    """Rz(theta - h sg)^T = sum_u u(theta, sg) U_u, exactly (sg = +-1)."""
    ch, sh = math.cos(backlash), math.sin(backlash)
    return [P0, ch * P_C, ch * P_S, -sh * P_S, sh * P_C]


def _v_terms(dphi: float) -> list[np.ndarray]:
    """Ry(phi + dphi)^T = sum_v v(phi) V_v, exactly."""
    cd, sd = math.cos(dphi), math.sin(dphi)
    return [Q0, cd * Q_C + sd * Q_S, -sd * Q_C + cd * Q_S]


def _mean_ct(reg: np.ndarray, beta: float, backlash: float, dphi: float) -> np.ndarray:
    """sum over the 15 products of rho_uv U_u Rx(beta)^T V_v: the window's mean C^T."""
    rxt = _rx_t(beta)
    us, vs = _u_terms(backlash), _v_terms(dphi)
    out = np.zeros((3, 3))
    k = 0
    for u in us:
        ur = u @ rxt
        for v in vs:
            if reg[k] != 0.0:
                out += reg[k] * (ur @ v)
            k += 1
    return out


def _mean_ft(reg: np.ndarray, dphi: float) -> np.ndarray:
    """rho_1 Q0 + rho_c V_c + rho_s V_s: the window's mean Ry(phi)^T (the tilt frame)."""
    vs = _v_terms(dphi)
    return reg[0] * vs[0] + reg[1] * vs[1] + reg[2] * vs[2]


def _unit(i: int, size: int) -> SensorWindow:
    """A synthetic window whose regressors are the i-th unit vector (basis terms)."""
    reg = np.zeros(size)
    reg[i] = 1.0
    return _window(reg=reg)


def _tilt_moved(win: Window) -> bool:
    return any(w.tilt_moved for w in win.sensors.values())


class TwoAxisAccelModel(AccelModel):
    """Accelerometers of a two-axis bench (still or moving base)."""

    def __init__(
        self,
        cfg: BenchConfig,
        base: str = "still",
        single_sensor: bool = False,
        noise: NoiseProfile | None = None,
    ) -> None:
        if cfg.tilt is None:
            raise ValueError("the two-axis model needs a [tilt] servo in the config")
        super().__init__(cfg, base, single_sensor, noise)
        L = self.L
        L.add("lever_z", 1)  # the rotor's offset along the spin axis from the tilt axis
        L.add("beta", 1)
        L.add("backlash", 1)
        L.add("dphi", 1)

    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        x, P = super().prior()
        L = self.L
        x[L["lever_z"]] = self.rotor.lever_arm_m[2]
        P[L["lever_z"], L["lever_z"]] = LEVER_SIGMA**2
        P[L["beta"], L["beta"]] = BETA_SIGMA**2
        P[L["backlash"], L["backlash"]] = BACKLASH_SIGMA**2
        P[L["dphi"], L["dphi"]] = DPHI_SIGMA**2
        return x, P

    def rows(self, win: Window) -> list:
        # while the tilt moves, its reading wanders through the play and the tilt's own
        # accelerations act on the lever arm: those windows are left to the gyros
        return [] if _tilt_moved(win) else super().rows(win)

    def renewed(self, win: Window) -> tuple[str, ...]:
        """States that start afresh in this window: the dwell's tilt error after a move."""
        return ("dphi",) if _tilt_moved(win) else ()

    def predict_sensor(self, x: np.ndarray, r: str, w: SensorWindow) -> np.ndarray:
        L = self.L
        f = self.specific_force(x)
        E = x[L[f"E_{r}"]].reshape(3, 3)
        reg = w.accel_reg
        dphi = float(x[L["dphi"]][0])
        if r == "s":
            v = self.M_s.T @ (_mean_ft(reg, dphi) @ f)
        else:
            ct = _mean_ct(reg, float(x[L["beta"]][0]), float(x[L["backlash"]][0]), dphi)
            lever = np.array([x[L["lever"]][0], x[L["lever"]][1], x[L["lever_z"]][0]])
            v = self.M_r.T @ (ct @ f + reg[15:24].reshape(3, 3) @ lever)
        return v + E @ v + self.bias_value(x, r) * reg[0]  # reg[0] is 1: linear in reg

    def regressors(self, r: str, w: SensorWindow) -> np.ndarray:
        return w.accel_reg

    def unit_windows(self, r: str) -> list[SensorWindow]:
        n = len(STATOR_ACCEL_REG) if r == "s" else len(ROTOR_ACCEL_REG)
        return [_unit(i, n) for i in range(n)]


class TwoAxisGyroModel(GyroModel):
    """Gyros of a two-axis bench."""

    BOUNDARIES = ("e", "dphi")  # the tilt's dwell error is a boundary state too

    def __init__(
        self,
        cfg: BenchConfig,
        base: str = "still",
        single_sensor: bool = False,
        noise: NoiseProfile | None = None,
    ) -> None:
        if cfg.tilt is None:
            raise ValueError("the two-axis model needs a [tilt] servo in the config")
        super().__init__(cfg, base, single_sensor, noise)
        L = self.L
        L.add("beta", 1)
        L.add("backlash", 1)
        L.add("tilt_backlash", 1)  # half the tilt's play: its load lags through a move
        L.add("dphi", 1)

    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        x, P = super().prior()
        L = self.L
        P[L["beta"], L["beta"]] = BETA_SIGMA**2
        P[L["backlash"], L["backlash"]] = BACKLASH_SIGMA**2
        P[L["tilt_backlash"], L["tilt_backlash"]] = BACKLASH_SIGMA**2
        P[L["dphi"], L["dphi"]] = DPHI_SIGMA**2
        return x, P

    def boundary_sigmas(self) -> tuple[float, ...]:
        return (ENCODER_SIGMA, DPHI_SIGMA)

    def boundaries_renewed(self, win: Window) -> tuple[bool, ...]:
        """Per boundary: is its far value a new one? The spin's always (it turns or its
        reading's error is taken as new), the tilt's only after the tilt moved."""
        return (True, _tilt_moved(win))

    def predict_sensor(
        self, x: np.ndarray, r: str, w: SensorWindow, e_new: float, dphi_new: float = 0.0
    ) -> np.ndarray:
        L = self.L
        om = x[L["w"]]
        E = x[L[f"E_{r}"]].reshape(3, 3)
        reg = w.gyro_reg
        beta = float(x[L["beta"]][0])
        dphi = float(x[L["dphi"]][0])
        t_enc = float(x[L["dt_enc"]][0])
        d_dphi = dphi_new - dphi
        if r == "s":
            ft = _mean_ft(reg[:3], dphi)
            turn = reg[3] + t_enc * reg[5] + reg[4] * d_dphi
            v = self.M_s.T @ (ft @ om + np.array([0.0, turn, 0.0]))
            return v + E @ v + self.bias_value(x, r) * reg[0]
        span = reg[0]
        ct = _mean_ct(reg[:15], beta, float(x[L["backlash"]][0]), dphi)
        (dph, dph_c, dph_s, dth, dthd, dsg, mv, c_s, s_s, c_e, s_e, pl_c, pl_s) = reg[15:28]
        (dpd, dpd_c, dpd_s, one, dph_sc, dph_ss) = reg[28:34]
        cb, sb = math.cos(beta), math.sin(beta)
        h = float(x[L["backlash"]][0])
        ht = float(x[L["tilt_backlash"]][0])
        ch, sh = math.cos(h), math.sin(h)
        # the tilt turns the plate about u = Rz(theta - h sg)^T Rx(beta)^T y (the plate lags
        # its horn by the spin backlash): as read; plus its dwell errors, the old one
        # leaving where the motion starts and the new one joining where it ends; plus its
        # own play (the load lags through the move, the horn crossed it at the start);
        # plus the encoders' lateness at the window's edges
        tilt = np.array(
            [
                cb * (ch * dph_s - sh * dph_sc + dphi_new * s_e - dphi * s_s + ht * pl_s)
                + cb * t_enc * dpd_s,
                cb * (ch * dph_c + sh * dph_ss + dphi_new * c_e - dphi * c_s + ht * pl_c)
                + cb * t_enc * dpd_c,
                -sb * (dph + d_dphi * mv + t_enc * dpd),
            ]
        )
        spin = dth + t_enc * dthd - float(x[L["backlash"]][0]) * dsg
        spin += (x[L["e"]][0] - e_new) * one
        v = self.M_r.T @ (ct @ om + tilt + np.array([0.0, 0.0, spin]))
        return v + E @ v + self.bias_value(x, r) * span

    def regressors(self, r: str, w: SensorWindow) -> np.ndarray:
        return w.gyro_reg

    def unit_windows(self, r: str) -> list[SensorWindow]:
        n = len(STATOR_GYRO_REG) if r == "s" else len(ROTOR_GYRO_REG)
        return [_unit(i, n) for i in range(n)]
