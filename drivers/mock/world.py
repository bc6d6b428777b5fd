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
  with ``a_lever = Rz(th) (th'' z x r + th'^2 z x (z x r))``

then errors: ``(I + S) (true) + bias(t) + noise``, with ``M`` the *true* mount
(nominal turned by the drawn misalignment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.clock import Clock, VirtualClock
from common.config import BenchConfig, ImuConfig
from common.plate import PlatePlant
from common.specs import CHIP_SPECS
from drivers.mock.base_motion import BaseMotion
from drivers.mock.imu_source import ImuReading
from drivers.mock.sensor_errors import BiasProcess, ErrorParams, draw_errors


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

    @staticmethod
    def concat(parts: list[ImuTruth]) -> ImuTruth:
        return ImuTruth(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in ImuTruth.__dataclass_fields__)
        )


def _cross_z(v: np.ndarray) -> np.ndarray:
    """z x v for rows v."""
    out = np.empty_like(v)
    out[..., 0] = -v[..., 1]
    out[..., 1] = v[..., 0]
    out[..., 2] = 0.0
    return out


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
        self._bias = BiasProcess(
            params,
            np.random.default_rng(rng.integers(2**63)),
            t0_s=world.t_start_s - world.elapsed_s,
        )
        self.keep_truth = True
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
        ab = p.accel_turn_on + wander[:, :3] + dtemp * p.accel_tempco
        gb = p.gyro_turn_on + wander[:, 3:] + dtemp * p.gyro_tempco
        return ab, gb, temp

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """True specific force and rate in sensor axes, plate angle and rate."""
        f_b, w_b = self.world.base.state(t)
        m = self.mount_true
        if not self.rotor:
            zeros = np.zeros(t.shape[0])
            return f_b @ m, w_b @ m, zeros, zeros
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
        return f_t @ m, w_t @ m, plate.angle, rate

    def truth(self, t_s: np.ndarray) -> ImuTruth:
        """Truth at times t (does not consume noise; biases must not go backwards)."""
        t = np.asarray(t_s, dtype=float)
        f, w, ang, rate = self.kinematics(t)
        ab, gb, temp = self.biases(t)
        return ImuTruth(t, f, w, ab, gb, temp, ang, rate)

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
        base_seed, plate_seed, *imu_seeds = seq.spawn(2 + len(config.imus))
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
        )
        level = config.simulation.error_model
        ripple = 0.005 if level == "realistic" else 0.0
        self.plate = PlatePlant(ripple_fraction=ripple, t0_s=self.t_start_s)
        #: the tilt servo's plant on a two-axis bench (its angle: the servo's own angle,
        #: starting at the level position)
        self.tilt = (
            PlatePlant(angle0=config.tilt.level, ripple_fraction=ripple, t0_s=self.t_start_s)
            if config.tilt is not None
            else None
        )
        self.imus: dict[str, SimulatedImu] = {}
        for cfg, s in zip(config.imus, imu_seeds, strict=True):
            rng = np.random.default_rng(s)
            params = draw_errors(
                CHIP_SPECS[cfg.chip],
                cfg.odr_hz,
                level,
                config.simulation.overrides.get(cfg.name, {}),
                rng,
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


def describe_truth_constants(world: World) -> dict[str, object]:
    """The fixed part of the truth (for a simulated recording's metadata)."""
    out: dict[str, object] = {"gravity_mps2": world.gravity, "earth_rate_b": world.base.w0.tolist()}
    for name, imu in world.imus.items():
        p = imu.params
        out[name] = {
            "mount_true": imu.mount_true.tolist(),
            "accel_scale": p.accel_scale.tolist(),
            "gyro_scale": p.gyro_scale.tolist(),
            "odr_error": p.odr_error,
            "accel_turn_on": p.accel_turn_on.tolist(),
            "gyro_turn_on": p.gyro_turn_on.tolist(),
        }
    return out
