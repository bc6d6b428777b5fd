"""Emulated servos behind a pseudo-terminal, for the stock ``PortHandler``.

``PtyServoServer(emulator).start()`` returns a path like ``/dev/pts/7``; the stock
``dynamixel_sdk.PortHandler(path)`` opens it with pyserial exactly as it opens a
U2D2. A thread reads the master side, feeds the emulator, and writes its status
packets back after the Return Delay Time. The baud rate the client set on the tty is
read back with ``tcgetattr`` and compared with the servo's: at a wrong baud the servo
hears garbage and stays silent, as a real one does.

Use a WallClock here: the client's SDK times its packets on the wall clock.
"""

from __future__ import annotations

import contextlib
import os
import pty
import select
import termios
import threading
import tty

from common.clock import Clock, WallClock
from drivers.mock.servo_emulator import ServoBus, ServoEmulator, as_bus

#: termios speed constant -> bits per second
_SPEEDS: dict[int, int] = {
    getattr(termios, f"B{bps}"): bps
    for bps in (
        9600,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
        1152000,
        2000000,
        2500000,
        3000000,
        3500000,
        4000000,
    )
    if hasattr(termios, f"B{bps}")
}


class PtyServoServer:
    """Serve a servo bus on a pseudo-terminal from a background thread."""

    def __init__(self, emulator: ServoEmulator | ServoBus, clock: Clock | None = None) -> None:
        self.bus = as_bus(emulator)
        self.clock = clock if clock is not None else WallClock()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.path = ""
        self.error: BaseException | None = None

    def start(self) -> str:
        master, slave = pty.openpty()
        tty.setraw(slave)  # no echo, no line discipline until the client configures it
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self._thread = threading.Thread(target=self._serve, name="pty-servo", daemon=True)
        self._thread.start()
        return self.path

    def line_baud(self) -> int | None:
        """The baud rate the client set on the tty (None if not a known speed)."""
        if self._slave is None:
            return None
        ospeed = termios.tcgetattr(self._slave)[5]
        return _SPEEDS.get(ospeed)

    def _serve(self) -> None:
        assert self._master is not None
        master = self._master
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([master], [], [], 0.005)
                self.bus.update()
                if not ready:
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError:
                    continue  # the client closed its side for a moment
                if not data:
                    continue
                for reply in self.bus.receive(data, self.line_baud()):
                    self.clock.sleep(reply.return_delay_s)
                    os.write(master, reply.data)
        except BaseException as exc:  # noqa: BLE001 - kept for the test to see
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def __enter__(self) -> PtyServoServer:
        if not self.path:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
