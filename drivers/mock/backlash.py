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

import math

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
        self._eng_t_eval = np.array([-np.inf])
        self._eng_a_eval = np.zeros(1)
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
        # impacts before t_from stand (the trajectory up to there did not change)
        self._find_engagements(keep, t_from)
        # for evaluation: the first stretch reaches back for ever (the plant's first
        # segment does too), so every time finds one
        self._t_eval = self._t.copy()
        self._t_eval[0] = -np.inf

    def _find_engagements(self, first: int, t_from: float) -> None:
        """Where inside stretches ``first``.. (those from ``t_from`` on) the horn,
        crossing the play, takes the load along; earlier impacts stand."""
        assert self._segs is not None
        T, TH, W, A = self._segs
        t0 = self._t[first:]
        t1 = np.append(t0[1:], t0[-1] + 1e6)
        load = self._load[first:]
        gap0 = self._horn(t0) - load
        gap1 = self._horn(np.nextafter(t1, -np.inf)) - load
        # the load is taken along inside a stretch if by its end the horn leans on the
        # side it moves to (gap1 = +-half), having not at its start (the load rested
        # in the play, or leant on the other side after a reversal)
        side = np.sign(gap1)
        tol = 1e-12
        cand = np.nonzero((np.abs(gap1) >= self.half - tol) & (gap0 * side < self.half - tol))[0]
        eps, order = self.plant.ripple_fraction, self.plant.ripple_order
        eng_t, eng_dv = [], []
        for j in cand:  # a few per reversal
            t_lo, t_hi = float(t0[j]), float(t1[j])
            k = max(0, int(np.searchsorted(T, t_lo, side="right")) - 1)  # one segment
            seg = (float(T[k]), float(TH[k]), float(W[k]), float(A[k]))
            target = float(load[j]) + float(side[j]) * self.half
            t_e = _crossing(seg, eps, order, target, t_lo, t_hi)
            d = t_e - seg[0]
            th = seg[1] + seg[2] * d + 0.5 * seg[3] * d * d
            eng_t.append(t_e)
            eng_dv.append((seg[2] + seg[3] * d) * (1.0 + eps * math.cos(order * th)))
        kept = self._eng_t < t_from
        self._eng_t = np.concatenate([self._eng_t[kept], eng_t])
        self._eng_dv = np.concatenate([self._eng_dv[kept], eng_dv])
        # evaluation: a sentinel impact at -inf, so every time finds one before it
        self._eng_t_eval = np.concatenate([[-np.inf], self._eng_t])
        self._eng_a_eval = np.concatenate([[0.0], self._eng_dv / ENGAGE_S])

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
            k = np.searchsorted(self._eng_t_eval, t, side="right") - 1
            hit = t - self._eng_t_eval[k] < ENGAGE_S
            if hit.any():
                acc = acc + np.where(hit, self._eng_a_eval[k], 0.0)
        return angle, np.where(engaged, rate, 0.0), acc

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The load's angle, rate and acceleration at times ``t``."""
        s = self.plant.state(np.asarray(t, dtype=float))
        return self.load(s.t_s, s.angle, s.rate, s.accel)


def _crossing(
    seg: tuple[float, float, float, float],
    eps: float,
    order: int,
    target: float,
    t_lo: float,
    t_hi: float,
) -> float:
    """When, in ``[t_lo, t_hi)``, the rippled horn angle of one plant segment
    ``(t, angle, rate, accel)`` reaches ``target``: solved, not searched, so the answer
    depends only on the segment and the target (never on how far the stretch reached
    when it was asked, which keeps the model independent of the order of questions)."""
    tk, thk, wk, ak = seg
    # the nominal angle at which x + (eps/N) sin(N x) = target (monotonic: eps < 1)
    x = target
    for _ in range(50):
        dx = (x + (eps / order) * math.sin(order * x) - target) / (1.0 + eps * math.cos(order * x))
        x -= dx
        if abs(dx) <= 1e-15 * max(1.0, abs(x)):
            break
    # thk + wk d + ak d^2 / 2 = x: the earliest root at or after t_lo (stable form)
    c, a2 = thk - x, 0.5 * ak
    if a2 == 0.0:
        roots = [-c / wk] if wk != 0.0 else []
    else:
        sq = math.sqrt(max(wk * wk - 4.0 * a2 * c, 0.0))
        q = -0.5 * (wk + (sq if wk >= 0.0 else -sq))
        roots = [q / a2] + ([c / q] if q != 0.0 else [])
    d_lo, d_hi = t_lo - tk, t_hi - tk
    span = 1e-9 * max(1.0, d_hi - d_lo)
    inside = [r for r in roots if d_lo - span <= r <= d_hi + span]
    if not inside:  # round-off at a stretch's edge: the edge nearer the target
        miss = [abs(c + wk * d + a2 * d * d) for d in (d_lo, d_hi)]
        return t_lo if miss[0] <= miss[1] else t_hi
    return tk + min(max(min(inside), d_lo), d_hi)
