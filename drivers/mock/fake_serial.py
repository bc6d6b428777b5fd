"""A scripted serial line: every exchange listed, every exchange consumed.

In the style of PyMeasure's ``expected_protocol``: a test lists the bytes the driver
must send and the bytes the device answers with; the script fails on the first
byte that differs, and the context manager fails if an exchange was never used::

    with expected_protocol([(ping_bytes, status_bytes)]) as port:
        Turntable(port, 1, "XM430-W210").connect(57600, watchdog_s=0)

``answer=None`` means the device stays silent (the SDK times out); an answer may
also be a function of the clock's ``now_ns`` at the write, for replies that carry the
device's own time (a servo's Realtime Tick). Time is virtual:
an empty read advances the port's VirtualClock by ``POLL_NS``, so timeouts cost no
wall time, and the SDK's packet timer runs on that clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import serial
from dynamixel_sdk import PortHandler

from common.clock import VirtualClock
from drivers.mock.servo_protocol import hexbytes

POLL_NS = 100_000

Answer = bytes | Callable[[int], bytes] | None
Exchange = tuple[bytes, Answer]


class ScriptMismatchError(AssertionError):
    """The driver sent something other than the script says."""


class ScriptedSerial:
    """Plays a device from a list of (expected write, answer) pairs."""

    def __init__(self, exchanges: Sequence[Exchange], clock: VirtualClock, baudrate: int) -> None:
        self.exchanges = [
            (bytes(w), a if a is None or callable(a) else bytes(a)) for w, a in exchanges
        ]
        self.clock = clock
        self.baudrate = baudrate
        self.is_open = True
        self.timeout = 0
        self.index = 0
        self.failure: ScriptMismatchError | None = None
        self._rx = bytearray()

    def _check(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self._check()
        self._rx.clear()

    def write(self, data: bytes | list[int]) -> int:
        self._check()
        data = bytes(data)
        if self.index >= len(self.exchanges):
            self.failure = ScriptMismatchError(
                f"unexpected write #{self.index + 1} (script has {len(self.exchanges)}): "
                f"{hexbytes(data)}"
            )
            raise self.failure
        expected, answer = self.exchanges[self.index]
        if data != expected:
            self.failure = ScriptMismatchError(
                f"write #{self.index + 1} differs:\n  expected {hexbytes(expected)}\n"
                f"  sent     {hexbytes(data)}"
            )
            raise self.failure
        self.index += 1
        if callable(answer):
            answer = answer(self.clock.now_ns())
        if answer is not None:
            self._rx.extend(answer)
        return len(data)

    def read(self, size: int = 1) -> bytes:
        self._check()
        if not self._rx:
            self.clock.advance_ns(POLL_NS)
            return b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def close(self) -> None:
        self.is_open = False

    @property
    def remaining(self) -> list[Exchange]:
        return self.exchanges[self.index :]


class ScriptedPortHandler(PortHandler):
    """A PortHandler whose serial port is a :class:`ScriptedSerial`."""

    def __init__(
        self,
        exchanges: Sequence[Exchange],
        port_name: str = "scripted",
        clock: VirtualClock | None = None,
    ) -> None:
        super().__init__(port_name)
        self.exchanges = list(exchanges)
        self.clock = clock if clock is not None else VirtualClock()
        self.script: ScriptedSerial | None = None

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
        if self.script is None:
            self.script = ScriptedSerial(self.exchanges, self.clock, self.baudrate)
        else:  # a baud change keeps the script's place
            self.script.is_open = True
            self.script.baudrate = self.baudrate
        self.ser = self.script
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def getCurrentTime(self) -> float:
        return self.clock.now_ns() / 1e6

    def assert_done(self) -> None:
        """Fail if the driver strayed from the script or left part of it unused."""
        if self.script is not None and self.script.failure is not None:
            raise self.script.failure
        left = self.exchanges if self.script is None else self.script.remaining
        if left:
            lines = "; ".join(hexbytes(w) for w, _ in left)
            raise ScriptMismatchError(f"{len(left)} expected exchange(s) never happened: {lines}")


@contextmanager
def expected_protocol(
    exchanges: Sequence[Exchange], port_name: str = "scripted"
) -> Iterator[ScriptedPortHandler]:
    """A scripted port; on leaving, every exchange must have been consumed."""
    port = ScriptedPortHandler(exchanges, port_name)
    yield port
    port.assert_done()
