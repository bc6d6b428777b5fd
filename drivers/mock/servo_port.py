"""An in-process serial line to emulated servos, for the unmodified dynamixel-sdk.

:class:`EmulatedPortHandler` is a ``dynamixel_sdk.PortHandler`` whose ``setupPort``
installs an :class:`EmulatedSerial` instead of ``serial.Serial``; everything above it
(PacketHandler's txPacket / rxPacket, GroupSyncRead, the driver) runs unchanged and
moves real bytes.

Time on the wire is physical when the clock is virtual (has ``advance_ns``): a
transaction advances it by the instruction's wire time at the line's baud (10 bits a
byte: start, 8 data, stop), then for each status packet by the servo's Return Delay
Time plus its wire time. The servo acts on the instruction when its last byte is in.
Each read that finds nothing advances the clock by ``POLL_NS``, so the SDK's packet
timeout (its own clock, here the same virtual one) expires in virtual time and costs
no wall time. With a WallClock nothing is advanced: the wall clock runs by itself.

Not modelled: the USB-serial adapter's latency timer (FTDI default 16 ms, 1 ms after
``echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer``).
"""

from __future__ import annotations

import errno
import termios

import serial
from dynamixel_sdk import PortHandler

from common.clock import Clock, VirtualClock
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoBus, ServoEmulator, as_bus

#: virtual time that one empty read of the input buffer takes
POLL_NS = 100_000
BITS_PER_BYTE = 10


def wire_ns(n_bytes: int, baud: int) -> int:
    """Time to send ``n_bytes`` at ``baud`` with 8N1 framing."""
    return round(n_bytes * BITS_PER_BYTE * 1e9 / baud)


class EmulatedSerial:
    """The part of ``serial.Serial`` that dynamixel-sdk uses, wired to a servo bus."""

    def __init__(self, bus: ServoBus, clock: Clock, baudrate: int, port: str = "sim") -> None:
        self.bus = bus
        self.clock = clock
        self.port = port
        self.baudrate = baudrate
        self.timeout = 0
        self.is_open = True
        self._rx = bytearray()
        self._lost = False
        self._advance = getattr(clock, "advance_ns", None)
        self.bytes_written = 0
        self.bytes_read = 0

    def _check(self) -> None:
        if self._lost:
            raise serial.SerialException(
                "device reports readiness to read but returned no data "
                "(device disconnected or multiple access on port?)"
            )
        if not self.is_open:
            raise serial.PortNotOpenError()

    def lose(self) -> None:
        """The USB cable is pulled: every later call fails like pyserial's does."""
        self._lost = True

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        if self._lost:
            # pyserial calls termios.tcflush, which fails with EIO on a vanished tty
            raise termios.error(errno.EIO, "Input/output error")
        self._check()
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    def flush(self) -> None:
        self._check()

    def write(self, data: bytes | list[int]) -> int:
        self._check()
        data = bytes(data)
        self.bytes_written += len(data)
        if self._advance is not None:
            self._advance(wire_ns(len(data), self.baudrate))
        for reply in self.bus.receive(data, self.baudrate):
            if self._advance is not None:
                self._advance(
                    round(reply.return_delay_s * 1e9) + wire_ns(len(reply.data), self.baudrate)
                )
            self._rx.extend(reply.data)
        return len(data)

    def read(self, size: int = 1) -> bytes:
        self._check()
        if not self._rx:
            if self._advance is not None:
                self._advance(POLL_NS)
            return b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        self.bytes_read += len(out)
        return out

    def close(self) -> None:
        self.is_open = False


class EmulatedPortHandler(PortHandler):
    """A PortHandler whose port is an in-memory line to emulated servo(s).

    ``EmulatedPortHandler(emulator)`` then hand it to the driver like any port:
    ``Turntable(port, 1, "XM430-W350", clock=clock).connect(57600)``.
    """

    def __init__(
        self,
        emulator: ServoEmulator | ServoBus,
        port_name: str = "sim",
        clock: Clock | None = None,
    ) -> None:
        super().__init__(port_name)
        self.bus = as_bus(emulator)
        self.clock = clock if clock is not None else self.bus.clock
        self.unplugged = False
        self.ser: EmulatedSerial | None = None  # type: ignore[assignment]

    @property
    def emulator(self) -> ServoEmulator:
        """The (first) servo on this line."""
        return self.bus.servos[0]

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
        if self.unplugged:
            raise serial.SerialException(
                errno.ENOENT,
                f"could not open port {self.port_name}: [Errno 2] No such file or directory",
            )
        self.ser = EmulatedSerial(self.bus, self.clock, self.baudrate, self.port_name)
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def getCurrentTime(self) -> float:
        """Milliseconds on the emulation's clock (the SDK times its packets with it)."""
        return self.clock.now_ns() / 1e6

    def unplug(self) -> None:
        """Pull the cable: the open port fails from now on, and cannot be reopened."""
        self.unplugged = True
        if self.ser is not None:
            self.ser.lose()


def simulated_turntable_port(
    plant: PlatePlant | None = None,
    clock: Clock | None = None,
    *,
    model: str = "XM430-W350",
    servo_id: int = 1,
    baud: int = 57600,
    port_name: str = "sim",
    **emulator_options: object,
) -> EmulatedPortHandler:
    """One emulated servo driving ``plant`` on ``clock`` (defaults: a VirtualClock at 0
    and a plate at rest at angle 0), behind an in-process port."""
    clock = clock if clock is not None else VirtualClock()
    if plant is None:
        plant = PlatePlant(t0_s=clock.now_ns() * 1e-9)
    emulator = ServoEmulator(plant, clock, model, servo_id, baud, **emulator_options)  # type: ignore[arg-type]
    return EmulatedPortHandler(emulator, port_name, clock)
