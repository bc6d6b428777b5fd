"""Every register map and option table is sound, and the check really catches faults."""

from __future__ import annotations

import pytest

from drivers.imu import icm42688p_regs, mpu6050_regs
from drivers.imu.regmap import Field, OptionTable, Register, RegisterMap

MAPS = [icm42688p_regs.MAP, mpu6050_regs.MAP]
TABLES = [
    icm42688p_regs.ACCEL_RANGES,
    icm42688p_regs.GYRO_RANGES,
    icm42688p_regs.ODR_CODES,
    icm42688p_regs.I2C_ODRS,
    icm42688p_regs.UI_FILTERS,
    icm42688p_regs.AAF_BANDWIDTHS,
    mpu6050_regs.ACCEL_RANGES,
    mpu6050_regs.GYRO_RANGES,
    mpu6050_regs.DLPF,
]


@pytest.mark.parametrize("regmap", MAPS, ids=lambda m: m.chip)
def test_every_map_is_sound(regmap: RegisterMap) -> None:
    assert regmap.problems() == []
    names = [r.name for r in regmap]
    assert len(names) == len(set(names))
    places = [(r.bank, r.address) for r in regmap]
    assert len(places) == len(set(places))
    for r in regmap:
        used = 0
        for f in r.fields:
            assert used & f.mask == 0, f"{r.name}.{f.name} overlaps"
            assert f.mask <= 0xFF
            used |= f.mask


@pytest.mark.parametrize("table", TABLES, ids=lambda t: t.setting)
def test_every_option_table_is_sound(table: OptionTable) -> None:
    assert table.problems() == []
    for o in table:
        assert isinstance(o.code, int) and o.code >= 0


def test_map_rejects_duplicate_names() -> None:
    with pytest.raises(ValueError, match="duplicate register name PWR"):
        RegisterMap("X", [Register("PWR", 0x10), Register("PWR", 0x11)])


def test_map_rejects_duplicate_address_in_a_bank_but_not_across_banks() -> None:
    with pytest.raises(ValueError, match="both at 0x10 in bank 0"):
        RegisterMap("X", [Register("A", 0x10), Register("B", 0x10)])
    RegisterMap("X", [Register("A", 0x10, bank=0), Register("B", 0x10, bank=1)])


def test_map_rejects_overlapping_fields() -> None:
    bad = Register("CFG", 0x10, fields=(Field("MODE", 4, 2), Field("FLAG", 5)))
    with pytest.raises(ValueError, match="CFG.FLAG: overlaps"):
        RegisterMap("X", [bad])


def test_map_rejects_field_outside_the_byte_and_duplicate_field_names() -> None:
    with pytest.raises(ValueError, match="outside the byte"):
        RegisterMap("X", [Register("CFG", 0x10, fields=(Field("ODR", 6, 4),))])
    with pytest.raises(ValueError, match="duplicate field EN"):
        RegisterMap("X", [Register("CFG", 0x10, fields=(Field("EN", 0), Field("EN", 1)))])


def test_option_table_rejects_duplicate_code_and_name() -> None:
    with pytest.raises(ValueError, match="duplicate code 1"):
        OptionTable("r", "g", [("A", 1, 2), ("B", 1, 4)])
    with pytest.raises(ValueError, match="duplicate name 'A'"):
        OptionTable("r", "g", [("A", 1, 2), ("A", 2, 4)])


def test_field_encode_refuses_values_that_do_not_fit() -> None:
    f = Field("FS_SEL", 3, 2)
    assert f.encode(3) == 0b11000
    assert f.decode(0b11000) == 3
    with pytest.raises(ValueError, match="does not fit"):
        f.encode(4)


def test_datasheet_facts_in_the_maps() -> None:
    icm, mpu = icm42688p_regs.MAP, mpu6050_regs.MAP
    assert icm["WHO_AM_I"].address == 0x75 and icm["WHO_AM_I"].reset == 0x47
    assert icm["REG_BANK_SEL"].address == 0x76
    assert (icm["GYRO_CONFIG_STATIC3"].bank, icm["GYRO_CONFIG_STATIC3"].address) == (1, 0x0C)
    assert (icm["ACCEL_CONFIG_STATIC2"].bank, icm["ACCEL_CONFIG_STATIC2"].address) == (2, 0x03)
    assert icm["INTF_CONFIG0"].reset == 0x30  # big-endian data and count
    assert mpu["WHO_AM_I"].reset == 0x68 and mpu["PWR_MGMT_1"].reset == 0x40
    # ACCEL_CONFIG0 for +-4 g at 1 kHz is 0x46; GYRO_CONFIG0 for +-2000 dps at 1 kHz 0x06
    a = icm42688p_regs.ACCEL_RANGES.by_value(4).code
    odr = icm42688p_regs.ODR_CODES.by_value(1000).code
    assert icm["ACCEL_CONFIG0"].encode(ACCEL_FS_SEL=a, ACCEL_ODR=odr) == 0x46
    g = icm42688p_regs.GYRO_RANGES.by_value(2000).code
    assert icm["GYRO_CONFIG0"].encode(GYRO_FS_SEL=g, GYRO_ODR=odr) == 0x06
    # the anti-alias table's rows that are the chip's reset values
    assert icm42688p_regs.AAF_COEFFICIENTS[13] == (170, 8)  # gyro: 0x0D, 0xAA, 0x80
    assert icm42688p_regs.AAF_COEFFICIENTS[24] == (576, 6)  # accel: 0x30, 0x40, 0x62
