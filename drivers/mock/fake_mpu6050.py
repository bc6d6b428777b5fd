"""Register-level emulation of an InvenSense MPU-6050 on the fake I2C bus.

What it models (addresses written here from the register map RM-MPU-6000A,
independently of the driver):

- reset values (PWR_MGMT_1 = 0x40: asleep), read-only registers, WHO_AM_I 0x68;
- PWR_MGMT_1.DEVICE_RESET: every register back to reset, FIFO emptied;
  SLEEP stops sampling;
- sample rate = gyro output rate / (1 + SMPLRT_DIV), the gyro output rate being
  8 kHz with DLPF_CFG 0 or 7 and 1 kHz otherwise, times (1 + source.odr_error),
  phase-continuous from wake-up or the last rate change;
- quantisation to FS_SEL / AFS_SEL (131 LSB/dps at +-250 dps ... 16.4 at +-2000;
  16384 LSB/g at +-2 g ... 2048 at +-16 g), round to nearest, int16 clipping;
- the FIFO: 1024 bytes, filled while USER_CTRL.FIFO_EN is set with the records
  FIFO_EN selects (accel 6 bytes, temperature 2, each gyro axis 2, in register
  order); when full, new bytes overwrite the oldest and INT_STATUS.FIFO_OFLOW_INT
  is set (if INT_ENABLE.FIFO_OFLOW_EN): 1024 is not a multiple of 12, so the
  FIFO is then misaligned, as on the real chip; USER_CTRL.FIFO_RESET empties it
  only when written with USER_CTRL.FIFO_EN = 0, as the register map says;
  FIFO_COUNTH/L big-endian (reading COUNTH latches COUNTL); FIFO_R_W (0x74) pops
  a byte per byte read (0xFF when empty);
- INT_STATUS (clear on read): FIFO_OFLOW_INT, DATA_RDY_INT (if enabled);
- data registers ACCEL_*OUT, TEMP_OUT = (T - 36.53) * 340, GYRO_*OUT with the
  latest sample.

- the accelerometer's 1 kHz output rate: at an 8 kHz sample rate each accelerometer
  value repeats until the next millisecond's (the gyro's are new every sample);
- the DLPF (``drivers.mock.dlpf``): the sensing element is read at the internal rate
  (1 kHz, the gyro 8 kHz with DLPF_CFG 0/7; the world draws its white noise for that
  rate) and each sensor's signal goes through a first-order low-pass of the register
  map's bandwidth and a delay that makes the table's group delay (e.g. DLPF_CFG 1,
  the driver's default: 184/188 Hz, 2.0/1.9 ms); output samples are every
  ``1 + SMPLRT_DIV`` internal ones, so a bandwidth above the output's Nyquist
  aliases, as on the chip. A 5 Hz DLPF passes 1/8 of the white noise.

Known differences from the datasheet, not modelled: the DLPF's exact response (the
register map gives only a bandwidth and a delay per setting; the model's -3 dB points
come out 153/156 Hz at DLPF_CFG 1 and 91/93 Hz at 2 (the fractional delay's linear
interpolation is a gentle low-pass too), the table's from DLPF_CFG 3 on; at DLPF_CFG 5 and 6
its group delay is its first-order
section's own, 15.4 and 31.3 ms, longer than the table's 13.8/13.4 and 19.0/18.6 ms);
the filter starts from its first input after a wake or a change of DLPF_CFG (the
chip's start-up transient is not documented); cycle mode, the auxiliary I2C master
(SLVx FIFO data), self-test, FSYNC. The sensing element's errors are the world's
(``drivers.mock.sensor_errors`` with ``common.specs.MPU_6050``): zero-g offsets
within +-50 mg (X, Y) and +-80 mg (Z), their change over 0..70 degC within +-35 mg
(X, Y) and +-60 mg (Z), as the product specification's accelerometer table says.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.mock.dlpf import ACCEL_INTERNAL_HZ, DLPF_TABLE, LowPassDelay, gyro_internal_hz
from drivers.mock.fake_i2c_chip import RegisterChip, SampleTimer, quantise
from drivers.mock.imu_source import ImuReading, ImuSource

G0 = 9.80665

SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
FIFO_EN = 0x23
INT_ENABLE = 0x38
INT_STATUS = 0x3A
ACCEL_XOUT_H = 0x3B
TEMP_OUT_H = 0x41
GYRO_XOUT_H = 0x43
USER_CTRL = 0x6A
PWR_MGMT_1 = 0x6B
FIFO_COUNTH = 0x72
FIFO_COUNTL = 0x73
FIFO_R_W = 0x74
WHO_AM_I = 0x75

RESET_VALUES = {PWR_MGMT_1: 0x40, WHO_AM_I: 0x68}
READ_ONLY = frozenset(range(0x3A, 0x61)) | {FIFO_COUNTH, FIFO_COUNTL, WHO_AM_I}
#: registers read as a stream (successive bytes pop the FIFO)
STREAM_REGISTERS: frozenset[int] = frozenset({FIFO_R_W})

ACCEL_LSB_PER_G = {0: 16384.0, 1: 8192.0, 2: 4096.0, 3: 2048.0}
GYRO_LSB_PER_DPS = {0: 131.0, 1: 65.5, 2: 32.8, 3: 16.4}
FIFO_SIZE = 1024


class FakeMpu6050(RegisterChip):
    """An MPU-6050 whose sensing element is ``source``; time from ``clock``."""

    def __init__(self, source: ImuSource, clock: Any) -> None:
        super().__init__(clock)
        self.source = source
        self._timer = SampleTimer()
        self.samples_generated = 0
        self.bytes_overwritten = 0
        self._device_reset()

    def _power_on_reset(self) -> None:
        self._device_reset()

    def _device_reset(self) -> None:
        self._regs = bytearray(256)
        for reg, value in RESET_VALUES.items():
            self._regs[reg] = value
        self._fifo = bytearray()
        self._status = 0
        self._count_latch: int | None = None
        self._timer.stop()
        self._rate: float | None = None
        self._accel_ms: tuple[int, np.ndarray] | None = None  # see _accel_at_1khz
        self._div = 1  # internal samples per output sample (1 + SMPLRT_DIV)
        self._filters: tuple[LowPassDelay, LowPassDelay] | None = None  # accel, gyro
        self._next_j = 0  # the first internal sample not yet through the filters

    @property
    def fifo_level_bytes(self) -> int:
        return len(self._fifo)

    def _record_layout(self) -> list[tuple[str, int]]:
        """(what, axis) of each int16 in a FIFO record, in register order."""
        en = self._regs[FIFO_EN]
        if en & 0x07:
            raise NotImplementedError("fake MPU-6050 has no auxiliary I2C slaves (SLVx_FIFO_EN)")
        layout = []
        if en & 0x08:
            layout += [("accel", 0), ("accel", 1), ("accel", 2)]
        if en & 0x80:
            layout.append(("temp", 0))
        for bit, axis in ((0x40, 0), (0x20, 1), (0x10, 2)):
            if en & bit:
                layout.append(("gyro", axis))
        return layout

    # -- bus-facing behaviour ----------------------------------------------------------------
    def stream_registers(self) -> frozenset[int]:
        return STREAM_REGISTERS

    def read_register(self, register: int) -> int:
        if register == INT_STATUS:
            value, self._status = self._status, 0
            return value
        if register == FIFO_COUNTH or (register == FIFO_COUNTL and self._count_latch is None):
            self._count_latch = len(self._fifo)
        if register == FIFO_COUNTH:
            return self._count_latch >> 8
        if register == FIFO_COUNTL:
            low, self._count_latch = self._count_latch & 0xFF, None
            return low
        return self._regs[register]

    def read_stream(self, register: int, length: int) -> bytes:
        out = bytes(self._fifo[:length])
        del self._fifo[:length]
        return out + b"\xff" * (length - len(out))

    def write_register(self, register: int, value: int) -> None:
        if register in READ_ONLY or register == FIFO_R_W:
            return
        if register == PWR_MGMT_1 and value & 0x80:
            self._device_reset()
            return
        if register == USER_CTRL:
            if value & 0x04 and not value & 0x40:  # FIFO_RESET while FIFO_EN = 0
                self._fifo.clear()
                self._count_latch = None
            value &= ~0x07  # the reset bits clear themselves
        self._regs[register] = value
        if register in (PWR_MGMT_1, SMPLRT_DIV, CONFIG):
            self._reconfigure_sampling()

    def _reconfigure_sampling(self) -> None:
        if self._regs[PWR_MGMT_1] & 0x40:  # SLEEP
            self._timer.stop()
            self._rate = None
            return
        dlpf = self._regs[CONFIG] & 0x07
        base = gyro_internal_hz(dlpf)
        rate = base / (1 + self._regs[SMPLRT_DIV])
        a_bw, a_delay, g_bw, g_delay = DLPF_TABLE[dlpf]
        fs = base * (1.0 + self.source.odr_error)
        filters = (
            LowPassDelay(a_bw, a_delay * 1e-3, ACCEL_INTERNAL_HZ * (1.0 + self.source.odr_error)),
            LowPassDelay(g_bw, g_delay * 1e-3, fs),
        )
        if base != ACCEL_INTERNAL_HZ:  # (8 kHz: the accelerometer passes; see _accel_at_1khz)
            filters = (LowPassDelay(a_bw, 0.0, fs), filters[1])
        same = self._filters is not None and all(
            (f.a, f.extra) == (g.a, g.extra) for f, g in zip(filters, self._filters, strict=True)
        )
        if not self._timer.running or rate != self._rate or not same:
            self._timer.start(self.clock.now_ns(), rate * (1.0 + self.source.odr_error))
            self._filters, self._next_j = filters, 0
        self._div = 1 + self._regs[SMPLRT_DIV]
        self._rate = rate

    # -- sampling -------------------------------------------------------------------------------
    def sync(self) -> None:
        ks = self._timer.due(self.clock.now_ns())
        if ks.size == 0:
            return
        self.samples_generated += ks.size
        collecting = bool(self._regs[USER_CTRL] & 0x40) and self._regs[FIFO_EN] != 0
        layout = self._record_layout() if collecting else []
        record = 2 * len(layout)
        # only the samples that can still be in the FIFO afterwards need computing
        take = ks[-(FIFO_SIZE // record + 1) :] if collecting else ks[:0]
        needed = take if take.size else ks[-1:]
        times_ns = self._timer.times_ns(needed)
        reading = self._filtered(needed)
        accel = self._accel_at_1khz(times_ns, reading.accel)
        a_lsb = G0 / ACCEL_LSB_PER_G[(self._regs[ACCEL_CONFIG] >> 3) & 0x03]
        g_lsb = (np.pi / 180.0) / GYRO_LSB_PER_DPS[(self._regs[GYRO_CONFIG] >> 3) & 0x03]
        codes = {
            "accel": quantise(accel, a_lsb),
            "gyro": quantise(reading.gyro, g_lsb),
            "temp": quantise((np.asarray(reading.temperature) - 36.53)[:, None], 1 / 340.0),
        }
        if collecting:
            self._push(ks.size, take.size, layout, codes)
        self._latch_data_registers(codes)
        if self._regs[INT_ENABLE] & 0x01:
            self._status |= 0x01  # DATA_RDY_INT

    def _filtered(self, ks: np.ndarray) -> ImuReading:
        """The output samples ``ks`` as the DLPF gives them: the sensing element read at
        the internal rate (``1 + SMPLRT_DIV`` internal samples per output sample, the
        same clock), through each sensor's filter (``drivers.mock.dlpf``). After a gap
        (samples that came and went unread) the filters restart a warm-up before the
        first needed sample: what they forgot is below 1e-6 of it."""
        assert self._filters is not None
        div = self._div
        j_first, j_last = int(ks[0]) * div, int(ks[-1]) * div
        warm = max(f.warmup for f in self._filters)
        j0 = self._next_j
        if j0 < j_first - warm:  # a gap: restart just early enough
            j0 = j_first - warm
            for f in self._filters:
                f.reset()
        j0 = max(j0, 1) if self._next_j == 0 else j0
        js = np.arange(j0, j_last + 1, dtype=np.int64)
        t_ns = self._timer.t0_ns + js * (self._timer.period_ns / div)
        raw = self.source.read(t_ns * 1e-9)
        self._next_j = j_last + 1
        pick = ks * div - j0
        accel = self._filters[0].process(raw.accel)[pick]
        gyro = self._filters[1].process(raw.gyro)[pick]
        return ImuReading(
            t_s=raw.t_s[pick], accel=accel, gyro=gyro, temperature=raw.temperature[pick]
        )

    def _accel_at_1khz(self, times_ns: np.ndarray, accel: np.ndarray) -> np.ndarray:
        """The register map (SMPLRT_DIV): the accelerometer's output rate is 1 kHz; at a
        faster sample rate (8 kHz gyro, DLPF_CFG 0 or 7) an accelerometer sample repeats
        until the next one: each sample holds the value of the first in its millisecond."""
        if self._rate is None or self._rate <= 1000.0 or times_ns.size == 0:
            self._accel_ms = None
            return accel
        ms = np.asarray(times_ns, dtype=np.int64) // 1_000_000
        first = np.r_[True, ms[1:] != ms[:-1]]
        idx = np.maximum.accumulate(np.where(first, np.arange(ms.size), 0))
        held = accel[idx].copy()
        if self._accel_ms is not None:  # (the millisecond the last batch ended in)
            held[ms == self._accel_ms[0]] = self._accel_ms[1]
        self._accel_ms = (int(ms[-1]), held[-1].copy())
        return held

    def _push(self, n_due: int, n_take: int, layout, codes) -> None:
        columns = np.stack([codes[what][:, axis] for what, axis in layout], axis=1)
        data = columns.astype(">i2").tobytes()
        skipped = (n_due - n_take) * columns.shape[1] * 2  # bytes that came and went
        self._fifo += data
        overflow = len(self._fifo) - FIFO_SIZE
        if overflow > 0:
            del self._fifo[:overflow]
        lost = max(overflow, 0) + skipped
        if lost:
            self.bytes_overwritten += lost
            if self._regs[INT_ENABLE] & 0x10:
                self._status |= 0x10  # FIFO_OFLOW_INT

    def _latch_data_registers(self, codes) -> None:
        r = self._regs
        for base, values in ((ACCEL_XOUT_H, codes["accel"][-1]), (GYRO_XOUT_H, codes["gyro"][-1])):
            r[base : base + 6] = values.astype(">i2").tobytes()
        r[TEMP_OUT_H : TEMP_OUT_H + 2] = codes["temp"][-1].astype(">i2").tobytes()
