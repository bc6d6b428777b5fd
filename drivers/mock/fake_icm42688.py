"""Register-level emulation of a TDK ICM-42688-P on the fake I2C bus.

What it models (register addresses and values written here from the datasheet,
independently of the driver's map, so a wrong address in either shows up in tests):

- register banks 0/1/2 behind REG_BANK_SEL (0x76, present in every bank), reset
  values, read-only registers (writes ignored), WHO_AM_I 0x47;
- soft reset (DEVICE_CONFIG bit 0): every register back to its reset value, FIFO
  emptied, sensors off, INT_STATUS.RESET_DONE_INT set, and the chip NACKs for the
  1 ms the datasheet says to wait;
- PWR_MGMT0 gyro/accel modes: sampling runs while either is on, at the ODR of
  GYRO_CONFIG0/ACCEL_CONFIG0 times (1 + source.odr_error); a sensor's samples read
  -32768 (invalid) until its start-up time has passed (gyro 30 ms, accel 10 ms) or
  while it is off;
- quantisation to the range of GYRO_FS_SEL/ACCEL_FS_SEL (datasheet sensitivities,
  e.g. 8192 LSB/g at +-4 g, 16.4 LSB/dps at +-2000 dps), round to nearest, clipped
  to +-32767 so that -32768 keeps its meaning of "no valid data";
- the FIFO: 2048 bytes of 16-byte packet-3 records (header 0x68, accel, gyro,
  temp8 = (T - 25) * 2.07, 16-bit timestamp in chip microseconds), filled while
  FIFO_CONFIG.FIFO_MODE is not bypass and FIFO_CONFIG1 enables accel and gyro;
  stop-on-full drops new packets (and sets FIFO_FULL_INT), stream mode drops the
  oldest packets (a modelling choice: whole packets, the FIFO stays aligned);
  FIFO_COUNTH/L in bytes or records (INTF_CONFIG0.FIFO_COUNT_REC), big or little
  endian (FIFO_COUNT_ENDIAN), reading COUNTH latches COUNTL; FIFO_DATA (0x30) pops
  the FIFO on every byte read, 0xFF when empty; SIGNAL_PATH_RESET.FIFO_FLUSH;
- INT_STATUS (clear on read): RESET_DONE, DATA_RDY, FIFO_THS (count >= watermark
  of FIFO_CONFIG2/3), FIFO_FULL;
- data registers TEMP_DATA (T - 25) * 132.48, ACCEL_DATA_*, GYRO_DATA_* with the
  latest sample, in the endianness of INTF_CONFIG0.SENSOR_DATA_ENDIAN.

The sensing element's errors are the world's (``drivers.mock.sensor_errors`` with
``common.specs.ICM_42688_P``), checked against the datasheet's tables: zero-g offset
+-20 mg and its change +-0.15 mg/degC, zero-rate offset +-0.5 dps and its change
+-0.005 dps/degC, sensitivity +-0.5 %, cross-axis +-1 %, noise 70 ug/sqrt(Hz) and
2.8 mdps/sqrt(Hz) (the same on every axis).

Not modelled (known differences from the datasheet): the filters: the anti-alias
filter and the UI path's low-pass (ACCEL/GYRO_UI_FILT_ORD, _BW), with their group
delay (the ImuSource's white noise, drawn flat to the ODR's Nyquist, is what comes
out, undelayed); the 20-bit packet 4, FSYNC, APEX, interrupts pins, FIFO_LOST_PKT
counters, partial-packet read rules, and low-power accel mode timing (treated as
low noise).
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np

from drivers.mock.fake_i2c_chip import RegisterChip, SampleTimer, quantise
from drivers.mock.imu_source import ImuSource

G0 = 9.80665

# --- register addresses (bank 0 unless noted) -----------------------------------------
DEVICE_CONFIG = 0x11
FIFO_CONFIG = 0x16
TEMP_DATA1 = 0x1D
ACCEL_DATA_X1 = 0x1F
GYRO_DATA_X1 = 0x25
INT_STATUS = 0x2D
FIFO_COUNTH = 0x2E
FIFO_COUNTL = 0x2F
FIFO_DATA = 0x30
SIGNAL_PATH_RESET = 0x4B
TMST_CONFIG = 0x54
INTF_CONFIG0 = 0x4C
PWR_MGMT0 = 0x4E
GYRO_CONFIG0 = 0x4F
ACCEL_CONFIG0 = 0x50
FIFO_CONFIG1 = 0x5F
FIFO_CONFIG2 = 0x60
FIFO_CONFIG3 = 0x61
WHO_AM_I = 0x75
REG_BANK_SEL = 0x76

RESET_VALUES: dict[int, dict[int, int]] = {
    0: {
        0x11: 0x00, 0x13: 0x05, 0x14: 0x00, 0x16: 0x00,
        0x1D: 0x80, 0x1F: 0x80, 0x21: 0x80, 0x23: 0x80, 0x25: 0x80, 0x27: 0x80, 0x29: 0x80,
        0x2D: 0x10, 0x4C: 0x30, 0x4D: 0x91, 0x4E: 0x00, 0x4F: 0x06, 0x50: 0x06,
        0x51: 0x16, 0x52: 0x11, 0x53: 0x0D, 0x54: 0x23, 0x5F: 0x00, 0x60: 0x00, 0x61: 0x00,
        0x63: 0x00, 0x64: 0x10, 0x65: 0x10, 0x75: 0x47,
    },
    1: {0x0B: 0xA0, 0x0C: 0x0D, 0x0D: 0xAA, 0x0E: 0x80},
    2: {0x03: 0x30, 0x04: 0x40, 0x05: 0x62},
    3: {},
    4: {},
}  # fmt: skip
READ_ONLY_BANK0 = frozenset(range(0x1D, 0x31)) | {0x6C, 0x6D, WHO_AM_I}
#: registers read as a stream (successive bytes pop the FIFO): bank 0 / other banks
STREAM_BANK0: frozenset[int] = frozenset({FIFO_DATA})
STREAM_NONE: frozenset[int] = frozenset()

#: ODR codes (low-noise mode) -> Hz
ODR_HZ = {
    1: 32000.0, 2: 16000.0, 3: 8000.0, 4: 4000.0, 5: 2000.0, 6: 1000.0, 7: 200.0,
    8: 100.0, 9: 50.0, 10: 25.0, 11: 12.5, 12: 6.25, 13: 3.125, 14: 1.5625, 15: 500.0,
}  # fmt: skip
ACCEL_LSB_PER_G = {0: 2048.0, 1: 4096.0, 2: 8192.0, 3: 16384.0}
GYRO_LSB_PER_DPS = {
    0: 16.4, 1: 32.8, 2: 65.5, 3: 131.0, 4: 262.0, 5: 524.3, 6: 1048.6, 7: 2097.2,
}  # fmt: skip

FIFO_SIZE = 2048
PACKET_SIZE = 16
PACKET3_HEADER = 0x68
INVALID = -32768
SOFT_RESET_BUSY_S = 0.001
GYRO_STARTUP_S = 0.030
ACCEL_STARTUP_S = 0.010

#: TEMP_DATA1/0, ACCEL_DATA_X1..Z0, GYRO_DATA_X1..Z0: seven 16-bit registers in a row,
#: little- or big-endian (SENSOR_DATA_ENDIAN)
_DATA_REGISTERS = {big: struct.Struct(">7h" if big else "<7h") for big in (False, True)}
assert ACCEL_DATA_X1 == TEMP_DATA1 + 2 and GYRO_DATA_X1 == ACCEL_DATA_X1 + 6


@functools.cache
def _packet_dtype(big: bool) -> np.dtype:
    e = ">" if big else "<"
    return np.dtype(
        [
            ("header", "u1"),
            ("accel", e + "i2", (3,)),
            ("gyro", e + "i2", (3,)),
            ("temp", "i1"),
            ("tmst", e + "u2"),
        ]
    )


@functools.cache
def _lsb_row(accel_fs_sel: int, gyro_fs_sel: int) -> np.ndarray:
    """SI value of one count for (ax, ay, az, gx, gy, gz) at these full-scale codes."""
    a_lsb = G0 / ACCEL_LSB_PER_G[accel_fs_sel]
    g_lsb = (np.pi / 180.0) / GYRO_LSB_PER_DPS[gyro_fs_sel]
    row = np.array([a_lsb] * 3 + [g_lsb] * 3)
    row.flags.writeable = False  # shared by every call
    return row


class FakeIcm42688p(RegisterChip):
    """An ICM-42688-P whose sensing element is ``source``; time from ``clock``."""

    def __init__(self, source: ImuSource, clock: Any) -> None:
        super().__init__(clock)
        self.source = source
        self._timer = SampleTimer()
        self.samples_generated = 0
        self.packets_dropped = 0
        self._power_on_reset()

    # -- state ---------------------------------------------------------------------------
    def _power_on_reset(self) -> None:
        self._banks = {b: bytearray(256) for b in RESET_VALUES}
        for bank, values in RESET_VALUES.items():
            for reg, value in values.items():
                self._banks[bank][reg] = value
        self._bank = 0
        self._fifo = bytearray()
        self._status = 0x10  # RESET_DONE_INT
        self._count_latch: int | None = None
        self._timer.stop()
        self._odr_code: int | None = None
        self._gyro_on_ns: int | None = None
        self._accel_on_ns: int | None = None
        self._reset_ns = self.clock.now_ns()

    @property
    def fifo_level_bytes(self) -> int:
        return len(self._fifo)

    def _b0(self, reg: int) -> int:
        return self._banks[0][reg]

    def _fifo_collecting(self) -> bool:
        return (self._b0(FIFO_CONFIG) >> 6) != 0 and (self._b0(FIFO_CONFIG1) & 0x03) != 0

    def _big_endian_data(self) -> bool:
        return bool(self._b0(INTF_CONFIG0) & 0x10)

    # -- bus-facing behaviour ----------------------------------------------------------------
    def stream_registers(self) -> frozenset[int]:
        return STREAM_BANK0 if self._bank == 0 else STREAM_NONE

    def read_register(self, register: int) -> int:
        if register == REG_BANK_SEL:
            return self._bank
        if self._bank != 0:
            return self._banks[self._bank][register]
        if register == INT_STATUS:
            value, self._status = self._status, 0
            return value
        if register in (FIFO_COUNTH, FIFO_COUNTL):
            return self._read_count(register)
        return self._banks[0][register]

    def _read_count(self, register: int) -> int:
        if register == FIFO_COUNTH or self._count_latch is None:
            count = len(self._fifo)
            if self._b0(INTF_CONFIG0) & 0x40:  # FIFO_COUNT_REC: records
                count //= PACKET_SIZE
            self._count_latch = count
        order = "big" if self._b0(INTF_CONFIG0) & 0x20 else "little"
        pair = self._count_latch.to_bytes(2, order)
        if register == FIFO_COUNTH:
            return pair[0]
        self._count_latch = None
        return pair[1]

    def read_stream(self, register: int, length: int) -> bytes:
        out = bytes(self._fifo[:length])
        del self._fifo[:length]
        return out + b"\xff" * (length - len(out))

    def write_register(self, register: int, value: int) -> None:
        if register == REG_BANK_SEL:
            self._bank = value & 0x07
            return
        if self._bank != 0:
            self._banks[self._bank][register] = value
            return
        if register in READ_ONLY_BANK0:
            return
        if register == DEVICE_CONFIG and value & 0x01:
            self._power_on_reset()
            self.busy_for(SOFT_RESET_BUSY_S)
            return
        if register == SIGNAL_PATH_RESET:
            if value & 0x02:  # FIFO_FLUSH, self-clearing
                self._fifo.clear()
                self._count_latch = None
            return
        self._banks[0][register] = value
        if register in (PWR_MGMT0, GYRO_CONFIG0, ACCEL_CONFIG0):
            self._reconfigure_sampling()

    def _reconfigure_sampling(self) -> None:
        now = self.clock.now_ns()
        pwr = self._b0(PWR_MGMT0)
        gyro_on = ((pwr >> 2) & 0x03) == 0b11
        accel_on = (pwr & 0x03) in (0b10, 0b11)
        if gyro_on and self._gyro_on_ns is None:
            self._gyro_on_ns = now
        if not gyro_on:
            self._gyro_on_ns = None
        if accel_on and self._accel_on_ns is None:
            self._accel_on_ns = now
        if not accel_on:
            self._accel_on_ns = None
        g_odr, a_odr = self._b0(GYRO_CONFIG0) & 0x0F, self._b0(ACCEL_CONFIG0) & 0x0F
        if gyro_on and accel_on and g_odr != a_odr:
            raise NotImplementedError("fake ICM-42688-P: accel and gyro ODRs must match")
        code = g_odr if gyro_on else a_odr if accel_on else None
        if code is None:
            self._timer.stop()
        elif code not in ODR_HZ:
            raise NotImplementedError(f"fake ICM-42688-P: reserved ODR code {code}")
        elif not self._timer.running or code != self._odr_code:
            self._timer.start(now, ODR_HZ[code] * (1.0 + self.source.odr_error))
        self._odr_code = code

    # -- sampling -------------------------------------------------------------------------------
    def sync(self) -> None:
        ks = self._timer.due(self.clock.now_ns())
        if ks.size == 0:
            return
        self.samples_generated += ks.size
        collecting = self._fifo_collecting()
        if collecting and (self._b0(FIFO_CONFIG1) & 0x13) != 0x03:
            raise NotImplementedError("fake ICM-42688-P models FIFO packet 3 only")
        if collecting and (self._b0(TMST_CONFIG) & 0x0D) != 0x01:
            # TMST_CONFIG (bank 0, 0x54): TMST_EN (bit 0), TMST_DELTA_EN (2), TMST_RES (3)
            raise NotImplementedError(
                "fake ICM-42688-P models the packets' absolute 1 us timestamp only "
                "(TMST_CONFIG: TMST_EN = 1, TMST_DELTA_EN = 0, TMST_RES = 0)"
            )
        capacity = FIFO_SIZE // PACKET_SIZE
        stop_on_full = (self._b0(FIFO_CONFIG) >> 6) >= 0b10
        take = ks[:0]
        dropped = 0
        if collecting:
            if stop_on_full:
                room = capacity - len(self._fifo) // PACKET_SIZE
                take = ks[:room]
                dropped = ks.size - take.size
            else:
                take = ks[-capacity:]
                dropped = max(0, len(self._fifo) // PACKET_SIZE + take.size - capacity)
                dropped += ks.size - take.size
            self.packets_dropped += dropped
        needed = take if take.size and take[-1] == ks[-1] else np.concatenate([take, ks[-1:]])
        t_ns = self._timer.times_ns(needed)
        reading = self.source.read(t_ns * 1e-9)
        accel, gyro = self._codes(t_ns, reading.accel, reading.gyro)
        temperature = np.asarray(reading.temperature, dtype=float)
        if take.size:
            self._push_packets(t_ns[: take.size], accel, gyro, temperature)
        if collecting:
            self._update_fifo_flags(dropped)
        self._latch_data_registers(accel[-1], gyro[-1], float(temperature[-1]))
        self._status |= 0x08  # DATA_RDY_INT

    def _codes(self, t_ns: np.ndarray, accel: np.ndarray, gyro: np.ndarray):
        # accel and gyro quantised side by side: one (n, 6) array, one LSB per column
        lsb = _lsb_row(self._b0(ACCEL_CONFIG0) >> 5, self._b0(GYRO_CONFIG0) >> 5)
        codes = quantise(np.concatenate((accel, gyro), axis=1), lsb, lo=-32767)
        a, g = codes[:, :3], codes[:, 3:]
        for part, on_ns, startup_s in (
            (a, self._accel_on_ns, ACCEL_STARTUP_S),
            (g, self._gyro_on_ns, GYRO_STARTUP_S),
        ):
            not_ready = self._not_ready(t_ns, on_ns, startup_s)
            if not_ready is not None:
                part[not_ready] = INVALID
        return a, g

    @staticmethod
    def _not_ready(t_ns: np.ndarray, on_ns: int | None, startup_s: float) -> np.ndarray | None:
        """Where the sensor is not started yet at ``t_ns`` (ascending); None: nowhere."""
        if on_ns is None:
            return np.ones(t_ns.shape, dtype=bool)
        ready_ns = on_ns + startup_s * 1e9
        if t_ns.size == 0 or t_ns[0] >= ready_ns:
            return None  # started before the first of these samples
        return t_ns < ready_ns

    def _push_packets(self, t_ns, accel, gyro, temperature) -> None:
        n = t_ns.size
        packets = np.zeros(n, dtype=_packet_dtype(self._big_endian_data()))
        packets["header"] = PACKET3_HEADER
        packets["accel"] = accel[:n]
        packets["gyro"] = gyro[:n]
        temp = np.rint((temperature[:n] - 25.0) * 2.07)
        np.maximum(temp, -128, out=temp)  # np.clip(temp, -128, 127), without its overhead
        np.minimum(temp, 127, out=temp)
        packets["temp"] = temp
        # the timestamp counts the chip's own microseconds: its oscillator runs
        # (1 + odr_error) fast, exactly as its ODR does
        chip_us = t_ns - self._reset_ns
        chip_us *= 1e-3
        chip_us *= 1.0 + self.source.odr_error
        np.floor(chip_us, out=chip_us)
        packets["tmst"] = chip_us.astype(np.int64) & 0xFFFF
        self._fifo += packets.tobytes()
        if len(self._fifo) > FIFO_SIZE:  # stream mode: the oldest packets go
            del self._fifo[: len(self._fifo) - FIFO_SIZE]

    def _update_fifo_flags(self, dropped: int) -> None:
        if dropped or len(self._fifo) >= FIFO_SIZE:
            self._status |= 0x02  # FIFO_FULL_INT
        watermark = self._b0(FIFO_CONFIG2) | ((self._b0(FIFO_CONFIG3) & 0x0F) << 8)
        level = len(self._fifo)
        if self._b0(INTF_CONFIG0) & 0x40:
            level //= PACKET_SIZE
        if watermark and level >= watermark:
            self._status |= 0x04  # FIFO_THS_INT

    def _latch_data_registers(self, accel: np.ndarray, gyro: np.ndarray, temp_c: float) -> None:
        # clipped, then rounded half to even: as int(np.clip(np.rint(...))) has it
        temp = round(min(max((temp_c - 25.0) * 132.48, -32768.0), 32767.0))
        _DATA_REGISTERS[self._big_endian_data()].pack_into(
            self._banks[0], TEMP_DATA1, temp, *accel.tolist(), *gyro.tolist()
        )
