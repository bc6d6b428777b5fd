"""The fake MPU-6050 against its register map, where an early version differed.

At an 8 kHz sample rate (DLPF_CFG 0: 260 Hz, SMPLRT_DIV 0) the gyro gives a new
value every sample but the accelerometer's output rate stays 1 kHz: each
accelerometer value repeats until the next millisecond's (RM-MPU-6000A, SMPLRT_DIV).
Read at register level over the fake bus (the driver itself stops at 1 kHz).
"""

from __future__ import annotations

import numpy as np

from common.clock import VirtualClock
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import ImuReading


class Ramp:
    """Accelerometer and gyro both change at every instant (a ramp in time)."""

    odr_error = 0.0

    def read(self, t_s: np.ndarray) -> ImuReading:
        t = np.asarray(t_s, dtype=float)
        ramp = (t % 1.0)[:, None] * np.array([100.0, 50.0, 20.0])  # m/s^2 per s (mod 1 s)
        return ImuReading(
            t_s=t,
            accel=ramp - 10.0,
            gyro=ramp * 0.5,
            temperature=np.full(t.size, 25.0),
        )


def _read(smplrt_div: int, dlpf_cfg: int, ms: float = 5.0):
    """Register-level, as the register map describes it (the driver stops at 1 kHz):
    wake, set the rate, FIFO on (accel + gyro), wait, read the FIFO."""
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    bus.attach(0x68, FakeMpu6050(Ramp(), clock))
    for reg, value in (
        (0x6B, 0x01),  # PWR_MGMT_1: awake, PLL with the X gyro
        (0x1A, dlpf_cfg),  # CONFIG
        (0x19, smplrt_div),  # SMPLRT_DIV
        (0x23, 0x78),  # FIFO_EN: accel, gyro x, y, z
        (0x6A, 0x40),  # USER_CTRL: FIFO on
    ):
        bus.write_byte_data(0x68, reg, value)
    clock.advance_ns(int(ms * 1e6))
    # stop collecting before reading: at 8 kHz the FIFO fills faster than 400 kHz I2C
    # drains it (it would overflow, and misalign, meanwhile, as the real chip's does)
    bus.write_byte_data(0x68, 0x6A, 0x00)
    hi, lo = bus.read_i2c_block_data(0x68, 0x72, 2)
    n = ((hi << 8) | lo) // 12 * 12
    data = bytearray()
    while len(data) < n:
        data += bytes(bus.read_i2c_block_data(0x68, 0x74, min(24, n - len(data))))
    words = np.frombuffer(bytes(data), dtype=">i2").reshape(-1, 6)
    return words[:, :3], words[:, 3:]


def _runs(a: np.ndarray) -> np.ndarray:
    """Lengths of the runs of equal consecutive rows."""
    change = np.r_[True, np.any(a[1:] != a[:-1], axis=1)]
    starts = np.flatnonzero(change)
    return np.diff(np.r_[starts, len(a)])


def test_at_8_khz_the_accelerometer_still_updates_at_1_khz():
    accel, gyro = _read(smplrt_div=0, dlpf_cfg=0)  # 8 kHz (the FIFO holds 10 ms of it)
    assert len(accel) >= 35
    runs = _runs(accel)[1:-1]  # (the first and last run may be cut by the reads)
    assert np.all(runs == 8), runs
    assert np.all(_runs(gyro) == 1)  # the gyro is new every sample


def test_at_1_khz_every_sample_is_new():
    accel, gyro = _read(smplrt_div=0, dlpf_cfg=1, ms=40.0)  # 1 kHz
    assert np.all(_runs(accel) == 1) and np.all(_runs(gyro) == 1)
