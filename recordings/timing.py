"""How the scheduler kept time: lateness of drains and reads, FIFO fill, gaps.

One definition each, used by the session (its summary and live line) and by
``bench info`` (from the file) alike:

* **lateness** of a drain or read: how long after it was due it started (ns);
  summarised per device as p50 / p99 / max;
* **fill**: the samples a FIFO held at a drain (all of them are read), against its
  capacity; a drain at :data:`NEAR_FULL` of it or more came within 25 % of an
  overflow (samples lost) and is warned about;
* a **gap**: a step between two consecutive reconstructed sample times longer than
  :data:`GAP_FACTOR` sample periods. Samples were lost there (an overflow, or a
  FIFO reset); a late drain alone makes none, since the sample times come from the
  sample count, not from when the host happened to look (``bench.timebase``).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np

#: a step longer than this many sample periods is a gap
GAP_FACTOR = 1.5
#: a drain that finds the FIFO at least this full is warned about
NEAR_FULL = 0.75


def count_gaps(
    t_ns: np.ndarray, period_ns: float | None = None, before_ns: int | None = None
) -> int:
    """Gaps in ``t_ns`` (and between ``before_ns``, the sample before, and its first).

    ``period_ns``: the sample period (the session's fitted one); without it, the
    median step of ``t_ns`` (a file read back).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if before_ns is not None and t.size:
        t = np.concatenate(([before_ns], t))
    if t.size < 2:
        return 0
    d = np.diff(t)
    if period_ns is None:
        if t.size < 3:
            return 0
        period_ns = float(np.median(d))
    return int(np.count_nonzero(d > GAP_FACTOR * period_ns))


@dataclass
class TimingSamples:
    """A block of one device's drain or read timings (``/timing/<device>``)."""

    device: str
    t_ns: np.ndarray  # int64, when each was due
    late_ns: np.ndarray  # int32
    fill: np.ndarray  # uint16 (0 for servo reads)
    capacity: int = 0

    @property
    def n(self) -> int:
        return int(self.t_ns.shape[0])


def lateness_summary(late_ns: np.ndarray, fill: np.ndarray, capacity: int) -> dict:
    """p50 / p99 / max lateness (ms), the worst fill, drains near full: a device's."""
    late = np.asarray(late_ns, dtype=np.float64)
    out: dict = {"count": int(late.size)}
    if late.size:
        p50, p99 = np.percentile(late, [50, 99])
        out.update(
            late_p50_ms=round(float(p50) * 1e-6, 3),
            late_p99_ms=round(float(p99) * 1e-6, 3),
            late_max_ms=round(float(late.max()) * 1e-6, 3),
        )
    else:
        out.update(late_p50_ms=None, late_p99_ms=None, late_max_ms=None)
    if capacity:
        f = np.asarray(fill)
        worst = int(f.max()) if f.size else 0
        out.update(
            capacity=int(capacity),
            worst_fill=worst,
            worst_fill_pct=round(100.0 * worst / capacity, 1),
            near_full=int(np.count_nonzero(f >= NEAR_FULL * capacity)),
        )
    return out


class TimingLog:
    """One device's timings through a session: blocks for the file, a summary."""

    def __init__(self, device: str, capacity: int = 0) -> None:
        self.device = device
        self.capacity = int(capacity)
        self._t = array("q")
        self._late = array("q")
        self._fill = array("H")
        self._sent = 0  # how many went out in blocks so far
        self.near_full = 0

    def add(self, due_ns: int, late_ns: int, fill: int = 0) -> bool:
        """Note one drain or read; True if it found the FIFO near full."""
        self._t.append(int(due_ns))
        self._late.append(max(0, int(late_ns)))
        self._fill.append(min(int(fill), 0xFFFF))
        near = bool(self.capacity) and fill >= NEAR_FULL * self.capacity
        self.near_full += near
        return near

    def block(self) -> TimingSamples | None:
        """What was noted since the last block (None: nothing)."""
        i, j = self._sent, len(self._t)
        if j == i:
            return None
        self._sent = j
        return TimingSamples(
            device=self.device,
            t_ns=np.frombuffer(self._t, dtype=np.int64)[i:j].copy(),
            late_ns=np.minimum(np.frombuffer(self._late, dtype=np.int64)[i:j], 2**31 - 1).astype(
                np.int32
            ),
            fill=np.frombuffer(self._fill, dtype=np.uint16)[i:j].copy(),
            capacity=self.capacity,
        )

    def summary(self) -> dict:
        return lateness_summary(
            np.frombuffer(self._late, dtype=np.int64),
            np.frombuffer(self._fill, dtype=np.uint16),
            self.capacity,
        )

    def recent_max(self, since: int) -> tuple[float, int]:
        """(max lateness ms, max fill) over the entries from index ``since``."""
        late = np.frombuffer(self._late, dtype=np.int64)[since:]
        fill = np.frombuffer(self._fill, dtype=np.uint16)[since:]
        return (float(late.max()) * 1e-6 if late.size else 0.0, int(fill.max()) if fill.size else 0)

    def __len__(self) -> int:
        return len(self._t)
