"""Backlash: the play between a servo's output horn (which its encoder reads) and the load.

A gear train and a horn coupling leave a little play ``p`` between the horn and the
load it carries. While the horn drives the load, the load lags it by half the play
in the direction of motion; after a reversal the load stands still while the horn
crosses the play, then is taken along again. That is the play (hysteresis)
operator, with ``h = p / 2``::

    load(t) = clip(load(t_j), horn(t) - h, horn(t) + h)

on every stretch ``[t_j, t_j+1)`` over which the horn moves one way only (or rests).
The horn's motion is the plant's piecewise-constant-acceleration trajectory (plus
its ripple, which never reverses the motion: it scales the rate by ``1 + eps cos``),
so the stretches are its segments split where the rate crosses zero, and the load at
their starts follows by one pass of that recurrence. The load at any vector of times
is then one ``searchsorted`` and one ``clip``: vectorised, and the same whichever
reader (an IMU, the other IMU, the encoder) asks first, because it depends only on
the trajectory, never on the order of the questions.

The recurrence is redone only from the first segment the plant changed (commands
only ever replace the future), so a long session costs one pass in all.

Taking the load along again is an impact: its rate jumps from rest to the horn's.
The acceleration a sensor on the load feels then is that jump spread over the
contact (``ENGAGE_S``), so that the acceleration integrates to the rate change, as a
real accelerometer's does (a lever arm's tangential term depends on it).
"""

from __future__ import annotations

import numpy as np

from common.plate import PlatePlant

#: how long the impact of re-engaging the play lasts (a stiff coupling: milliseconds)
ENGAGE_S = 0.002


class Backlash:
    """The load behind ``plant``'s horn with a play of ``play`` rad.

    ``offset0``: where the load starts inside the play, relative to the horn (rad,
    within ``+-play/2``): 0 is centred.
    """

    def __init__(self, plant: PlatePlant, play: float, offset0: float = 0.0) -> None:
        if play < 0:
            raise ValueError(f"play must be >= 0, not {play!r}")
        self.plant = plant
        self.half = 0.5 * float(play)
        if abs(offset0) > self.half + 1e-15:
            raise ValueError("offset0 must lie within +-play/2")
        self.offset0 = float(offset0)
        self._segs: tuple[np.ndarray, ...] | None = None  # plant segments last used
        self._t = np.zeros(0)  # stretch start times
        self._load = np.zeros(0)  # load angle at each stretch start
        self._eng_t = np.zeros(0)  # when the horn takes the load along again
        self._eng_dv = np.zeros(0)  # the load's rate jump then (rad/s)
        self._t_eval = np.zeros(0)

    # -- stretches and their anchors ----------------------------------------------
    def _horn(self, t: np.ndarray) -> np.ndarray:
        return self.plant.state(t).angle

    def _sync(self) -> None:
        segs = self.plant.segments()
        if segs is self._segs:
            return
        T, TH, W, A = segs
        if self._segs is None:
            keep = 0
            t_from = float(T[0])
            load_from = float(self._horn(np.array([t_from]))[0]) + self.offset0
        else:
            # segments before the first one that differs are untouched; so are the
            # anchors of stretches that start before it
            To, THo, Wo, Ao = self._segs
            i0 = int(np.searchsorted(To, T[0]))
            n = min(To.size - i0, T.size)
            same = (
                (To[i0 : i0 + n] == T[:n])
                & (THo[i0 : i0 + n] == TH[:n])
                & (Wo[i0 : i0 + n] == W[:n])
                & (Ao[i0 : i0 + n] == A[:n])
            )
            m = int(np.argmin(same)) if not same.all() else n
            if m == T.size:  # nothing changed but the head the plant forgot
                self._segs = segs
                return
            t_from = float(T[m])
            keep = int(np.searchsorted(self._t, t_from, side="left"))
            if keep == 0:
                load_from = float(self._horn(np.array([t_from]))[0]) + self.offset0
            else:
                h = float(self._horn(np.array([t_from]))[0])
                load_from = min(max(self._load[keep - 1], h - self.half), h + self.half)
        # stretch starts from t_from on: segment starts, and zero crossings of the rate
        k = max(0, int(np.searchsorted(T, t_from, side="right")) - 1)
        Tk, Wk, Ak = T[k:], W[k:], A[k:]
        ends = np.append(Tk[1:], np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            tz = Tk - Wk / Ak
        cross = (Ak != 0) & (tz > Tk) & (tz < ends)
        starts = np.sort(np.concatenate([Tk, tz[cross]]))
        starts = starts[starts > t_from]
        loads = np.empty(starts.size)
        if starts.size:
            horn = self._horn(starts)
            lo, hi = horn - self.half, horn + self.half
            x = load_from
            for i in range(starts.size):  # a few per reversal: cheap
                x = min(max(x, lo[i]), hi[i])
                loads[i] = x
        self._t = np.concatenate([self._t[:keep], [t_from], starts])
        self._load = np.concatenate([self._load[:keep], [load_from], loads])
        self._segs = segs
        self._find_engagements()

    def _find_engagements(self) -> None:
        """Where inside a stretch the horn, crossing the play, takes the load along."""
        t0 = self._t
        t1 = np.append(t0[1:], t0[-1] + 1e6)
        gap0 = self._horn(t0) - self._load
        gap1 = self._horn(np.nextafter(t1, -np.inf)) - self._load
        # the load is taken along inside a stretch if by its end the horn leans on the
        # side it moves to (gap1 = +-half), having not at its start (the load rested
        # in the play, or leant on the other side after a reversal)
        side = np.sign(gap1)
        tol = 1e-12
        cand = np.nonzero((np.abs(gap1) >= self.half - tol) & (gap0 * side < self.half - tol))[0]
        eng_t, eng_dv = [], []
        for j in cand:  # a few per reversal: bisect the monotonic horn in its stretch
            lo, hi = float(t0[j]), float(min(t1[j], t0[j] + 1e3))
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                g = (float(self._horn(np.array([mid]))[0]) - self._load[j]) * side[j]
                lo, hi = (mid, hi) if g < self.half - tol else (lo, mid)
            eng_t.append(hi)
            eng_dv.append(float(self.plant.state(np.array([hi])).rate[0]))
        self._eng_t = np.asarray(eng_t)
        self._eng_dv = np.asarray(eng_dv)
        # for evaluation: the first stretch reaches back for ever (the plant's first
        # segment does too), so every time finds one
        self._t_eval = self._t.copy()
        self._t_eval[0] = -np.inf

    # -- evaluation ---------------------------------------------------------------
    def load(
        self, t: np.ndarray, horn: np.ndarray, rate: np.ndarray, accel: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The load's angle, rate and acceleration at times ``t``, given the horn's
        (``plant.state(t)``): the horn's motion while engaged, at rest in the play."""
        if self.half == 0.0:
            return horn, rate, accel
        self._sync()
        anchor = self._load[np.searchsorted(self._t_eval, t, side="right") - 1]
        angle = np.minimum(np.maximum(anchor, horn - self.half), horn + self.half)
        engaged = angle != anchor  # taken along by the horn (else resting in the play)
        acc = np.where(engaged, accel, 0.0)
        if self._eng_t.size:  # the impacts of being taken along again
            k = np.searchsorted(self._eng_t, t, side="right") - 1
            since = t - self._eng_t[np.maximum(k, 0)]
            hit = (k >= 0) & (since < ENGAGE_S)
            acc = acc + np.where(hit, self._eng_dv[np.maximum(k, 0)] / ENGAGE_S, 0.0)
        return angle, np.where(engaged, rate, 0.0), acc

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The load's angle, rate and acceleration at times ``t``."""
        s = self.plant.state(np.asarray(t, dtype=float))
        return self.load(s.t_s, s.angle, s.rate, s.accel)
