"""Building blocks of the register-level chip emulations behind :class:`FakeSMBus`.

- :class:`RegisterChip`: an I2C target with a register pointer that auto-increments
  on every byte, except on "stream" registers (FIFO data ports), where successive
  reads pop successive FIFO bytes, as on the InvenSense parts.
- :class:`SampleTimer`: the instants at which a chip samples, at its *true* ODR
  (nominal * (1 + odr_error)), phase-continuous from the moment it started.
- :func:`quantise`: the ADC's round-to-nearest and the full-scale clipping.

The chip emulations synchronise on every bus access: all samples whose instants
fall at or before ``clock.now_ns()`` are generated then, with one vectorised call
to the ImuSource, so a driver that drains late finds a full FIFO, exactly as on
the bench.
"""

from __future__ import annotations

import errno
import math
import os
from typing import Any

import numpy as np


def quantise(values: np.ndarray, lsb: float, lo: int = -32768, hi: int = 32767) -> np.ndarray:
    """Round to the nearest count of size ``lsb`` and clip to [lo, hi] (int16)."""
    counts = np.rint(np.asarray(values, dtype=float) / lsb)
    if counts.ndim == 0:
        return np.clip(counts, lo, hi).astype(np.int16)
    # what np.clip does, without its per-call overhead (NaN stays NaN as with np.clip)
    np.maximum(counts, lo, out=counts)
    np.minimum(counts, hi, out=counts)
    return counts.astype(np.int16)


class SampleTimer:
    """Sample k (k = 1, 2, ...) is taken at ``t0 + k * period``; nothing is accumulated,
    so the phase never drifts however the instants are asked for."""

    def __init__(self) -> None:
        self.running = False
        self.t0_ns = 0
        self.period_ns = 0.0
        self.next_k = 1

    def start(self, t0_ns: int, odr_hz: float) -> None:
        self.running = True
        self.t0_ns = int(t0_ns)
        self.period_ns = 1e9 / odr_hz
        self.next_k = 1

    def stop(self) -> None:
        self.running = False

    def due(self, now_ns: int) -> np.ndarray:
        """Indices of the samples taken since the last call, up to ``now_ns`` inclusive."""
        if not self.running:
            return np.empty(0, dtype=np.int64)
        last = math.floor((now_ns - self.t0_ns) / self.period_ns)
        if last < self.next_k:
            return np.empty(0, dtype=np.int64)
        ks = np.arange(self.next_k, last + 1, dtype=np.int64)
        self.next_k = last + 1
        return ks

    def times_ns(self, ks: np.ndarray) -> np.ndarray:
        return self.t0_ns + ks * self.period_ns


class RegisterChip:
    """Byte-level I2C target; subclasses provide the registers' behaviour."""

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self._pointer = 0
        self._busy_until_ns = -1

    # -- what the bus calls --------------------------------------------------------------
    def i2c_write(self, data: bytes) -> None:
        self._check_busy()
        self.sync()
        if not data:
            return
        self._pointer = data[0]
        for value in data[1:]:
            self.write_register(self._pointer, value)
            self._step()

    def i2c_read(self, length: int) -> bytes:
        self._check_busy()
        self.sync()
        out = bytearray()
        while len(out) < length:
            if self._pointer in self.stream_registers():
                out += self.read_stream(self._pointer, length - len(out))
                break
            out.append(self.read_register(self._pointer) & 0xFF)
            self._step()
        return bytes(out)

    # -- for subclasses -------------------------------------------------------------------
    def sync(self) -> None:
        """Bring the chip's state (samples, FIFO) up to ``clock.now_ns()``."""

    def stream_registers(self) -> frozenset[int]:
        return frozenset()

    def read_register(self, register: int) -> int:
        raise NotImplementedError

    def write_register(self, register: int, value: int) -> None:
        raise NotImplementedError

    def read_stream(self, register: int, length: int) -> bytes:
        raise NotImplementedError

    def busy_for(self, seconds: float) -> None:
        """NACK every access for ``seconds`` (e.g. while a soft reset completes)."""
        self._busy_until_ns = self.clock.now_ns() + round(seconds * 1e9)

    # -- fault injection ------------------------------------------------------------------
    def power_cycle(self, off_s: float = 0.001) -> None:
        """A brown-out: the chip loses power now and comes back with its power-on
        register defaults (sleeping, FIFO off and empty), NACKing meanwhile; what a
        loose supply wire or an ESD event does mid-session."""
        self.sync()
        self._power_on_reset()
        self.busy_for(off_s)

    def _power_on_reset(self) -> None:
        raise NotImplementedError

    # -- internals --------------------------------------------------------------------------
    def _step(self) -> None:
        if self._pointer not in self.stream_registers():
            self._pointer = (self._pointer + 1) & 0xFF

    def _check_busy(self) -> None:
        if self.clock.now_ns() < self._busy_until_ns:
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
