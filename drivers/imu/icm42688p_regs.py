"""TDK ICM-42688-P register map and option tables (datasheet DS-000347).

Only the registers this driver touches or reads are declared, with their reset
values. Banks: most registers are in bank 0; the gyro anti-alias filter lives in
bank 1 and the accel one in bank 2, reached through REG_BANK_SEL (0x76, present in
every bank, declared once here in bank 0).
"""

from __future__ import annotations

from drivers.imu.regmap import Field, OptionTable, Register, RegisterMap

F, R = Field, Register

MAP = RegisterMap(
    "ICM-42688-P",
    [
        # ---- bank 0 ----------------------------------------------------------------
        R("DEVICE_CONFIG", 0x11, 0, 0x00, "rw", (F("SPI_MODE", 4), F("SOFT_RESET_CONFIG", 0))),
        R(
            "DRIVE_CONFIG",
            0x13,
            0,
            0x05,
            "rw",
            (F("I2C_SLEW_RATE", 3, 3), F("SPI_SLEW_RATE", 0, 3)),
        ),
        R(
            "INT_CONFIG",
            0x14,
            0,
            0x00,
            "rw",
            (
                F("INT2_MODE", 5),
                F("INT2_DRIVE_CIRCUIT", 4),
                F("INT2_POLARITY", 3),
                F("INT1_MODE", 2),
                F("INT1_DRIVE_CIRCUIT", 1),
                F("INT1_POLARITY", 0),
            ),
        ),
        R("FIFO_CONFIG", 0x16, 0, 0x00, "rw", (F("FIFO_MODE", 6, 2),)),
        R("TEMP_DATA1", 0x1D, 0, 0x80, "r"),
        R("TEMP_DATA0", 0x1E, 0, 0x00, "r"),
        R("ACCEL_DATA_X1", 0x1F, 0, 0x80, "r"),
        R("ACCEL_DATA_X0", 0x20, 0, 0x00, "r"),
        R("ACCEL_DATA_Y1", 0x21, 0, 0x80, "r"),
        R("ACCEL_DATA_Y0", 0x22, 0, 0x00, "r"),
        R("ACCEL_DATA_Z1", 0x23, 0, 0x80, "r"),
        R("ACCEL_DATA_Z0", 0x24, 0, 0x00, "r"),
        R("GYRO_DATA_X1", 0x25, 0, 0x80, "r"),
        R("GYRO_DATA_X0", 0x26, 0, 0x00, "r"),
        R("GYRO_DATA_Y1", 0x27, 0, 0x80, "r"),
        R("GYRO_DATA_Y0", 0x28, 0, 0x00, "r"),
        R("GYRO_DATA_Z1", 0x29, 0, 0x80, "r"),
        R("GYRO_DATA_Z0", 0x2A, 0, 0x00, "r"),
        R("TMST_FSYNCH", 0x2B, 0, 0x00, "r"),
        R("TMST_FSYNCL", 0x2C, 0, 0x00, "r"),
        R(
            "INT_STATUS",
            0x2D,
            0,
            0x10,
            "rc",
            (
                F("UI_FSYNC_INT", 6),
                F("PLL_RDY_INT", 5),
                F("RESET_DONE_INT", 4),
                F("DATA_RDY_INT", 3),
                F("FIFO_THS_INT", 2),
                F("FIFO_FULL_INT", 1),
                F("AGC_RDY_INT", 0),
            ),
        ),
        # reading FIFO_COUNTH latches both halves: read the pair in one burst
        R("FIFO_COUNTH", 0x2E, 0, 0x00, "r"),
        R("FIFO_COUNTL", 0x2F, 0, 0x00, "r"),
        R("FIFO_DATA", 0x30, 0, 0xFF, "r"),
        R(
            "SIGNAL_PATH_RESET",
            0x4B,
            0,
            0x00,
            "rw",
            (
                F("DMP_INIT_EN", 6),
                F("DMP_MEM_RESET_EN", 5),
                F("ABORT_AND_RESET", 3),
                F("TMST_STROBE", 2),
                F("FIFO_FLUSH", 1),
            ),
        ),
        R(
            "INTF_CONFIG0",
            0x4C,
            0,
            0x30,
            "rw",
            (
                F("FIFO_HOLD_LAST_DATA_EN", 7),
                F("FIFO_COUNT_REC", 6),
                F("FIFO_COUNT_ENDIAN", 5),
                F("SENSOR_DATA_ENDIAN", 4),
                F("UI_SIFS_CFG", 0, 2),
            ),
        ),
        R(
            "INTF_CONFIG1",
            0x4D,
            0,
            0x91,
            "rw",
            (F("ACCEL_LP_CLK_SEL", 3), F("RTC_MODE", 2), F("CLKSEL", 0, 2)),
        ),
        R(
            "PWR_MGMT0",
            0x4E,
            0,
            0x00,
            "rw",
            (F("TEMP_DIS", 5), F("IDLE", 4), F("GYRO_MODE", 2, 2), F("ACCEL_MODE", 0, 2)),
        ),
        R("GYRO_CONFIG0", 0x4F, 0, 0x06, "rw", (F("GYRO_FS_SEL", 5, 3), F("GYRO_ODR", 0, 4))),
        R("ACCEL_CONFIG0", 0x50, 0, 0x06, "rw", (F("ACCEL_FS_SEL", 5, 3), F("ACCEL_ODR", 0, 4))),
        R(
            "GYRO_CONFIG1",
            0x51,
            0,
            0x16,
            "rw",
            (F("TEMP_FILT_BW", 5, 3), F("GYRO_UI_FILT_ORD", 2, 2), F("GYRO_DEC2_M2_ORD", 0, 2)),
        ),
        R(
            "GYRO_ACCEL_CONFIG0",
            0x52,
            0,
            0x11,
            "rw",
            (F("ACCEL_UI_FILT_BW", 4, 4), F("GYRO_UI_FILT_BW", 0, 4)),
        ),
        R(
            "ACCEL_CONFIG1",
            0x53,
            0,
            0x0D,
            "rw",
            (F("ACCEL_UI_FILT_ORD", 3, 2), F("ACCEL_DEC2_M2_ORD", 1, 2)),
        ),
        R(
            "TMST_CONFIG",
            0x54,
            0,
            0x23,
            "rw",
            (
                F("TMST_TO_REGS_EN", 4),
                F("TMST_RES", 3),
                F("TMST_DELTA_EN", 2),
                F("TMST_FSYNC_EN", 1),
                F("TMST_EN", 0),
            ),
        ),
        R(
            "FIFO_CONFIG1",
            0x5F,
            0,
            0x00,
            "rw",
            (
                F("FIFO_RESUME_PARTIAL_RD", 6),
                F("FIFO_WM_GT_TH", 5),
                F("FIFO_HIRES_EN", 4),
                F("FIFO_TMST_FSYNC_EN", 3),
                F("FIFO_TEMP_EN", 2),
                F("FIFO_GYRO_EN", 1),
                F("FIFO_ACCEL_EN", 0),
            ),
        ),
        R("FIFO_CONFIG2", 0x60, 0, 0x00, "rw", (F("FIFO_WM_LO", 0, 8),)),
        R("FIFO_CONFIG3", 0x61, 0, 0x00, "rw", (F("FIFO_WM_HI", 0, 4),)),
        R(
            "INT_CONFIG1",
            0x64,
            0,
            0x10,
            "rw",
            (F("INT_TPULSE_DURATION", 6), F("INT_TDEASSERT_DISABLE", 5), F("INT_ASYNC_RESET", 4)),
        ),
        R(
            "INT_SOURCE0",
            0x65,
            0,
            0x10,
            "rw",
            (
                F("UI_FSYNC_INT1_EN", 6),
                F("PLL_RDY_INT1_EN", 5),
                F("RESET_DONE_INT1_EN", 4),
                F("UI_DRDY_INT1_EN", 3),
                F("FIFO_THS_INT1_EN", 2),
                F("FIFO_FULL_INT1_EN", 1),
                F("UI_AGC_RDY_INT1_EN", 0),
            ),
        ),
        R("FIFO_LOST_PKT0", 0x6C, 0, 0x00, "r"),
        R("FIFO_LOST_PKT1", 0x6D, 0, 0x00, "r"),
        R("WHO_AM_I", 0x75, 0, 0x47, "r"),
        R("REG_BANK_SEL", 0x76, 0, 0x00, "rw", (F("BANK_SEL", 0, 3),)),
        # ---- bank 1: gyro anti-alias filter ------------------------------------------
        R(
            "GYRO_CONFIG_STATIC2",
            0x0B,
            1,
            0xA0,
            "rw",
            (F("GYRO_AAF_DIS", 1), F("GYRO_NF_DIS", 0)),
        ),
        R("GYRO_CONFIG_STATIC3", 0x0C, 1, 0x0D, "rw", (F("GYRO_AAF_DELT", 0, 6),)),
        R("GYRO_CONFIG_STATIC4", 0x0D, 1, 0xAA, "rw", (F("GYRO_AAF_DELTSQR_LO", 0, 8),)),
        R(
            "GYRO_CONFIG_STATIC5",
            0x0E,
            1,
            0x80,
            "rw",
            (F("GYRO_AAF_BITSHIFT", 4, 4), F("GYRO_AAF_DELTSQR_HI", 0, 4)),
        ),
        # ---- bank 2: accel anti-alias filter ------------------------------------------
        R(
            "ACCEL_CONFIG_STATIC2",
            0x03,
            2,
            0x30,
            "rw",
            (F("ACCEL_AAF_DELT", 1, 6), F("ACCEL_AAF_DIS", 0)),
        ),
        R("ACCEL_CONFIG_STATIC3", 0x04, 2, 0x40, "rw", (F("ACCEL_AAF_DELTSQR_LO", 0, 8),)),
        R(
            "ACCEL_CONFIG_STATIC4",
            0x05,
            2,
            0x62,
            "rw",
            (F("ACCEL_AAF_BITSHIFT", 4, 4), F("ACCEL_AAF_DELTSQR_HI", 0, 4)),
        ),
    ],
)

# ---- field values --------------------------------------------------------------------
FIFO_MODE_BYPASS = 0b00
FIFO_MODE_STREAM = 0b01
FIFO_MODE_STOP_ON_FULL = 0b10  # 0b11 is also stop-on-full
MODE_OFF = 0b00
GYRO_MODE_LN = 0b11
ACCEL_MODE_LN = 0b11

# ---- option tables: (name, code, value, sensitivity) --------------------------------
ACCEL_RANGES = OptionTable(
    "accel_range_g",
    "g",
    [
        ("RANGE_16G", 0b000, 16, 2048.0),
        ("RANGE_8G", 0b001, 8, 4096.0),
        ("RANGE_4G", 0b010, 4, 8192.0),
        ("RANGE_2G", 0b011, 2, 16384.0),
    ],
)

GYRO_RANGES = OptionTable(
    "gyro_range_dps",
    "dps",
    [
        ("RANGE_2000DPS", 0b000, 2000, 16.4),
        ("RANGE_1000DPS", 0b001, 1000, 32.8),
        ("RANGE_500DPS", 0b010, 500, 65.5),
        ("RANGE_250DPS", 0b011, 250, 131.0),
        ("RANGE_125DPS", 0b100, 125, 262.0),
        ("RANGE_62_5DPS", 0b101, 62.5, 524.3),
        ("RANGE_31_25DPS", 0b110, 31.25, 1048.6),
        ("RANGE_15_625DPS", 0b111, 15.625, 2097.2),
    ],
)

#: every GYRO_ODR / ACCEL_ODR code the chip has in low-noise mode (Hz)
ODR_CODES = OptionTable(
    "odr_hz",
    "Hz",
    [
        ("ODR_32KHZ", 0b0001, 32000),
        ("ODR_16KHZ", 0b0010, 16000),
        ("ODR_8KHZ", 0b0011, 8000),
        ("ODR_4KHZ", 0b0100, 4000),
        ("ODR_2KHZ", 0b0101, 2000),
        ("ODR_1KHZ", 0b0110, 1000),
        ("ODR_200HZ", 0b0111, 200),
        ("ODR_100HZ", 0b1000, 100),
        ("ODR_50HZ", 0b1001, 50),
        ("ODR_25HZ", 0b1010, 25),
        ("ODR_12_5HZ", 0b1011, 12.5),
        ("ODR_500HZ", 0b1111, 500),
    ],
)

#: the ODRs the driver accepts: 16-byte packets above ~2.7 kHz do not fit a 400 kHz bus
I2C_ODRS = OptionTable(
    "odr_hz", "Hz", [(o.name, o.code, o.value) for o in ODR_CODES if o.value <= 2000]
)

#: UI filter (GYRO_ACCEL_CONFIG0), low-noise mode: code -> divisor of the bandwidth.
#: Code 0 gives BW = ODR/2; codes 1..7 give BW = max(400 Hz, ODR)/divisor.
UI_FILTERS = OptionTable(
    "ui_filter_div",
    "divisor",
    [
        ("BW_ODR_DIV_2", 0, 2),
        ("BW_MAX400_ODR_DIV_4", 1, 4),
        ("BW_MAX400_ODR_DIV_5", 2, 5),
        ("BW_MAX400_ODR_DIV_8", 3, 8),
        ("BW_MAX400_ODR_DIV_10", 4, 10),
        ("BW_MAX400_ODR_DIV_16", 5, 16),
        ("BW_MAX400_ODR_DIV_20", 6, 20),
        ("BW_MAX400_ODR_DIV_40", 7, 40),
    ],
)


def ui_filter_bandwidth_hz(div: int, odr_hz: float) -> float:
    """-3 dB bandwidth of the UI filter for divisor ``div`` at ``odr_hz``."""
    return odr_hz / 2 if div == 2 else max(400.0, odr_hz) / div


#: anti-alias filter programming (datasheet section 5.3): (3 dB bandwidth Hz, DELT,
#: DELTSQR, BITSHIFT). Reset values: gyro 585 Hz (DELT 13), accel 1163 Hz (DELT 24).
AAF_PROGRAMMING: tuple[tuple[int, int, int, int], ...] = (
    (42, 1, 1, 15), (84, 2, 4, 13), (126, 3, 9, 12), (170, 4, 16, 11),
    (213, 5, 25, 10), (258, 6, 36, 10), (303, 7, 49, 9), (348, 8, 64, 9),
    (394, 9, 81, 9), (441, 10, 100, 8), (488, 11, 122, 8), (536, 12, 144, 8),
    (585, 13, 170, 8), (634, 14, 196, 7), (684, 15, 224, 7), (734, 16, 256, 7),
    (785, 17, 288, 7), (837, 18, 324, 7), (890, 19, 360, 6), (943, 20, 400, 6),
    (997, 21, 440, 6), (1051, 22, 488, 6), (1107, 23, 528, 6), (1163, 24, 576, 6),
    (1220, 25, 624, 6), (1277, 26, 680, 6), (1336, 27, 736, 5), (1395, 28, 784, 5),
    (1454, 29, 848, 5), (1515, 30, 896, 5), (1577, 31, 960, 5), (1639, 32, 1024, 5),
    (1702, 33, 1088, 5), (1766, 34, 1152, 5), (1830, 35, 1232, 5), (1896, 36, 1296, 5),
    (1962, 37, 1376, 4), (2029, 38, 1440, 4), (2097, 39, 1536, 4), (2166, 40, 1600, 4),
    (2235, 41, 1696, 4), (2306, 42, 1760, 4), (2377, 43, 1856, 4), (2449, 44, 1952, 4),
    (2522, 45, 2016, 4), (2596, 46, 2112, 4), (2671, 47, 2208, 4), (2746, 48, 2304, 4),
    (2823, 49, 2400, 4), (2900, 50, 2496, 4), (2978, 51, 2592, 4), (3057, 52, 2720, 4),
    (3137, 53, 2816, 3), (3217, 54, 2944, 3), (3299, 55, 3008, 3), (3381, 56, 3136, 3),
    (3464, 57, 3264, 3), (3548, 58, 3392, 3), (3633, 59, 3456, 3), (3718, 60, 3584, 3),
    (3805, 61, 3712, 3), (3892, 62, 3840, 3), (3979, 63, 3968, 3),
)  # fmt: skip

AAF_BANDWIDTHS = OptionTable(
    "aaf_bandwidth_hz", "Hz", [(f"AAF_{hz}HZ", delt, hz) for hz, delt, _, _ in AAF_PROGRAMMING]
)
#: DELT -> (DELTSQR, BITSHIFT)
AAF_COEFFICIENTS = {delt: (sq, shift) for _, delt, sq, shift in AAF_PROGRAMMING}

# ---- FIFO packet 3 ---------------------------------------------------------------------
FIFO_BYTES = 2048
PACKET_BYTES = 16
#: header of a packet 3 (accel + gyro, 16-bit, ODR timestamp), ignoring the two
#: "ODR changed" bits: HEADER_ACCEL | HEADER_GYRO | HEADER_TIMESTAMP_FSYNC=0b10
PACKET3_HEADER = 0x68
PACKET3_HEADER_MASK = 0xFC
#: value of a 16-bit FIFO sample that carries no valid data
INVALID_SAMPLE = -32768

# ---- temperature -----------------------------------------------------------------------
TEMP_FIFO_LSB_PER_C = 2.07  # FIFO temp8: T = raw / 2.07 + 25
TEMP_REG_LSB_PER_C = 132.48  # TEMP_DATA 16-bit: T = raw / 132.48 + 25
TEMP_OFFSET_C = 25.0

# ---- timing ----------------------------------------------------------------------------
SOFT_RESET_WAIT_S = 0.001  # "wait 1 ms for soft reset to be effective"
SENSOR_OFF_TO_ON_WAIT_S = 200e-6  # no register writes for 200 us after leaving OFF
GYRO_STARTUP_S = 0.030  # gyro start-up from sleep to valid data (typ.)
