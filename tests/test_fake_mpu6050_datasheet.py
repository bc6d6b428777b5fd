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
    # the gyro is new every sample (after the first few: the DLPF's delay line starts
    # full of its first input)
    assert np.all(_runs(gyro[4:]) == 1)


def test_at_1_khz_every_sample_is_new():
    accel, gyro = _read(smplrt_div=0, dlpf_cfg=1, ms=40.0)  # 1 kHz
    assert np.all(_runs(accel[4:]) == 1) and np.all(_runs(gyro[4:]) == 1)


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


# -- the DLPF (RM-MPU-6000A, CONFIG: bandwidth and delay per DLPF_CFG) --------------------
class Noise:
    """White noise of one sigma on every axis, around zero."""

    odr_error = 0.0

    def __init__(self, sigma: float, seed: int = 3) -> None:
        self.sigma = sigma
        self.rng = np.random.default_rng(seed)

    def read(self, t_s: np.ndarray) -> ImuReading:
        t = np.asarray(t_s, dtype=float)
        return ImuReading(
            t_s=t,
            accel=self.sigma * self.rng.standard_normal((t.size, 3)),
            gyro=self.sigma * self.rng.standard_normal((t.size, 3)),
            temperature=np.full(t.size, 25.0),
        )


def _noise_through_the_driver(source, dlpf_hz: int, seconds: float):
    from drivers.imu import open_imu
    from drivers.imu.mpu6050 import Mpu6050Settings

    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    bus.attach(0x68, FakeMpu6050(source, clock))
    settings = Mpu6050Settings(odr_hz=1000, dlpf_hz=dlpf_hz, accel_range_g=16, gyro_range_dps=2000)
    imu = open_imu("MPU-6050", bus, 0x68, settings, clock=clock)
    imu.read_block()
    blocks = []
    for _ in range(int(seconds / 0.05)):
        clock.advance_ns(50_000_000)
        blocks.append(imu.read_block())
    assert not any(b.overflow for b in blocks)
    return np.concatenate([b.accel for b in blocks]), np.concatenate([b.gyro for b in blocks])


def test_the_dlpf_setting_shapes_the_noise():
    sigma = 2.0  # m/s^2 and rad/s: far above the ADC's step at these ranges
    spread = {}
    for hz in (184, 44, 5):
        accel, gyro = _noise_through_the_driver(Noise(sigma), hz, 20.0)
        spread[hz] = (accel[500:].std(axis=0), gyro[500:].std(axis=0))
    # a first-order low-pass of the table's bandwidth (plus its delay) at 1 kHz passes
    # sqrt(sum h^2) of white noise: 0.59 at 184 Hz, 0.35 at 44 Hz, 0.125 at 5 Hz
    for hz, gain in ((184, 0.59), (44, 0.35), (5, 0.125)):
        for s in spread[hz]:
            # (5 Hz: correlated over ~60 samples, so ~300 independent in 20 s: +-12 %)
            assert np.all(np.abs(s / (gain * sigma) - 1) < 0.12), (hz, s / sigma)
    # the 5 Hz filter cuts the noise about 8x against none, 4.7x against 184 Hz
    assert np.all(spread[184][0] / spread[5][0] > 4.0)


@pytest.mark.parametrize(
    ("cfg", "accel_ms", "gyro_ms"),
    [(1, 2.0, 1.9), (2, 3.0, 2.8), (3, 4.9, 4.8), (4, 8.5, 8.3), (6, 31.33, 31.33)],
)
def test_the_dlpf_delays_the_signal_by_the_register_map_s_delay(cfg, accel_ms, gyro_ms):
    """A ramp comes out of a low-pass plus delay late by exactly its DC group delay: the
    table's (at DLPF_CFG 6 the first-order section's own 31.3 ms, longer than the
    table's 19 ms: the fake's known difference, documented beside it). Read at register
    level from the data registers (the latest sample) at known sample instants."""
    accel_slope, gyro_slope = 100.0, 20.0  # m/s^2 and rad/s per second
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    fake = FakeMpu6050(_Ramp2(accel_slope, gyro_slope), clock)
    bus.attach(0x68, fake)
    for reg, value in (
        (0x6B, 0x01),  # PWR_MGMT_1: awake
        (0x1B, 0x18),  # GYRO_CONFIG: +-2000 dps
        (0x1C, 0x18),  # ACCEL_CONFIG: +-16 g
        (0x19, 0x00),  # SMPLRT_DIV: 1 kHz
        (0x1A, cfg),  # CONFIG: DLPF_CFG
    ):
        bus.write_byte_data(0x68, reg, value)
    t0, period = fake._timer.t0_ns, fake._timer.period_ns  # (the fake's sample clock)
    lags = []
    for k in range(1400, 1480, 2):  # 1.4 s on: long settled
        clock.advance_ns(max(0, int(t0 + (k + 0.3) * period) - clock.now_ns()))
        b = bytes(bus.read_i2c_block_data(0x68, 0x3B, 14))
        w = np.frombuffer(b, dtype=">i2").astype(float)
        t_k = (t0 + k * period) * 1e-9
        accel = w[0:3] * 9.80665 / 2048.0
        gyro = w[4:7] * (np.pi / 180.0) / 16.4
        lags.append(np.r_[t_k - accel / accel_slope, t_k - gyro / gyro_slope])
    lag_ms = np.mean(lags, axis=0) * 1e3
    assert np.all(np.abs(lag_ms[:3] - accel_ms) < 0.05), lag_ms
    assert np.all(np.abs(lag_ms[3:] - gyro_ms) < 0.05), lag_ms


class _Ramp2:
    odr_error = 0.0

    def __init__(self, accel_slope: float, gyro_slope: float) -> None:
        self.a, self.g = accel_slope, gyro_slope

    def read(self, t_s: np.ndarray) -> ImuReading:
        t = np.asarray(t_s, dtype=float)[:, None]
        return ImuReading(
            t_s=t[:, 0],
            accel=np.repeat(self.a * t, 3, axis=1),
            gyro=np.repeat(self.g * t, 3, axis=1),
            temperature=np.full(t.shape[0], 25.0),
        )


@pytest.mark.slow
def test_sessions_on_mpu_6050s_stay_within_their_sigma_with_the_dlpf(tmp_path):
    """The estimator on the more faithful fake (its DLPF delays the samples 2.0/1.9 ms,
    which the encoder time offset absorbs): bias NEES over seeds, through the drivers,
    the timebase and the recorder, inside the chi-square band."""
    from bench.run import plan_session, run_session
    from common.config import DEFAULT_BENCH_TOML, load_config

    f = tmp_path / "mpu.toml"
    f.write_text(DEFAULT_BENCH_TOML.replace('chip = "ICM-42688-P"', 'chip = "MPU-6050"'))
    cfg = load_config(f)
    assert {i.chip for i in cfg.imus} == {"MPU-6050"}
    total = {"gyro": 0.0, "accel": 0.0}
    for seed in range(30, 34):
        plan = plan_session(
            cfg,
            profile=None,
            duration_s=20.0,
            out=tmp_path / f"s{seed}.mcap",
            seed=seed,
            sim=True,
            realtime=False,
            force=False,
        )
        result, est = run_session(plan)
        assert result.ok, result.stop_reason
        s = est.sensors["rotor"]
        for kind, b, cov in (
            ("gyro", s.gyro_bias, s.gyro_cov),
            ("accel", s.accel_bias, s.accel_cov),
        ):
            e = b - est.truth["rotor"][f"{kind}_bias"]
            total[kind] += float(e @ np.linalg.solve(cov, e))
    # chi-square(12): two-sided 99 % is 3.07 .. 28.3
    for kind, nees in total.items():
        assert 3.07 < nees < 28.3, (kind, nees)
