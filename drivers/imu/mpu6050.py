"""InvenSense MPU-6050 driver: 12-byte accel+gyro FIFO records over I2C.

connect() does, in this order (single register writes):

1. read WHO_AM_I (0x75) and expect 0x68;
2. PWR_MGMT_1 = DEVICE_RESET, wait 100 ms; PWR_MGMT_1 = CLKSEL 1 (awake, PLL on the
   X gyro);
3. CONFIG = DLPF_CFG, SMPLRT_DIV, GYRO_CONFIG = FS_SEL, ACCEL_CONFIG = AFS_SEL;
4. INT_ENABLE = FIFO_OFLOW_EN, FIFO_EN = accel + X/Y/Z gyro;
5. wait the gyro start-up (30 ms typ.), USER_CTRL = FIFO_RESET (with FIFO_EN 0, as
   the register map requires), USER_CTRL = FIFO_EN, read INT_STATUS.

Each drain reads INT_STATUS..TEMP_OUT_L in one 9-byte burst (status and the
temperature, which is attached to every sample of the block), FIFO_COUNT, then the
whole records with one i2c_rdwr.

On overflow the MPU-6050 keeps writing and drops the oldest *bytes*; 1024 is not a
multiple of 12, so after an overflow no byte in the FIFO is known to start a record.
The driver then reports the overflow, resets the FIFO and returns an empty block.
For the same reason a FIFO read that needed a retry (a transfer may have popped
bytes before it failed) is discarded and the FIFO reset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.imu import mpu6050_regs as regs
from drivers.imu.base import FifoImu
from drivers.imu.block import ImuBlock
from drivers.imu.mpu6050_regs import MAP

CHIP = "MPU-6050"
STARTUP_WAIT_S = 0.050


def _allowed_odrs(base_hz: float) -> list[float]:
    return [base_hz / k for k in range(1, 257) if base_hz % k == 0 and base_hz / k <= 1000]


@dataclass(frozen=True)
class Mpu6050Settings:
    """Settings of an MPU-6050, checked against the register map.

    - ``odr_hz``: gyro output rate / (1 + SMPLRT_DIV), at most 1000 (the accel
      updates at 1 kHz): with the DLPF on (``dlpf_hz`` < 260) 1000, 500, 250, 200,
      125, 100, 50, 40, 25, 20, 10, 8, 5, 4; with 260 Hz (DLPF off, 8 kHz gyro
      rate) 1000, 800, 500, 400, 320, 250, 200, 160, 125, 100, 80, 64, 50, 40, 32;
    - ``accel_range_g``: 2, 4, 8, 16; ``gyro_range_dps``: 250, 500, 1000, 2000;
    - ``dlpf_hz``: accel bandwidth of the digital low-pass filter: 260, 184, 94,
      44, 21, 10, 5 (gyro: 256, 188, 98, 42, 20, 10, 5).
    """

    odr_hz: float = 1000.0
    accel_range_g: float = 4
    gyro_range_dps: float = 250
    dlpf_hz: int = 184

    def __post_init__(self) -> None:
        regs.ACCEL_RANGES.by_value(self.accel_range_g, CHIP)
        regs.GYRO_RANGES.by_value(self.gyro_range_dps, CHIP)
        dlpf = regs.DLPF.by_value(self.dlpf_hz, CHIP)
        base = regs.gyro_output_rate_hz(dlpf.code)
        allowed = _allowed_odrs(base)
        if isinstance(self.odr_hz, bool) or self.odr_hz not in allowed:
            listed = ", ".join(f"{v:g}" for v in sorted(allowed))
            raise ValueError(
                f"odr_hz={self.odr_hz!r} is not supported on the {CHIP} with "
                f"dlpf_hz={self.dlpf_hz}; allowed (Hz): {listed}"
            )

    @property
    def smplrt_div(self) -> int:
        base = regs.gyro_output_rate_hz(regs.DLPF.by_value(self.dlpf_hz).code)
        return round(base / self.odr_hz) - 1


class Mpu6050(FifoImu):
    """InvenSense MPU-6050 on I2C (address 0x68, or 0x69 with AD0 high)."""

    CHIP = CHIP
    WHO_AM_I = 0x68
    FIFO_BYTES = regs.FIFO_BYTES
    BYTES_PER_SAMPLE = regs.RECORD_BYTES
    REGS = regs
    SETTINGS = Mpu6050Settings

    def _write(self, name: str, value: int) -> None:
        self._io.write(MAP[name].address, value)

    def _read(self, name: str, length: int = 1) -> bytes:
        return self._io.read(MAP[name].address, length)

    # -- connect ------------------------------------------------------------------------------
    def _configure(self) -> None:
        s = self.settings
        self._write("PWR_MGMT_1", MAP["PWR_MGMT_1"].encode(DEVICE_RESET=1))
        self._sleep(regs.DEVICE_RESET_WAIT_S)
        self._write("PWR_MGMT_1", MAP["PWR_MGMT_1"].encode(CLKSEL=regs.CLKSEL_PLL_XGYRO))
        self._write("CONFIG", MAP["CONFIG"].encode(DLPF_CFG=regs.DLPF.by_value(s.dlpf_hz).code))
        self._write("SMPLRT_DIV", s.smplrt_div)
        fs = regs.GYRO_RANGES.by_value(s.gyro_range_dps).code
        afs = regs.ACCEL_RANGES.by_value(s.accel_range_g).code
        self._write("GYRO_CONFIG", MAP["GYRO_CONFIG"].encode(FS_SEL=fs))
        self._write("ACCEL_CONFIG", MAP["ACCEL_CONFIG"].encode(AFS_SEL=afs))
        self._write("INT_ENABLE", MAP["INT_ENABLE"].encode(FIFO_OFLOW_EN=1))
        self._write(
            "FIFO_EN",
            MAP["FIFO_EN"].encode(XG_FIFO_EN=1, YG_FIFO_EN=1, ZG_FIFO_EN=1, ACCEL_FIFO_EN=1),
        )
        self._sleep(STARTUP_WAIT_S)
        self._restart_fifo()

    def _restart_fifo(self) -> None:
        """Empty the FIFO and clear INT_STATUS: a full FIFO keeps overflowing (and setting
        FIFO_OFLOW_INT) until the reset, which must not be taken for a new overflow."""
        self._write("USER_CTRL", MAP["USER_CTRL"].encode(FIFO_RESET=1))  # FIFO_EN must be 0
        self._write("USER_CTRL", MAP["USER_CTRL"].encode(FIFO_EN=1))
        self._read("INT_STATUS")

    def _sleep_chip(self) -> None:
        self._write("USER_CTRL", 0x00)
        self._write("PWR_MGMT_1", MAP["PWR_MGMT_1"].encode(SLEEP=1))

    # -- reading --------------------------------------------------------------------------------
    def read_temperature_c(self) -> float:
        """Die temperature from TEMP_OUT_H/L (T = raw/340 + 36.53)."""
        raw = int.from_bytes(self._read("TEMP_OUT_H", 2), "big", signed=True)
        return raw / regs.TEMP_LSB_PER_C + regs.TEMP_OFFSET_C

    def _drain(self) -> ImuBlock:
        head = self._read("INT_STATUS", 9)  # INT_STATUS, ACCEL_XOUT_H..ZOUT_L, TEMP_OUT_H/L
        status = head[0]
        temp_c = int.from_bytes(head[7:9], "big", signed=True) / regs.TEMP_LSB_PER_C
        temp_c += regs.TEMP_OFFSET_C
        t_before = self._now_ns()
        count_bytes = self._read("FIFO_COUNTH", 2)
        t_after = self._now_ns()
        t_ns = None if t_before is None else (t_before + t_after) // 2
        count = (count_bytes[0] << 8) | count_bytes[1]
        overflow = bool(MAP["INT_STATUS"].decode(status, "FIFO_OFLOW_INT"))
        overflow = overflow or count >= self.FIFO_BYTES
        if overflow:
            self.overflows += 1
            self._restart_fifo()
            return ImuBlock.empty(
                self.accel_lsb,
                self.gyro_lsb,
                with_timestamp=False,
                overflow=True,
                fifo_reset=True,
                t_ns=t_ns,
            )
        nbytes = count - count % self.BYTES_PER_SAMPLE
        retries_before = self.bus_retries
        data = self._read_fifo(nbytes)
        if self.bus_retries != retries_before:
            self._restart_fifo()
            return ImuBlock.empty(
                self.accel_lsb, self.gyro_lsb, with_timestamp=False, fifo_reset=True, t_ns=t_ns
            )
        raw = np.frombuffer(data, dtype=">i2").reshape(-1, 6).astype(np.int16)
        raw_accel, raw_gyro = raw[:, :3], raw[:, 3:]
        a_lsb, g_lsb = self.accel_lsb, self.gyro_lsb
        return ImuBlock(
            accel=raw_accel * a_lsb,
            gyro=raw_gyro * g_lsb,
            temperature=np.full(raw.shape[0], temp_c),
            raw_accel=raw_accel,
            raw_gyro=raw_gyro,
            accel_lsb=a_lsb,
            gyro_lsb=g_lsb,
            chip_timestamp=None,
            overflow=False,
            fifo_reset=False,
            t_ns=t_ns,
        )

    def _read_fifo(self, nbytes: int) -> bytes:
        parts = []
        address = MAP["FIFO_R_W"].address
        while nbytes > 0:
            chunk = min(nbytes, self.max_burst_bytes)
            parts.append(self._io.burst_read(address, chunk))
            nbytes -= chunk
        return b"".join(parts)
