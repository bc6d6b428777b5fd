"""``expected_protocol`` for I2C: a bus that plays a listed script of exchanges.

In the manner of PyMeasure's ``expected_protocol``: every exchange the driver makes
must be the next one listed, with the same address, register and bytes; every
listed exchange must be used (:meth:`ScriptedSMBus.assert_done`, also run when the
``with`` block ends without an exception). Replies come from the script, so a test
states the datasheet's bytes directly, independently of any chip emulation.

Exchanges:

- ``("w", address, register, [bytes written])``: write_byte_data /
  write_i2c_block_data, or an i2c_rdwr made of one write message;
- ``("r", address, register, [bytes returned])``: read_byte_data /
  read_i2c_block_data of exactly that many bytes;
- ``("burst", address, register, bytes returned)``: an i2c_rdwr of a one-byte write
  (the register) and a read of exactly that many bytes;
- ``("err", address, errno)``: the next transaction to ``address`` fails with
  OSError(errno), whatever it is.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Sequence
from typing import Any

from smbus2 import i2c_msg

I2C_M_RD = 0x0001


class ScriptedSMBus:
    """An smbus2.SMBus stand-in that checks every transaction against a script."""

    def __init__(self, exchanges: Sequence[tuple], name: str = "/dev/i2c-1") -> None:
        self.name = name
        self._script = list(exchanges)
        self._used = 0

    # -- checking ---------------------------------------------------------------------------
    def assert_done(self) -> None:
        left = self._script[self._used :]
        if left:
            raise AssertionError(f"{len(left)} scripted exchange(s) never happened: {left[:5]}")

    def _next(self, got: tuple) -> tuple:
        if self._used >= len(self._script):
            raise AssertionError(f"unexpected exchange {_fmt(got)}: the script is finished")
        want = self._script[self._used]
        self._used += 1
        if want[0] == "err":
            if want[1] != got[1]:
                raise AssertionError(f"expected an exchange with 0x{want[1]:02X}, got {_fmt(got)}")
            raise OSError(want[2], os.strerror(want[2]))
        return want

    def _expect(self, got: tuple) -> tuple:
        want = self._next(got)
        same_kind = want[0] == got[0]
        same_place = want[1] == got[1] and want[2] == got[2]
        if not (same_kind and same_place):
            raise AssertionError(f"expected {_fmt(want)}, got {_fmt(got)}")
        return want

    # -- smbus2.SMBus interface ---------------------------------------------------------------
    def write_byte_data(self, i2c_addr: int, register: int, value: int, force=None) -> None:
        self._write(i2c_addr, register, [value])

    def write_i2c_block_data(self, i2c_addr: int, register: int, data, force=None) -> None:
        self._write(i2c_addr, register, list(data))

    def read_byte_data(self, i2c_addr: int, register: int, force=None) -> int:
        return self._read(i2c_addr, register, 1)[0]

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force=None):
        if length > 32:
            raise ValueError("Desired block length over 32 bytes")
        return list(self._read(i2c_addr, register, length))

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        kinds = [bool(m.flags & I2C_M_RD) for m in msgs]
        if kinds == [False] and len(msgs[0]) >= 1:
            payload = bytes(msgs[0])
            self._write(msgs[0].addr, payload[0], list(payload[1:]))
            return
        if kinds != [False, True] or len(msgs[0]) != 1:
            raise AssertionError(f"unsupported i2c_rdwr shape: {msgs!r}")
        register = bytes(msgs[0])[0]
        got = ("burst", msgs[1].addr, register, msgs[1].len)
        want = self._expect(got)
        reply = bytes(want[3])
        if len(reply) != msgs[1].len:
            raise AssertionError(f"expected a read of {len(reply)} bytes, got {_fmt(got)}")
        ctypes.memmove(msgs[1].buf, reply, len(reply))

    def close(self) -> None:
        pass

    def __enter__(self) -> ScriptedSMBus:
        return self

    def __exit__(self, exc_type: Any, *exc: object) -> None:
        if exc_type is None:
            self.assert_done()

    # -- internals ------------------------------------------------------------------------------
    def _write(self, addr: int, register: int, data: list[int]) -> None:
        got = ("w", addr, register, data)
        want = self._expect(got)
        if list(want[3]) != data:
            raise AssertionError(f"expected {_fmt(want)}, got {_fmt(got)}")

    def _read(self, addr: int, register: int, length: int) -> bytes:
        got = ("r", addr, register, length)
        want = self._expect(got)
        reply = bytes(want[3])
        if len(reply) != length:
            raise AssertionError(f"expected a read of {len(reply)} bytes, got {_fmt(got)}")
        return reply


def _fmt(x: tuple) -> str:
    if x[0] == "err":
        return f"(err at 0x{x[1]:02X}: errno {x[2]})"
    kind, addr, reg, data = x
    if isinstance(data, int):
        shown = f"{data} byte(s)"
    else:
        shown = bytes(data).hex(" ") if len(data) <= 16 else f"{len(data)} bytes"
    return f"({kind} 0x{addr:02X} reg 0x{reg:02X}: {shown})"
