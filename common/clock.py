"""Clocks: one host clock for everything.

Every timestamp in modbench is integer nanoseconds on the host's monotonic clock
(``time.monotonic_ns``). Simulated sessions use a :class:`VirtualClock` instead, so
simulated time runs independently of (and usually much faster than) wall time, and
two runs with the same seed see exactly the same times.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What a clock offers: the time now, and a way to wait."""

    def now_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """The host's monotonic clock; ``sleep`` really sleeps."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """Simulated time: it stands still until someone advances it.

    ``sleep`` advances it instantly, so code written against :class:`Clock` runs
    unchanged on simulated devices, only faster.
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)

    def now_ns(self) -> int:
        return self._now_ns

    def now_s(self) -> float:
        return self._now_ns * 1e-9

    def advance_ns(self, dt_ns: int) -> None:
        if dt_ns < 0:
            raise ValueError(f"a clock does not run backwards (dt_ns={dt_ns})")
        self._now_ns += int(dt_ns)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.advance_ns(round(seconds * 1e9))
