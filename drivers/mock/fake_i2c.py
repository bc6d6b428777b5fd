"""A fake I2C bus with smbus2.SMBus's methods, for register-level chip emulations.

Every call is turned into I2C messages (a write of the register pointer and data,
or a write of the pointer then a repeated-start read) and delivered to the device
attached at the address, which sees only bytes, as a real chip does. Like the Linux
kernel, a transaction to an address where nothing is attached fails with
``OSError(121, 'Remote I/O error')`` (EREMOTEIO: the address byte was not ACKed).

Timing: when the clock is a VirtualClock (it has ``advance_ns``), every transaction
advances it by its time on the wire at ``scl_hz`` (400 kHz fast mode by default):
9 bits per byte (8 data + ACK), address bytes included, plus one bit each for the
start, every repeated start and the stop. Host-side latency (the kernel, the
adapter's FIFO) is not modelled: these figures are the physical floor.

Tests can record every transaction (``record=True``; see :class:`BusOp`) and inject
faults (:meth:`FakeSMBus.fail_next`).
"""

from __future__ import annotations

import ctypes
import errno
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from smbus2 import i2c_msg

#: smbus2's I2C_M_RD flag of a read message
I2C_M_RD = 0x0001
#: I2C_SMBUS_BLOCK_MAX: smbus2 refuses longer SMBus block transfers
SMBUS_BLOCK_MAX = 32


class I2cTarget(Protocol):
    """A device on the bus, seen as a byte-level I2C target."""

    def i2c_write(self, data: bytes) -> None:
        """A write message: the first byte sets the register pointer, the rest is data."""

    def i2c_read(self, length: int) -> bytes:
        """A read message: ``length`` bytes from the current register pointer."""


@dataclass(frozen=True)
class BusOp:
    """One recorded register access.

    ``kind`` is "write" (``data`` = bytes written from ``register`` on) or "read"
    (``data`` = bytes returned, read from ``register`` on); ``method`` is the smbus2
    call that made it ("write_byte_data", "read_i2c_block_data", "i2c_rdwr", ...).
    """

    method: str
    address: int
    kind: str
    register: int
    data: bytes


@dataclass
class _Fault:
    count: int
    errno: int
    address: int | None


class FakeSMBus:
    """Drop-in for ``smbus2.SMBus(bus_number)`` with emulated chips attached."""

    def __init__(
        self,
        bus_number: int = 1,
        clock: Any = None,
        *,
        scl_hz: float = 400_000.0,
        record: bool = False,
    ) -> None:
        self.bus_number = bus_number
        self.clock = clock
        self.scl_hz = float(scl_hz)
        self.name = f"/dev/i2c-{bus_number} (simulated)"
        self._devices: dict[int, I2cTarget] = {}
        self._faults: list[_Fault] = []
        self._open = True
        #: recorded register accesses (only when record=True)
        self.log: list[BusOp] | None = [] if record else None
        #: bytes that crossed the wire, address bytes included
        self.bytes_transferred = 0
        #: bus transactions (start ... stop), failed ones included
        self.transactions = 0
        #: total time on the wire (ns)
        self.wire_time_ns = 0
        self._pending_ns = 0

    # -- set-up -------------------------------------------------------------------------
    def attach(self, address: int, device: I2cTarget) -> None:
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"0x{address:02X} is not a 7-bit device address")
        if address in self._devices:
            raise ValueError(f"a device is already attached at 0x{address:02X}")
        self._devices[address] = device

    def detach(self, address: int) -> None:
        del self._devices[address]

    def fail_next(self, n: int = 1, errno_: int = errno.EREMOTEIO, address: int | None = None):
        """Make the next ``n`` transactions (to ``address``, or to any) fail with ``errno_``."""
        self._faults.append(_Fault(n, errno_, address))

    @property
    def addresses(self) -> list[int]:
        return sorted(self._devices)

    # -- smbus2.SMBus interface ------------------------------------------------------------
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        data = self._combined("read_byte_data", i2c_addr, register, 1)
        return data[0]

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        self._write("write_byte_data", i2c_addr, register, [value])

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        data = self._combined("read_word_data", i2c_addr, register, 2)
        return data[0] | (data[1] << 8)  # SMBus words are little-endian

    def write_word_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        self._write("write_word_data", i2c_addr, register, [value & 0xFF, (value >> 8) & 0xFF])

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if length > SMBUS_BLOCK_MAX:
            raise ValueError(f"Desired block length over {SMBUS_BLOCK_MAX} bytes")
        return list(self._combined("read_i2c_block_data", i2c_addr, register, length))

    def write_i2c_block_data(
        self, i2c_addr: int, register: int, data: Sequence[int], force: bool | None = None
    ) -> None:
        if len(data) > SMBUS_BLOCK_MAX:
            raise ValueError(f"Data length cannot exceed {SMBUS_BLOCK_MAX} bytes")
        self._write("write_i2c_block_data", i2c_addr, register, list(data))

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        """A bare read (what ``i2cdetect -r`` does): one byte from the current pointer."""
        self._begin(i2c_addr, [1], 0)
        try:
            return self._devices[i2c_addr].i2c_read(1)[0]
        finally:
            self._advance_clock()

    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None:
        """Messages with repeated starts between them; read messages are filled in place."""
        if not i2c_msgs:
            return
        reads = [m.len for m in i2c_msgs if m.flags & I2C_M_RD]
        writes = [m.len for m in i2c_msgs if not m.flags & I2C_M_RD]
        for m in i2c_msgs:
            if m.addr not in self._devices:
                self._begin(m.addr, reads, sum(writes))  # raises EREMOTEIO
        self._check_open()
        self._maybe_fail(i2c_msgs[0].addr, len(i2c_msgs))
        self._account(sum(writes) + sum(reads), len(i2c_msgs))
        pointer: int | None = None
        try:
            for m in i2c_msgs:
                device = self._devices[m.addr]
                if m.flags & I2C_M_RD:
                    data = bytes(device.i2c_read(m.len))
                    ctypes.memmove(m.buf, data, m.len)
                    self._record("i2c_rdwr", m.addr, "read", pointer, data)
                    pointer = None
                else:
                    payload = bytes(m)
                    device.i2c_write(payload)
                    if payload:
                        pointer = payload[0]
                        if len(payload) > 1:
                            self._record("i2c_rdwr", m.addr, "write", pointer, payload[1:])
        finally:
            self._advance_clock()

    def close(self) -> None:
        self._open = False

    def open(self, bus: int) -> None:
        self.bus_number = bus
        self._open = True

    def __enter__(self) -> FakeSMBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------
    def _write(self, method: str, addr: int, register: int, data: list[int]) -> None:
        for v in data:
            if not isinstance(v, int) or not 0 <= v <= 0xFF:
                raise ValueError(f"{method}: {v!r} is not a byte")
        self._begin(addr, [], 1 + len(data))
        try:
            self._devices[addr].i2c_write(bytes([register, *data]))
        finally:
            self._advance_clock()
        self._record(method, addr, "write", register, bytes(data))

    def _combined(self, method: str, addr: int, register: int, length: int) -> bytes:
        """Write the register pointer, repeated start, read ``length`` bytes."""
        self._begin(addr, [length], 1)
        device = self._devices[addr]
        try:
            device.i2c_write(bytes([register]))
            data = bytes(device.i2c_read(length))
        finally:
            self._advance_clock()
        self._record(method, addr, "read", register, data)
        return data

    def _begin(self, addr: int, reads: list[int], written: int) -> None:
        """Bus checks and accounting for a transaction of ``written`` + ``reads`` bytes."""
        self._check_open()
        messages = len(reads) + (1 if written else 0)
        if addr not in self._devices:
            self._account(0, 1)  # start, address byte NACKed, stop
            self._advance_clock()
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
        self._maybe_fail(addr, messages)
        self._account(written + sum(reads), messages)

    def _maybe_fail(self, addr: int, messages: int) -> None:
        for fault in self._faults:
            if fault.address is None or fault.address == addr:
                fault.count -= 1
                if fault.count <= 0:
                    self._faults.remove(fault)
                self._account(0, 1)
                self._advance_clock()
                raise OSError(fault.errno, os.strerror(fault.errno))

    def _account(self, data_bytes: int, messages: int) -> None:
        self.transactions += 1
        wire_bytes = data_bytes + messages  # one address byte per message
        self.bytes_transferred += wire_bytes
        bits = 9 * wire_bytes + messages + 1  # start / repeated starts, stop
        self._pending_ns = round(bits * 1e9 / self.scl_hz)
        self.wire_time_ns += self._pending_ns

    def _advance_clock(self) -> None:
        advance = getattr(self.clock, "advance_ns", None)
        pending, self._pending_ns = self._pending_ns, 0
        if advance is not None and pending:
            advance(pending)

    def _check_open(self) -> None:
        if not self._open:
            raise OSError(errno.EBADF, "I2C bus is closed")

    def _record(self, method: str, addr: int, kind: str, register: int | None, data: bytes):
        if self.log is not None:
            self.log.append(BusOp(method, addr, kind, -1 if register is None else register, data))
