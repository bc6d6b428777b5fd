"""MPU-6050 driver: the bytes it exchanges, and its behaviour on the emulated chip."""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from common.clock import VirtualClock
from drivers.imu import ImuIdentityError, ImuNotFoundError
from drivers.imu.mpu6050 import Mpu6050, Mpu6050Settings
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_i2c_script import ScriptedSMBus
from drivers.mock.fake_icm42688 import FakeIcm42688p
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import StaticSource

G0 = 9.80665
DPS = math.pi / 180
A = 0x68

#: connect() with +-2 g, +-250 dps, 1 kHz, DLPF 184 Hz, byte for byte
CONNECT = [
    ("r", A, 0x75, [0x68]),  # WHO_AM_I
    ("w", A, 0x6B, [0x80]),  # PWR_MGMT_1: DEVICE_RESET, then 100 ms
    ("w", A, 0x6B, [0x01]),  # PWR_MGMT_1: awake, CLKSEL 1 (PLL, X gyro)
    ("w", A, 0x1A, [0x01]),  # CONFIG: DLPF_CFG 1 (accel 184 Hz, gyro 188 Hz, 1 kHz)
    ("w", A, 0x19, [0x00]),  # SMPLRT_DIV: 1 kHz / (1 + 0)
    ("w", A, 0x1B, [0x00]),  # GYRO_CONFIG: FS_SEL 0, +-250 dps (131 LSB/dps)
    ("w", A, 0x1C, [0x00]),  # ACCEL_CONFIG: AFS_SEL 0, +-2 g (16384 LSB/g)
    ("w", A, 0x38, [0x10]),  # INT_ENABLE: FIFO_OFLOW_EN
    ("w", A, 0x23, [0x78]),  # FIFO_EN: XG, YG, ZG, ACCEL
    ("w", A, 0x6A, [0x04]),  # USER_CTRL: FIFO_RESET with FIFO_EN 0
    ("w", A, 0x6A, [0x40]),  # USER_CTRL: FIFO_EN
    ("r", A, 0x3A, [0x00]),  # INT_STATUS (clears it)
]
SETTINGS = Mpu6050Settings(accel_range_g=2, gyro_range_dps=250)


def record(accel, gyro) -> bytes:
    return b"".join(int(v).to_bytes(2, "big", signed=True) for v in (*accel, *gyro))


def head(status: int, temp_raw: int) -> list[int]:
    """INT_STATUS, ACCEL_XOUT_H..ACCEL_ZOUT_L (unused), TEMP_OUT_H/L."""
    return [status, 0, 0, 0, 0, 0, 0, *temp_raw.to_bytes(2, "big", signed=True)]


def connected_scripted(extra, settings=SETTINGS) -> tuple[Mpu6050, ScriptedSMBus]:
    bus = ScriptedSMBus(CONNECT + list(extra))
    imu = Mpu6050(bus, A, settings, clock=VirtualClock())
    imu.connect()
    return imu, bus


def bench(source=None, settings=SETTINGS, address=A):
    clock = VirtualClock()
    bus = FakeSMBus(1, clock, record=True)
    chip = FakeMpu6050(source or StaticSource(), clock)
    bus.attach(address, chip)
    return Mpu6050(bus, address, settings, clock=clock), bus, chip, clock


# ---- bytes -----------------------------------------------------------------------------------
def test_connect_writes_exactly_the_register_map_sequence() -> None:
    clock = VirtualClock()
    with ScriptedSMBus(CONNECT) as bus:
        imu = Mpu6050(bus, A, SETTINGS, clock=clock).connect()
    assert clock.now_ns() >= 100_000_000 + 30_000_000  # reset wait + gyro start-up
    assert imu.accel_lsb == pytest.approx(G0 / 16384)
    assert imu.gyro_lsb == pytest.approx(DPS / 131)


def test_connect_on_the_emulated_chip_makes_the_same_transactions() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    got = [(op.kind[0], op.address, op.register, op.data) for op in bus.log]
    want = [(k, a, r, bytes(d)) for k, a, r, d in CONNECT]
    assert [g if g[0] == "w" else g[:3] for g in got] == [w if w[0] == "w" else w[:3] for w in want]


@pytest.mark.parametrize(
    ("settings", "config", "div", "gyro", "accel"),
    [
        (Mpu6050Settings(odr_hz=200, dlpf_hz=44), 0x03, 4, 0x00, 0x08),
        (Mpu6050Settings(odr_hz=1000, dlpf_hz=260), 0x00, 7, 0x00, 0x08),  # 8 kHz base
        (Mpu6050Settings(odr_hz=100, gyro_range_dps=2000, accel_range_g=16), 0x01, 9, 0x18, 0x18),
    ],
)
def test_settings_codes(settings, config, div, gyro, accel) -> None:
    script = list(CONNECT)
    script[3] = ("w", A, 0x1A, [config])
    script[4] = ("w", A, 0x19, [div])
    script[5] = ("w", A, 0x1B, [gyro])
    script[6] = ("w", A, 0x1C, [accel])
    with ScriptedSMBus(script) as bus:
        Mpu6050(bus, A, settings, clock=VirtualClock()).connect()


def test_fifo_records_are_decoded_to_si_units_with_the_drain_temperature() -> None:
    data = record((16384, -16384, 0), (131, -131, 0)) + record((1, 2, 3), (-4, -5, -6))
    drain = [
        ("r", A, 0x3A, head(0x00, -521)),  # TEMP_OUT -521 -> 35.10 degC
        ("r", A, 0x72, [0x00, 0x1A]),  # FIFO_COUNT 26: two whole records
        ("burst", A, 0x74, data),
    ]
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.n == 2 and not block.overflow and block.chip_timestamp is None
    np.testing.assert_allclose(block.accel[0], [G0, -G0, 0])
    np.testing.assert_allclose(block.gyro[0], [DPS, -DPS, 0])
    assert block.raw_gyro[1].tolist() == [-4, -5, -6] and block.raw_gyro.dtype == np.int16
    np.testing.assert_allclose(block.temperature, [-521 / 340 + 36.53] * 2)


def test_overflow_resets_the_fifo_and_returns_nothing_misaligned() -> None:
    drain = [
        ("r", A, 0x3A, head(0x10, 0)),  # FIFO_OFLOW_INT
        ("r", A, 0x72, [0x04, 0x00]),  # 1024
        ("w", A, 0x6A, [0x04]),
        ("w", A, 0x6A, [0x40]),
        ("r", A, 0x3A, [0x10]),  # clears FIFO_OFLOW_INT set again before the reset
    ]
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.overflow and block.fifo_reset and block.n == 0 and imu.overflows == 1


def test_a_retried_fifo_read_is_discarded() -> None:
    drain = [
        ("r", A, 0x3A, head(0x00, 0)),
        ("r", A, 0x72, [0x00, 0x0C]),
        ("err", A, errno.EIO),
        ("burst", A, 0x74, record((0, 0, 16384), (0, 0, 0))),
        ("w", A, 0x6A, [0x04]),
        ("w", A, 0x6A, [0x40]),
        ("r", A, 0x3A, [0x00]),
    ]
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.n == 0 and block.fifo_reset and not block.overflow and imu.bus_retries == 1


def test_register_temperature_and_close() -> None:
    imu, bus = connected_scripted(
        [("r", A, 0x41, [0x00, 0xAA]), ("w", A, 0x6A, [0x00]), ("w", A, 0x6B, [0x40])]
    )
    assert imu.read_temperature_c() == pytest.approx(170 / 340 + 36.53)
    imu.close()
    bus.assert_done()


# ---- errors ----------------------------------------------------------------------------------
def test_wrong_chip_is_named() -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    bus.attach(0x69, FakeIcm42688p(StaticSource(), clock))
    with pytest.raises(ImuIdentityError) as exc:
        Mpu6050(bus, 0x69, clock=clock, bus_name="/dev/i2c-1").connect()
    assert str(exc.value) == (
        "expected MPU-6050 (WHO_AM_I 0x68) at 0x69 on /dev/i2c-1, "
        "found 0x47 (looks like ICM-42688-P)"
    )


def test_absent_device() -> None:
    clock = VirtualClock()
    with pytest.raises(ImuNotFoundError, match="no device answered at 0x68 .*i2cdetect -y 1"):
        Mpu6050(FakeSMBus(1, clock), 0x68, clock=clock).connect()


# ---- behaviour on the emulated chip -------------------------------------------------------
def test_drain_reads_status_and_temperature_count_then_one_burst() -> None:
    imu, bus, chip, clock = bench(StaticSource(accel=(0, 0, G0), temperature=40.0))
    imu.connect()
    bus.log.clear()
    clock.advance_ns(20_000_000)
    block = imu.read_block()
    assert block.n == 20
    ops = [(op.method, op.register, len(op.data)) for op in bus.log]
    assert ops == [
        ("read_i2c_block_data", 0x3A, 9),
        ("read_i2c_block_data", 0x72, 2),
        ("i2c_rdwr", 0x74, 240),
    ]
    assert np.all(block.raw_accel == [0, 0, 16384])
    np.testing.assert_allclose(block.temperature, round(3.47 * 340) / 340 + 36.53)


def test_late_drain_overflow_then_clean_aligned_data() -> None:
    source = StaticSource(accel=(1.0, -2.0, 9.0), gyro=(0.1, -0.2, 0.3))
    imu, bus, chip, clock = bench(source)
    imu.connect()
    clock.advance_ns(200_000_000)  # 200 records = 2400 bytes into a 1024-byte FIFO
    block = imu.read_block()
    assert block.overflow and block.fifo_reset and block.n == 0
    clock.advance_ns(20_000_000)
    after = imu.read_block()
    assert not after.overflow and after.n == 20
    np.testing.assert_allclose(after.accel, np.tile([1.0, -2.0, 9.0], (20, 1)), atol=imu.accel_lsb)
    np.testing.assert_allclose(after.gyro, np.tile([0.1, -0.2, 0.3], (20, 1)), atol=imu.gyro_lsb)


def test_the_emulated_fifo_really_is_misaligned_after_an_overflow() -> None:
    """Why the driver resets: 1024 bytes of 12-byte records, oldest bytes overwritten."""
    imu, bus, chip, clock = bench(StaticSource(accel=(0, 0, G0), gyro=(0, 0, 0)))
    imu.connect()
    clock.advance_ns(100_000_000)  # 100 records = 1200 bytes: 176 bytes overwritten
    assert bus.read_i2c_block_data(A, 0x3A, 1)[0] & 0x10  # FIFO_OFLOW_INT
    assert bus.read_i2c_block_data(A, 0x72, 2) == [0x04, 0x00]
    first = bus.read_i2c_block_data(A, 0x74, 12)
    aligned = list(record((0, 0, 16384), (0, 0, 0)))
    assert first != aligned  # 176 % 12 = 8: the FIFO starts 8 bytes into a record
    assert first == aligned[8:] + aligned[:8]


def test_fifo_reset_needs_fifo_en_cleared() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    clock.advance_ns(10_000_000)
    bus.write_byte_data(A, 0x6A, 0x44)  # FIFO_RESET together with FIFO_EN: ignored
    assert chip.fifo_level_bytes == 120
    bus.write_byte_data(A, 0x6A, 0x04)
    assert chip.fifo_level_bytes == 0


def test_range_clipping_reads_exactly_full_scale() -> None:
    for sign, full in ((+1, 32767), (-1, -32768)):
        source = StaticSource(accel=(0, sign * 50.0, 0), gyro=(0, 0, sign * 10.0))
        imu, bus, chip, clock = bench(source)
        imu.connect()
        clock.advance_ns(5_000_000)
        block = imu.read_block()
        assert np.all(block.raw_accel[:, 1] == full) and np.all(block.raw_gyro[:, 2] == full)
        np.testing.assert_array_equal(block.accel[:, 1], full * G0 / 16384)
        np.testing.assert_array_equal(block.gyro[:, 2], full * DPS / 131)


def test_settings_are_validated_strictly() -> None:
    with pytest.raises(ValueError, match=r"accel_range_g=3 .*allowed \(g\): 2, 4, 8, 16"):
        Mpu6050Settings(accel_range_g=3)
    with pytest.raises(ValueError, match=r"gyro_range_dps=125 .*250, 500, 1000, 2000"):
        Mpu6050Settings(gyro_range_dps=125)
    with pytest.raises(ValueError, match=r"dlpf_hz=100 .*5, 10, 21, 44, 94, 184, 260"):
        Mpu6050Settings(dlpf_hz=100)
    with pytest.raises(ValueError, match=r"odr_hz=333 .*dlpf_hz=184; allowed \(Hz\): 4, 5, 8"):
        Mpu6050Settings(odr_hz=333)
    with pytest.raises(ValueError, match=r"odr_hz=4 .*dlpf_hz=260.* 32, 40"):
        Mpu6050Settings(odr_hz=4, dlpf_hz=260)
    assert Mpu6050Settings(odr_hz=800, dlpf_hz=260).smplrt_div == 9
