"""Dynamixel X-series control tables (Protocol 2.0), as data.

Each model's table is a tuple of :class:`ControlItem` rows taken from the ROBOTIS
e-manual (XM430-W350: model 1020, XM430-W210: model 1030, XL430-W250: model 1060;
firmware v45+ items included). A row carries everything the driver and the emulator
need: address, size, sign, unit and SI scale, access, EEPROM/RAM area, default and
valid range. Raw values stay inside the driver; callers see SI units.

Tables are looked up by model name (``CONTROL_TABLES["XM430-W350"]``) or by the model
number a servo answers a PING with (``TABLES_BY_NUMBER[1020]``). Adding a model is
adding a table here.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from types import MappingProxyType

# -- units: SI value of one raw count -----------------------------------------------
#: Present/Goal Position: 4096 pulses per revolution
POSITION_RAD = 2.0 * math.pi / 4096.0
#: Velocity items: 0.229 rev/min per count
VELOCITY_RAD_S = 0.229 * 2.0 * math.pi / 60.0
#: Profile Acceleration (velocity-based profile): 214.577 rev/min^2 per count
ACCELERATION_RAD_S2 = 214.577 * 2.0 * math.pi / 3600.0
#: XM Current items: 2.69 mA per count
CURRENT_A = 2.69e-3
#: XL430 Present Load: 0.1 % of the maximum torque per count
LOAD_PERCENT = 0.1
#: PWM items: 0.113 % per count (885 = 100 %)
PWM_PERCENT = 0.113
#: Voltage items: 0.1 V per count
VOLTAGE_V = 0.1
#: Return Delay Time: 2 us per count (default 250 = 500 us)
RETURN_DELAY_S = 2e-6
#: Bus Watchdog: 20 ms per count
WATCHDOG_S = 0.020
#: Realtime Tick: 1 ms per count, wraps at 32768
TICK_S = 1e-3
TICK_MODULUS = 32768

#: Extended Position Control Mode goal range (+-256 rev)
EXTENDED_POSITION_LIMIT = 1_048_575

#: Baud Rate(8) register value -> bits per second
BAUD_RATES: dict[int, int] = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}
BAUD_CODES: dict[int, int] = {bps: code for code, bps in BAUD_RATES.items()}


class Access(Enum):
    R = "R"
    RW = "RW"


class Area(Enum):
    EEPROM = "EEPROM"  # persistent; writable only with Torque Enable = 0
    RAM = "RAM"  # volatile; back to defaults at power-up and reboot


class OperatingMode(IntEnum):
    """Operating Mode(11) values of the X series."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


#: modes in which Goal Position is followed
POSITION_MODES = frozenset(
    {
        OperatingMode.POSITION,
        OperatingMode.EXTENDED_POSITION,
        OperatingMode.CURRENT_BASED_POSITION,
    }
)

#: Hardware Error Status(70) / Shutdown(63) bits
HARDWARE_ERROR_BITS: dict[int, str] = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def decode_hardware_errors(bits: int) -> tuple[str, ...]:
    """Names of the bits set in a Hardware Error Status value."""
    if not bits:
        return ()
    return tuple(name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit))


@dataclass(frozen=True)
class ControlItem:
    """One control-table item.

    ``scale`` is the SI value of one raw count in ``si_unit`` (None: a plain number or
    a code). ``lo``/``hi`` is the fixed range the servo accepts on a write;
    ``limit`` names the items that bound it further at run time, e.g. Goal Velocity
    is limited to +-Velocity Limit (a leading "-" negates). ``choices`` lists the
    only values allowed, for codes such as Operating Mode.
    """

    name: str
    address: int
    size: int
    signed: bool
    access: Access
    area: Area
    scale: float | None = None
    si_unit: str = ""
    default: int | None = None
    lo: int | None = None
    hi: int | None = None
    limit: tuple[str, str] | None = None
    choices: frozenset[int] | None = None

    @property
    def end(self) -> int:
        """One past the last address of this item."""
        return self.address + self.size

    @property
    def writable(self) -> bool:
        return self.access is Access.RW

    def decode(self, data: Sequence[int]) -> int:
        """Raw value from ``size`` little-endian bytes, sign applied."""
        if len(data) != self.size:
            raise ValueError(f"{self.name}: expected {self.size} bytes, got {len(data)}")
        return int.from_bytes(bytes(data), "little", signed=self.signed)

    def encode(self, raw: int) -> bytes:
        """``size`` little-endian bytes of a raw value (refuses what does not fit)."""
        try:
            return int(raw).to_bytes(self.size, "little", signed=self.signed)
        except OverflowError:
            kind = "signed" if self.signed else "unsigned"
            raise ValueError(
                f"{self.name}: {raw} does not fit in {self.size} {kind} byte(s)"
            ) from None

    def to_si(self, raw: int) -> float:
        if self.scale is None:
            raise ValueError(f"{self.name} has no physical unit")
        return raw * self.scale

    def in_range(self, raw: int) -> bool:
        """Within the fixed range / choices (run-time limits are not checked here)."""
        if self.choices is not None and raw not in self.choices:
            return False
        if self.lo is not None and raw < self.lo:
            return False
        return not (self.hi is not None and raw > self.hi)


@dataclass(frozen=True)
class ControlTable:
    """All items of one model, by name and by address.

    The lookups (by name, the items of an address range, the decoding of a block) are
    derived from ``items`` once and cached: a session decodes the same block a
    hundred times a second.
    """

    model: str
    model_number: int
    items: tuple[ControlItem, ...]
    size: int = field(init=False)
    operating_modes: frozenset[int] = field(init=False)

    def __post_init__(self) -> None:
        # derived lookups (not dataclass fields: they take no part in ==, hash, repr)
        by_name = {item.name: item for item in self.items}  # a repeated name: the last
        first: dict[str, ControlItem] = {}
        for item in self.items:
            first.setdefault(item.name, item)
        object.__setattr__(self, "_by_name", MappingProxyType(by_name))
        object.__setattr__(self, "_first_by_name", first)
        object.__setattr__(self, "_ranges", {})
        object.__setattr__(self, "_plans", {})
        object.__setattr__(self, "size", max(item.end for item in self.items))
        mode = self.by_name.get("Operating Mode")
        modes = mode.choices if mode is not None and mode.choices else frozenset()
        object.__setattr__(self, "operating_modes", modes)

    # copies and pickles carry the fields only; the lookups are derived again
    def __getstate__(self) -> dict[str, object]:
        return {"model": self.model, "model_number": self.model_number, "items": self.items}

    def __setstate__(self, state: dict[str, object]) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

    @property
    def by_name(self) -> Mapping[str, ControlItem]:
        """Items by name (read-only)."""
        return self._by_name  # type: ignore[attr-defined]

    def __getitem__(self, name: str) -> ControlItem:
        try:
            return self._first_by_name[name]  # type: ignore[attr-defined]
        except (KeyError, TypeError):
            raise KeyError(f"{self.model} has no control item {name!r}") from None

    def __contains__(self, name: object) -> bool:
        try:
            return name in self._first_by_name  # type: ignore[attr-defined]
        except TypeError:  # unhashable: no item has that name
            return False

    def _items_in(self, start: int, end: int) -> tuple[ControlItem, ...]:
        key = (start, end)
        found = self._ranges.get(key)  # type: ignore[attr-defined]
        if found is None:
            found = tuple(
                sorted(
                    (i for i in self.items if i.address < end and i.end > start),
                    key=lambda i: i.address,
                )
            )
            self._ranges[key] = found  # type: ignore[attr-defined]
        return found

    def items_in(self, start: int, end: int) -> list[ControlItem]:
        """Items overlapping the address range [start, end), in address order."""
        return list(self._items_in(start, end))

    def _plan(self, start: int, length: int) -> _BlockPlan:
        key = (start, length)
        plan = self._plans.get(key)  # type: ignore[attr-defined]
        if plan is None:
            end = start + length
            inside = [i for i in self._items_in(start, end) if i.address >= start and i.end <= end]
            plan = _BlockPlan(start, length, inside)
            self._plans[key] = plan  # type: ignore[attr-defined]
        return plan

    def decode_block(self, start: int, data: Sequence[int]) -> dict[str, int]:
        """Raw values of every item wholly inside a block read from ``start``."""
        return self._plan(start, len(data)).decode(data)


_STRUCT_CODES = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h"}
_STRUCT_CODES.update({(4, False): "I", (4, True): "i"})


def block_struct(
    start: int, items: Sequence[ControlItem], length: int | None = None
) -> struct.Struct | None:
    """A little-endian struct for ``items`` (in address order) in a block from ``start``.

    Gaps between the items, and up to ``length`` bytes at the end, are pad bytes.
    None when the items overlap, start before ``start`` or have a size struct does
    not know (1, 2 and 4 bytes it does).
    """
    fmt, pos = "<", 0
    for item in items:
        code = _STRUCT_CODES.get((item.size, item.signed))
        if code is None or item.address - start < pos:
            return None
        fmt += "x" * (item.address - start - pos) + code
        pos = item.end - start
    if length is not None:
        if length < pos:
            return None
        fmt += "x" * (length - pos)
    return struct.Struct(fmt)


class _BlockPlan:
    """How to decode one block: the items wholly inside it, by offset, in address order.

    With :func:`block_struct` they are decoded by one ``struct.unpack``; otherwise item
    by item, as :meth:`ControlItem.decode` does.
    """

    def __init__(self, start: int, length: int, items: list[ControlItem]) -> None:
        self.names = tuple(i.name for i in items)
        self.fields = tuple((i.address - start, i.size, i.signed) for i in items)
        self.unpacker = block_struct(start, items, length)

    def decode(self, data: Sequence[int]) -> dict[str, int]:
        raw = data if isinstance(data, bytes | bytearray) else bytes(data)
        if self.unpacker is not None:
            return dict(zip(self.names, self.unpacker.unpack(raw), strict=True))
        out: dict[str, int] = {}
        for name, (off, size, signed) in zip(self.names, self.fields, strict=True):
            out[name] = int.from_bytes(raw[off : off + size], "little", signed=signed)
        return out


# -- table rows ----------------------------------------------------------------------
R, RW = Access.R, Access.RW


def _row(
    name: str,
    address: int,
    size: int,
    access: Access,
    default: int | None = None,
    lo: int | None = None,
    hi: int | None = None,
    *,
    signed: bool = False,
    scale: float | None = None,
    si_unit: str = "",
    limit: tuple[str, str] | None = None,
    choices: Iterable[int] | None = None,
) -> ControlItem:
    return ControlItem(
        name=name,
        address=address,
        size=size,
        signed=signed,
        access=access,
        area=Area.EEPROM if address < 64 else Area.RAM,
        scale=scale,
        si_unit=si_unit,
        default=default,
        lo=lo,
        hi=hi,
        limit=limit,
        choices=frozenset(choices) if choices is not None else None,
    )


def _indirect_rows() -> list[ControlItem]:
    """Indirect Address 1..56 (2 bytes each) and Indirect Data 1..56 (1 byte each)."""
    rows = []
    for n in range(1, 57):
        if n <= 28:
            addr_at, data_at = 168 + 2 * (n - 1), 224 + (n - 1)
        else:
            addr_at, data_at = 578 + 2 * (n - 29), 634 + (n - 29)
        rows.append(_row(f"Indirect Address {n}", addr_at, 2, RW, data_at, 64, 661))
        rows.append(_row(f"Indirect Data {n}", data_at, 1, RW, 0, 0, 255))
    return rows


def _x430_table(model: str, model_number: int, *, current_sensing: bool) -> ControlTable:
    """X430 table. ``current_sensing``: XM (Current items, current modes) vs XL (Load)."""
    xm = current_sensing
    rpm = dict(scale=VELOCITY_RAD_S, si_unit="rad/s")
    pulse = dict(scale=POSITION_RAD, si_unit="rad")
    volts = dict(scale=VOLTAGE_V, si_unit="V")
    amps = dict(scale=CURRENT_A, si_unit="A")
    pwm = dict(scale=PWM_PERCENT, si_unit="%")
    modes = (0, 1, 3, 4, 5, 16) if xm else (1, 3, 4, 16)
    v_lo, v_hi = (95, 160) if xm else (60, 140)
    rows = [
        # EEPROM area: name, address, size, access, default, lo, hi
        _row("Model Number", 0, 2, R, model_number),
        _row("Model Information", 2, 4, R, 0),
        _row("Firmware Version", 6, 1, R),
        _row("ID", 7, 1, RW, 1, 0, 252),
        _row("Baud Rate", 8, 1, RW, 1, 0, 7),
        _row("Return Delay Time", 9, 1, RW, 250, 0, 254, scale=RETURN_DELAY_S, si_unit="s"),
        _row("Drive Mode", 10, 1, RW, 0, 0, 13),
        _row("Operating Mode", 11, 1, RW, 3, choices=modes),
        _row("Secondary ID", 12, 1, RW, 255, 0, 255),
        _row("Protocol Type", 13, 1, RW, 2, 1, 2),
        _row("Homing Offset", 20, 4, RW, 0, -1_044_479, 1_044_479, signed=True, **pulse),
        _row("Moving Threshold", 24, 4, RW, 10, 0, 1023, **rpm),
        _row("Temperature Limit", 31, 1, RW, 80 if xm else 72, 0, 100, scale=1.0, si_unit="degC"),
        _row("Max Voltage Limit", 32, 2, RW, v_hi, v_lo, v_hi, **volts),
        _row("Min Voltage Limit", 34, 2, RW, v_lo, v_lo, v_hi, **volts),
        _row("PWM Limit", 36, 2, RW, 885, 0, 885, **pwm),
        *([_row("Current Limit", 38, 2, RW, 1193, 0, 1193, **amps)] if xm else []),
        _row("Velocity Limit", 44, 4, RW, 200 if xm else 265, 0, 1023, **rpm),
        _row("Max Position Limit", 48, 4, RW, 4095, 0, 4095, **pulse),
        _row("Min Position Limit", 52, 4, RW, 0, 0, 4095, **pulse),
        _row("Startup Configuration", 60, 1, RW, 0, 0, 3),  # firmware v45+
        _row("Shutdown", 63, 1, RW, 52, 0, 255),
        # RAM area
        _row("Torque Enable", 64, 1, RW, 0, 0, 1),
        _row("LED", 65, 1, RW, 0, 0, 1),
        _row("Status Return Level", 68, 1, RW, 2, 0, 2),
        _row("Registered Instruction", 69, 1, R, 0),
        _row("Hardware Error Status", 70, 1, R, 0),
        _row("Velocity I Gain", 76, 2, RW, 1920 if xm else 1000, 0, 16383),
        _row("Velocity P Gain", 78, 2, RW, 100, 0, 16383),
        _row("Position D Gain", 80, 2, RW, 0 if xm else 4000, 0, 16383),
        _row("Position I Gain", 82, 2, RW, 0, 0, 16383),
        _row("Position P Gain", 84, 2, RW, 800 if xm else 640, 0, 16383),
        _row("Feedforward 2nd Gain", 88, 2, RW, 0, 0, 16383),
        _row("Feedforward 1st Gain", 90, 2, RW, 0, 0, 16383),
        # 1..127 arms it, 0 disarms and clears a trip; the servo writes -1 on a trip
        _row("Bus Watchdog", 98, 1, RW, 0, 0, 127, signed=True, scale=WATCHDOG_S, si_unit="s"),
        _row("Goal PWM", 100, 2, RW, 885, signed=True, limit=("-PWM Limit", "PWM Limit"), **pwm),
        *(
            [
                _row(
                    "Goal Current",
                    102,
                    2,
                    RW,
                    1193,
                    signed=True,
                    limit=("-Current Limit", "Current Limit"),
                    **amps,
                )
            ]
            if xm
            else []
        ),
        _row(
            "Goal Velocity",
            104,
            4,
            RW,
            0,
            signed=True,
            limit=("-Velocity Limit", "Velocity Limit"),
            **rpm,
        ),
        _row(
            "Profile Acceleration",
            108,
            4,
            RW,
            0,
            0,
            32767,
            scale=ACCELERATION_RAD_S2,
            si_unit="rad/s^2",
        ),
        _row("Profile Velocity", 112, 4, RW, 0, 0, 32767, **rpm),
        # range depends on the mode: Min..Max Position Limit in Position Control Mode,
        # +-EXTENDED_POSITION_LIMIT in the extended / current-based position modes
        _row(
            "Goal Position",
            116,
            4,
            RW,
            0,
            -EXTENDED_POSITION_LIMIT,
            EXTENDED_POSITION_LIMIT,
            signed=True,
            limit=("Min Position Limit", "Max Position Limit"),
            **pulse,
        ),
        _row("Realtime Tick", 120, 2, R, 0, scale=TICK_S, si_unit="s"),
        _row("Moving", 122, 1, R, 0),
        _row("Moving Status", 123, 1, R, 0),
        _row("Present PWM", 124, 2, R, 0, signed=True, **pwm),
        (
            _row("Present Current", 126, 2, R, 0, signed=True, **amps)
            if xm
            else _row("Present Load", 126, 2, R, 0, signed=True, scale=LOAD_PERCENT, si_unit="%")
        ),
        _row("Present Velocity", 128, 4, R, 0, signed=True, **rpm),
        _row("Present Position", 132, 4, R, 0, signed=True, **pulse),
        _row("Velocity Trajectory", 136, 4, R, 0, signed=True, **rpm),
        _row("Position Trajectory", 140, 4, R, 0, signed=True, **pulse),
        _row("Present Input Voltage", 144, 2, R, 120, **volts),
        _row("Present Temperature", 146, 1, R, 25, scale=1.0, si_unit="degC"),
        _row("Backup Ready", 147, 1, R, 0),  # firmware v45+
        *_indirect_rows(),
    ]
    return ControlTable(model=model, model_number=model_number, items=tuple(rows))


CONTROL_TABLES: dict[str, ControlTable] = {
    t.model: t
    for t in (
        _x430_table("XM430-W350", 1020, current_sensing=True),
        # same table as the W350, another gearbox; the e-manual's packet examples use it
        _x430_table("XM430-W210", 1030, current_sensing=True),
        _x430_table("XL430-W250", 1060, current_sensing=False),
    )
}
TABLES_BY_NUMBER: dict[int, ControlTable] = {t.model_number: t for t in CONTROL_TABLES.values()}


def control_table(model: str) -> ControlTable:
    """The table of a model name, with a clear error listing the known ones."""
    try:
        return CONTROL_TABLES[model]
    except KeyError:
        known = ", ".join(sorted(CONTROL_TABLES))
        raise ValueError(f"unknown Dynamixel model {model!r}; known models: {known}") from None


def model_name(model_number: int) -> str:
    """Model name of a PING answer, or 'unknown model N'."""
    table = TABLES_BY_NUMBER.get(model_number)
    return table.model if table else f"unknown model {model_number}"
