"""ICM-42688-P driver: the bytes it exchanges, and its behaviour on the emulated chip."""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from common.clock import VirtualClock
from drivers.imu import ImuBusError, ImuIdentityError, ImuNotFoundError, ImuStateError
from drivers.imu.icm42688p import Icm42688p, Icm42688pSettings
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_i2c_script import ScriptedSMBus
from drivers.mock.fake_icm42688 import FakeIcm42688p
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import StaticSource

G0 = 9.80665
DPS = math.pi / 180
A = 0x68

#: connect() with the default settings (+-4 g, +-250 dps, 1 kHz, UI filter /4,
#: watermark 64 packets), byte for byte, as the datasheet's register map reads
CONNECT = [
    ("r", A, 0x75, [0x47]),  # WHO_AM_I
    ("w", A, 0x11, [0x01]),  # DEVICE_CONFIG: SOFT_RESET_CONFIG, then 1 ms
    ("r", A, 0x2D, [0x10]),  # INT_STATUS: RESET_DONE_INT (clears it)
    ("w", A, 0x4F, [0x66]),  # GYRO_CONFIG0: FS_SEL 011 (+-250 dps), ODR 0110 (1 kHz)
    ("w", A, 0x50, [0x46]),  # ACCEL_CONFIG0: FS_SEL 010 (+-4 g), ODR 0110 (1 kHz)
    ("w", A, 0x52, [0x11]),  # GYRO_ACCEL_CONFIG0: UI filter BW = max(400 Hz, ODR)/4
    ("w", A, 0x64, [0x00]),  # INT_CONFIG1: INT_ASYNC_RESET = 0
    ("w", A, 0x65, [0x06]),  # INT_SOURCE0: FIFO_THS_INT1_EN | FIFO_FULL_INT1_EN
    ("w", A, 0x54, [0x23]),  # TMST_CONFIG: TMST_EN, 1 us, absolute (its reset value)
    ("w", A, 0x5F, [0x27]),  # FIFO_CONFIG1: WM_GT_TH | TEMP_EN | GYRO_EN | ACCEL_EN
    ("w", A, 0x60, [0x00]),  # FIFO_CONFIG2: watermark 64 * 16 = 0x400 bytes
    ("w", A, 0x61, [0x04]),  # FIFO_CONFIG3
    ("w", A, 0x16, [0x80]),  # FIFO_CONFIG: FIFO_MODE 10 = stop-on-full
    ("w", A, 0x4E, [0x0F]),  # PWR_MGMT0: GYRO_MODE 11, ACCEL_MODE 11 (low noise)
    ("w", A, 0x4B, [0x02]),  # SIGNAL_PATH_RESET: FIFO_FLUSH (drop start-up packets)
    ("r", A, 0x2D, [0x00]),  # INT_STATUS
]


def packet(accel, gyro, temp8: int, tmst: int, header: int = 0x68) -> bytes:
    """A FIFO packet 3 written out by hand from the datasheet's layout."""
    out = bytes([header])
    for v in (*accel, *gyro):
        out += int(v).to_bytes(2, "big", signed=True)
    return out + temp8.to_bytes(1, "big", signed=True) + tmst.to_bytes(2, "big")


def connected_scripted(extra, settings=None, **kw) -> tuple[Icm42688p, ScriptedSMBus]:
    bus = ScriptedSMBus(CONNECT + list(extra))
    imu = Icm42688p(bus, A, settings, clock=VirtualClock(), **kw)
    imu.connect()
    return imu, bus


def bench(source=None, settings=None, address=A, **kw):
    clock = VirtualClock()
    bus = FakeSMBus(1, clock, record=True)
    chip = FakeIcm42688p(source or StaticSource(), clock)
    bus.attach(address, chip)
    imu = Icm42688p(bus, address, settings, clock=clock, **kw)
    return imu, bus, chip, clock


# ---- bytes -----------------------------------------------------------------------------------
def test_constructor_does_no_io_and_read_needs_connect() -> None:
    with ScriptedSMBus([]) as bus:
        imu = Icm42688p(bus, A, clock=VirtualClock())
        with pytest.raises(ImuStateError, match="connect"):
            imu.read_block()


def test_connect_writes_exactly_the_datasheet_sequence() -> None:
    clock = VirtualClock()
    with ScriptedSMBus(CONNECT) as bus:
        Icm42688p(bus, A, clock=clock).connect()
    assert clock.now_ns() >= 1_000_000 + 50_000_000  # reset wait + start-up wait


def test_connect_on_the_emulated_chip_makes_the_same_transactions() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    # same writes, same reads (what the emulated chip answers may differ: e.g. its
    # last INT_STATUS also has DATA_RDY_INT set)
    got = [(op.kind[0], op.address, op.register, op.data) for op in bus.log]
    want = [(k, a, r, bytes(d)) for k, a, r, d in CONNECT]
    assert [g if g[0] == "w" else g[:3] for g in got] == [w if w[0] == "w" else w[:3] for w in want]
    assert got[0][3] == b"\x47" and got[2][3] == b"\x10"  # WHO_AM_I, RESET_DONE_INT


def test_other_settings_change_the_codes() -> None:
    s = Icm42688pSettings(odr_hz=200, accel_range_g=16, gyro_range_dps=2000, ui_filter_div=2)
    script = list(CONNECT)
    script[3] = ("w", A, 0x4F, [0x07])  # +-2000 dps, 200 Hz
    script[4] = ("w", A, 0x50, [0x07])  # +-16 g, 200 Hz
    script[5] = ("w", A, 0x52, [0x00])  # BW = ODR/2
    with ScriptedSMBus(script) as bus:
        imu = Icm42688p(bus, A, s, clock=VirtualClock()).connect()
    assert imu.accel_lsb == pytest.approx(G0 / 2048)
    assert imu.gyro_lsb == pytest.approx(DPS / 16.4)


def test_anti_alias_filter_goes_through_banks_1_and_2_and_back_to_0() -> None:
    s = Icm42688pSettings(aaf_bandwidth_hz=258)  # DELT 6, DELTSQR 36, BITSHIFT 10
    aaf = [
        ("w", A, 0x76, [0x01]),  # REG_BANK_SEL = 1
        ("w", A, 0x0C, [0x06]),  # GYRO_CONFIG_STATIC3: GYRO_AAF_DELT
        ("w", A, 0x0D, [0x24]),  # GYRO_CONFIG_STATIC4: DELTSQR[7:0]
        ("w", A, 0x0E, [0xA0]),  # GYRO_CONFIG_STATIC5: BITSHIFT << 4 | DELTSQR[11:8]
        ("w", A, 0x76, [0x02]),  # REG_BANK_SEL = 2
        ("w", A, 0x03, [0x0C]),  # ACCEL_CONFIG_STATIC2: DELT << 1, AAF enabled
        ("w", A, 0x04, [0x24]),  # ACCEL_CONFIG_STATIC3
        ("w", A, 0x05, [0xA0]),  # ACCEL_CONFIG_STATIC4
        ("w", A, 0x76, [0x00]),  # back to bank 0
    ]
    with ScriptedSMBus(CONNECT[:6] + aaf + CONNECT[6:]) as bus:
        Icm42688p(bus, A, s, clock=VirtualClock()).connect()
    # and on the emulated chip the values land in the right banks, bank 0 is left selected
    imu, bus, chip, clock = bench(settings=Icm42688pSettings(aaf_bandwidth_hz=2029))
    imu.connect()  # DELT 38, DELTSQR 1440 = 0x5A0, BITSHIFT 4
    assert list(chip._banks[1][0x0C:0x0F]) == [38, 0xA0, 0x45]
    assert list(chip._banks[2][0x03:0x06]) == [76, 0xA0, 0x45]
    assert bus.read_byte_data(A, 0x76) == 0
    clock.advance_ns(10_000_000)
    assert imu.read_block().n == 10


def test_fifo_packets_are_decoded_to_si_units() -> None:
    p1 = packet((8192, -8192, 0), (131, -131, -32768), temp8=21, tmst=0x1234)
    p2 = packet((1, 2, 3), (4, 5, 6), temp8=-10, tmst=0x1234 + 1000)
    drain = [("r", A, 0x2D, [0x00, 0x00, 0x25]), ("burst", A, 0x30, p1 + p2)]  # 37 bytes
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.n == 2 and not block.overflow and not block.fifo_reset
    np.testing.assert_allclose(block.accel[0], [G0, -G0, 0.0])  # 8192 LSB/g at +-4 g
    np.testing.assert_allclose(block.gyro[0, :2], [DPS, -DPS])  # 131 LSB/dps at +-250
    assert np.isnan(block.gyro[0, 2])  # -32768: no valid sample
    assert block.raw_accel.dtype == np.int16 and block.raw_accel[1].tolist() == [1, 2, 3]
    np.testing.assert_allclose(block.accel[1], np.array([1, 2, 3]) * G0 / 8192)
    np.testing.assert_allclose(block.temperature, [21 / 2.07 + 25, -10 / 2.07 + 25])
    assert block.chip_timestamp.tolist() == [0x1234, 0x1234 + 1000]
    assert block.accel_lsb == pytest.approx(G0 / 8192)
    assert block.gyro_lsb == pytest.approx(DPS / 131)


def test_full_fifo_is_read_then_flushed_and_reported() -> None:
    packets = b"".join(packet((0, 0, 8192), (0, 0, 0), 0, (1000 * i) & 0xFFFF) for i in range(128))
    drain = [
        ("r", A, 0x2D, [0x02, 0x08, 0x00]),  # FIFO_FULL_INT, count 2048
        ("burst", A, 0x30, packets),
        ("w", A, 0x4B, [0x02]),  # FIFO_FLUSH
        ("r", A, 0x2D, [0x02]),  # INT_STATUS: clears FIFO_FULL_INT set again meanwhile
    ]
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.n == 128 and block.overflow and block.fifo_reset and imu.overflows == 1


def test_malformed_packets_are_dropped_and_the_fifo_flushed() -> None:
    good = packet((0, 0, 8192), (0, 0, 0), 0, 0)
    bad = b"\x80" + good[1:]  # HEADER_MSG: "FIFO empty"
    drain = [
        ("r", A, 0x2D, [0x00, 0x00, 0x30]),
        ("burst", A, 0x30, good + bad + good),
        ("w", A, 0x4B, [0x02]),
        ("r", A, 0x2D, [0x00]),
    ]
    imu, bus = connected_scripted(drain)
    block = imu.read_block()
    bus.assert_done()
    assert block.n == 1 and block.fifo_reset and not block.overflow
    assert imu.invalid_packets == 2


def test_fifo_reads_are_split_at_max_burst_bytes() -> None:
    p = packet((0, 0, 8192), (0, 0, 0), 0, 0)
    drain = [
        ("r", A, 0x2D, [0x00, 0x00, 0x50]),  # 80 bytes = 5 packets
        ("burst", A, 0x30, p * 2),
        ("burst", A, 0x30, p * 2),
        ("burst", A, 0x30, p),
    ]
    imu, bus = connected_scripted(drain, max_burst_bytes=40)  # rounds down to 32
    assert imu.read_block().n == 5
    bus.assert_done()


def test_register_temperature() -> None:
    # TEMP_DATA 16-bit: T = raw / 132.48 + 25 ; 0x0A5A = 2650 -> 45.0 degC
    imu, bus = connected_scripted([("r", A, 0x1D, [0x0A, 0x5A])])
    assert imu.read_temperature_c() == pytest.approx(2650 / 132.48 + 25)
    bus.assert_done()


def test_close_turns_the_sensors_off() -> None:
    imu, bus = connected_scripted([("w", A, 0x4E, [0x00])])
    imu.close()
    imu.close()  # second close does nothing
    bus.assert_done()


# ---- errors ----------------------------------------------------------------------------------
def test_wrong_chip_is_named() -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    bus.attach(0x68, FakeMpu6050(StaticSource(), clock))
    imu = Icm42688p(bus, 0x68, clock=clock, bus_name="/dev/i2c-1")
    with pytest.raises(ImuIdentityError) as exc:
        imu.connect()
    assert str(exc.value) == (
        "expected ICM-42688-P (WHO_AM_I 0x47) at 0x68 on /dev/i2c-1, "
        "found 0x68 (looks like MPU-6050)"
    )


def test_unknown_identity_after_checking_the_bank() -> None:
    script = [("r", A, 0x75, [0x5A]), ("r", A, 0x76, [0x00])]
    bus = ScriptedSMBus(script, name="/dev/i2c-7")
    with pytest.raises(ImuIdentityError, match="on /dev/i2c-7, found 0x5A .*another device"):
        Icm42688p(bus, A, clock=VirtualClock()).connect()
    bus.assert_done()


def test_a_bank_left_selected_by_a_previous_session_is_recovered() -> None:
    imu, bus, chip, clock = bench()
    bus.write_byte_data(A, 0x76, 1)  # someone left bank 1 selected
    bus.log.clear()
    imu.connect()
    first = [(op.kind, op.register, list(op.data)) for op in bus.log[:4]]
    assert first == [
        ("read", 0x75, [0x00]),  # not WHO_AM_I in bank 1
        ("read", 0x76, [0x01]),  # REG_BANK_SEL says bank 1
        ("write", 0x76, [0x00]),
        ("read", 0x75, [0x47]),
    ]


def test_absent_device_message_says_what_to_check() -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    imu = Icm42688p(bus, 0x69, clock=clock)
    with pytest.raises(ImuNotFoundError) as exc:
        imu.connect()
    msg = str(exc.value)
    assert "no device answered at 0x69 on /dev/i2c-1 (simulated)" in msg
    for hint in ("wiring", "powered", "AD0", "0x68", "i2cdetect -y 1"):
        assert hint in msg


def test_enxio_from_the_adapter_also_means_absent() -> None:
    bus = ScriptedSMBus([("err", A, errno.ENXIO)])
    with pytest.raises(ImuNotFoundError, match="no device answered at 0x68 on /dev/i2c-1"):
        Icm42688p(bus, A, clock=VirtualClock()).connect()
    bus.assert_done()


def test_reset_wait_is_needed_the_chip_nacks_for_1_ms() -> None:
    class NoSleep(VirtualClock):
        def sleep(self, seconds: float) -> None:
            pass

    clock = NoSleep()
    bus = FakeSMBus(1, clock)
    bus.attach(A, FakeIcm42688p(StaticSource(), clock))
    with pytest.raises(ImuBusError, match="failed 6 time"):
        Icm42688p(bus, A, clock=clock).connect()


# ---- behaviour on the emulated chip -------------------------------------------------------
def test_fifo_drain_is_one_status_read_and_one_rdwr_burst() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    bus.log.clear()
    clock.advance_ns(20_000_000)
    block = imu.read_block()
    assert block.n == 20
    methods = [(op.method, op.register, len(op.data)) for op in bus.log]
    assert methods == [("read_i2c_block_data", 0x2D, 3), ("i2c_rdwr", 0x30, 320)]
    assert not np.isnan(block.accel).any() and not np.isnan(block.gyro).any()
    assert np.all(np.diff(block.chip_timestamp.astype(int)) % 65536 == 1000)  # chip us, wraps


def test_late_drain_reports_overflow_and_keeps_the_oldest_samples() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    clock.advance_ns(300_000_000)  # 300 samples due, the FIFO holds 128
    block = imu.read_block()
    assert block.overflow and block.fifo_reset and block.n == imu.fifo_capacity_samples == 128
    assert np.all(np.diff(block.chip_timestamp.astype(int)) % 65536 == 1000)  # continuous
    assert chip.packets_dropped >= 300 - 128
    clock.advance_ns(20_000_000)
    after = imu.read_block()
    assert not after.overflow and 20 <= after.n <= 70  # the 2 KB burst itself took 46 ms


def test_range_clipping_reads_exactly_full_scale() -> None:
    s = Icm42688pSettings(accel_range_g=2, gyro_range_dps=250)
    for sign in (+1, -1):
        source = StaticSource(accel=(sign * 50.0, 0, 0), gyro=(0, sign * 10.0, 0))
        imu, bus, chip, clock = bench(source, s)
        imu.connect()
        clock.advance_ns(5_000_000)
        block = imu.read_block()
        full = 32767 * sign  # -32768 is kept for "invalid", so the chip clips at +-32767
        assert np.all(block.raw_accel[:, 0] == full) and np.all(block.raw_gyro[:, 1] == full)
        np.testing.assert_array_equal(block.accel[:, 0], full * G0 / 16384)
        np.testing.assert_array_equal(block.gyro[:, 1], full * DPS / 131)


def test_temperature_from_fifo_and_register() -> None:
    imu, bus, chip, clock = bench(StaticSource(temperature=35.0))
    imu.connect()
    clock.advance_ns(5_000_000)
    block = imu.read_block()
    # FIFO temp8 = round(10 * 2.07) = 21 -> 21 / 2.07 + 25 = 35.14 degC
    np.testing.assert_allclose(block.temperature, 21 / 2.07 + 25)
    assert imu.read_temperature_c() == pytest.approx(1325 / 132.48 + 25)  # round(10*132.48)


def test_after_close_the_chip_stops_sampling() -> None:
    imu, bus, chip, clock = bench()
    imu.connect()
    imu.close()
    before = chip.samples_generated
    clock.advance_ns(100_000_000)
    bus.read_byte_data(A, 0x75)
    assert chip.samples_generated == before


def test_settings_are_validated_strictly() -> None:
    with pytest.raises(ValueError, match=r"accel_range_g=3 .*allowed \(g\): 2, 4, 8, 16"):
        Icm42688pSettings(accel_range_g=3)
    with pytest.raises(ValueError, match=r"gyro_range_dps=300 .*15.625, 31.25, 62.5"):
        Icm42688pSettings(gyro_range_dps=300)
    with pytest.raises(ValueError, match=r"odr_hz=4000 .*2000 .*I2C bus"):
        Icm42688pSettings(odr_hz=4000)
    with pytest.raises(ValueError, match=r"ui_filter_div=3 .*2, 4, 5, 8, 10, 16, 20, 40"):
        Icm42688pSettings(ui_filter_div=3)
    with pytest.raises(ValueError, match=r"aaf_bandwidth_hz=500 .*42, 84, 126"):
        Icm42688pSettings(aaf_bandwidth_hz=500)
    with pytest.raises(ValueError, match=r"fifo_watermark_samples=128 .*1\.\.127"):
        Icm42688pSettings(fifo_watermark_samples=128)
    with pytest.raises(ValueError, match="address=0x6A"):
        Icm42688p(ScriptedSMBus([]), 0x6A)
    assert Icm42688pSettings(odr_hz=100).ui_filter_bandwidth_hz == 100.0  # max(400, 100)/4
    assert Icm42688pSettings(odr_hz=2000, ui_filter_div=2).ui_filter_bandwidth_hz == 1000.0
