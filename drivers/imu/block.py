"""A block of IMU samples drained from a chip's FIFO, in SI units."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: standard gravity: the "g" of the datasheets' LSB/g sensitivities (m/s^2)
STANDARD_GRAVITY = 9.80665
DEG = np.pi / 180.0


@dataclass(frozen=True, eq=False)
class ImuBlock:
    """The samples that were waiting in the FIFO at one drain, oldest first.

    ``accel`` (n,3) m/s^2 and ``gyro`` (n,3) rad/s are in the sensor's own axes;
    ``temperature`` (n,) degC. ``raw_accel``/``raw_gyro`` are the chip's int16 counts
    and ``accel_lsb``/``gyro_lsb`` the SI value of one count, so
    ``accel == raw_accel * accel_lsb``. A count of -32768 from an ICM-42688-P FIFO
    means "no valid sample" (sensor still starting); its SI value is NaN.

    ``chip_timestamp`` (ICM-42688-P only) is the packet's 16-bit ODR timestamp in
    the chip's own microseconds (it wraps every 65.536 ms and runs on the chip's
    oscillator, so it does not reveal the ODR error); None for chips without one.

    ``overflow``: the FIFO filled before this drain, so samples were lost after the
    last one here (ICM-42688-P in stop-on-full mode keeps the oldest and drops the
    newest) or the whole FIFO had to be discarded (MPU-6050: its FIFO overwrites
    bytes, so after an overflow nothing in it is sample-aligned; the block is empty).
    ``fifo_reset``: the driver reset the FIFO after this drain (always after an
    overflow, and after a read that returned malformed packets), so the next block
    does not continue this one in time.

    ``t_ns``: host clock (the driver's clock) at the middle of the bus transaction
    that read the FIFO count; the last sample here was taken at most one sample
    period before it. None if the clock has no ``now_ns``.
    """

    accel: np.ndarray
    gyro: np.ndarray
    temperature: np.ndarray
    raw_accel: np.ndarray
    raw_gyro: np.ndarray
    accel_lsb: float
    gyro_lsb: float
    chip_timestamp: np.ndarray | None
    overflow: bool
    fifo_reset: bool = False
    t_ns: int | None = None

    @property
    def n(self) -> int:
        """Number of samples in the block."""
        return int(self.raw_accel.shape[0])

    @classmethod
    def empty(
        cls,
        accel_lsb: float,
        gyro_lsb: float,
        *,
        with_timestamp: bool,
        overflow: bool = False,
        fifo_reset: bool = False,
        t_ns: int | None = None,
    ) -> ImuBlock:
        return cls(
            accel=np.empty((0, 3)),
            gyro=np.empty((0, 3)),
            temperature=np.empty(0),
            raw_accel=np.empty((0, 3), dtype=np.int16),
            raw_gyro=np.empty((0, 3), dtype=np.int16),
            accel_lsb=accel_lsb,
            gyro_lsb=gyro_lsb,
            chip_timestamp=np.empty(0, dtype=np.uint16) if with_timestamp else None,
            overflow=overflow,
            fifo_reset=fifo_reset,
            t_ns=t_ns,
        )
