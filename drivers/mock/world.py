"""The simulated world: truth kinematics and sensor errors behind the fake devices.

One :class:`World` per simulated bench: the site, the base's motion, the turntable
plant and one :class:`SimulatedImu` per configured sensor. Fake chips ask a
``SimulatedImu`` what its sensing element outputs at their sample instants; the
servo emulator drives and reads the :class:`~common.plate.PlatePlant`. Every
reading also leaves its truth behind (``pop_truth``), so a recording of a simulated
session can carry what really happened.

Measurement models (DESIGN.md; ``M`` maps sensor axes into B or T):

* stator:  ``a = M_s^T f``,  ``w = M_s^T omega``
* rotor:   ``a = M_r^T Rz(th)^T (f + a_lever)``,  ``w = M_r^T (Rz(th)^T omega + th' z)``
  with ``a_lever = Rz(th) (th'' z x r + th'^2 z x (z x r))``; ``th`` is the encoder's
  angle plus the encoder zero's (``[simulation] encoder_zero_deg``, else ``[base]``'s:
  on a horizontal axis the zero's angle from ``x_B``, up, about the axis)

then errors: ``(I + S) (true) + bias(t) + noise``, with ``M`` the *true* mount
(nominal turned by the drawn misalignment).

A two-axis bench (``config.tilt`` set) moves the sensors by tilt, then spin
(``common.frames``): the stator rides the tilt frame ``F = Ry(phi)``, the rotor the
plate, ``C_BT = Ry(phi) Rx(beta) Rz(theta)``, with ``phi`` the tilt servo's load angle
minus its level angle and ``theta`` the spin servo's load angle:

* rotor:  ``f_T = C_BT^T f_B + alpha_T x r + omega_T x (omega_T x r)``,
  ``w_T = C_BT^T w_B + omega_T``, with ``omega_T`` the plate's rate relative to B
  (``frames.plate_rate``), ``alpha_T`` its derivative, ``r`` the rotor's lever arm
  in T from the axes' intersection;
* stator: ``f_F = Ry(phi)^T f_B + phi'' y x r + phi'^2 y x (y x r)``,
  ``w_F = Ry(phi)^T w_B + phi' y``, ``r`` its lever arm in F from the intersection.

The realistic error model adds the bench's own errors there (:class:`BenchErrors`):
the true base frame ``B`` is the nominal one turned a little (the tilt axis off
horizontal, the tilt encoder's zero), the axes are ``beta`` off perpendicular, and
each servo's load lags its horn (which its encoder reads) through a play
(:mod:`drivers.mock.backlash`). A one-axis bench has none of them and keeps the
one-axis formulas above exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.clock import Clock, VirtualClock
from common.config import BenchConfig, ImuConfig
from common.frames import plate_accel, plate_rate, rot_x, rot_y, rot_z
from common.plate import PlatePlant
from common.specs import CHIP_SPECS, DEG, G0
from drivers.mock.backlash import Backlash
from drivers.mock.base_motion import BaseMotion
from drivers.mock.dlpf import internal_rates_hz
from drivers.mock.imu_source import ImuReading
from drivers.mock.passive_plate import SegmentPlate, passive_plate
from drivers.mock.sensor_errors import BiasProcess, ErrorParams, draw_errors, flicker_process


@dataclass(frozen=True)
class ImuTruth:
    """What really happened at a block of sample instants (sensor axes, SI)."""

    t_s: np.ndarray  # (n,)
    specific_force: np.ndarray  # (n, 3) true specific force at the sensor, m/s^2
    rate: np.ndarray  # (n, 3) true angular rate of the sensor, rad/s
    accel_bias: np.ndarray  # (n, 3) current accelerometer bias, m/s^2
    gyro_bias: np.ndarray  # (n, 3) current gyro bias, rad/s
    temperature: np.ndarray  # (n,) degC
    plate_angle: np.ndarray  # (n,) true plate angle, rad (zeros for the stator)
    plate_rate: np.ndarray  # (n,) rad/s
    #: (n,) true tilt phi (the tilt servo's load angle minus level), rad; zeros on a
    #: one-axis bench
    tilt_angle: np.ndarray

    @staticmethod
    def concat(parts: list[ImuTruth]) -> ImuTruth:
        return ImuTruth(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ImuTruth.__dataclass_fields__)
        )


#: the bench's own errors on a two-axis bench, realistic level (1-sigma, or bounds)
TILT_AXIS_SIGMA_DEG = 0.15  # the tilt axis off horizontal (rotation of B about x)
TILT_ZERO_SIGMA_DEG = 0.15  # the tilt encoder's zero (rotation of B about y)
NON_PERPENDICULAR_SIGMA_DEG = 0.1  # beta
PLAY_DEG = (0.02, 0.05)  # each servo's play between horn and load, uniform in this


@dataclass(frozen=True)
class BenchErrors:
    """A two-axis bench's own errors, drawn once per seed (SI: rad)."""

    tilt_axis_tilt: float  # rotation of the true B about the nominal x: y_B's elevation
    tilt_zero: float  # rotation of the true B about y: the level reading's error
    non_perpendicularity: float  # beta of ``common.frames``
    spin_play: float  # full play; the load lags the horn by half of it while driven
    tilt_play: float
    spin_offset0: float  # where the load starts inside the play, relative to the horn
    tilt_offset0: float
    #: where the spin servo's horn starts (its encoder's angle): a real bench's plate
    #: starts wherever it was left, so the encoder's rounding pattern differs by seed
    spin_start: float = 0.0

    @property
    def base_rotation(self) -> np.ndarray:
        """``C_B0B = Rx(tilt_axis_tilt) Ry(tilt_zero)``: the true base frame's axes in
        the nominal one (the frame the ``[base]`` table describes). ``y_B``, the tilt
        axis, rises by ``tilt_axis_tilt`` out of the level plane; about it the true
        tilt is ``phi + tilt_zero`` (``C_B0T = Rx(e_x) Ry(e_y + phi) Rx(beta) Rz(theta)``)."""
        return rot_x(self.tilt_axis_tilt) @ rot_y(self.tilt_zero)

    @staticmethod
    def draw(rng: np.random.Generator, realistic: bool) -> BenchErrors:
        # drawn whatever the level, so the stream does not depend on it
        ex, ey, beta = rng.normal(0.0, 1.0, size=3) * np.radians(
            [TILT_AXIS_SIGMA_DEG, TILT_ZERO_SIGMA_DEG, NON_PERPENDICULAR_SIGMA_DEG]
        )
        plays = np.radians(rng.uniform(*PLAY_DEG, size=2))
        offs = rng.uniform(-0.5, 0.5, size=2) * plays
        start = rng.uniform(0.0, 2 * np.pi)
        on = 1.0 if realistic else 0.0
        return BenchErrors(
            *(on * float(x) for x in (ex, ey, beta, plays[0], plays[1], offs[0], offs[1], start))
        )


class SimulatedImu:
    """The sensing element of one IMU: an :class:`~drivers.mock.imu_source.ImuSource`."""

    def __init__(
        self, world: World, cfg: ImuConfig, params: ErrorParams, rng: np.random.Generator
    ) -> None:
        self.world = world
        self.cfg = cfg
        self.params = params
        self.odr_error = params.odr_error
        self.mount_true = cfg.mount_matrix @ params.misalignment
        self.lever_arm = np.asarray(cfg.lever_arm_m, dtype=float)
        self.rotor = cfg.role == "rotor"
        self._noise_rng = np.random.default_rng(rng.integers(2**63))
        bias_rng = np.random.default_rng(rng.integers(2**63))
        # drawn last, so a world without flicker draws what it drew before flicker existed
        flicker_rng = np.random.default_rng(rng.integers(2**63))
        t0 = world.t_start_s - world.elapsed_s
        self._bias = BiasProcess(params, bias_rng, t0_s=t0)
        #: the flicker bank: (its bias part, its noise part), or None
        self._flicker = (
            flicker_process(params, flicker_rng, t0)
            if params.accel_flicker > 0 or params.gyro_flicker > 0
            else None
        )
        self.keep_truth = True
        self._frame: tuple[float | None, np.ndarray] = (None, np.eye(3))  # the stator's at rest
        self._truth: list[ImuTruth] = []

    # -- truth ----------------------------------------------------------------------
    def temperature(self, t: np.ndarray) -> np.ndarray:
        p = self.params
        since_on = t - self.world.t_start_s + self.world.elapsed_s + p.powered_before_s
        return p.ambient_c + p.warmup_delta_c * (1 - np.exp(-since_on / p.warmup_tau_s))

    def biases(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accel bias, gyro bias, temperature) at times t: the truth of the biases."""
        p = self.params
        temp = self.temperature(t)
        dtemp = (temp - p.reference_c)[:, None]
        wander = self._bias.at(t)
        if self._flicker is not None:
            wander = wander + self._flicker[0].at(t)
        ab = p.accel_turn_on + wander[:, :3] + dtemp * p.accel_tempco
        gb = p.gyro_turn_on + wander[:, 3:] + dtemp * p.gyro_tempco
        return ab, gb, temp

    def kinematics(
        self, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """True specific force and rate in sensor axes, plate angle and rate, tilt."""
        if self.world.tilt is not None:
            return self._kinematics_two_axis(t)
        f_b, w_b = self.world.base.state(t)
        m = self.mount_true
        if not self.rotor:
            zeros = np.zeros(t.shape[0])
            return f_b @ m, w_b @ m, zeros, zeros, zeros
        zr = self.world.zero_rotation
        if zr is not None:  # the plate is at the encoder's angle plus the zero's from x_B
            f_b, w_b = f_b @ zr, w_b @ zr
        plate = self.world.plate.state(t)
        c, s = np.cos(plate.angle), np.sin(plate.angle)
        rate, acc = plate.rate, plate.accel
        r = self.lever_arm
        n = t.shape[0]
        # f in T: Rz(theta)^T f_B plus the lever arm's acceleration in T,
        # theta'' z x r + theta'^2 z x (z x r)
        f_t = np.empty((n, 3))
        f_t[:, 0] = c * f_b[:, 0] + s * f_b[:, 1] - acc * r[1] - rate * rate * r[0]
        f_t[:, 1] = -s * f_b[:, 0] + c * f_b[:, 1] + acc * r[0] - rate * rate * r[1]
        f_t[:, 2] = f_b[:, 2]
        w_t = np.empty((n, 3))
        w_t[:, 0] = c * w_b[:, 0] + s * w_b[:, 1]
        w_t[:, 1] = -s * w_b[:, 0] + c * w_b[:, 1]
        w_t[:, 2] = w_b[:, 2] + rate
        return f_t @ m, w_t @ m, plate.angle, rate, np.zeros(n)

    def _kinematics_two_axis(self, t: np.ndarray, fast: bool = True):
        """Tilt, then spin. ``fast``: while the tilt holds still over the whole block
        (most of a session) its rotation is one constant matrix, and the rotor's
        formulas are the one-axis ones in the tilted frame (the same numbers to
        round-off: ``fast=False`` takes the general path, for the tests)."""
        world = self.world
        r = self.lever_arm
        m = self.mount_true
        n = t.shape[0]
        phi_rest = world.tilt_at_rest(t) if fast else None
        if phi_rest is not None:
            f_b, w_b = world.base.state(t)  # nominal B: the base rotation is in the matrix
            tilt = np.full(n, phi_rest)
            if not self.rotor:
                if self._frame[0] != phi_rest:
                    self._frame = (phi_rest, world.frame_matrix(phi_rest, plate=False) @ m)
                k = self._frame[1]
                zeros = np.zeros(n)
                return f_b @ k, w_b @ k, zeros, zeros, tilt
            k = world.frame_matrix(phi_rest, plate=True)
            fp, wp = f_b @ k, w_b @ k  # in the plate's frame before the spin
            theta, rate, acc = world.spin_load(t)
            c, s = np.cos(theta), np.sin(theta)
            f = np.empty((n, 3))
            f[:, 0] = c * fp[:, 0] + s * fp[:, 1] - acc * r[1] - rate * rate * r[0]
            f[:, 1] = -s * fp[:, 0] + c * fp[:, 1] + acc * r[0] - rate * rate * r[1]
            f[:, 2] = fp[:, 2]
            w = np.empty((n, 3))
            w[:, 0] = c * wp[:, 0] + s * wp[:, 1]
            w[:, 1] = -s * wp[:, 0] + c * wp[:, 1]
            w[:, 2] = wp[:, 2] + rate
            return f @ m, w @ m, theta, rate, tilt
        f_b, w_b = world.base_state(t)
        phi, phi_d, phi_dd = world.tilt_load(t)
        cp, sp = np.cos(phi), np.sin(phi)
        # Ry(phi)^T v = (c x - s z, y, s x + c z): into the tilt frame F
        fx = cp * f_b[:, 0] - sp * f_b[:, 2]
        fy = f_b[:, 1]
        fz = sp * f_b[:, 0] + cp * f_b[:, 2]
        wx = cp * w_b[:, 0] - sp * w_b[:, 2]
        wy = w_b[:, 1]
        wz = sp * w_b[:, 0] + cp * w_b[:, 2]
        f = np.empty((n, 3))
        w = np.empty((n, 3))
        if not self.rotor:
            # the tilt frame turns about y at phi': y x r = (r_z, 0, -r_x),
            # y x (y x r) = (-r_x, 0, -r_z)
            p2 = phi_d * phi_d
            f[:, 0] = fx + phi_dd * r[2] - p2 * r[0]
            f[:, 1] = fy
            f[:, 2] = fz - phi_dd * r[0] - p2 * r[2]
            w[:, 0], w[:, 1], w[:, 2] = wx, wy + phi_d, wz
            zeros = np.zeros(n)
            return f @ m, w @ m, zeros, zeros, phi
        theta, th_d, th_dd = world.spin_load(t)
        beta = world.bench.non_perpendicularity
        if beta:  # Rx(beta)^T v = (x, cb y + sb z, -sb y + cb z)
            cb, sb = math.cos(beta), math.sin(beta)
            fy, fz = cb * fy + sb * fz, -sb * fy + cb * fz
            wy, wz = cb * wy + sb * wz, -sb * wy + cb * wz
        c, s = np.cos(theta), np.sin(theta)
        om = plate_rate(phi_d, theta, th_d, beta)
        al = plate_accel(phi_d, phi_dd, theta, th_d, th_dd, beta)
        # alpha x r + omega x (omega x r) = alpha x r + omega (omega . r) - |omega|^2 r
        od = om @ r
        o2 = np.einsum("ij,ij->i", om, om)
        f[:, 0] = c * fx + s * fy + al[:, 1] * r[2] - al[:, 2] * r[1] + om[:, 0] * od - o2 * r[0]
        f[:, 1] = -s * fx + c * fy + al[:, 2] * r[0] - al[:, 0] * r[2] + om[:, 1] * od - o2 * r[1]
        f[:, 2] = fz + al[:, 0] * r[1] - al[:, 1] * r[0] + om[:, 2] * od - o2 * r[2]
        w[:, 0] = c * wx + s * wy + om[:, 0]
        w[:, 1] = -s * wx + c * wy + om[:, 1]
        w[:, 2] = wz + om[:, 2]
        return f @ m, w @ m, theta, th_d, phi

    def truth(self, t_s: np.ndarray) -> ImuTruth:
        """Truth at times t (does not consume noise; biases must not go backwards)."""
        t = np.asarray(t_s, dtype=float)
        f, w, ang, rate, tilt = self.kinematics(t)
        ab, gb, temp = self.biases(t)
        return ImuTruth(t, f, w, ab, gb, temp, ang, rate, tilt)

    # -- the ImuSource interface --------------------------------------------------------
    def read(self, t_s: np.ndarray) -> ImuReading:
        tr = self.truth(t_s)
        p = self.params
        n = tr.t_s.shape[0]
        noise = self._noise_rng.standard_normal((n, 6))
        accel = (
            tr.specific_force @ p.accel_scale.T + tr.accel_bias + p.accel_noise_sigma * noise[:, :3]
        )
        gyro = tr.rate @ p.gyro_scale.T + tr.gyro_bias + p.gyro_noise_sigma * noise[:, 3:]
        if self._flicker is not None and n:  # flicker too fast to be bias: noise
            fast = self._flicker[1].at(tr.t_s)
            accel = accel + fast[:, :3]
            gyro = gyro + fast[:, 3:]
        if self.keep_truth and n:
            self._truth.append(tr)
        return ImuReading(t_s=tr.t_s, accel=accel, gyro=gyro, temperature=tr.temperature)

    def pop_truth(self) -> ImuTruth | None:
        """Truth of every sample read since the last call, or None."""
        if not self._truth:
            return None
        parts, self._truth = self._truth, []
        return parts[0] if len(parts) == 1 else ImuTruth.concat(parts)


class World:
    """A whole simulated bench, seeded and deterministic."""

    def __init__(
        self, config: BenchConfig, clock: Clock | None = None, *, elapsed_s: float = 0.0
    ) -> None:
        """``elapsed_s``: sensor time since an earlier session of the same seed began
        (that session's length plus the pause): the biases go on along the same path
        and the chips stay warm, as real sensors do between sessions."""
        if not math.isfinite(elapsed_s) or elapsed_s < 0:
            raise ValueError(f"elapsed_s must be a finite time >= 0, not {elapsed_s!r}")
        self.config = config
        self.clock = clock if clock is not None else VirtualClock()
        self.elapsed_s = float(elapsed_s)
        self.t_start_s = self.clock.now_ns() * 1e-9  # world time zero: the session's start
        seq = np.random.SeedSequence(config.simulation.seed)
        base_seed, bench_seed, *imu_seeds, plate_seed = seq.spawn(3 + len(config.imus))
        b = config.base
        self.base = BaseMotion(
            latitude_deg=config.site.latitude_deg,
            height_m=config.site.height_m,
            gravity=config.site.gravity_mps2,
            axis=b.axis,
            heading_deg=b.heading_deg,
            tilt_deg=b.tilt_deg,
            motion=b.motion,
            vibration_rms=b.vibration_rms_mps2,
            tilt_amplitude_deg=b.tilt_amplitude_deg,
            tilt_period_s=b.tilt_period_s,
            rng=np.random.default_rng(base_seed),
            trajectory=b.trajectory,
            t0_s=self.t_start_s,
        )
        level = config.simulation.error_model
        ripple = 0.005 if level == "realistic" else 0.0
        if config.tilt is not None:
            self.bench: BenchErrors | None = BenchErrors.draw(
                np.random.default_rng(bench_seed), level == "realistic"
            )
        else:
            self.bench = None  # a one-axis bench has none of its own errors
        spin_start = self.bench.spin_start if self.bench is not None else 0.0
        self.plate: PlatePlant | SegmentPlate = PlatePlant(
            angle0=spin_start, ripple_fraction=ripple, t0_s=self.t_start_s
        )
        #: the plate turns by itself (a spring, a hand) while its servo holds torque off
        self.passive_plate = config.simulation.plate != "driven"
        if self.passive_plate:
            self.plate = passive_plate(
                config.simulation.plate, np.random.default_rng(plate_seed), self.t_start_s
            )
        #: the tilt servo's plant on a two-axis bench (its angle: the servo's own angle,
        #: starting at the level position)
        self.tilt = (
            PlatePlant(angle0=config.tilt.level, ripple_fraction=ripple, t0_s=self.t_start_s)
            if config.tilt is not None
            else None
        )
        #: a horizontal axis: the encoder zero's true angle from x_B (up) about z_B, rad
        #: (``[simulation] encoder_zero_deg``, else the bench file's ``[base]`` value)
        self.encoder_zero = math.radians(
            config.simulation.encoder_zero_deg
            if config.simulation.encoder_zero_deg is not None
            else config.base.encoder_zero_deg
        )
        #: ``Rz(encoder_zero)``: rows ``v`` in B, ``v @ zr`` is ``Rz^T v``; None if 0
        self.zero_rotation = (
            None
            if self.encoder_zero == 0.0 or config.tilt is not None
            else rot_z(self.encoder_zero)
        )
        self._base_rot: np.ndarray | None = None
        self._frames: dict[tuple[float, bool], np.ndarray] = {}
        self._rest: tuple[object, int, float] = (None, -1, 0.0)  # tilt_at_rest's last answer
        if self.bench is not None:
            rot = self.bench.base_rotation
            self._base_rot = None if np.array_equal(rot, np.eye(3)) else rot
            self.spin_backlash = Backlash(self.plate, self.bench.spin_play, self.bench.spin_offset0)
            self.tilt_backlash = Backlash(self.tilt, self.bench.tilt_play, self.bench.tilt_offset0)
        self.imus: dict[str, SimulatedImu] = {}
        for cfg, s in zip(config.imus, imu_seeds, strict=True):
            rng = np.random.default_rng(s)
            params = draw_errors(
                CHIP_SPECS[cfg.chip],
                cfg.odr_hz,
                level,
                config.simulation.overrides.get(cfg.name, {}),
                rng,
                bias_drift=config.simulation.bias_drift,
                drift_scale=config.simulation.drift_scale,
                # the fake MPU-6050 reads its sensing element at its internal rates and
                # low-pass filters it (its DLPF): the white noise is drawn for those
                noise_rates_hz=internal_rates_hz(cfg.odr_hz) if cfg.chip == "MPU-6050" else None,
            )
            self.imus[cfg.name] = SimulatedImu(self, cfg, params, rng)

    @property
    def gravity(self) -> float:
        return self.base.gravity

    def imu(self, name_or_role: str) -> SimulatedImu:
        if name_or_role in self.imus:
            return self.imus[name_or_role]
        for imu in self.imus.values():
            if imu.cfg.role == name_or_role:
                return imu
        raise KeyError(name_or_role)

    def now_s(self) -> float:
        return self.clock.now_ns() * 1e-9

    # -- the truth of a two-axis bench's motion -------------------------------------
    def base_state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f_B, w_B) in the *true* base frame (the nominal one on a one-axis bench)."""
        f, w = self.base.state(t)
        if self._base_rot is not None:  # v_B = C_B0B^T v_B0, rows: v @ C_B0B
            f, w = f @ self._base_rot, w @ self._base_rot
        return f, w

    def spin_load(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plate's true angle, rate and acceleration (rad, /s, /s^2) at times t:
        the spin servo's load, behind its horn's play on a two-axis bench."""
        s = self.plate.state(t)
        if self.tilt is None:
            return s.angle, s.rate, s.accel
        return self.spin_backlash.load(s.t_s, s.angle, s.rate, s.accel)

    def tilt_at_rest(self, t: np.ndarray) -> float | None:
        """The true tilt ``phi`` if the tilt servo holds still over all of ``t`` (one
        resting segment of its plant covers them), else None."""
        tilt = self.tilt
        assert tilt is not None
        if t.size == 0:
            return None
        t0, t1 = float(t.min()), float(t.max())
        k = tilt.still_segment(t0, t1)
        if k is None:
            return None
        segs = tilt.segments()
        if self._rest[0] is segs and self._rest[1] == k:
            return self._rest[2]  # holding still, the load stays where it stopped
        # new: evaluate it (which also lets the servo's watchers catch up; a watchdog
        # stop of a plate at rest starts a new resting segment, so look again)
        st = tilt.state(t0)
        k = tilt.still_segment(t0, t1)
        if k is None:
            return None
        angle = self.tilt_backlash.load(st.t_s, st.angle, st.rate, st.accel)[0]
        self._rest = (tilt.segments(), k, float(angle[0]) - self.config.tilt.level)
        return self._rest[2]

    def frame_matrix(self, phi: float, plate: bool) -> np.ndarray:
        """For rows ``v`` in the nominal base frame, ``v @ K`` is the same vector in the
        tilt frame F (``plate=False``: ``K = C_B0B Ry(phi)``) or in the plate's frame
        before its spin (``plate=True``: ``K = C_B0B Ry(phi) Rx(beta)``)."""
        key = (phi, plate)
        k = self._frames.get(key)
        if k is None:
            assert self.bench is not None
            k = self.bench.base_rotation @ rot_y(phi)
            if plate:
                k = k @ rot_x(self.bench.non_perpendicularity)
            if len(self._frames) > 64:
                self._frames.clear()
            self._frames[key] = k
        return k

    def tilt_load(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The true tilt ``phi`` (the tilt servo's load angle minus its level angle),
        its rate and acceleration at times t; zeros on a one-axis bench."""
        if self.tilt is None:
            z = np.zeros(np.shape(t))
            return z, z, z
        s = self.tilt.state(t)
        angle, rate, accel = self.tilt_backlash.load(s.t_s, s.angle, s.rate, s.accel)
        return angle - self.config.tilt.level, rate, accel


def allan_truth(imu: SimulatedImu) -> dict[str, dict[str, object]]:
    """The Allan terms the world's configuration gives one IMU (SI, 3-lists per axis):
    ``accel`` / ``gyro`` -> ``white_noise_density`` (the IEEE coefficient N, the
    Allan deviation at 1 s: the sensing element's noise and the ADC's rounding at the
    configured range, ``LSB^2 / 12`` per sample, together; the datasheet's one-sided
    density is ``sqrt(2) N``, ``common.noise_model``),
    ``bias_instability`` (the flicker coefficient B; 0 without flicker),
    ``rate_random_walk``, and ``gauss_markov`` (``sigma``, ``correlation_s``: the
    Gauss-Markov wander, which no IEEE term describes; sigma 0 without it)."""
    p, cfg = imu.params, imu.cfg
    lsb = {"accel": cfg.accel_range_g * G0 / 32768.0, "gyro": cfg.gyro_range_dps * DEG / 32768}
    out: dict[str, dict[str, object]] = {}
    for k in ("accel", "gyro"):
        sigma = getattr(p, f"{k}_noise_sigma")  # per sample
        per_sample = math.sqrt(sigma**2 + lsb[k] ** 2 / 12.0)
        nd = per_sample / math.sqrt(cfg.odr_hz * (1 + p.odr_error))
        out[k] = {
            "white_noise_density": [nd] * 3,
            "bias_instability": [getattr(p, f"{k}_flicker")] * 3,
            "rate_random_walk": [getattr(p, f"{k}_rw")] * 3,
            "gauss_markov": {"sigma": getattr(p, f"{k}_gm_sigma"), "correlation_s": p.corr_s},
        }
    return out


def describe_truth_constants(world: World) -> dict[str, object]:
    """The fixed part of the truth (for a simulated recording's metadata).

    On a two-axis bench ``earth_rate_b`` is in the true base frame and a ``bench`` entry
    holds the bench's own errors (SI): ``base_rotation`` (``C_B0B``, the true base
    axes in the nominal frame), ``tilt_axis_tilt_rad`` and ``tilt_zero_rad`` (its two
    angles: about x, the tilt axis's elevation; about y, the level reading's error),
    ``specific_force_b`` (the still base's specific force in the true B),
    ``non_perpendicularity_rad`` (``beta``), and per servo ``*_play_rad`` (the full
    play), ``*_lag_rad`` (half of it: how far the load lags its horn while driven)
    and ``*_offset0_rad`` (where the load started inside the play, load minus horn).
    """
    w0 = world.base.w0 if world.bench is None else world.bench.base_rotation.T @ world.base.w0
    out: dict[str, object] = {
        "gravity_mps2": world.gravity,
        "earth_rate_b": w0.tolist(),
        # the session clock's time (s) of the world's zero: where a cart's trajectory starts
        "base_t0_s": world.base.t0_s,
    }
    if world.bench is None:  # one axis: the encoder zero's angle from x_B about z_B
        out["encoder_zero_rad"] = world.encoder_zero
    if world.bench is not None:
        b = world.bench
        rot = b.base_rotation
        out["bench"] = {
            "base_rotation": rot.tolist(),
            "tilt_axis_tilt_rad": b.tilt_axis_tilt,
            "tilt_zero_rad": b.tilt_zero,
            "specific_force_b": (rot.T @ world.base.f0).tolist(),
            "non_perpendicularity_rad": b.non_perpendicularity,
            "spin_play_rad": b.spin_play,
            "spin_lag_rad": 0.5 * b.spin_play,
            "spin_offset0_rad": b.spin_offset0,
            "spin_start_rad": b.spin_start,
            "tilt_play_rad": b.tilt_play,
            "tilt_lag_rad": 0.5 * b.tilt_play,
            "tilt_offset0_rad": b.tilt_offset0,
            "tilt_level_rad": world.config.tilt.level,
            "encoder_counts_per_turn": 4096,
        }
    for name, imu in world.imus.items():
        p = imu.params
        out[name] = {
            "mount_true": imu.mount_true.tolist(),
            "accel_scale": p.accel_scale.tolist(),
            "gyro_scale": p.gyro_scale.tolist(),
            "odr_error": p.odr_error,
            "accel_turn_on": p.accel_turn_on.tolist(),
            "gyro_turn_on": p.gyro_turn_on.tolist(),
            "allan": allan_truth(imu),
        }
    return out
