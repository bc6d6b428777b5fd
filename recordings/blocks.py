"""The blocks a session streams: what the scheduler hands to every subscriber.

Live, the scheduler produces them; on replay, the reader rebuilds them from the
file; so the recorder, the estimator and any display consume one kind of thing.
Each block holds numpy arrays for many samples, never a Python object per sample.
All times are integer nanoseconds on the session's host clock (monotonic).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImuSamples:
    """A block of IMU samples from one sensor's FIFO, in the sensor's own axes."""

    name: str  # IMU name from the config
    t_ns: np.ndarray  # (n,) int64, reconstructed sample times
    raw_accel: np.ndarray  # (n, 3) int16 counts
    raw_gyro: np.ndarray  # (n, 3) int16 counts
    accel_lsb: float  # m/s^2 per count
    gyro_lsb: float  # rad/s per count
    temperature: np.ndarray  # (n,) float32 degC
    drain_t_ns: int  # host time of the FIFO drain
    overflow: bool  # the FIFO overflowed before this drain: samples were lost

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])

    def take(self, i: int, j: int) -> ImuSamples:
        """Samples i..j-1 as a block of their own."""
        return ImuSamples(
            name=self.name,
            t_ns=self.t_ns[i:j],
            raw_accel=self.raw_accel[i:j],
            raw_gyro=self.raw_gyro[i:j],
            accel_lsb=self.accel_lsb,
            gyro_lsb=self.gyro_lsb,
            temperature=self.temperature[i:j],
            drain_t_ns=self.drain_t_ns,
            overflow=self.overflow,
        )

    @property
    def accel(self) -> np.ndarray:
        """(n, 3) specific force, m/s^2."""
        return self.raw_accel * self.accel_lsb

    @property
    def gyro(self) -> np.ndarray:
        """(n, 3) angular rate, rad/s."""
        return self.raw_gyro * self.gyro_lsb


@dataclass(frozen=True)
class TurntableSamples:
    """A block of turntable state reads, each stamped with its bus transaction."""

    t_ns: np.ndarray  # (n,) int64, midpoint of the read transaction
    latency_ns: np.ndarray  # (n,) int32, transaction duration
    position: np.ndarray  # (n,) int32 encoder counts (multi-turn)
    angle: np.ndarray  # (n,) float64 unwrapped plate angle, rad
    velocity: np.ndarray  # (n,) float32 rad/s (servo's own estimate)
    current: np.ndarray  # (n,) float32 A
    voltage: np.ndarray  # (n,) float32 V
    temperature: np.ndarray  # (n,) float32 degC
    hardware_error: np.ndarray  # (n,) uint8 Hardware Error Status bits
    #: which servo: "spin" (the turntable, /turntable/state) or "tilt" (the second
    #: axis of a two-axis bench, /turntable/tilt/state); angle is that servo's angle
    axis: str = "spin"

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True)
class TruthSamples:
    """Simulation only: what really happened, at (a decimation of) sample instants."""

    name: str
    t_ns: np.ndarray  # (n,) int64
    specific_force: np.ndarray  # (n, 3) float64, sensor axes, m/s^2
    rate: np.ndarray  # (n, 3) float64, rad/s
    accel_bias: np.ndarray  # (n, 3) float64, m/s^2
    gyro_bias: np.ndarray  # (n, 3) float64, rad/s
    temperature: np.ndarray  # (n,) float32
    plate_angle: np.ndarray  # (n,) float64 rad
    #: (n,) float64 true tilt phi (tilt load angle minus level), rad; None on a
    #: one-axis bench (and in recordings that do not carry it)
    tilt_angle: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])


def concat_imu(blocks: list[ImuSamples]) -> ImuSamples:
    """One block from many of the same sensor (same scale)."""
    b0 = blocks[0]
    return ImuSamples(
        name=b0.name,
        t_ns=np.concatenate([b.t_ns for b in blocks]),
        raw_accel=np.concatenate([b.raw_accel for b in blocks]),
        raw_gyro=np.concatenate([b.raw_gyro for b in blocks]),
        accel_lsb=b0.accel_lsb,
        gyro_lsb=b0.gyro_lsb,
        temperature=np.concatenate([b.temperature for b in blocks]),
        drain_t_ns=blocks[-1].drain_t_ns,
        overflow=any(b.overflow for b in blocks),
    )
