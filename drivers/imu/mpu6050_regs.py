"""InvenSense MPU-6050 register map and option tables (register map RM-MPU-6000A)."""

from __future__ import annotations

from drivers.imu.regmap import Field, OptionTable, Register, RegisterMap

F, R = Field, Register

MAP = RegisterMap(
    "MPU-6050",
    [
        R("SMPLRT_DIV", 0x19, 0, 0x00, "rw", (F("SMPLRT_DIV", 0, 8),)),
        R("CONFIG", 0x1A, 0, 0x00, "rw", (F("EXT_SYNC_SET", 3, 3), F("DLPF_CFG", 0, 3))),
        R(
            "GYRO_CONFIG",
            0x1B,
            0,
            0x00,
            "rw",
            (F("XG_ST", 7), F("YG_ST", 6), F("ZG_ST", 5), F("FS_SEL", 3, 2)),
        ),
        R(
            "ACCEL_CONFIG",
            0x1C,
            0,
            0x00,
            "rw",
            (F("XA_ST", 7), F("YA_ST", 6), F("ZA_ST", 5), F("AFS_SEL", 3, 2)),
        ),
        R(
            "FIFO_EN",
            0x23,
            0,
            0x00,
            "rw",
            (
                F("TEMP_FIFO_EN", 7),
                F("XG_FIFO_EN", 6),
                F("YG_FIFO_EN", 5),
                F("ZG_FIFO_EN", 4),
                F("ACCEL_FIFO_EN", 3),
                F("SLV2_FIFO_EN", 2),
                F("SLV1_FIFO_EN", 1),
                F("SLV0_FIFO_EN", 0),
            ),
        ),
        R(
            "INT_PIN_CFG",
            0x37,
            0,
            0x00,
            "rw",
            (
                F("INT_LEVEL", 7),
                F("INT_OPEN", 6),
                F("LATCH_INT_EN", 5),
                F("INT_RD_CLEAR", 4),
                F("FSYNC_INT_LEVEL", 3),
                F("FSYNC_INT_EN", 2),
                F("I2C_BYPASS_EN", 1),
            ),
        ),
        R(
            "INT_ENABLE",
            0x38,
            0,
            0x00,
            "rw",
            (F("FIFO_OFLOW_EN", 4), F("I2C_MST_INT_EN", 3), F("DATA_RDY_EN", 0)),
        ),
        R(
            "INT_STATUS",
            0x3A,
            0,
            0x00,
            "rc",
            (F("FIFO_OFLOW_INT", 4), F("I2C_MST_INT", 3), F("DATA_RDY_INT", 0)),
        ),
        R("ACCEL_XOUT_H", 0x3B, 0, 0x00, "r"),
        R("ACCEL_XOUT_L", 0x3C, 0, 0x00, "r"),
        R("ACCEL_YOUT_H", 0x3D, 0, 0x00, "r"),
        R("ACCEL_YOUT_L", 0x3E, 0, 0x00, "r"),
        R("ACCEL_ZOUT_H", 0x3F, 0, 0x00, "r"),
        R("ACCEL_ZOUT_L", 0x40, 0, 0x00, "r"),
        R("TEMP_OUT_H", 0x41, 0, 0x00, "r"),
        R("TEMP_OUT_L", 0x42, 0, 0x00, "r"),
        R("GYRO_XOUT_H", 0x43, 0, 0x00, "r"),
        R("GYRO_XOUT_L", 0x44, 0, 0x00, "r"),
        R("GYRO_YOUT_H", 0x45, 0, 0x00, "r"),
        R("GYRO_YOUT_L", 0x46, 0, 0x00, "r"),
        R("GYRO_ZOUT_H", 0x47, 0, 0x00, "r"),
        R("GYRO_ZOUT_L", 0x48, 0, 0x00, "r"),
        R(
            "SIGNAL_PATH_RESET",
            0x68,
            0,
            0x00,
            "rw",
            (F("GYRO_RESET", 2), F("ACCEL_RESET", 1), F("TEMP_RESET", 0)),
        ),
        R(
            "USER_CTRL",
            0x6A,
            0,
            0x00,
            "rw",
            (
                F("FIFO_EN", 6),
                F("I2C_MST_EN", 5),
                F("I2C_IF_DIS", 4),
                F("FIFO_RESET", 2),
                F("I2C_MST_RESET", 1),
                F("SIG_COND_RESET", 0),
            ),
        ),
        R(
            "PWR_MGMT_1",
            0x6B,
            0,
            0x40,
            "rw",
            (
                F("DEVICE_RESET", 7),
                F("SLEEP", 6),
                F("CYCLE", 5),
                F("TEMP_DIS", 3),
                F("CLKSEL", 0, 3),
            ),
        ),
        R(
            "PWR_MGMT_2",
            0x6C,
            0,
            0x00,
            "rw",
            (
                F("LP_WAKE_CTRL", 6, 2),
                F("STBY_XA", 5),
                F("STBY_YA", 4),
                F("STBY_ZA", 3),
                F("STBY_XG", 2),
                F("STBY_YG", 1),
                F("STBY_ZG", 0),
            ),
        ),
        # reading FIFO_COUNTH latches the pair: read both in one burst
        R("FIFO_COUNTH", 0x72, 0, 0x00, "r"),
        R("FIFO_COUNTL", 0x73, 0, 0x00, "r"),
        R("FIFO_R_W", 0x74, 0, 0x00, "rw"),
        R("WHO_AM_I", 0x75, 0, 0x68, "r", (F("WHO_AM_I", 1, 6),)),
    ],
)

CLKSEL_PLL_XGYRO = 1  # PLL with the X gyro as reference: recommended over the 8 MHz RC

ACCEL_RANGES = OptionTable(
    "accel_range_g",
    "g",
    [
        ("RANGE_2G", 0, 2, 16384.0),
        ("RANGE_4G", 1, 4, 8192.0),
        ("RANGE_8G", 2, 8, 4096.0),
        ("RANGE_16G", 3, 16, 2048.0),
    ],
)

GYRO_RANGES = OptionTable(
    "gyro_range_dps",
    "dps",
    [
        ("RANGE_250DPS", 0, 250, 131.0),
        ("RANGE_500DPS", 1, 500, 65.5),
        ("RANGE_1000DPS", 2, 1000, 32.8),
        ("RANGE_2000DPS", 3, 2000, 16.4),
    ],
)

#: DLPF_CFG: (name, code, accel bandwidth Hz). Gyro bandwidths: 256, 188, 98, 42, 20,
#: 10, 5 Hz. With code 0 the gyro output rate is 8 kHz, otherwise 1 kHz; the sample
#: rate is gyro output rate / (1 + SMPLRT_DIV).
DLPF = OptionTable(
    "dlpf_hz",
    "Hz, accel bandwidth",
    [
        ("DLPF_260HZ", 0, 260),
        ("DLPF_184HZ", 1, 184),
        ("DLPF_94HZ", 2, 94),
        ("DLPF_44HZ", 3, 44),
        ("DLPF_21HZ", 4, 21),
        ("DLPF_10HZ", 5, 10),
        ("DLPF_5HZ", 6, 5),
    ],
)
GYRO_BANDWIDTH_HZ = {0: 256, 1: 188, 2: 98, 3: 42, 4: 20, 5: 10, 6: 5}


def gyro_output_rate_hz(dlpf_cfg: int) -> float:
    return 8000.0 if dlpf_cfg in (0, 7) else 1000.0


FIFO_BYTES = 1024
#: FIFO record with ACCEL_FIFO_EN and X/Y/Z G_FIFO_EN: accel X,Y,Z then gyro X,Y,Z,
#: big-endian int16 (the order of their registers, 0x3B..0x40 then 0x43..0x48)
RECORD_BYTES = 12

TEMP_LSB_PER_C = 340.0  # T = TEMP_OUT / 340 + 36.53
TEMP_OFFSET_C = 36.53

DEVICE_RESET_WAIT_S = 0.100  # the register map's reset sequence waits 100 ms
GYRO_STARTUP_S = 0.030  # gyro start-up time (typ.)
