"""The fake MPU-6050 against its register map, where an early version differed.

At an 8 kHz sample rate (DLPF_CFG 0: 260 Hz, SMPLRT_DIV 0) the gyro gives a new
value every sample but the accelerometer's output rate stays 1 kHz: each
accelerometer value repeats until the next millisecond's (RM-MPU-6000A, SMPLRT_DIV).
Read at register level over the fake bus (the driver itself stops at 1 kHz).
"""

from __future__ import annotations

import numpy as np
import pytest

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


# -- the error model's bounds (PS-MPU-6000A rev 3.4, accelerometer table) ----------------
def test_the_zero_g_offsets_and_their_temperature_drift_are_drawn_per_axis():
    from common.specs import G0, MPU_6050
    from drivers.mock.sensor_errors import draw_errors

    rng = np.random.default_rng(7)
    drawn = [draw_errors(MPU_6050, 1000.0, "realistic", {}, rng) for _ in range(400)]
    mg = 1e-3 * G0
    on = np.abs([p.accel_turn_on for p in drawn]) / mg
    tc = np.abs([p.accel_tempco for p in drawn]) / mg
    # initial calibration tolerance: X, Y +-50 mg, Z +-80 mg (uniform within: the largest
    # of 400 draws comes within 1 % of the bound)
    assert on[:, :2].max() <= 50 and on[:, :2].max() > 49
    assert on[:, 2].max() <= 80 and on[:, 2].max() > 79
    # zero-g level change over 0..70 degC: X, Y +-35 mg, Z +-60 mg
    assert 70 * tc[:, :2].max() <= 35.0 + 1e-9 and 70 * tc[:, :2].max() > 34.5
    assert 70 * tc[:, 2].max() <= 60.0 + 1e-3 and 70 * tc[:, 2].max() > 59
    # an override of the figure sets all three axes; its Z key the Z axis alone
    p = draw_errors(MPU_6050, 1000.0, "realistic", {"accel_turn_on_mg": 1.0}, rng)
    assert np.abs(p.accel_turn_on).max() <= 1.0 * mg
    p = draw_errors(
        MPU_6050, 1000.0, "realistic", {"accel_turn_on_mg": 1.0, "accel_turn_on_z_mg": 0.0}, rng
    )
    assert p.accel_turn_on[2] == 0.0


def test_the_estimator_s_prior_follows_the_per_axis_bounds():
    from dataclasses import replace

    from common.config import load_config
    from common.specs import G0
    from estimator.filter import BiasEstimator

    cfg = load_config()
    cfg = replace(cfg, imus=tuple(replace(i, chip="MPU-6050") for i in cfg.imus))
    est = BiasEstimator(cfg)
    G = est.bias_selector("rotor", "accel")
    sig = np.sqrt(np.diag(G @ est.prior["accel"][1] @ G.T)) / (1e-3 * G0)
    # uniform within +-b: sigma b / sqrt(3), plus the bias wander's own small prior
    assert sig[0] == pytest.approx(50 / np.sqrt(3), rel=0.01)
    assert sig[2] == pytest.approx(80 / np.sqrt(3), rel=0.01)
