"""A file that misbehaves as a disk does: full, failing, or slow.

The fault injection for the recorder's tests and the real-time fault tests
(``SessionRecorder(..., wrap_file=...)``). It wraps the real file, so what it does
let through is really written and read back by the real reader:

* ``fail_after``: once that many bytes have been written in all, a write writes
  what still fits and raises ``OSError(fail_errno)`` (ENOSPC: the disk is full;
  EIO: the medium failed), and so does every write after it, and every fsync
  (a full disk does not empty itself);
* ``fsync_stall_s`` every ``fsync_every_s``: an fsync that blocks, as an SD card's
  does while it erases (hundreds of milliseconds);
* ``write_stall_s`` with probability ``write_stall_p`` per write (seeded): writes
  that block now and then;
* ``hang_s`` once ``hang_after`` bytes are written: one write that blocks that long
  (a card that stops answering for a while).
"""

from __future__ import annotations

import errno
import os
import random
import time
from typing import Any, BinaryIO


class FaultyFile:
    """Wraps a binary file opened for writing; see the module's docstring."""

    def __init__(
        self,
        f: BinaryIO,
        *,
        fail_after: int | None = None,
        fail_errno: int = errno.ENOSPC,
        fsync_stall_s: float = 0.0,
        fsync_every_s: float = 1.0,
        write_stall_s: float = 0.0,
        write_stall_p: float = 0.0,
        hang_s: float = 0.0,
        hang_after: int = 0,
        seed: int = 0,
    ) -> None:
        self._f = f
        self.fail_after = fail_after
        self.fail_errno = fail_errno
        self.fsync_stall_s = fsync_stall_s
        self.fsync_every_s = fsync_every_s
        self.write_stall_s = write_stall_s
        self.write_stall_p = write_stall_p
        self.hang_s = hang_s
        self.hang_after = hang_after
        self._rng = random.Random(seed)
        self.written = 0
        self.failed = False
        self.stalls = 0
        self._next_fsync_stall = time.monotonic()

    def _error(self) -> OSError:
        self.failed = True
        return OSError(self.fail_errno, os.strerror(self.fail_errno))

    def write(self, data: Any) -> int:
        if self.hang_s and self.written >= self.hang_after:
            self.stalls += 1
            hang, self.hang_s = self.hang_s, 0.0
            time.sleep(hang)
        if self.write_stall_p and self._rng.random() < self.write_stall_p:
            self.stalls += 1
            time.sleep(self.write_stall_s)
        if self.failed:
            raise self._error()
        n = len(memoryview(data).cast("B"))
        if self.fail_after is not None and self.written + n > self.fail_after:
            fits = max(0, self.fail_after - self.written)
            if fits:
                self._f.write(memoryview(data).cast("B")[:fits])
                self.written += fits
            raise self._error()
        self.written += n
        return self._f.write(data)

    def fsync(self) -> None:
        if self.failed:
            raise self._error()
        now = time.monotonic()
        if self.fsync_stall_s and now >= self._next_fsync_stall:
            self.stalls += 1
            self._next_fsync_stall = now + self.fsync_every_s
            time.sleep(self.fsync_stall_s)
        self._f.flush()
        os.fsync(self._f.fileno())

    def flush(self) -> None:
        if self.failed:
            raise self._error()
        self._f.flush()

    def tell(self) -> int:
        return self._f.tell()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed
