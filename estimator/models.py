"""Measurement models of the bench, as the filter sees them (docs/estimator-model.md).

Two filters run side by side, because accelerometers and gyros share no state:

**Accelerometers.** State: the base's specific force (``f``, 3, in B), each sensor's
bias (``d_r``, ``d_s``), each sensor's geometry error ``E`` (a general small 3x3:
scale factor on the diagonal, cross-axis and mount misalignment off it; the sensor
measures ``(I + E) M^T v`` for a vector ``v`` in its mount frame), and the rotor's
lever arm in the plate plane (``r_x``, ``r_y``). Per window::

    stator:  mean(z_s) = (I + E_s) M_s^T f + d_s
    rotor:   mean(z_r) = (I + E_r) M_r^T (Rbar^T f + L) + d_r
             Rbar = mean Rz(theta),  L = mean(theta'') z x r - mean(theta'^2) r

**Gyroscopes.** State: the base rate ``w`` (3, in B), biases ``b_r``, ``b_s``,
geometry ``E_r``, ``E_s``, and the encoder's angle error at the current window
boundary ``e`` (quantisation: consecutive windows share a boundary, so that error is
carried as a state rather than as independent noise). Per window (integrals)::

    stator:  int(w_s) = (I + E_s) M_s^T w dt + b_s dt
    rotor:   int(w_r) = (I + E_r) M_r^T (Rbar^T w dt + (dtheta - e' + e) z) + b_r dt

Still-bench knowledge (``base = "still"``): ``|f|`` is local gravity, so ``f`` is
carried as gravity turned by a small base tilt (two angles) with the magnitude
known to the gravity model's accuracy; ``w`` is Earth rate with its vertical part
known from the latitude and its horizontal part (heading) left free. With
``base = "moving"`` both are free and follow a random walk.

Priors come from the chip specs (``common.specs``): turn-on bias bounds, scale and
cross-axis tolerances, mount misalignment. Bias drift (instability and random walk)
is the process noise of the bias states: the bias is a constant that random-walks
plus a wander of Gauss-Markov states, one (the datasheet's bias instability,
correlation ``bias_correlation_s``) or a bank that together is flicker (a noise
profile from `bench noise`, ``estimator.noise_profile``; or the datasheet's flicker
figure when the bench file's ``[simulation] bias_drift`` says its chips drift so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import HORIZONTAL_AXES, BenchConfig, ImuConfig
from common.site import base_attitude, earth_rate_enu, normal_gravity, rot_z
from common.specs import CHIP_SPECS, DPH, G0, GM_ADEV_PEAK
from estimator.noise_profile import NoiseProfile, datasheet_noise
from estimator.windows import EDGE_ACCEL_NOISE, SensorWindow, Window

#: one-sigma prior of the base's level (tilt) on a bench set up with a spirit level
LEVEL_SIGMA = math.radians(1.0)
#: normal gravity vs the real local value (unknown anomaly), m/s^2; 1e-5 if measured
GRAVITY_MODEL_SIGMA = 3e-4
GRAVITY_MEASURED_SIGMA = 1e-5
#: one-sigma of the mount misalignment prior (3D-printed mounts), rad
MOUNT_SIGMA = math.radians(0.3)
#: one-sigma prior of the lever arm in the plate plane, m
LEVER_SIGMA = 0.002
#: encoder angle error at a window boundary: quantisation (4096/turn) and timing, rad
ENCODER_SIGMA = math.hypot(2 * math.pi / 4096 / math.sqrt(12), 2e-4)
#: prior of the encoder's time offset against the IMUs: the servo samples its angle
#: when the instruction arrives, before the middle of the transaction that is its
#: stamp, and USB adapters add their own latency (s)
ENCODER_DELAY_SIGMA = 2e-3
#: random-walk intensity of a moving base: specific force (m/s^2)^2/s, rate (rad/s)^2/s
MOVING_F_Q = 1.0
MOVING_W_Q = (math.radians(1.0)) ** 2
#: a cart on level ground ([base] motion = "cart"): its horizontal acceleration and its
#: yaw rate change by steps (up to 3 m/s^2 and 30 deg/s from one second to the next),
#: its vertical acceleration and roll/pitch rates little: the random walk's intensity
#: per direction, (horizontal, vertical)
CART_F_Q = (3.0**2, 0.1**2)
CART_W_Q = (math.radians(0.5) ** 2, math.radians(30.0) ** 2)


def moving_noise(cfg: BenchConfig, kind: str) -> np.ndarray:
    """Per B axis, the random-walk intensity of a moving base's f (accel) or w (gyro)."""
    if cfg.base.motion != "cart":
        return np.full(3, MOVING_F_Q if kind == "accel" else MOVING_W_Q)
    b = cfg.base
    up = base_attitude(b.axis, b.heading_deg, b.tilt_deg).T @ np.array([0.0, 0.0, 1.0])
    h, v = CART_F_Q if kind == "accel" else CART_W_Q
    return h + (v - h) * up**2  # exact where the vertical is a B axis (no static tilt)


def _uniform_sigma(bound: float) -> float:
    return bound / math.sqrt(3.0)


@dataclass
class Block:
    """A named slice of the state vector."""

    name: str
    start: int
    size: int

    @property
    def sl(self) -> slice:
        return slice(self.start, self.start + self.size)


class Layout:
    def __init__(self) -> None:
        self.blocks: dict[str, Block] = {}
        self.size = 0

    def add(self, name: str, size: int) -> Block:
        b = Block(name, self.size, size)
        self.blocks[name] = b
        self.size += size
        return b

    def __getitem__(self, name: str) -> slice:
        return self.blocks[name].sl

    def __contains__(self, name: str) -> bool:
        return name in self.blocks

    def names(self) -> list[str]:
        out = []
        for b in self.blocks.values():
            out += [f"{b.name}[{i}]" for i in range(b.size)] if b.size > 1 else [b.name]
        return out


def geometry_prior(spec_scale_pct: float, spec_cross_pct: float) -> np.ndarray:
    """Covariance of vec(E) (row-major 3x3) for E = S - [phi x]: scale, cross-axis, mount."""
    s_sf = _uniform_sigma(spec_scale_pct * 1e-2)
    s_ca = _uniform_sigma(spec_cross_pct * 1e-2)
    C = np.zeros((9, 9))
    for i in range(3):
        for j in range(3):
            k = 3 * i + j
            C[k, k] = s_sf**2 if i == j else s_ca**2 + MOUNT_SIGMA**2
    # [phi x] puts -phi_k at (i,j) and +phi_k at (j,i): those pairs are anti-correlated
    for i, j in ((0, 1), (0, 2), (1, 2)):
        C[3 * i + j, 3 * j + i] = C[3 * j + i, 3 * i + j] = -(MOUNT_SIGMA**2)
    return C


def _window(
    c: float = 0.0,
    s: float = 0.0,
    r2: float = 0.0,
    acc: float = 0.0,
    span: float = 1.0,
    dtheta: float = 0.0,
    reg: np.ndarray | None = None,
) -> SensorWindow:
    """A synthetic window with the given regressors (for basis terms); ``reg`` gives
    a two-axis model's regressor vector (accelerometer and gyro alike)."""
    return SensorWindow(
        n=1,
        t_mid_ns=0,
        span_s=span,
        accel_mean=np.zeros(3),
        gyro_integral=np.zeros(3),
        temperature=25.0,
        cos_mean=c,
        sin_mean=s,
        rate2_mean=r2,
        accel_mean_plate=acc,
        dtheta=dtheta,
        accel_reg=reg,
        gyro_reg=reg,
    )


def _rbar_t(w: SensorWindow, zero: float = 0.0) -> np.ndarray:
    """mean Rz(theta)^T over the window's samples; ``zero``: the plate's angle is the
    encoder's plus the encoder zero's, ``Rz(zero)^T mean Rz(theta)^T``."""
    c, s = w.cos_mean, w.sin_mean
    rt = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return rt if zero == 0.0 else rot_z(zero).T @ rt


class _Model:
    """Shared plumbing of the accelerometer and gyro models."""

    kind = ""
    #: whether this model (one axis, with the encoder) may carry the encoder zero
    ENCODER_ZERO = True

    def __init__(
        self, cfg: BenchConfig, base: str, single_sensor: bool, noise: NoiseProfile | None = None
    ) -> None:
        self.cfg = cfg
        self.base = base
        #: a horizontal axis: the encoder zero's direction (the plate's angle from x_B,
        #: up, at the encoder's 0) matters, since gravity turns in the plate plane
        self.has_zero = self.ENCODER_ZERO and cfg.tilt is None and cfg.base.axis in HORIZONTAL_AXES
        #: the encoder zero a model without its state uses (rad): the gyros take the
        #: accelerometers' estimate (``BiasEstimator``), the bench file's until there is one
        self.zero_rad = math.radians(cfg.base.encoder_zero_deg) if self.has_zero else 0.0
        #: a chip's noise profile (``estimator.noise_profile``), or None: datasheet figures
        self.noise = noise
        self.rotor: ImuConfig = cfg.rotor  # type: ignore[assignment]
        if self.rotor is None:
            raise ValueError("the estimator needs a rotor IMU in the config")
        self.stator = None if single_sensor else cfg.stator
        self.M_r = self.rotor.mount_matrix
        self.M_s = self.stator.mount_matrix if self.stator else None
        b = cfg.base
        self.C_NB = base_attitude(b.axis, b.heading_deg, b.tilt_deg)
        self.gravity = (
            cfg.site.gravity_mps2
            if cfg.site.gravity_mps2 is not None
            else normal_gravity(cfg.site.latitude_deg, cfg.site.height_m)
        )
        self.gravity_sigma = (
            GRAVITY_MEASURED_SIGMA if cfg.site.gravity_mps2 is not None else GRAVITY_MODEL_SIGMA
        )
        self.L = Layout()

    def sensors(self) -> list[tuple[str, ImuConfig]]:
        out = [("r", self.rotor)]
        if self.stator is not None:
            out.append(("s", self.stator))
        return out

    def variance(self, imu: ImuConfig, w: SensorWindow) -> float:
        raise NotImplementedError

    def rows(self, win: Window) -> list[tuple[str, SensorWindow, float]]:
        """(role letter, the sensor's window, measurement variance per axis)."""
        rows = []
        for r, imu in self.sensors():
            w = win.sensors.get(imu.name)
            if w is not None:
                rows.append((r, w, self.variance(imu, w)))
        return rows

    # -- biases: a constant (turn-on, random walk) plus a Gauss-Markov wander ----------
    # (with a noise profile: a bank of Gauss-Markov states that together are flicker)
    @property
    def _p(self) -> str:
        return "d" if self.kind == "accel" else "b"

    def _profile(self, imu: ImuConfig):
        """The noise profile's figures of this sensor and kind, or None."""
        if self.noise is None:
            return None
        return self.noise.sensors.get(imu.role, {}).get(self.kind)

    def _components(self, imu: ImuConfig) -> tuple[np.ndarray, np.ndarray]:
        """(correlation times (m,), sigmas (m, 3)) of the sensor's wander states."""
        prof = self._profile(imu)
        if prof is not None and not prof.drift_from_datasheet:
            return prof.bank()
        # the datasheet's figures, in the drift shape the bench file names
        # ([simulation] bias_drift; a real bench's file leaves it at gauss-markov)
        _on, gm, tau, _k = self._bias_figures(imu)
        drift = self.cfg.simulation.bias_drift
        taus, sig = np.zeros(0), np.zeros((0, 3))
        if drift in ("gauss-markov", "both"):
            taus, sig = np.array([tau]), np.full((1, 3), gm)
        if drift in ("flicker", "both"):
            b = CHIP_SPECS[imu.chip].si()[f"{self.kind}_flicker"]
            ft, fs = datasheet_noise(b).bank()
            taus, sig = np.concatenate([taus, ft]), np.vstack([sig, fs])
        return taus, sig

    def _random_walk(self, imu: ImuConfig) -> np.ndarray:
        prof = self._profile(imu)
        return prof.random_walk if prof is not None else np.full(3, self._bias_figures(imu)[3])

    def _white_sigma(self, imu: ImuConfig) -> np.ndarray | float:
        """One sample's white-noise sigma per axis (datasheet: ND sqrt(ODR / 2), the
        one-sided density; a profile's IEEE N: N sqrt(ODR))."""
        prof = self._profile(imu)
        if prof is not None:
            return prof.white * math.sqrt(imu.odr_hz)
        si = CHIP_SPECS[imu.chip].si()
        return si[f"{self.kind}_noise_density"] * math.sqrt(imu.odr_hz / 2)

    def _add_bias_blocks(self) -> None:
        for r, _imu in self.sensors():
            self.L.add(f"{self._p}_{r}", 3)  # turn-on offset, slowly random-walking
        for r, imu in self.sensors():
            m = self._components(imu)[0].size  # bias-instability wander (Gauss-Markov)
            self.L.add(f"{self._p}w_{r}", 3 * m)  # component-major: [c0 xyz, c1 xyz, ...]

    def _bias_figures(self, imu: ImuConfig) -> tuple[float, float, float, float]:
        """(turn-on sigma, GM sigma, GM correlation time, random-walk intensity), SI,
        from the datasheet."""
        si = CHIP_SPECS[imu.chip].si()
        k = self.kind
        return (
            _uniform_sigma(si[f"{k}_turn_on"]),
            si[f"{k}_bias_instability"] / GM_ADEV_PEAK,
            si["bias_correlation"],
            si[f"{k}_random_walk"],
        )

    def turn_on_sigmas(self, imu: ImuConfig) -> np.ndarray:
        """(3,) the turn-on offset's prior sigma per axis (the datasheet's bound per axis:
        the MPU-6050's accelerometer Z has its own)."""
        spec = CHIP_SPECS[imu.chip]
        if self.kind == "accel":
            bounds = np.array(spec.per_axis("accel_turn_on_mg")) * 1e-3 * G0
            return np.array([_uniform_sigma(b) for b in bounds])
        return np.full(3, self._bias_figures(imu)[0])

    def _bias_prior(self, P: np.ndarray) -> None:
        for r, imu in self.sensors():
            on = self.turn_on_sigmas(imu)
            _taus, sig = self._components(imu)
            P[self.L[f"{self._p}_{r}"], self.L[f"{self._p}_{r}"]] = np.diag(on**2)
            P[self.L[f"{self._p}w_{r}"], self.L[f"{self._p}w_{r}"]] = np.diag(sig.ravel() ** 2)

    def _bias_noise(self, q: np.ndarray, dt: float) -> None:
        for r, imu in self.sensors():
            taus, sig = self._components(imu)
            q[self.L[f"{self._p}_{r}"]] = self._random_walk(imu) ** 2 * dt
            decay = 1 - np.exp(-2 * dt / taus)
            q[self.L[f"{self._p}w_{r}"]] = (sig**2 * decay[:, None]).ravel()

    def transition(self, dt: float) -> np.ndarray:
        """The diagonal of the state transition over dt (the Gauss-Markov decay)."""
        F = np.ones(self.L.size)
        for r, imu in self.sensors():
            taus = self._components(imu)[0]
            F[self.L[f"{self._p}w_{r}"]] = np.repeat(np.exp(-dt / taus), 3)
        return F

    def bias_selector(self, role: str) -> np.ndarray:
        """G (3 x n): one sensor's current bias is G @ x (constant plus wander)."""
        G = np.zeros((3, self.L.size))
        G[:, self.L[f"{self._p}_{role[0]}"]] = np.eye(3)
        blk = self.L.blocks[f"{self._p}w_{role[0]}"]
        G[:, blk.sl] = np.tile(np.eye(3), blk.size // 3)
        return G

    def bias_value(self, x: np.ndarray, r: str) -> np.ndarray:
        wander = x[self.L[f"{self._p}w_{r}"]].reshape(-1, 3).sum(axis=0)
        return x[self.L[f"{self._p}_{r}"]] + wander

    # -- a moving base: linearise each window at its own base motion --------------------
    def moving_block(self) -> str | None:
        """The block of the base's motion a moving base re-points each window: the model
        is bilinear in it and the sensors' geometry ``E``, and its value changes from
        window to window by far more than a fixed linearisation point can stand for
        (a cart's 25 deg/s turn times a 0.5 % scale error is 450 deg/h)."""
        block = "f" if self.kind == "accel" else "w"
        if self.base != "moving" or self.cfg.tilt is not None or block not in self.L:
            return None
        return block

    def zero_at(self, x: np.ndarray) -> float:
        """The encoder zero (rad) at state x: its state, or the fixed ``zero_rad``."""
        return float(x[self.L["zero"]][0]) if "zero" in self.L else self.zero_rad

    def window_motion(self, win: Window, x_lin: np.ndarray) -> np.ndarray | None:
        """The base's motion over this window (``moving_block``, in B) as the stator saw
        it, less its bias and geometry at the linearisation point (the rotor's, turned
        back by the plate, on a single-sensor bench); None where there is no moving base
        or no such reading."""
        block = self.moving_block()
        if block is None:
            return None
        L = self.L
        for r, imu in self.sensors():
            w = win.sensors.get(imu.name)
            if w is None or w.span_s <= 0:
                continue
            E = x_lin[L[f"E_{r}"]].reshape(3, 3)
            if self.kind == "accel":
                z = w.accel_mean - self.bias_value(x_lin, r)
            else:
                z = w.gyro_integral / w.span_s - self.bias_value(x_lin, r)
            v = np.linalg.solve(np.eye(3) + E, z)
            if r == "s":
                return self.M_s @ v
            u = self.M_r @ v  # in T, mean over the window: Rbar^T (motion) + plate terms
            if self.kind == "gyro":
                u = u - np.array([0.0, 0.0, w.dtheta / w.span_s])
            rt = _rbar_t(w, self.zero_at(x_lin))
            if abs(np.linalg.det(rt)) < 0.25:  # turned too far within the window
                return None
            return np.linalg.solve(rt, u)
        return None


class AccelModel(_Model):
    kind = "accel"

    def __init__(
        self,
        cfg: BenchConfig,
        base: str = "still",
        single_sensor: bool = False,
        noise: NoiseProfile | None = None,
    ) -> None:
        super().__init__(cfg, base, single_sensor, noise)
        L = self.L
        if base == "still":
            L.add("tilt", 2)  # the base's tilt: gravity's direction off nominal, 2 angles
            L.add("g", 1)  # gravity magnitude
        else:
            L.add("f", 3)
        self._add_bias_blocks()
        for r, _imu in self.sensors():
            L.add(f"E_{r}", 9)
        L.add("lever", 2)
        if self.has_zero:
            L.add("zero", 1)  # the encoder zero's angle from x_B (up) about z_B
        self.f0_dir = self.C_NB.T @ np.array([0.0, 0.0, 1.0])
        # two directions across nominal gravity: the tilt moves f along them (and only
        # them: a rotation about gravity itself changes nothing and is no state)
        helper = np.array([1.0, 0, 0]) if abs(self.f0_dir[0]) < 0.9 else np.array([0, 1.0, 0])
        e_a = np.cross(self.f0_dir, helper)
        e_a /= np.linalg.norm(e_a)
        self.tilt_dirs = np.vstack([e_a, np.cross(self.f0_dir, e_a)])

    def specific_force(self, x: np.ndarray) -> np.ndarray:
        L = self.L
        if "f" in L:
            return x[L["f"]]
        d = self.f0_dir + x[L["tilt"]] @ self.tilt_dirs
        return x[L["g"]][0] * d / np.linalg.norm(d)

    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        L = self.L
        x = np.zeros(L.size)
        P = np.zeros((L.size, L.size))
        if "f" in L:
            x[L["f"]] = self.gravity * self.f0_dir
            P[L["f"], L["f"]] = np.eye(3) * (self.gravity * LEVEL_SIGMA) ** 2 * 10
        else:
            P[L["tilt"], L["tilt"]] = np.eye(2) * LEVEL_SIGMA**2
            x[L["g"]] = self.gravity
            P[L["g"], L["g"]] = self.gravity_sigma**2
        self._bias_prior(P)
        for r, imu in self.sensors():
            spec = CHIP_SPECS[imu.chip]
            P[L[f"E_{r}"], L[f"E_{r}"]] = geometry_prior(spec.scale_error_pct, spec.cross_axis_pct)
        x[L["lever"]] = self.rotor.lever_arm_m[:2]
        P[L["lever"], L["lever"]] = np.eye(2) * LEVER_SIGMA**2
        if "zero" in L:
            x[L["zero"]] = math.radians(self.cfg.base.encoder_zero_deg)
            P[L["zero"], L["zero"]] = math.radians(self.cfg.base.encoder_zero_sigma_deg) ** 2
        return x, P

    def process_noise(self, dt: float) -> np.ndarray:
        L = self.L
        q = np.zeros(L.size)
        self._bias_noise(q, dt)
        if "f" in L:
            q[L["f"]] = moving_noise(self.cfg, "accel") * dt
        else:
            q[L["tilt"]] = (1e-7) ** 2 * dt  # a still bench settles very slowly
        return q

    def predict_sensor(self, x: np.ndarray, r: str, w: SensorWindow) -> np.ndarray:
        L = self.L
        f = self.specific_force(x)
        E = x[L[f"E_{r}"]].reshape(3, 3)
        if r == "s":
            v = self.M_s.T @ f
        else:
            rx, ry = x[L["lever"]]
            lever = w.accel_mean_plate * np.array([-ry, rx, 0.0]) - w.rate2_mean * np.array(
                [rx, ry, 0.0]
            )
            v = self.M_r.T @ (_rbar_t(w, self.zero_at(x)) @ f + lever)
        return v + E @ v + self.bias_value(x, r)

    # the model is linear in these per-window regressors (for fixed states), so its
    # value and Jacobian at a fixed point are combinations of a few basis terms
    def regressors(self, r: str, w: SensorWindow) -> np.ndarray:
        if r == "s":
            return np.array([1.0])
        return np.array([1.0, w.cos_mean, w.sin_mean, w.rate2_mean, w.accel_mean_plate])

    def unit_windows(self, r: str) -> list[SensorWindow]:
        if r == "s":
            return [_window()]
        return [_window(), _window(c=1.0), _window(s=1.0), _window(r2=1.0), _window(acc=1.0)]

    def variance(self, imu: ImuConfig, w: SensorWindow) -> float | np.ndarray:
        """Per-axis variance of the window's mean accelerometer sample (one number for
        all three, or three with a noise profile).

        A vibrating base adds its own acceleration noise (taken as white: its
        window mean shrinks at least that fast for vibration well above 1 Hz).
        """
        sigma = self._white_sigma(imu)
        vib = self.cfg.base.vibration_rms_mps2 if self.cfg.base.motion == "vibrating" else 0.0
        var = (sigma**2 + vib**2) / w.n
        if imu.role == "rotor" and w.span_s > 0:
            # the lever arm's tangential term uses the window's mean plate acceleration,
            # which the encoder's quantisation makes noisy (estimator.windows)
            lever = max(float(np.linalg.norm(imu.lever_arm_m)), LEVER_SIGMA)
            var += (lever * EDGE_ACCEL_NOISE / w.span_s) ** 2
        return var

    def observation(self, w: SensorWindow) -> np.ndarray:
        return w.accel_mean

    def renewed(self, win: Window) -> tuple[str, ...]:
        """States that start afresh in this window (none on one axis)."""
        return ()


class GyroModel(_Model):
    kind = "gyro"

    #: states whose value at a window's far boundary joins the state vector per window
    #: (the spin encoder's angle error there: consecutive windows share it)
    BOUNDARIES: tuple[str, ...] = ("e",)

    def __init__(
        self,
        cfg: BenchConfig,
        base: str = "still",
        single_sensor: bool = False,
        noise: NoiseProfile | None = None,
    ) -> None:
        super().__init__(cfg, base, single_sensor, noise)
        L = self.L
        L.add("w", 3)
        self._add_bias_blocks()
        for r, _imu in self.sensors():
            L.add(f"E_{r}", 9)
        L.add("e", 1)
        L.add("dt_enc", 1)  # how late the encoder's stamps are against the IMUs' (s)
        self.w_enu = earth_rate_enu(cfg.site.latitude_deg)

    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        L = self.L
        x = np.zeros(L.size)
        P = np.zeros((L.size, L.size))
        if self.base == "still":
            x[L["w"]] = self.C_NB.T @ self.w_enu
            # level frame: the vertical part is known (latitude; tilt couples a little
            # of the horizontal part in), the horizontal part depends on the heading
            # (floored: at a pole the horizontal part vanishes, the prior must not)
            horiz = max(float(np.hypot(*self.w_enu[:2])), 0.1 * DPH)
            cov_n = np.diag([horiz**2, horiz**2, (LEVEL_SIGMA * horiz) ** 2])
            P[L["w"], L["w"]] = self.C_NB.T @ cov_n @ self.C_NB
        else:
            P[L["w"], L["w"]] = np.eye(3) * math.radians(1.0) ** 2
        self._bias_prior(P)
        for r, imu in self.sensors():
            spec = CHIP_SPECS[imu.chip]
            P[L[f"E_{r}"], L[f"E_{r}"]] = geometry_prior(spec.scale_error_pct, spec.cross_axis_pct)
        P[L["e"], L["e"]] = ENCODER_SIGMA**2
        P[L["dt_enc"], L["dt_enc"]] = ENCODER_DELAY_SIGMA**2
        return x, P

    def process_noise(self, dt: float) -> np.ndarray:
        L = self.L
        q = np.zeros(L.size)
        self._bias_noise(q, dt)
        if self.base != "still":
            q[L["w"]] = moving_noise(self.cfg, "gyro") * dt
        else:
            q[L["w"]] = (0.01 * DPH) ** 2 * dt
        return q

    def predict_sensor(self, x: np.ndarray, r: str, w: SensorWindow, e_new: float) -> np.ndarray:
        L = self.L
        om = x[L["w"]]
        E = x[L[f"E_{r}"]].reshape(3, 3)
        dt = w.span_s
        if r == "s":
            v = self.M_s.T @ om * dt
        else:
            # the encoder samples the angle dt_enc before its stamp, so over a window
            # whose rate changes by (w_hi - w_lo) the true turn is that much more
            rate_change = w.accel_mean_plate * w.span_s
            dth = w.dtheta + x[L["dt_enc"]][0] * rate_change - e_new + x[L["e"]][0]
            rt = _rbar_t(w, self.zero_rad)
            v = self.M_r.T @ (rt @ om * dt + np.array([0.0, 0.0, dth]))
        return v + E @ v + self.bias_value(x, r) * dt

    def regressors(self, r: str, w: SensorWindow) -> np.ndarray:
        dt = w.span_s
        if r == "s":
            return np.array([1.0, dt])
        return np.array(
            [1.0, dt, dt * w.cos_mean, dt * w.sin_mean, w.dtheta, w.accel_mean_plate * dt]
        )

    def unit_windows(self, r: str) -> list[SensorWindow]:
        if r == "s":
            return [_window(span=0.0), _window(span=1.0)]
        return [
            _window(span=0.0),
            _window(span=1.0),
            _window(span=1.0, c=1.0),
            _window(span=1.0, s=1.0),
            _window(span=0.0, dtheta=1.0),
            _window(span=1.0, acc=1.0),
        ]

    def variance(self, imu: ImuConfig, w: SensorWindow) -> float | np.ndarray:
        """Per-axis variance of the window's gyro integral (one or three numbers)."""
        sigma = self._white_sigma(imu)
        period = w.span_s / w.n
        return (sigma * period) ** 2 * w.n

    def observation(self, w: SensorWindow) -> np.ndarray:
        return w.gyro_integral

    def boundary_sigmas(self) -> tuple[float, ...]:
        """The prior sigma of a new far-boundary value of each of BOUNDARIES."""
        return (ENCODER_SIGMA,)

    def boundaries_renewed(self, win: Window) -> tuple[bool, ...]:
        """Per boundary state: is its far value in this window a new one?"""
        return (True,)

    def boundaries_chained(self) -> tuple[bool, ...]:
        """Per boundary state: does its far value start from the near one (its prior the
        near value plus ``boundary_sigmas``) rather than afresh? (The encoder's error at
        each edge is a new draw; the passive track's error accumulates.)"""
        return (False,) * len(self.BOUNDARIES)
