"""The control tables as data: consistent, and as the e-manual prints them."""

from __future__ import annotations

import math

import pytest

from drivers.turntable.control_table import (
    ACCELERATION_RAD_S2,
    CONTROL_TABLES,
    POSITION_RAD,
    TABLES_BY_NUMBER,
    VELOCITY_RAD_S,
    Access,
    Area,
    ControlItem,
    ControlTable,
    control_table,
    decode_hardware_errors,
    model_name,
)


def table_problems(table: ControlTable) -> list[str]:
    """Duplicate names, overlapping address ranges, impossible rows."""
    problems = []
    seen: dict[str, int] = {}
    for item in table.items:
        if item.name in seen:
            problems.append(f"{item.name} defined twice (at {seen[item.name]} and {item.address})")
        seen[item.name] = item.address
        if item.size not in (1, 2, 4):
            problems.append(f"{item.name}: size {item.size}")
        expected_area = Area.EEPROM if item.address < 64 else Area.RAM
        if item.area is not expected_area:
            problems.append(f"{item.name}: {item.area} at address {item.address}")
        if item.default is not None:
            try:
                item.encode(item.default)
            except ValueError as exc:
                problems.append(str(exc))
            if item.writable and not item.in_range(item.default) and item.limit is None:
                problems.append(f"{item.name}: default {item.default} outside its range")
    ordered = sorted(table.items, key=lambda i: i.address)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if b.address < a.end:
            problems.append(
                f"{a.name} [{a.address}..{a.end}) overlaps {b.name} [{b.address}..{b.end})"
            )
    return problems


@pytest.mark.parametrize("model", sorted(CONTROL_TABLES))
def test_every_table_is_consistent(model: str) -> None:
    assert table_problems(CONTROL_TABLES[model]) == []


def test_the_check_finds_duplicates_and_overlaps() -> None:
    good = CONTROL_TABLES["XM430-W350"]
    dup = ControlItem("Goal Velocity", 300, 4, True, Access.RW, Area.RAM)
    overlap = ControlItem("Bogus", 130, 4, False, Access.R, Area.RAM)
    bad = ControlTable("bad", 1, (*good.items, dup, overlap))
    problems = table_problems(bad)
    assert any("Goal Velocity defined twice" in p for p in problems)
    assert any("overlaps Bogus" in p for p in problems)


# address, size, signed, access, from the e-manual's X430 control tables
EMANUAL_ROWS = [
    ("Model Number", 0, 2, False, "R"),
    ("Firmware Version", 6, 1, False, "R"),
    ("ID", 7, 1, False, "RW"),
    ("Baud Rate", 8, 1, False, "RW"),
    ("Return Delay Time", 9, 1, False, "RW"),
    ("Operating Mode", 11, 1, False, "RW"),
    ("Homing Offset", 20, 4, True, "RW"),
    ("Velocity Limit", 44, 4, False, "RW"),
    ("Max Position Limit", 48, 4, False, "RW"),
    ("Min Position Limit", 52, 4, False, "RW"),
    ("Shutdown", 63, 1, False, "RW"),
    ("Torque Enable", 64, 1, False, "RW"),
    ("Status Return Level", 68, 1, False, "RW"),
    ("Hardware Error Status", 70, 1, False, "R"),
    ("Bus Watchdog", 98, 1, True, "RW"),
    ("Goal Velocity", 104, 4, True, "RW"),
    ("Profile Acceleration", 108, 4, False, "RW"),
    ("Profile Velocity", 112, 4, False, "RW"),
    ("Goal Position", 116, 4, True, "RW"),
    ("Realtime Tick", 120, 2, False, "R"),
    ("Moving", 122, 1, False, "R"),
    ("Moving Status", 123, 1, False, "R"),
    ("Present PWM", 124, 2, True, "R"),
    ("Present Velocity", 128, 4, True, "R"),
    ("Present Position", 132, 4, True, "R"),
    ("Velocity Trajectory", 136, 4, True, "R"),
    ("Position Trajectory", 140, 4, True, "R"),
    ("Present Input Voltage", 144, 2, False, "R"),
    ("Present Temperature", 146, 1, False, "R"),
    ("Indirect Address 1", 168, 2, False, "RW"),
    ("Indirect Address 28", 222, 2, False, "RW"),
    ("Indirect Data 1", 224, 1, False, "RW"),
    ("Indirect Data 28", 251, 1, False, "RW"),
    ("Indirect Address 29", 578, 2, False, "RW"),
    ("Indirect Data 56", 661, 1, False, "RW"),
]


@pytest.mark.parametrize("model", ["XM430-W350", "XL430-W250"])
@pytest.mark.parametrize(("name", "address", "size", "signed", "access"), EMANUAL_ROWS)
def test_items_match_the_emanual(
    model: str, name: str, address: int, size: int, signed: bool, access: str
) -> None:
    item = control_table(model)[name]
    assert (item.address, item.size, item.signed, item.access.value) == (
        address,
        size,
        signed,
        access,
    )


def test_models_differ_where_the_emanual_says() -> None:
    xm, xl = control_table("XM430-W350"), control_table("XL430-W250")
    assert xm.model_number == 1020 and xl.model_number == 1060
    assert "Goal Current" in xm and "Goal Current" not in xl
    assert "Current Limit" in xm and "Current Limit" not in xl
    assert xm["Present Current"].address == 126 and xl["Present Load"].address == 126
    assert xm["Velocity Limit"].default == 200 and xl["Velocity Limit"].default == 265
    assert xm.operating_modes == {0, 1, 3, 4, 5, 16}
    assert xl.operating_modes == {1, 3, 4, 16}
    assert xm["Return Delay Time"].default == 250  # x 2 us = 500 us


def test_lookup_by_name_and_number() -> None:
    assert TABLES_BY_NUMBER[1020] is CONTROL_TABLES["XM430-W350"]
    assert TABLES_BY_NUMBER[1060].model == "XL430-W250"
    assert model_name(1030) == "XM430-W210"
    assert model_name(9999) == "unknown model 9999"
    with pytest.raises(ValueError, match="known models: XL430-W250, XM430-W210, XM430-W350"):
        control_table("XM999")


def test_units_and_signed_conversion() -> None:
    table = control_table("XM430-W350")
    assert pytest.approx(2 * math.pi) == POSITION_RAD * 4096
    assert pytest.approx(0.229 * 2 * math.pi / 60) == VELOCITY_RAD_S
    assert pytest.approx(214.577 * 2 * math.pi / 3600) == ACCELERATION_RAD_S2
    pos = table["Present Position"]
    assert pos.decode(b"\xa6\x00\x00\x00") == 166
    assert pos.decode(b"\xff\xff\xff\xff") == -1
    assert pos.encode(-131073) == b"\xff\xff\xfd\xff"
    assert table["Bus Watchdog"].decode(b"\xff") == -1
    assert table["Model Number"].decode(b"\xfc\x03") == 1020
    with pytest.raises(ValueError, match="does not fit"):
        table["Torque Enable"].encode(256)
    block = table.decode_block(128, b"\x0a\x00\x00\x00\xa6\x00\x00\x00")
    assert block == {"Present Velocity": 10, "Present Position": 166}


def test_hardware_error_bits_decode() -> None:
    assert decode_hardware_errors(0) == ()
    assert decode_hardware_errors(0x24) == ("overheating", "overload")
    assert decode_hardware_errors(0x01) == ("input voltage",)
