"""Register access to one chip on an smbus2-compatible bus, with bounded retries.

Small reads and writes go through the SMBus calls (``read_byte_data``,
``read_i2c_block_data`` up to 32 bytes, ``write_byte_data``); FIFO bursts go through
``i2c_rdwr`` with a write of the register address followed by a repeated-start read,
which has no 32-byte limit.

Transient errors (EREMOTEIO 121, EIO 5, ETIMEDOUT 110: a NACK or a glitch on a long
cable) are retried up to ``retries`` times, waiting longer before each retry
(``BACKOFF_S``: 1, 2, 4, 8, 16 ms, about 31 ms in all, well inside the FIFOs' 128 ms
at 1 kHz), so a burst of interference is ridden out rather than ending the session;
retries are counted in :attr:`bus_retries`; an error that persists becomes an
:class:`~drivers.imu.errors.ImuBusError`.
"""

from __future__ import annotations

import errno
import re
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

from smbus2 import i2c_msg

from drivers.imu.errors import ImuBusError

#: errno values worth a retry: NACK / remote I/O error, I/O error, timeout
TRANSIENT_ERRNOS = frozenset({errno.EREMOTEIO, errno.EIO, errno.ETIMEDOUT})
#: errno values that mean "nobody acknowledged this address" when seen at first contact
ABSENT_ERRNOS = frozenset({errno.EREMOTEIO, errno.ENXIO})

#: the wait before each retry of a transient error, seconds (doubling)
BACKOFF_S = (0.001, 0.002, 0.004, 0.008, 0.016)

#: smbus2 refuses SMBus block transfers longer than this
SMBUS_BLOCK_MAX = 32

T = TypeVar("T")


class SMBusLike(Protocol):
    """The part of ``smbus2.SMBus`` the drivers use."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]: ...

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int]) -> None: ...

    def i2c_rdwr(self, *i2c_msgs: Any) -> None: ...


def bus_label(bus: object, bus_name: str | None) -> str:
    """What to call the bus in messages: an explicit name, ``bus.name``, or a generic one."""
    if bus_name:
        return bus_name
    name = getattr(bus, "name", None)
    if isinstance(name, str) and name:
        return name
    return "the I2C bus"


def i2cdetect_hint(label: str) -> str:
    m = re.search(r"i2c-(\d+)", label)
    return f"i2cdetect -y {m.group(1)}" if m else "i2cdetect -y <bus number>"


class RegisterBus:
    """Register-level access to the chip at ``address``; counts retries."""

    def __init__(
        self,
        bus: SMBusLike,
        address: int,
        chip: str,
        bus_name: str | None = None,
        retries: int = len(BACKOFF_S),
        sleep: Callable[[float], None] | None = None,
    ) -> None:
        """``sleep``: how to wait before a retry (the driver's clock; None: no wait)."""
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"I2C address 0x{address:02X} is outside 0x03..0x77")
        self.bus = bus
        self.address = address
        self.chip = chip
        self.label = bus_label(bus, bus_name)
        self.retries = retries
        self.bus_retries = 0
        self.sleep = sleep

    # -- the four kinds of access -------------------------------------------------
    def read(self, register: int, length: int = 1) -> bytes:
        """``length`` bytes from consecutive registers starting at ``register``."""
        if length == 1:
            value = self._call(
                f"read 0x{register:02X}",
                lambda: self.bus.read_byte_data(self.address, register),
            )
            return bytes([value])
        if length > SMBUS_BLOCK_MAX:
            return self.burst_read(register, length)
        data = self._call(
            f"read {length} bytes from 0x{register:02X}",
            lambda: self.bus.read_i2c_block_data(self.address, register, length),
        )
        return bytes(data)

    def write(self, register: int, value: int) -> None:
        self._call(
            f"write 0x{value:02X} to 0x{register:02X}",
            lambda: self.bus.write_byte_data(self.address, register, value),
        )

    def burst_read(self, register: int, length: int) -> bytes:
        """One combined transaction: write the register address, repeated start, read."""

        def transfer() -> bytes:
            write = i2c_msg.write(self.address, [register])
            read = i2c_msg.read(self.address, length)
            self.bus.i2c_rdwr(write, read)
            return bytes(read)

        return self._call(f"burst read {length} bytes from 0x{register:02X}", transfer)

    # -- retries ---------------------------------------------------------------------
    def _call(self, what: str, fn: Callable[[], T]) -> T:
        attempt = 0
        while True:
            try:
                return fn()
            except OSError as exc:
                if exc.errno not in TRANSIENT_ERRNOS or attempt >= self.retries:
                    raise self._persistent(what, exc, attempt + 1) from exc
                if self.sleep is not None:
                    self.sleep(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)])
                attempt += 1
                self.bus_retries += 1

    def _persistent(self, what: str, exc: OSError, attempts: int) -> ImuBusError:
        return ImuBusError(
            f"{self.chip} at 0x{self.address:02X} on {self.label}: {what} failed "
            f"{attempts} time(s), last error [Errno {exc.errno}] {exc.strerror}; "
            "check the wiring and pull-ups, keep the cable short, or lower the bus speed",
            errno=exc.errno,
        )
