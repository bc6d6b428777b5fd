"""From sample blocks to filter windows: the sufficient statistics of short spans.

The filter's states (biases, base motion, geometry) hardly change in a second, so
the filter does not need every sample: it needs, per window and per sensor, the
mean of the accelerometer samples and the integral of the gyro samples, together
with the same averages of the model's regressors (the plate's ``Rz(theta)`` and
its rate terms) over the same samples. The measurement model is linear in those
regressors for states held constant over the window, so averaging them is exact.

Windows are a fixed grid of session time (``t0 + k * W``); a sensor's window holds
the samples whose times fall in it. Its gyro integral covers the samples' own
intervals ``[t_first - T/2, t_last + T/2]``, and the encoder angle is interpolated
to exactly those ends, so the plate angle and the gyro integral cover one span.
The grid depends only on timestamps, never on how blocks happened to arrive, so
live and replay give the same windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recordings.blocks import ImuSamples, TurntableSamples, concat_imu

#: encoder reads either side of the central differences that give the plate's rate
#: (at 100 Hz): +-50 ms for the rates at window edges (a window's mean acceleration
#: is their difference over its span; the encoder's quantisation puts ~0.009 rad/s^2
#: of noise into it then), +-20 ms for the rate at each sample, whose window mean
#: square is the centripetal regressor. A central difference over +-h is the true rate
#: averaged over +-h: it rounds the kinks where a ramp starts or ends, and the mean
#: rate^2 then misses ~(h^2/3) * rate * (change of acceleration) per kink. Rate changes
#: are where the lever arm shows against the bias, so +-50 ms there put the estimated
#: lever arm 3 % (5 sigma) long; +-20 ms leaves 0.5 % and only ~2e-4 (rad/s)^2 of noise.
RATE_HALF_SPAN = 5
SAMPLE_RATE_HALF_SPAN = 2
#: the quantisation noise of a window's mean plate acceleration from edge rates at
#: 100 Hz (rad/s^2 times the window's span in s): two edges, each a difference of two
#: reads 2 * RATE_HALF_SPAN apart, of 4096 counts a turn
EDGE_ACCEL_NOISE = 2 * np.pi / 4096 / np.sqrt(12) * 2 / (2 * RATE_HALF_SPAN / 100.0)


@dataclass(frozen=True)
class SensorWindow:
    """One sensor's share of one window."""

    n: int  # samples
    t_mid_ns: int
    span_s: float  # gyro integral span: n * T
    accel_mean: np.ndarray  # (3,) m/s^2
    gyro_integral: np.ndarray  # (3,) rad
    temperature: float
    # plate regressors over the same samples (identity / zeros for a still sensor)
    cos_mean: float  # mean cos(theta)
    sin_mean: float  # mean sin(theta)
    rate2_mean: float  # mean theta_dot^2, (rad/s)^2
    accel_mean_plate: float  # mean theta_ddot, rad/s^2
    dtheta: float  # plate angle change over the gyro span, rad
    # two-axis benches only (``estimator.two_axis`` says what each entry is): the
    # accelerometer and gyro regressors of the sensor's model over the same samples,
    # and whether the tilt servo moved during the window
    accel_reg: np.ndarray | None = None
    gyro_reg: np.ndarray | None = None
    tilt_moved: bool = False


@dataclass(frozen=True)
class Window:
    index: int
    t0_ns: int
    t1_ns: int
    sensors: dict[str, SensorWindow]
    contiguous: dict[str, bool]  # this sensor's span starts where its previous ended


#: a plate turning slower than this (rad/s) keeps the direction it last moved in
DIRECTION_RATE = 0.02


class PlateTrack:
    """The encoder's plate angle, with smoothed rate, interpolated to any times."""

    def __init__(self) -> None:
        self.t = np.zeros(0, dtype=np.int64)
        self.angle = np.zeros(0)
        #: direction of the last motion before the reads kept (0: never moved yet)
        self._dir_before = 0.0

    def extend(self, b: TurntableSamples) -> None:
        self.t = np.concatenate([self.t, b.t_ns])
        self.angle = np.concatenate([self.angle, b.angle])

    @property
    def last_t(self) -> int | None:
        return int(self.t[-1]) if self.t.size else None

    def rate_at_reads(self, k: int = RATE_HALF_SPAN) -> np.ndarray:
        """Central-difference plate rate at each read over +-k reads."""
        t, a = self.t * 1e-9, self.angle
        n = t.size
        lo = np.clip(np.arange(n) - k, 0, n - 1)
        hi = np.clip(np.arange(n) + k, 0, n - 1)
        dt = t[hi] - t[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(dt > 0, (a[hi] - a[lo]) / dt, 0.0)
        return r

    def direction_at_reads(self, rate: np.ndarray | None = None) -> np.ndarray:
        """The direction (+1/-1) the plate last moved in, at each read (0 before any).

        The load of a geared turntable rests against one side of its backlash: the
        side of its last motion, until the horn moves the other way.
        """
        r = self.rate_at_reads() if rate is None else rate
        d = np.where(np.abs(r) > DIRECTION_RATE, np.sign(r), 0.0)
        idx = np.where(d != 0, np.arange(d.size), -1)
        np.maximum.accumulate(idx, out=idx)
        return np.where(idx >= 0, d[np.maximum(idx, 0)], self._dir_before)

    def forget_before(self, t_ns: int) -> None:
        keep = np.searchsorted(self.t, t_ns) - 2 * RATE_HALF_SPAN - 2
        if keep > 0:
            self._dir_before = float(self.direction_at_reads()[keep - 1])
            self.t, self.angle = self.t[keep:], self.angle[keep:]


class WindowBuilder:
    """Streams windows out of IMU and turntable blocks (live or replay alike).

    ``still_sensors`` are on the base (no plate regressors); others ride the plate.
    A window is emitted once every sensor's samples and the encoder reach past it.
    """

    def __init__(
        self,
        window_s: float,
        plate_sensors: set[str],
        all_sensors: set[str],
        tilt_level: float | None = None,
    ) -> None:
        """``tilt_level`` (rad): a two-axis bench, whose tilt servo reads this at the
        level position; every sensor then rides the tilt (the rotor on the plate too)."""
        self.window_ns = int(round(window_s * 1e9))
        self.plate_sensors = set(plate_sensors)
        self.sensors = set(all_sensors)
        self.tilt_level = tilt_level
        self.t0: int | None = None
        self.next_index = 0
        self._pending: dict[str, list[ImuSamples]] = {s: [] for s in self.sensors}
        self._last_end: dict[str, float | None] = {s: None for s in self.sensors}
        self.plate = PlateTrack()
        self.tilt = PlateTrack()  # the tilt servo's angle (two-axis benches)

    # -- input --------------------------------------------------------------------------
    def push(self, block: object) -> list[Window]:
        if isinstance(block, ImuSamples):
            if block.name in self._pending and block.n:
                self._pending[block.name].append(block)
                if self.t0 is None:
                    self.t0 = int(block.t_ns[0])
        elif isinstance(block, TurntableSamples):
            if block.n:
                (self.tilt if block.axis == "tilt" else self.plate).extend(block)
        else:
            return []
        return self._emit(final=False)

    def finish(self) -> list[Window]:
        """Emit what is left (the last, possibly short, windows)."""
        return self._emit(final=True)

    # -- windows ----------------------------------------------------------------------
    def _ready_until(self) -> int | None:
        ends = []
        for s in self.sensors:
            if not self._pending[s]:
                return None
            ends.append(int(self._pending[s][-1].t_ns[-1]))
        if self.plate_sensors:
            if self.plate.last_t is None:
                return None
            # the encoder must reach beyond the window for interpolation and rate
            ends.append(self.plate.last_t - int(0.06e9))
        if self.tilt_level is not None:
            if self.tilt.last_t is None:
                return None
            ends.append(self.tilt.last_t - int(0.06e9))
        return min(ends)

    def _emit(self, final: bool) -> list[Window]:
        if self.t0 is None:
            return []
        ready = self._ready_until()
        if ready is None and not final:
            return []
        cut_at = None
        if final:
            # the last, partial window: only samples the encoder still covers (past
            # its last read the plate angle is unknown, and holding it would be wrong)
            last = [int(p[-1].t_ns[-1]) + 1 for p in self._pending.values() if p]
            if not last:
                return []
            cut_at = max(last)
            if self.plate_sensors and self.plate.last_t is not None:
                cut_at = min(cut_at, self.plate.last_t - int(0.06e9))
            if self.tilt_level is not None and self.tilt.last_t is not None:
                cut_at = min(cut_at, self.tilt.last_t - int(0.06e9))
            ready = cut_at + self.window_ns - 1
        n_ready = (ready - self.t0) // self.window_ns
        out: list[Window] = []
        if n_ready <= self.next_index:
            return out
        t_end = self.t0 + n_ready * self.window_ns
        if cut_at is not None:
            t_end = min(t_end, cut_at)
        data = {}
        for s in self.sensors:
            if not self._pending[s]:
                data[s] = None
                continue
            allb = (
                concat_imu(self._pending[s]) if len(self._pending[s]) > 1 else self._pending[s][0]
            )
            cut = int(np.searchsorted(allb.t_ns, t_end))
            data[s] = allb.take(0, cut)
            rest = allb.take(cut, allb.n)
            self._pending[s] = [rest] if rest.n else []
        out = self._windows(data, self.next_index, n_ready, t_end)
        self.next_index = n_ready
        self.plate.forget_before(t_end)
        self.tilt.forget_before(t_end)
        return out

    def _windows(
        self, data: dict[str, ImuSamples | None], k0: int, k1: int, t_end: int
    ) -> list[Window]:
        edges = self.t0 + np.arange(k0, k1 + 1, dtype=np.int64) * self.window_ns
        edges[-1] = min(int(edges[-1]), t_end)
        per_sensor: dict[str, dict[int, SensorWindow]] = {}
        contig: dict[str, dict[int, bool]] = {}
        rate_reads = self.plate.rate_at_reads() if self.plate.t.size else None
        rate_fine = self.plate.rate_at_reads(SAMPLE_RATE_HALF_SPAN) if self.plate.t.size else None
        two_axis = self.tilt_level is not None and self.tilt.t.size > 0
        if two_axis:
            dir_reads = (
                self.plate.direction_at_reads(rate_reads) if rate_reads is not None else None
            )
            tilt_rate_reads = self.tilt.rate_at_reads()
            tilt_rate_fine = self.tilt.rate_at_reads(SAMPLE_RATE_HALF_SPAN)
        for s, b in data.items():
            per_sensor[s], contig[s] = {}, {}
            if b is None or b.n == 0:
                continue
            idx = np.searchsorted(b.t_ns, edges)
            counts = np.diff(idx)
            nz = np.nonzero(counts)[0]
            if nz.size == 0:
                continue
            starts = idx[:-1][nz]
            t = b.t_ns.astype(np.float64)
            acc = b.accel
            gyr = b.gyro
            # sample period from the timestamps (the fitted ODR)
            period = np.median(np.diff(t)) * 1e-9 if b.n > 1 else 1e-3
            a_sum = np.add.reduceat(acc, starts, axis=0)
            g_sum = np.add.reduceat(gyr, starts, axis=0)
            temp = np.add.reduceat(b.temperature.astype(np.float64), starts)
            t_first = t[starts]
            t_last = t[starts + counts[nz] - 1]
            if s in self.plate_sensors and rate_reads is not None:
                th = np.interp(t, self.plate.t, self.plate.angle)
                rate = np.interp(t, self.plate.t, rate_fine)
                c_sum = np.add.reduceat(np.cos(th), starts)
                s_sum = np.add.reduceat(np.sin(th), starts)
                r2_sum = np.add.reduceat(rate * rate, starts)
                lo_t = t_first - 0.5 * period * 1e9
                hi_t = t_last + 0.5 * period * 1e9
                th_lo = np.interp(lo_t, self.plate.t, self.plate.angle)
                th_hi = np.interp(hi_t, self.plate.t, self.plate.angle)
                w_lo = np.interp(lo_t, self.plate.t, rate_reads)
                w_hi = np.interp(hi_t, self.plate.t, rate_reads)
            else:
                c_sum = counts[nz].astype(float)
                s_sum = r2_sum = np.zeros(nz.size)
                th_lo = th_hi = w_lo = w_hi = np.zeros(nz.size)
            extra = None
            if two_axis:
                on_plate = s in self.plate_sensors and rate_reads is not None
                extra = two_axis_regressors(
                    t,
                    starts,
                    counts[nz],
                    period,
                    self.tilt,
                    tilt_rate_reads,
                    tilt_rate_fine,
                    self.tilt_level,
                    self.plate if on_plate else None,
                    rate_reads if on_plate else None,
                    rate_fine if on_plate else None,
                    dir_reads if on_plate else None,
                )
            for j, k in enumerate(nz):
                n = int(counts[k])
                span = n * period
                wi = k0 + int(k)
                prev_end = self._last_end[s]
                start = t_first[j] - 0.5 * period * 1e9
                contig[s][wi] = prev_end is not None and abs(start - prev_end) < 0.25 * period * 1e9
                self._last_end[s] = t_last[j] + 0.5 * period * 1e9
                per_sensor[s][wi] = SensorWindow(
                    n=n,
                    t_mid_ns=int(0.5 * (t_first[j] + t_last[j])),
                    span_s=span,
                    accel_mean=a_sum[j] / n,
                    gyro_integral=g_sum[j] * period,
                    temperature=float(temp[j] / n),
                    cos_mean=float(c_sum[j] / n),
                    sin_mean=float(s_sum[j] / n),
                    rate2_mean=float(r2_sum[j] / n),
                    accel_mean_plate=float((w_hi[j] - w_lo[j]) / span) if span > 0 else 0.0,
                    dtheta=float(th_hi[j] - th_lo[j]),
                    accel_reg=None if extra is None else extra[0][j],
                    gyro_reg=None if extra is None else extra[1][j],
                    tilt_moved=False if extra is None else bool(extra[2][j]),
                )
        out = []
        for i in range(k1 - k0):
            wi = k0 + i
            sens = {s: per_sensor[s][wi] for s in per_sensor if wi in per_sensor[s]}
            if not sens:
                continue
            out.append(
                Window(
                    index=wi,
                    t0_ns=int(edges[i]),
                    t1_ns=int(edges[i + 1]),
                    sensors=sens,
                    contiguous={s: contig[s].get(wi, False) for s in sens},
                )
            )
        return out


#: a tilt reading that changes by more than this within a window (rad: half an encoder
#: count of 4096 a turn) means the tilt servo moved
TILT_MOVED = 0.5 * 2 * np.pi / 4096
#: the tilt turns (its smoothed rate from the encoder, rad/s) where it moves at all
TILT_MOVING_RATE = 0.005


def two_axis_regressors(
    t: np.ndarray,
    starts: np.ndarray,
    counts: np.ndarray,
    period: float,
    tilt: PlateTrack,
    tilt_rate_reads: np.ndarray,
    tilt_rate_fine: np.ndarray,
    level: float,
    plate: PlateTrack | None,
    rate_reads: np.ndarray | None,
    rate_fine: np.ndarray | None,
    dir_reads: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window: (accel regressors, gyro regressors, tilt moved) of one sensor.

    The entries are defined in ``estimator.two_axis`` (``ROTOR_ACCEL_REG`` etc.); a
    sensor on the plate (``plate`` given) gets the rotor's, one on the tilt frame the
    stator's. ``t`` are the sample times (ns, float), windows ``starts``/``counts``;
    ``*_reads`` are the rates at the encoder reads for window edges, ``*_fine`` those
    for each sample (see RATE_HALF_SPAN).
    """
    T_ns = period * 1e9
    lo_t = t[starts] - 0.5 * T_ns
    hi_t = t[starts + counts - 1] + 0.5 * T_ns
    phi = np.interp(t, tilt.t, tilt.angle) - level
    phid = np.interp(t, tilt.t, tilt_rate_fine)
    cp, sp = np.cos(phi), np.sin(phi)
    phi_lo = np.interp(lo_t, tilt.t, tilt.angle)
    phi_hi = np.interp(hi_t, tilt.t, tilt.angle)
    pd_lo = np.interp(lo_t, tilt.t, tilt_rate_reads)
    pd_hi = np.interp(hi_t, tilt.t, tilt_rate_reads)
    # moved: the readings over the window's span (and its edges) differ
    ph_max = np.maximum(np.maximum.reduceat(phi, starts), np.maximum(phi_lo, phi_hi) - level)
    ph_min = np.minimum(np.minimum.reduceat(phi, starts), np.minimum(phi_lo, phi_hi) - level)
    moved = (ph_max - ph_min) > TILT_MOVED
    n = counts.astype(float)
    span = n * period
    m = moved.astype(float)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.add.reduceat(v, starts) / n

    if plate is None:
        accel = np.stack([np.ones_like(n), mean(cp), mean(sp)], axis=1)
        gyro = np.stack(
            [span, span * mean(cp), span * mean(sp), phi_hi - phi_lo, m, m * (pd_hi - pd_lo)],
            axis=1,
        )
        return accel, gyro, moved
    th = np.interp(t, plate.t, plate.angle)
    thd = np.interp(t, plate.t, rate_fine)
    idx = np.clip(np.searchsorted(plate.t, t, side="right") - 1, 0, plate.t.size - 1)
    sig = dir_reads[idx]
    ct, st = np.cos(th), np.sin(th)
    us = (np.ones_like(th), ct, st, sig * ct, sig * st)
    vs = (np.ones_like(th), cp, sp)
    prods = [mean(u * v) for u in us for v in vs]
    # the lever arm: K = [alpha x] + [omega x]^2 with omega = (phi' s, phi' c, theta')
    # in plate axes (non-perpendicularity neglected: second order), alpha = omega'. The
    # angular accelerations are each window's mean, from the rates at its ends (as on
    # one axis): differentiating the encoder's rate per sample is all noise
    th_lo = np.interp(lo_t, plate.t, plate.angle)
    th_hi = np.interp(hi_t, plate.t, plate.angle)
    w_lo = np.interp(lo_t, plate.t, rate_reads)
    w_hi = np.interp(hi_t, plate.t, rate_reads)
    which = np.repeat(np.arange(counts.size), counts)
    th_acc = ((w_hi - w_lo) / span)[which]
    ph_acc = ((pd_hi - pd_lo) / span)[which]
    w = np.stack([phid * st, phid * ct, thd], axis=1)
    a = np.stack([ph_acc * st + phid * thd * ct, ph_acc * ct - phid * thd * st, th_acc], axis=1)
    K = np.empty((t.size, 3, 3))
    K[:, 0, 0] = -(w[:, 1] ** 2 + w[:, 2] ** 2)
    K[:, 1, 1] = -(w[:, 0] ** 2 + w[:, 2] ** 2)
    K[:, 2, 2] = -(w[:, 0] ** 2 + w[:, 1] ** 2)
    K[:, 0, 1] = w[:, 0] * w[:, 1] - a[:, 2]
    K[:, 1, 0] = w[:, 0] * w[:, 1] + a[:, 2]
    K[:, 0, 2] = w[:, 0] * w[:, 2] + a[:, 1]
    K[:, 2, 0] = w[:, 0] * w[:, 2] - a[:, 1]
    K[:, 1, 2] = w[:, 1] * w[:, 2] - a[:, 0]
    K[:, 2, 1] = w[:, 1] * w[:, 2] + a[:, 0]
    Kbar = np.add.reduceat(K.reshape(-1, 9), starts, axis=0) / n[:, None]
    accel = np.column_stack(prods + [Kbar])
    # gyro: the spin angles where the tilt's motion starts and ends in the window (its
    # dwell errors leave and join there), the direction it moves in, and the spin angle
    # at the window's edges (the encoders' lateness acts there)
    going = np.abs(phid) > TILT_MOVING_RATE
    idx = np.arange(t.size)
    first = np.minimum.reduceat(np.where(going, idx, t.size), starts)
    last = np.maximum.reduceat(np.where(going, idx, -1), starts)
    has = moved & (last >= 0)
    first = np.where(has, first, starts)
    last = np.where(has, last, starts)
    mm = has.astype(float)
    c_s, s_s = ct[first] * mm, st[first] * mm
    c_e, s_e = ct[last] * mm, st[last] * mm
    tdir = np.sign(phi_hi - phi_lo) * mm
    i_lo = np.clip(np.searchsorted(plate.t, lo_t, side="right") - 1, 0, plate.t.size - 1)
    i_hi = np.clip(np.searchsorted(plate.t, hi_t, side="right") - 1, 0, plate.t.size - 1)
    th_lo = np.interp(lo_t, plate.t, plate.angle)
    th_hi = np.interp(hi_t, plate.t, plate.angle)
    # the tilt's turn over each sample's own interval (they add up to phi_hi - phi_lo)
    dphi = np.interp(t + 0.5 * T_ns, tilt.t, tilt.angle) - np.interp(
        t - 0.5 * T_ns, tilt.t, tilt.angle
    )
    gyro = np.column_stack(
        [span[:, None] * np.column_stack(prods)]
        + [
            np.column_stack(
                [
                    phi_hi - phi_lo,
                    np.add.reduceat(dphi * ct, starts),
                    np.add.reduceat(dphi * st, starts),
                    th_hi - th_lo,
                    w_hi - w_lo,
                    dir_reads[i_hi] - dir_reads[i_lo],
                    mm,
                    c_s,
                    s_s,
                    c_e,
                    s_e,
                    tdir * (c_e - c_s),
                    tdir * (s_e - s_s),
                    pd_hi - pd_lo,
                    pd_hi * np.cos(th_hi) - pd_lo * np.cos(th_lo),
                    pd_hi * np.sin(th_hi) - pd_lo * np.sin(th_lo),
                    np.ones_like(span),
                    np.add.reduceat(dphi * sig * ct, starts),
                    np.add.reduceat(dphi * sig * st, starts),
                ]
            )
        ]
    )
    return accel, gyro, moved
