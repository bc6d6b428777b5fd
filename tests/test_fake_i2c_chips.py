"""The chip emulations by themselves, driven with raw bus calls (no driver)."""

from __future__ import annotations

import errno

import numpy as np
import pytest
from smbus2 import i2c_msg

from common.clock import VirtualClock
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_i2c_chip import SampleTimer, quantise
from drivers.mock.fake_icm42688 import FakeIcm42688p
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import ImuReading, StaticSource

G0 = 9.80665
A = 0x68


class SpySource(StaticSource):
    """A StaticSource that records every call."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.calls: list[np.ndarray] = []

    def read(self, t_s: np.ndarray) -> ImuReading:
        self.calls.append(np.asarray(t_s, float).copy())
        return super().read(t_s)


def icm(source=None):
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    chip = FakeIcm42688p(source or StaticSource(), clock)
    bus.attach(A, chip)
    return bus, chip, clock


def mpu(source=None):
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    chip = FakeMpu6050(source or StaticSource(), clock)
    bus.attach(A, chip)
    return bus, chip, clock


def burst(bus: FakeSMBus, register: int, n: int) -> bytes:
    read = i2c_msg.read(A, n)
    bus.i2c_rdwr(i2c_msg.write(A, [register]), read)
    return bytes(read)


def test_quantise_rounds_to_nearest_and_clips() -> None:
    q = quantise(np.array([0.49, 0.51, -0.51, 1e9, -1e9]), 1.0, lo=-32767)
    assert q.tolist() == [0, 1, -1, 32767, -32767] and q.dtype == np.int16


def test_sample_timer_is_phase_continuous_however_it_is_polled() -> None:
    timer = SampleTimer()
    timer.start(1_000, 1000 * 1.013)
    rng = np.random.default_rng(3)
    now, ks = 1_000, []
    for _ in range(2000):
        now += int(rng.integers(0, 3_000_000))
        ks.append(timer.due(now))
    k = np.concatenate(ks)
    assert np.array_equal(k, np.arange(1, k.size + 1))
    assert k.size == int((now - 1_000) * 1.013e-6)
    assert timer.times_ns(k[-1:])[0] <= now < timer.times_ns(k[-1:] + 1)[0]


# ---- ICM-42688-P --------------------------------------------------------------------------
def icm_start(bus: FakeSMBus, fifo_mode: int = 0x80, intf0: int = 0x30) -> None:
    bus.write_byte_data(A, 0x4C, intf0)
    bus.write_byte_data(A, 0x5F, 0x07)  # FIFO_CONFIG1: accel + gyro + temp
    bus.write_byte_data(A, 0x16, fifo_mode)
    bus.write_byte_data(A, 0x4E, 0x0F)  # PWR_MGMT0: gyro + accel low noise


def test_icm_soft_reset_restores_registers_and_nacks_for_1_ms() -> None:
    bus, chip, clock = icm()
    bus.write_byte_data(A, 0x50, 0x46)
    bus.write_byte_data(A, 0x75, 0x00)  # WHO_AM_I is read-only
    assert bus.read_byte_data(A, 0x75) == 0x47 and bus.read_byte_data(A, 0x50) == 0x46
    bus.write_byte_data(A, 0x11, 0x01)
    with pytest.raises(OSError) as exc:
        bus.read_byte_data(A, 0x50)
    assert exc.value.errno == errno.EREMOTEIO
    clock.advance_ns(1_000_000)
    assert bus.read_byte_data(A, 0x50) == 0x06
    assert bus.read_byte_data(A, 0x2D) == 0x10  # RESET_DONE_INT, cleared by the read
    assert bus.read_byte_data(A, 0x2D) == 0x00


def test_icm_banks_are_separate_and_bank_select_is_everywhere() -> None:
    bus, chip, clock = icm()
    bus.write_byte_data(A, 0x76, 1)
    assert bus.read_byte_data(A, 0x0C) == 0x0D  # GYRO_CONFIG_STATIC3 reset
    bus.write_byte_data(A, 0x0C, 0x05)
    assert bus.read_byte_data(A, 0x76) == 1
    bus.write_byte_data(A, 0x76, 2)
    assert bus.read_byte_data(A, 0x03) == 0x30  # ACCEL_CONFIG_STATIC2 reset
    bus.write_byte_data(A, 0x76, 0)
    assert bus.read_byte_data(A, 0x0C) == 0x00 and bus.read_byte_data(A, 0x75) == 0x47


def test_icm_bypass_mode_fills_no_fifo_but_updates_data_registers() -> None:
    source = StaticSource(accel=(G0, -2 * G0, 0.5 * G0), gyro=(0, 0, 0), temperature=45.0)
    bus, chip, clock = icm(source)
    icm_start(bus, fifo_mode=0x00)  # packet 3 selected, but FIFO_MODE bypass
    clock.advance_ns(50_000_000)
    assert bus.read_i2c_block_data(A, 0x2E, 2) == [0, 0]
    data = bytes(bus.read_i2c_block_data(A, 0x1D, 8))  # TEMP_DATA1/0, ACCEL X/Y/Z
    assert int.from_bytes(data[0:2], "big", signed=True) == round(20 * 132.48)
    accel = np.frombuffer(data[2:], ">i2")
    assert accel.tolist() == [2048, -4096, 1024]  # reset range +-16 g: 2048 LSB/g


def test_icm_little_endian_and_record_counting() -> None:
    bus, chip, clock = icm(StaticSource(accel=(0, 0, G0)))
    icm_start(bus, intf0=0x40)  # FIFO_COUNT_REC, little-endian count and data
    clock.advance_ns(40_500_000)  # 40 ms of data after the 30 ms gyro start-up
    count = bus.read_i2c_block_data(A, 0x2E, 2)
    assert count == [40, 0]  # records, little-endian
    packets = np.frombuffer(burst(bus, 0x30, 16 * 40), "u1").reshape(40, 16)
    assert np.all(packets[:, 0] == 0x68)
    z = packets[:, 5].astype(np.int16) | (packets[:, 6].astype(np.int16) << 8)
    assert np.all(z[10:] == 2048)  # after the accel's 10 ms start-up


def test_icm_start_up_samples_are_marked_invalid() -> None:
    bus, chip, clock = icm(StaticSource(accel=(0, 0, G0)))
    icm_start(bus)
    clock.advance_ns(40_500_000)
    count = int.from_bytes(bytes(bus.read_i2c_block_data(A, 0x2E, 2)), "big")
    assert count == 40 * 16
    packets = np.frombuffer(burst(bus, 0x30, count), "u1").reshape(-1, 16)
    gyro_x = packets[:, 7:9].copy().view(">i2").ravel()
    accel_z = packets[:, 5:7].copy().view(">i2").ravel()
    assert np.all(gyro_x[:29] == -32768) and np.all(gyro_x[30:] == 0)  # 30 ms gyro start-up
    assert np.all(accel_z[:9] == -32768) and np.all(accel_z[10:] == 2048)  # 10 ms accel


def test_icm_stop_on_full_keeps_oldest_stream_keeps_newest() -> None:
    tmst, generated = {}, {}
    for mode in (0x80, 0x40):
        bus, chip, clock = icm()
        icm_start(bus, fifo_mode=mode)
        clock.advance_ns(300_000_000)
        assert bus.read_byte_data(A, 0x2D) & 0x02  # FIFO_FULL_INT
        assert int.from_bytes(bytes(bus.read_i2c_block_data(A, 0x2E, 2)), "big") == 2048
        packets = np.frombuffer(burst(bus, 0x30, 2048), "u1").reshape(128, 16)
        tmst[mode] = packets[:, 14:16].copy().view(">u2").ravel().astype(int)
        generated[mode] = chip.samples_generated
    assert generated[0x80] == generated[0x40] == 300
    for mode in tmst:
        assert np.all(np.diff(tmst[mode]) % 65536 == 1000)
    # stop-on-full holds samples 1..128, stream the newest 128: 173..300
    assert (tmst[0x40][0] - tmst[0x80][0]) % 65536 == (173 - 1) * 1000 % 65536


def test_icm_flush_and_empty_reads() -> None:
    bus, chip, clock = icm()
    icm_start(bus)
    clock.advance_ns(50_000_000)
    bus.read_byte_data(A, 0x2D)  # the chip catches up on every access
    assert chip.fifo_level_bytes == 50 * 16
    bus.write_byte_data(A, 0x4B, 0x02)
    assert chip.fifo_level_bytes == 0
    assert burst(bus, 0x30, 4) == b"\xff" * 4


def test_icm_source_is_asked_once_per_sync_with_increasing_times() -> None:
    source = SpySource()
    bus, chip, clock = icm(source)
    icm_start(bus)
    for _ in range(10):
        clock.advance_ns(7_000_000)
        bus.read_i2c_block_data(A, 0x2D, 3)
    t = np.concatenate(source.calls)
    assert np.all(np.diff(t) > 0) and all(c.size >= 1 for c in source.calls)
    assert len(source.calls) <= 10 + 4  # one vector per sync, not one call per sample


# ---- MPU-6050 --------------------------------------------------------------------------------
def test_mpu_asleep_until_woken_then_samples() -> None:
    bus, chip, clock = mpu(StaticSource(accel=(0, 0, G0), temperature=36.53 + 1.0))
    clock.advance_ns(50_000_000)
    assert chip.samples_generated == 0
    bus.write_byte_data(A, 0x6B, 0x01)
    clock.advance_ns(10_000_000)
    data = bytes(bus.read_i2c_block_data(A, 0x3B, 14))
    assert np.frombuffer(data, ">i2").tolist() == [0, 0, 16384, 340, 0, 0, 0]
    bus.write_byte_data(A, 0x6B, 0x80)  # DEVICE_RESET
    assert bus.read_byte_data(A, 0x6B) == 0x40


def test_mpu_record_layout_follows_fifo_en() -> None:
    bus, chip, clock = mpu(StaticSource(accel=(0, 0, G0), gyro=(0.1, 0, 0), temperature=37.53))
    bus.write_byte_data(A, 0x1A, 0x01)  # DLPF on: 1 kHz (reset value 0 means 8 kHz)
    bus.write_byte_data(A, 0x6B, 0x01)
    bus.write_byte_data(A, 0x23, 0xC8)  # TEMP + XG + ACCEL: 6 + 2 + 2 = 10 bytes
    bus.write_byte_data(A, 0x6A, 0x40)
    clock.advance_ns(3_000_000)
    assert bus.read_i2c_block_data(A, 0x72, 2) == [0, 30]
    rec = np.frombuffer(burst(bus, 0x74, 10), ">i2").tolist()
    assert rec == [0, 0, 16384, 340, round(0.1 / (np.pi / 180) * 131)]


def test_mpu_sample_rate_divider_and_dlpf_base_rate() -> None:
    for config, div, expected in ((0x01, 4, 200), (0x00, 7, 1000), (0x00, 0, 8000)):
        bus, chip, clock = mpu()
        bus.write_byte_data(A, 0x1A, config)
        bus.write_byte_data(A, 0x19, div)
        bus.write_byte_data(A, 0x6B, 0x01)
        start = chip.samples_generated
        clock.advance_ns(100_000_000)
        bus.read_byte_data(A, 0x3A)
        assert chip.samples_generated - start == pytest.approx(expected / 10, abs=1)
