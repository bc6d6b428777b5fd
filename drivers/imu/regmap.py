"""Register maps as data: named registers, bit fields and option tables.

A chip module declares its datasheet as values of these types, so the driver code
reads like the datasheet and a single check (:meth:`RegisterMap.problems`, run at
import time) rejects the classic mistakes: two registers with one name, two
registers at one address in one bank, overlapping bit fields, a field that does not
fit in its register, an option table with a repeated name or code.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    """``width`` bits of a register starting at bit ``shift`` (bit 0 = LSB)."""

    name: str
    shift: int
    width: int = 1

    @property
    def mask(self) -> int:
        return ((1 << self.width) - 1) << self.shift

    def encode(self, value: int) -> int:
        """The register bits that put ``value`` into this field."""
        if not 0 <= value < (1 << self.width):
            raise ValueError(f"{self.name}: {value} does not fit in {self.width} bit(s)")
        return value << self.shift

    def decode(self, register_value: int) -> int:
        return (register_value & self.mask) >> self.shift


@dataclass(frozen=True)
class Register:
    """One 8-bit register. ``access`` is "rw", "r" (read-only) or "rc" (clear on read)."""

    name: str
    address: int
    bank: int = 0
    reset: int | None = None
    access: str = "rw"
    fields: tuple[Field, ...] = ()

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"register {self.name} has no field {name}")

    def encode(self, **values: int) -> int:
        """The register value with the given fields set and every other bit zero."""
        out = 0
        for name, value in values.items():
            out |= self.field(name).encode(value)
        return out

    def decode(self, register_value: int, name: str) -> int:
        return self.field(name).decode(register_value)


@dataclass(frozen=True)
class Option:
    """One entry of an option table: ``("RANGE_4G", 0b010, 4, 8192)``.

    ``value`` is the setting in its natural unit (g, dps, Hz); ``sensitivity`` is the
    datasheet's figure for it (LSB per g, LSB per dps; zero where it does not apply).
    """

    name: str
    code: int
    value: float
    sensitivity: float = 0.0


class OptionTable:
    """The allowed values of one setting, each with its register code."""

    def __init__(self, setting: str, unit: str, options: Iterable[tuple]) -> None:
        self.setting = setting
        self.unit = unit
        self.options = tuple(Option(*o) for o in options)
        problems = self.problems()
        if problems:
            raise ValueError(f"option table {setting}: " + "; ".join(problems))

    def problems(self) -> list[str]:
        out = []
        for attr in ("name", "code", "value"):
            seen: set = set()
            for o in self.options:
                key = getattr(o, attr)
                if key in seen:
                    out.append(f"duplicate {attr} {key!r}")
                seen.add(key)
        return out

    @property
    def values(self) -> list[float]:
        return [o.value for o in self.options]

    def allowed_text(self) -> str:
        return ", ".join(_fmt(v) for v in sorted(self.values))

    def by_value(self, value: float, chip: str = "") -> Option:
        """The option for ``value``; ValueError naming the setting and the allowed values."""
        for o in self.options:
            if o.value == value:
                return o
        who = f" on the {chip}" if chip else ""
        raise ValueError(
            f"{self.setting}={value!r} is not supported{who}; "
            f"allowed ({self.unit}): {self.allowed_text()}"
        )

    def by_code(self, code: int) -> Option:
        for o in self.options:
            if o.code == code:
                return o
        raise KeyError(f"{self.setting}: no option with code {code}")

    def __iter__(self) -> Iterator[Option]:
        return iter(self.options)


def _fmt(v: float) -> str:
    return f"{v:g}"


class RegisterMap:
    """All the registers of one chip, looked up by name: ``MAP["PWR_MGMT0"]``."""

    def __init__(self, chip: str, registers: Iterable[Register]) -> None:
        self.chip = chip
        self.registers = tuple(registers)
        problems = self.problems()
        if problems:
            raise ValueError(f"register map of {chip}: " + "; ".join(problems))
        self._by_name = {r.name: r for r in self.registers}

    def problems(self) -> list[str]:
        """Everything wrong with the map (empty when it is sound)."""
        out: list[str] = []
        names: set[str] = set()
        places: dict[tuple[int, int], str] = {}
        for r in self.registers:
            if r.name in names:
                out.append(f"duplicate register name {r.name}")
            names.add(r.name)
            if not 0 <= r.address <= 0xFF:
                out.append(f"{r.name}: address 0x{r.address:X} is not a byte")
            where = (r.bank, r.address)
            if where in places:
                out.append(
                    f"{r.name} and {places[where]} both at 0x{r.address:02X} in bank {r.bank}"
                )
            places[where] = r.name
            if r.access not in ("rw", "r", "rc"):
                out.append(f"{r.name}: unknown access {r.access!r}")
            if r.reset is not None and not 0 <= r.reset <= 0xFF:
                out.append(f"{r.name}: reset value 0x{r.reset:X} is not a byte")
            used = 0
            field_names: set[str] = set()
            for f in r.fields:
                if f.name in field_names:
                    out.append(f"{r.name}: duplicate field {f.name}")
                field_names.add(f.name)
                if f.width < 1 or f.shift < 0 or f.shift + f.width > 8:
                    out.append(f"{r.name}.{f.name}: bits {f.shift}+{f.width} outside the byte")
                    continue
                if used & f.mask:
                    out.append(f"{r.name}.{f.name}: overlaps another field")
                used |= f.mask
        return out

    def __getitem__(self, name: str) -> Register:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"{self.chip} has no register {name}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[Register]:
        return iter(self.registers)
