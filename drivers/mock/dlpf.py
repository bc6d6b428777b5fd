"""The MPU-6050's digital low-pass filter, as the fake chip models it.

The register map (RM-MPU-6000A, CONFIG) gives, per DLPF_CFG, the accelerometer's
and the gyro's bandwidth and delay, and the gyro's internal sample rate (8 kHz for
DLPF_CFG 0 and 7, else 1 kHz; the accelerometer's is 1 kHz always). The fake filters
the sensing element's signal at that internal rate with a first-order low-pass whose
-3 dB bandwidth is the table's (so the noise that comes out is as much as that
bandwidth lets through: a 5 Hz filter cuts white noise about 8x against no filter),
followed by a pure delay that makes its DC group delay the table's. Where the
first-order section alone is slower than the table (DLPF_CFG 5 and 6: 15.4 and
31.3 ms against 13.8 and 19.0 for the accelerometer) the delay is its own: the chip's
own filter is not documented beyond the table, and no first-order section has both
figures there. The accelerometer at DLPF_CFG 0 (260 Hz, no delay) passes unfiltered.
"""

from __future__ import annotations

import math

import numpy as np

#: DLPF_CFG -> (accel bandwidth Hz, accel delay ms, gyro bandwidth Hz, gyro delay ms);
#: 7 is "reserved" in the register map: it runs as 0 here (the gyro at 8 kHz)
DLPF_TABLE: dict[int, tuple[float, float, float, float]] = {
    0: (260.0, 0.0, 256.0, 0.98),
    1: (184.0, 2.0, 188.0, 1.9),
    2: (94.0, 3.0, 98.0, 2.8),
    3: (44.0, 4.9, 42.0, 4.8),
    4: (21.0, 8.5, 20.0, 8.3),
    5: (10.0, 13.8, 10.0, 13.4),
    6: (5.0, 19.0, 5.0, 18.6),
    7: (260.0, 0.0, 256.0, 0.98),
}
ACCEL_INTERNAL_HZ = 1000.0
#: the closed-form chunks of the recursion (a**-CHUNK stays far inside float range)
_CHUNK = 32


def gyro_internal_hz(dlpf_cfg: int) -> float:
    return 8000.0 if dlpf_cfg in (0, 7) else 1000.0


def internal_rates_hz(odr_hz: float) -> tuple[float, float]:
    """(accel, gyro) internal rates of a chip the driver runs at ``odr_hz`` (above
    1 kHz only with the DLPF off, DLPF_CFG 0: the gyro at 8 kHz)."""
    return ACCEL_INTERNAL_HZ, (8000.0 if odr_hz > 1000.0 else 1000.0)


class LowPassDelay:
    """``y[n] = a y[n-1] + (1 - a) x[n]``, then delayed by ``extra`` samples (linear
    interpolation between samples), on ``(n, channels)`` blocks in time order."""

    def __init__(self, bandwidth_hz: float, delay_s: float, fs_hz: float) -> None:
        if delay_s <= 0.0:
            self.a, self.extra = 0.0, 0.0  # no filter
        else:
            self.a = math.exp(-2.0 * math.pi * bandwidth_hz / fs_hz)
            own = self.a / (1.0 - self.a)  # the section's DC group delay, samples
            self.extra = max(0.0, delay_s * fs_hz - own)
        self.fs_hz = fs_hz
        self._whole = int(math.floor(self.extra))
        self._frac = self.extra - self._whole
        self.reset()

    @property
    def delay_s(self) -> float:
        """The DC group delay this model has (s)."""
        return (self.a / (1.0 - self.a) + self.extra) / self.fs_hz

    @property
    def warmup(self) -> int:
        """Samples after which a restart has forgotten where it started (1e-6)."""
        settle = 0 if self.a == 0.0 else math.ceil(math.log(1e-6) / math.log(self.a))
        return settle + self._whole + 2

    def reset(self) -> None:
        self._y: np.ndarray | None = None  # the recursion's last output
        self._hist: np.ndarray | None = None  # its last outputs, for the delay

    def process(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[0] == 0:
            return x.copy()
        if self._y is None:  # (re)started: as if the input had always been its first value
            self._y = x[0].copy()
            self._hist = np.repeat(x[:1], self._whole + 2, axis=0)
        y = self._recursion(x) if self.a else x.copy()
        assert self._hist is not None
        full = np.concatenate([self._hist, y])
        h = self._hist.shape[0]
        i = np.arange(y.shape[0]) + h - self._whole
        out = (1.0 - self._frac) * full[i] + self._frac * full[i - 1]
        self._hist = full[-(self._whole + 2) :]
        return out

    def _recursion(self, x: np.ndarray) -> np.ndarray:
        a, b = self.a, 1.0 - self.a
        out = np.empty_like(x)
        assert self._y is not None
        prev = self._y
        for s in range(0, x.shape[0], _CHUNK):
            c = x[s : s + _CHUNK]
            k = np.arange(c.shape[0])[:, None]
            up = a ** (-k)  # y[i] = a^(i+1) y0 + b a^i sum_{j<=i} a^-j x[j]
            seg = a ** (k + 1) * prev + b * a**k * np.cumsum(c * up, axis=0)
            out[s : s + c.shape[0]] = seg
            prev = seg[-1]
        self._y = prev.copy()
        return out
