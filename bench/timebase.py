"""Sample times from FIFO drains: the chip's clock fitted to the host's.

A FIFO does not say when its samples were taken. What the host knows, at each
drain, is the host time of the drain and how many samples have arrived since the
FIFO started; the last of them was taken at most one sample period (plus the bus
latency) before the drain. The chip's oscillator is off by up to a few percent, so
the period is fitted, not assumed:

* the period is the least-squares slope of drain time against sample count over
  the stream (running sums: O(1) per drain), from half a second on (the drain
  jitter of about a sample period is then already below the oscillator's
  percent-level error); until then, the nominal period;
* the offset is the lower envelope: every drain time is an upper bound on the last
  sample's time (delays only ever add: bus latency, scheduling stalls), so the
  smallest residual over the recent drains is the best estimate of "sample taken".

* the times are continuous: the offset the envelope gives is a *target* the
  stamps are steered to, by at most ``SLEW`` (5 %) of a period per sample. The
  envelope's offset moves when its best drain ages out of the window, or a better
  one comes, by up to a few milliseconds on a busy host; taken at once, such a move
  would put a step of several periods (a false gap) or a step backwards between two
  samples that the chip took one period apart. Steered, every step between
  consecutive samples stays within 5 % of the period, so a gap in the stamps is
  always a gap in the samples (a host stall without sample loss makes none).

A FIFO reset (after an overflow) breaks the count: a new segment starts, keeping
the fitted period. Not so for a chip that stamps its samples (the ICM-42688-P's
FIFO packets carry its 16-bit microsecond counter at each sample): there the
samples lost are counted from the chip's own timestamps (:class:`ChipTicks`) and
``skip``'d, so the count, the fit and the envelope go on across the reset and the
times after it are as good as before it.
"""

from __future__ import annotations

import numpy as np

#: seconds of drains the lower envelope looks back over: long enough for the drain
#: phase to have swept a whole sample period, short enough that a slope still being
#: refined does not tilt it
ENVELOPE_WINDOW_S = 5.0
#: at most this many drains in the envelope window
ENVELOPE_SLOTS = 2048
#: the slope is trusted once the fit spans this many seconds
MIN_FIT_SPAN_S = 0.5
#: the stamps follow the envelope's offset by at most this fraction of a period per
#: sample (a 5 ms move is taken over 100 samples)
SLEW = 0.05


class SampleClock:
    """Reconstructs per-sample host times for one IMU's FIFO stream."""

    def __init__(self, nominal_odr_hz: float) -> None:
        self.nominal_period_ns = 1e9 / nominal_odr_hz
        self.period_ns = self.nominal_period_ns
        self._fit_period: float | None = None
        self._reset_segment()
        # least-squares sums over all drains of all segments (k relative to segment)
        self._n = 0
        self._sk = self._st = self._skk = self._skt = 0.0
        self._seg_k0: float = 0.0
        self._seg_t0: float = 0.0

    def _reset_segment(self) -> None:
        self.count = 0  # samples so far in this segment
        # ring of recent drains for the lower envelope: (k_last, drain_t_ns)
        self._env_k = np.zeros(ENVELOPE_SLOTS)
        self._env_t = np.zeros(ENVELOPE_SLOTS)
        self._env_n = 0
        self._first_t: int | None = None
        self._last_k: int | None = None  # the last sample stamped, and its time
        self._last_t = 0.0

    def restart(self) -> None:
        """The FIFO was reset: sample counting starts again (period kept)."""
        self._reset_segment()
        # the count restarts, so the least-squares sums restart too (they are in
        # the old count); the fitted period is kept until the new segment refits it
        self._n = 0
        self._sk = self._st = self._skk = self._skt = 0.0

    def skip(self, n: int) -> None:
        """``n`` samples were taken but lost (counted from the chip's timestamps): the
        count moves past them, so the next stamps are on from them, with the gap."""
        self.count += max(0, int(n))

    @property
    def fitted(self) -> bool:
        return self._fit_period is not None

    def stamp(self, n: int, drain_t_ns: int, timed: bool = True) -> np.ndarray:
        """Times (int64 ns) of the ``n`` samples that a drain at ``drain_t_ns`` returned.

        ``timed=False``: the drain time says nothing of when these samples were taken
        (a FIFO that had filled and stopped: its samples are old); they are stamped on
        from the last ones at the period, and the drain is not used for the fit.
        """
        if self._first_t is None:
            self._first_t = drain_t_ns
        k_last = self.count + n - 1
        self.count += n
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        if not timed and self._last_k is not None:
            k = np.arange(k_last - n + 1, k_last + 1, dtype=np.float64)
            t = self._last_t + (k - self._last_k) * self.period_ns
            self._last_k, self._last_t = k_last, float(t[-1])
            return np.round(t).astype(np.int64)
        self._observe(k_last, drain_t_ns)
        T = self.period_ns
        # lower envelope of (t - T k) over the recent window
        m = min(self._env_n, ENVELOPE_SLOTS)
        t_env, k_env = self._env_t[:m], self._env_k[:m]
        recent = t_env >= drain_t_ns - ENVELOPE_WINDOW_S * 1e9
        resid = float((t_env[recent] - T * k_env[recent]).min())
        k = np.arange(k_last - n + 1, k_last + 1, dtype=np.float64)
        if self._last_k is None:  # a segment's first drain: the envelope as it is
            t = resid + T * k
        else:
            # on from the last stamp at the period, steered towards the envelope
            steps = k - self._last_k
            span = float(k_last - self._last_k)
            cont_last = self._last_t + T * span
            err = resid + T * k_last - cont_last
            lim = SLEW * T * span
            err = min(max(err, -lim), lim)
            t = self._last_t + steps * (T + err / span)
        self._last_k, self._last_t = k_last, float(t[-1])
        return np.round(t).astype(np.int64)

    def _observe(self, k: int, t: int) -> None:
        i = self._env_n % ENVELOPE_SLOTS
        self._env_k[i], self._env_t[i] = k, t
        self._env_n += 1
        # running least squares of t against k, centred on the first point for precision
        if self._n == 0:
            self._seg_k0, self._seg_t0 = float(k), float(t)
        x, y = k - self._seg_k0, t - self._seg_t0
        self._n += 1
        self._sk += x
        self._st += y
        self._skk += x * x
        self._skt += x * y
        span_ns = x * self.period_ns
        if self._n >= 3 and span_ns >= MIN_FIT_SPAN_S * 1e9:
            den = self._n * self._skk - self._sk**2
            if den > 0:
                slope = (self._n * self._skt - self._sk * self._st) / den
                # a wildly wrong slope (stalls early on) is not taken: +-5 % of nominal
                if abs(slope / self.nominal_period_ns - 1) < 0.05:
                    self._fit_period = slope
                    self.period_ns = slope

    @property
    def odr_hz(self) -> float:
        return 1e9 / self.period_ns


class ChipTicks:
    """Samples lost between two drains, from a chip's own FIFO timestamps.

    The ICM-42688-P stamps every FIFO packet with its 16-bit microsecond counter
    (TMST_CONFIG at reset: enabled, 1 us, absolute), which runs on the chip's
    oscillator, as its ODR does: one sample period is exactly ``1e6 / odr``
    counter microseconds, whatever the oscillator's error. Between the last sample
    of one drain and the first of the next, the counter moved by (lost + 1) periods,
    modulo 65.536 ms; the host's own estimate of that interval (good to a few
    milliseconds) picks the wrap.
    """

    WRAP = 1 << 16

    def __init__(self, nominal_odr_hz: float) -> None:
        self.us_per_sample = 1e6 / nominal_odr_hz
        self._last_tick: int | None = None
        self._last_t_ns: float | None = None

    def lost_before(
        self, ticks: np.ndarray, first_t_ns: float, period_ns: float, full: bool = False
    ) -> int:
        """Samples lost before this block (its ticks, the host's time of its first
        sample); 0 for the first block.

        ``full``: the FIFO had filled (stop-on-full: it keeps its oldest samples, so
        they follow the last block's and the loss comes after them). The drain time
        then says nothing of when its samples were taken, so the wrap is the one
        nearest to no loss.
        """
        lost = 0
        if self._last_tick is not None and self._last_t_ns is not None and ticks.size:
            d = (int(ticks[0]) - self._last_tick) % self.WRAP
            host_us = (
                self.us_per_sample
                if full
                else (first_t_ns - self._last_t_ns) / period_ns * self.us_per_sample
            )
            d += self.WRAP * round((host_us - d) / self.WRAP)
            lost = max(0, round(d / self.us_per_sample) - 1)
        return lost

    def note(self, ticks: np.ndarray, last_t_ns: float) -> None:
        """The block's last sample: its tick and its stamped time."""
        if ticks.size:
            self._last_tick, self._last_t_ns = int(ticks[-1]), float(last_t_ns)
