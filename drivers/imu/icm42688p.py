"""TDK ICM-42688-P driver: FIFO packet 3 (accel + gyro + temp8 + timestamp) over I2C.

connect() does, in this order (each a single register write unless noted):

1. read WHO_AM_I (0x75) and expect 0x47 (if a previous session left another
   register bank selected, select bank 0 and read again);
2. DEVICE_CONFIG = SOFT_RESET_CONFIG, then wait 1 ms as the datasheet asks;
   read INT_STATUS to clear RESET_DONE_INT;
3. GYRO_CONFIG0 / ACCEL_CONFIG0: full-scale range and ODR;
   GYRO_ACCEL_CONFIG0: UI filter bandwidth for both sensors;
   optionally the anti-alias filters: bank 1 GYRO_CONFIG_STATIC3..5, bank 2
   ACCEL_CONFIG_STATIC2..4, back to bank 0;
4. INT_CONFIG1 = 0 (INT_ASYNC_RESET off, as the datasheet asks for the INT pins),
   INT_SOURCE0 = FIFO watermark and FIFO full on INT1;
5. FIFO_CONFIG1 = accel + gyro + temp (packet 3) with "watermark when >=";
   FIFO_CONFIG2/3 = watermark in bytes; FIFO_CONFIG = stop-on-full;
6. PWR_MGMT0 = gyro and accel in low-noise mode, then wait for the gyro start-up
   (30 ms typ.) and flush the FIFO, so no start-up packet (-32768) is ever read.

Stop-on-full keeps the oldest packets when the host is late: what is in the FIFO is
continuous, the loss is at its end, and the driver reports it and flushes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.imu import icm42688p_regs as regs
from drivers.imu.base import FifoImu
from drivers.imu.block import ImuBlock
from drivers.imu.icm42688p_regs import MAP
from drivers.imu.identity import KNOWN_WHO_AM_I, WHO_AM_I_REGISTER

CHIP = "ICM-42688-P"

#: FIFO packet 3, big-endian (INTF_CONFIG0 reset value): 16 bytes
PACKET3 = np.dtype(
    [
        ("header", "u1"),
        ("accel", ">i2", (3,)),
        ("gyro", ">i2", (3,)),
        ("temp", "i1"),
        ("tmst", ">u2"),
    ]
)
assert PACKET3.itemsize == regs.PACKET_BYTES

#: wait after turning the sensors on, before flushing the start-up packets
STARTUP_WAIT_S = 0.050
#: the drain's overflow flag
FIFO_FULL_INT = MAP["INT_STATUS"].field("FIFO_FULL_INT")


#: TMST_CONFIG as the driver sets it (its reset value: TMST_EN, TMST_FSYNC_EN, the
#: reserved bit 5; TMST_RES 0 = 1 us, TMST_DELTA_EN 0 = absolute)
TMST_CONFIG_VALUE = 0x23


@dataclass(frozen=True)
class Icm42688pSettings:
    """Settings of an ICM-42688-P, checked against the datasheet's tables.

    - ``odr_hz``: 12.5, 25, 50, 100, 200, 500, 1000 or 2000 (accel and gyro alike);
    - ``accel_range_g``: 2, 4, 8, 16; ``gyro_range_dps``: 15.625 ... 2000;
    - ``ui_filter_div``: UI filter bandwidth divisor, BW = ODR/2 for 2, otherwise
      max(400 Hz, ODR)/div for 4, 5, 8, 10, 16, 20, 40 (chip default 4);
    - ``aaf_bandwidth_hz``: anti-alias filter 3 dB bandwidth from the datasheet
      table (42 ... 3979 Hz) for both sensors, or None to keep the reset values
      (gyro 585 Hz, accel 1163 Hz);
    - ``fifo_watermark_samples``: FIFO level (packets) that raises the watermark
      interrupt on INT1, 1 ... 127.
    """

    odr_hz: float = 1000.0
    accel_range_g: float = 4
    gyro_range_dps: float = 250
    ui_filter_div: int = 4
    aaf_bandwidth_hz: int | None = None
    fifo_watermark_samples: int = 64

    def __post_init__(self) -> None:
        try:
            regs.I2C_ODRS.by_value(self.odr_hz, CHIP)
        except ValueError as exc:
            raise ValueError(
                f"{exc} (the chip also runs at 4-32 kHz, but 16-byte packets faster than "
                "about 2.7 kHz do not fit through a 400 kHz I2C bus)"
            ) from None
        regs.ACCEL_RANGES.by_value(self.accel_range_g, CHIP)
        regs.GYRO_RANGES.by_value(self.gyro_range_dps, CHIP)
        regs.UI_FILTERS.by_value(self.ui_filter_div, CHIP)
        if self.aaf_bandwidth_hz is not None:
            regs.AAF_BANDWIDTHS.by_value(self.aaf_bandwidth_hz, CHIP)
        capacity = regs.FIFO_BYTES // regs.PACKET_BYTES
        wm = self.fifo_watermark_samples
        if isinstance(wm, bool) or not isinstance(wm, int) or not 1 <= wm < capacity:
            raise ValueError(
                f"fifo_watermark_samples={wm!r} is not supported on the {CHIP}; "
                f"allowed: an integer 1..{capacity - 1}"
            )

    @property
    def ui_filter_bandwidth_hz(self) -> float:
        return regs.ui_filter_bandwidth_hz(self.ui_filter_div, self.odr_hz)


class Icm42688p(FifoImu):
    """TDK ICM-42688-P on I2C (address 0x68, or 0x69 with AD0 high)."""

    CHIP = CHIP
    WHO_AM_I = 0x47
    FIFO_BYTES = regs.FIFO_BYTES
    BYTES_PER_SAMPLE = regs.PACKET_BYTES
    REGS = regs
    SETTINGS = Icm42688pSettings
    HAS_CHIP_TIMESTAMP = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Same arguments as :class:`~drivers.imu.base.FifoImu`."""
        super().__init__(*args, **kwargs)
        self._bank: int | None = None  # unknown until the soft reset
        #: FIFO packets dropped because their header was not a packet-3 header
        self.invalid_packets = 0

    # -- register access with bank selection -------------------------------------------------
    def _select_bank(self, bank: int) -> None:
        if bank != self._bank:
            self._io.write(MAP["REG_BANK_SEL"].address, bank)
            self._bank = bank

    def _write(self, name: str, value: int) -> None:
        reg = MAP[name]
        self._select_bank(reg.bank)
        self._io.write(reg.address, value)

    def _read(self, name: str, length: int = 1) -> bytes:
        reg = MAP[name]
        self._select_bank(reg.bank)
        return self._io.read(reg.address, length)

    def _read_who_am_i(self) -> int:
        who = self._io.read(WHO_AM_I_REGISTER)[0]
        if who != self.WHO_AM_I and who not in KNOWN_WHO_AM_I:
            # REG_BANK_SEL is at 0x76 in every bank: a previous session may have left
            # bank 1..4 selected, where 0x75 is not WHO_AM_I.
            bank = self._io.read(MAP["REG_BANK_SEL"].address)[0]
            if 1 <= bank <= 4:
                self._io.write(MAP["REG_BANK_SEL"].address, 0)
                who = self._io.read(WHO_AM_I_REGISTER)[0]
        if who == self.WHO_AM_I:
            self._bank = 0
        return who

    # -- connect ------------------------------------------------------------------------------
    def _configure(self) -> None:
        s = self.settings
        self._write("DEVICE_CONFIG", MAP["DEVICE_CONFIG"].encode(SOFT_RESET_CONFIG=1))
        self._sleep(regs.SOFT_RESET_WAIT_S)
        self._bank = 0  # the reset selected bank 0
        self._read("INT_STATUS")  # clears RESET_DONE_INT

        odr = regs.I2C_ODRS.by_value(s.odr_hz).code
        gfs = regs.GYRO_RANGES.by_value(s.gyro_range_dps).code
        afs = regs.ACCEL_RANGES.by_value(s.accel_range_g).code
        ui = regs.UI_FILTERS.by_value(s.ui_filter_div).code
        self._write("GYRO_CONFIG0", MAP["GYRO_CONFIG0"].encode(GYRO_FS_SEL=gfs, GYRO_ODR=odr))
        self._write("ACCEL_CONFIG0", MAP["ACCEL_CONFIG0"].encode(ACCEL_FS_SEL=afs, ACCEL_ODR=odr))
        self._write(
            "GYRO_ACCEL_CONFIG0",
            MAP["GYRO_ACCEL_CONFIG0"].encode(ACCEL_UI_FILT_BW=ui, GYRO_UI_FILT_BW=ui),
        )
        if s.aaf_bandwidth_hz is not None:
            self._program_aaf(s.aaf_bandwidth_hz)

        self._write("INT_CONFIG1", 0x00)
        self._write(
            "INT_SOURCE0", MAP["INT_SOURCE0"].encode(FIFO_THS_INT1_EN=1, FIFO_FULL_INT1_EN=1)
        )
        # the packets' timestamp: the chip's absolute microsecond counter at each sample
        # (TMST_EN, TMST_RES 1 us, TMST_DELTA_EN off: the reset value 0x23, written
        # explicitly: the host counts lost samples with it, bench.timebase.ChipTicks)
        self._write("TMST_CONFIG", TMST_CONFIG_VALUE)
        self._write(
            "FIFO_CONFIG1",
            MAP["FIFO_CONFIG1"].encode(
                FIFO_WM_GT_TH=1, FIFO_TEMP_EN=1, FIFO_GYRO_EN=1, FIFO_ACCEL_EN=1
            ),
        )
        wm = s.fifo_watermark_samples * regs.PACKET_BYTES  # FIFO_COUNT_REC=0: bytes
        self._write("FIFO_CONFIG2", wm & 0xFF)
        self._write("FIFO_CONFIG3", wm >> 8)
        self._write("FIFO_CONFIG", MAP["FIFO_CONFIG"].encode(FIFO_MODE=regs.FIFO_MODE_STOP_ON_FULL))
        self._write(
            "PWR_MGMT0",
            MAP["PWR_MGMT0"].encode(GYRO_MODE=regs.GYRO_MODE_LN, ACCEL_MODE=regs.ACCEL_MODE_LN),
        )
        self._sleep(STARTUP_WAIT_S)
        self._restart_fifo()  # drops the start-up packets

    def _program_aaf(self, bandwidth_hz: int) -> None:
        delt = regs.AAF_BANDWIDTHS.by_value(bandwidth_hz).code
        deltsqr, bitshift = regs.AAF_COEFFICIENTS[delt]
        self._write("GYRO_CONFIG_STATIC3", MAP["GYRO_CONFIG_STATIC3"].encode(GYRO_AAF_DELT=delt))
        self._write("GYRO_CONFIG_STATIC4", deltsqr & 0xFF)
        self._write(
            "GYRO_CONFIG_STATIC5",
            MAP["GYRO_CONFIG_STATIC5"].encode(
                GYRO_AAF_BITSHIFT=bitshift, GYRO_AAF_DELTSQR_HI=deltsqr >> 8
            ),
        )
        self._write(
            "ACCEL_CONFIG_STATIC2",
            MAP["ACCEL_CONFIG_STATIC2"].encode(ACCEL_AAF_DELT=delt, ACCEL_AAF_DIS=0),
        )
        self._write("ACCEL_CONFIG_STATIC3", deltsqr & 0xFF)
        self._write(
            "ACCEL_CONFIG_STATIC4",
            MAP["ACCEL_CONFIG_STATIC4"].encode(
                ACCEL_AAF_BITSHIFT=bitshift, ACCEL_AAF_DELTSQR_HI=deltsqr >> 8
            ),
        )
        self._select_bank(0)

    def _restart_fifo(self) -> None:
        """Flush the FIFO and clear INT_STATUS: a full FIFO keeps setting FIFO_FULL_INT
        until the flush, which must not be taken for a new overflow."""
        self._write("SIGNAL_PATH_RESET", MAP["SIGNAL_PATH_RESET"].encode(FIFO_FLUSH=1))
        self._read("INT_STATUS")

    def _sleep_chip(self) -> None:
        # gyro and accel off (the datasheet wants the gyro on >= 45 ms before; a
        # session is always longer than that)
        self._write(
            "PWR_MGMT0", MAP["PWR_MGMT0"].encode(GYRO_MODE=regs.MODE_OFF, ACCEL_MODE=regs.MODE_OFF)
        )

    # -- reading --------------------------------------------------------------------------------
    def read_temperature_c(self) -> float:
        """Die temperature from TEMP_DATA1/0 (16 bits: T = raw/132.48 + 25)."""
        raw = int.from_bytes(self._read("TEMP_DATA1", 2), "big", signed=True)
        return raw / regs.TEMP_REG_LSB_PER_C + regs.TEMP_OFFSET_C

    def _drain(self) -> ImuBlock:
        t_before = self._now_ns()
        head = self._read("INT_STATUS", 3)  # INT_STATUS, FIFO_COUNTH, FIFO_COUNTL
        t_after = self._now_ns()
        t_ns = None if t_before is None else (t_before + t_after) // 2
        status, count = head[0], (head[1] << 8) | head[2]
        full = bool(FIFO_FULL_INT.decode(status)) or count >= self.FIFO_BYTES
        nbytes = min(count, self.FIFO_BYTES)
        nbytes -= nbytes % self.BYTES_PER_SAMPLE
        packets = np.frombuffer(self._read_fifo(nbytes), dtype=PACKET3)

        good = (packets["header"] & regs.PACKET3_HEADER_MASK) == regs.PACKET3_HEADER
        malformed = not bool(good.all())
        if malformed:  # keep what precedes the first bad header; the rest is misaligned
            keep = int(np.argmin(good))
            self.invalid_packets += packets.size - keep
            packets = packets[:keep]
        if full:
            self.overflows += 1
        if full or malformed:
            self._restart_fifo()
        return self._block(packets, overflow=full, fifo_reset=full or malformed, t_ns=t_ns)

    def _read_fifo(self, nbytes: int) -> bytes:
        parts = []
        address = MAP["FIFO_DATA"].address
        while nbytes > 0:
            chunk = min(nbytes, self.max_burst_bytes)
            parts.append(self._io.burst_read(address, chunk))
            nbytes -= chunk
        return b"".join(parts)

    def _block(
        self, packets: np.ndarray, *, overflow: bool, fifo_reset: bool, t_ns: int | None
    ) -> ImuBlock:
        raw_accel = packets["accel"].astype(np.int16)
        raw_gyro = packets["gyro"].astype(np.int16)
        a_lsb, g_lsb = self.accel_lsb, self.gyro_lsb
        accel = np.where(raw_accel == regs.INVALID_SAMPLE, np.nan, raw_accel * a_lsb)
        gyro = np.where(raw_gyro == regs.INVALID_SAMPLE, np.nan, raw_gyro * g_lsb)
        temperature = packets["temp"] / regs.TEMP_FIFO_LSB_PER_C + regs.TEMP_OFFSET_C
        return ImuBlock(
            accel=accel,
            gyro=gyro,
            temperature=temperature.astype(float),
            raw_accel=raw_accel,
            raw_gyro=raw_gyro,
            accel_lsb=a_lsb,
            gyro_lsb=g_lsb,
            chip_timestamp=packets["tmst"].astype(np.uint16),
            overflow=overflow,
            fifo_reset=fifo_reset,
            t_ns=t_ns,
        )
