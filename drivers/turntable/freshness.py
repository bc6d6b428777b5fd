"""Is a status packet the reply to this request, or a late one to an earlier request?

dynamixel-sdk flushes stale input only before it sends. When the host stalls (these
machines stop a process for 30-125 ms about once a second) a status packet can miss
its timeout, arrive after the next request's flush, and be taken as that request's
reply. Its id, length and CRC are all fine; only its age gives it away.

The servo's Realtime Tick (address 120, 1 ms, wraps at 32768) tells when it sampled.
A fresh reply was sampled inside the host's transaction window
``[t_before, t_after]``, so each accepted reply bounds the offset
``host_ns - tick_ms * 1e6`` from both sides. A reply whose tick, with the tightest
upper bound on the offset, still lands before ``t_before`` was sampled before the
request went out: it is stale (unless it is far older than any late reply can be:
then the tick restarted, because someone rebooted the servo). Bounds loosen at
``drift_ppm`` of elapsed time so that a servo oscillator a few percent off is not
mistaken for staleness.
"""

from __future__ import annotations

from drivers.turntable.control_table import TICK_MODULUS

_MS = 1_000_000


class ReplyFreshness:
    """Tracks the host-servo clock offset from Realtime Tick and flags stale replies."""

    def __init__(
        self, slack_ns: int = 2 * _MS, drift_ppm: float = 20_000.0, max_age_ns: int = 1000 * _MS
    ) -> None:
        self.slack_ns = slack_ns
        self.max_age_ns = max_age_ns
        self.drift = drift_ppm * 1e-6
        #: how often the tick restarted under us (the servo rebooted by itself)
        self.restarts = 0
        self.reset()

    def reset(self) -> None:
        """Forget the offset (after connect or reboot: the tick restarts)."""
        self._hi: float | None = None  # upper bound on offset, and when it was set
        self._hi_t = 0
        self._lo: float | None = None
        self._lo_t = 0
        self._tick_u = 0  # unwrapped tick of the last accepted reply

    def _bounds(self, t_ns: int) -> tuple[float, float] | None:
        if self._hi is None or self._lo is None:
            return None
        hi = self._hi + self.drift * (t_ns - self._hi_t)
        lo = self._lo - self.drift * (t_ns - self._lo_t)
        return lo, hi

    def _unwrap(self, tick_ms: int, t_ns: int, bounds: tuple[float, float]) -> int:
        expected = (t_ns - 0.5 * (bounds[0] + bounds[1])) / _MS
        k = round((expected - tick_ms) / TICK_MODULUS)
        return tick_ms + k * TICK_MODULUS

    def check(self, tick_ms: int, t_before_ns: int, t_after_ns: int) -> str | None:
        """None if the reply can be fresh, else why it is not (nothing is updated)."""
        bounds = self._bounds(t_after_ns)
        if bounds is None:
            return None
        lo, hi = bounds
        tick_u = self._unwrap(tick_ms, t_after_ns, bounds)
        latest_sample = (tick_u + 1) * _MS + hi
        age_ns = t_before_ns - latest_sample
        if self.slack_ns < age_ns <= self.max_age_ns:
            # (much older than any late reply can be: the tick restarted, see accept)
            age_ms = age_ns / _MS
            return (
                f"stale status packet (Realtime Tick {tick_ms} ms: sampled at least "
                f"{age_ms:.1f} ms before this request was sent)"
            )
        return None

    def accept(self, tick_ms: int, t_before_ns: int, t_after_ns: int) -> None:
        """Take a reply as fresh and tighten the offset bounds with it."""
        bounds = self._bounds(t_after_ns)
        if bounds is None:
            tick_u = tick_ms
        else:
            tick_u = self._unwrap(tick_ms, t_after_ns, bounds)
            earliest_sample = tick_u * _MS + bounds[0]
            if earliest_sample > t_after_ns + self.slack_ns or tick_u < self._tick_u:
                # the tick restarted (a reboot we did not do): start again
                self.reset()
                self.restarts += 1
                tick_u = tick_ms
                bounds = None
        hi_new = t_after_ns - tick_u * _MS
        lo_new = t_before_ns - (tick_u + 1) * _MS
        if bounds is None or hi_new < bounds[1]:
            self._hi, self._hi_t = hi_new, t_after_ns
        else:
            self._hi, self._hi_t = bounds[1], t_after_ns
        if bounds is None or lo_new > bounds[0]:
            self._lo, self._lo_t = lo_new, t_after_ns
        else:
            self._lo, self._lo_t = bounds[0], t_after_ns
        self._tick_u = tick_u
