"""The turntable plant: where the plate truly is, given what the servo was told.

The plate follows its goal under acceleration and velocity limits, as a Dynamixel
X-series servo does with its Profile Acceleration / Profile Velocity registers:

* velocity mode: ramp at the acceleration limit to the goal rate, then hold it;
* position mode: the time-optimal trapezoid (or triangle) to the goal angle from
  whatever the plate is doing now, never faster than the velocity limit;
* torque off: the gearbox brakes the plate to rest at a fixed deceleration.

The nominal motion is stored as piecewise-constant-acceleration segments, so the
angle, rate and acceleration can be evaluated at any vector of times. On top of it
the plate carries a small velocity ripple (gear mesh / cogging), a function of the
angle: ``theta = theta_n + (eps/N) sin(N theta_n)``, so the rate is
``omega_n (1 + eps cos(N theta_n))``. Encoders and IMUs both see the rippled motion.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: deceleration of a torque-off plate braked by the servo's gearbox (rad/s^2)
TORQUE_OFF_DECEL = 20.0


@dataclass(frozen=True)
class PlateState:
    """True plate motion at some times (angle unwrapped, radians)."""

    t_s: np.ndarray
    angle: np.ndarray
    rate: np.ndarray
    accel: np.ndarray


class Watched:
    """Callbacks run before every evaluation of a plate (``watchers``), so time-driven
    servo behaviour (the Bus Watchdog of an emulator nobody is talking to) catches up
    with the clock; a watcher that evaluates the plate itself does not recurse."""

    def __init__(self) -> None:
        self.watchers: list[Callable[[], None]] = []
        self._watching = False

    def _run_watchers(self) -> None:
        if self.watchers and not self._watching:
            self._watching = True
            try:
                for w in self.watchers:
                    w()
            finally:
                self._watching = False


class PlatePlant(Watched):
    """Nominal piecewise-constant-acceleration trajectory plus angle ripple.

    Commands must arrive in time order. Every command starts from the plate's
    nominal state at the command time, as a real servo's profile generator does.
    """

    def __init__(
        self,
        angle0: float = 0.0,
        ripple_fraction: float = 0.005,
        ripple_order: int = 8,
        t0_s: float = 0.0,
    ) -> None:
        if ripple_order < 1:
            raise ValueError("ripple_order must be >= 1")
        super().__init__()
        self.ripple_fraction = float(ripple_fraction)
        self.ripple_order = int(ripple_order)
        # segment k: starts at t[k] with angle th[k], rate w[k], constant accel a[k]
        self._t = [float(t0_s)]
        self._th = [float(angle0)]
        self._w = [0.0]
        self._a = [0.0]
        self._arrays: tuple[np.ndarray, ...] | None = None
        # the last arrays built, and how many of their leading segments still hold
        # (commands only replace the tail: a rebuild converts only what is new)
        self._built: tuple[np.ndarray, ...] = tuple(np.zeros(0) for _ in range(4))
        self._built_valid = 0

    # -- commands -------------------------------------------------------------------
    def nominal(self, t_s: float) -> tuple[float, float]:
        """Nominal (ripple-free) angle and rate at one time."""
        k = max(0, bisect.bisect_right(self._t, t_s) - 1)
        dt = t_s - self._t[k]
        return (
            self._th[k] + self._w[k] * dt + 0.5 * self._a[k] * dt * dt,
            self._w[k] + self._a[k] * dt,
        )

    def _restart(self, t_s: float) -> tuple[float, float]:
        th, w = self.nominal(t_s)
        k = bisect.bisect_right(self._t, t_s)
        del self._t[k:], self._th[k:], self._w[k:], self._a[k:]
        self._arrays = None
        self._built_valid = min(self._built_valid, k)
        return th, w

    def _append(self, t: float, th: float, w: float, a: float) -> tuple[float, float, float]:
        """Add a segment starting at t; returns nothing new, just the start state."""
        if self._t and t <= self._t[-1]:
            # replace a segment starting at the same instant
            while self._t and self._t[-1] >= t:
                self._t.pop(), self._th.pop(), self._w.pop(), self._a.pop()
            self._built_valid = min(self._built_valid, len(self._t))
        self._t.append(t)
        self._th.append(th)
        self._w.append(w)
        self._a.append(a)
        self._arrays = None
        return t, th, w

    def _ramp(self, t: float, th: float, w: float, w_goal: float, acc: float):
        """Segment ramping w -> w_goal at |acc|; returns state where it ends."""
        if w_goal == w:
            return t, th, w
        a = math.copysign(acc, w_goal - w)
        dur = (w_goal - w) / a
        self._append(t, th, w, a)
        return t + dur, th + w * dur + 0.5 * a * dur * dur, w_goal

    def command_velocity(self, t_s: float, rate: float, accel_limit: float) -> None:
        """Velocity mode: ramp to ``rate`` (rad/s) at ``accel_limit`` (rad/s^2), hold."""
        if accel_limit <= 0:
            raise ValueError("accel_limit must be > 0 (an unlimited profile is not modelled)")
        th, w = self._restart(t_s)
        t, th, w = self._ramp(t_s, th, w, float(rate), accel_limit)
        self._append(t, th, w, 0.0)

    def command_position(
        self, t_s: float, angle: float, rate_limit: float, accel_limit: float
    ) -> None:
        """Position mode: time-optimal trapezoid to ``angle`` (rad), ending at rest."""
        if accel_limit <= 0 or rate_limit <= 0:
            raise ValueError("rate_limit and accel_limit must be > 0")
        a, vmax = float(accel_limit), float(rate_limit)
        th, w = self._restart(t_s)
        t = t_s
        if abs(w) > vmax:  # first come down to the limit
            t, th, w = self._ramp(t, th, w, math.copysign(vmax, w), a)
        d = angle - th
        stop = w * abs(w) / (2 * a)
        direction = math.copysign(1.0, d - stop) if d != stop else 0.0
        if direction == 0.0 or (w != 0.0 and direction != math.copysign(1.0, w)):
            t, th, w = self._ramp(t, th, w, 0.0, a)  # stop, then start again from rest
            d = angle - th
            direction = math.copysign(1.0, d) if d != 0 else 0.0
        if direction != 0.0:
            dist = abs(d)
            w0 = abs(w)
            vp = math.sqrt(a * dist + 0.5 * w0 * w0)
            if vp <= vmax:
                t, th, w = self._ramp(t, th, w, direction * vp, a)
            else:
                t, th, w = self._ramp(t, th, w, direction * vmax, a)
                cruise = (dist - (vmax**2 - w0**2) / (2 * a) - vmax**2 / (2 * a)) / vmax
                if cruise > 0:
                    self._append(t, th, w, 0.0)
                    t, th = t + cruise, th + w * cruise
            t, th, w = self._ramp(t, th, w, 0.0, a)
            th = angle  # remove round-off: the servo ends on its goal
        self._append(t, th, 0.0, 0.0)

    def torque_off(self, t_s: float) -> None:
        """Torque off: the gearbox brakes the plate to rest."""
        th, w = self._restart(t_s)
        t, th, w = self._ramp(t_s, th, w, 0.0, TORQUE_OFF_DECEL)
        self._append(t, th, 0.0, 0.0)

    def reset_to(self, t_s: float, angle: float, rate: float) -> None:
        """Forget the trajectory: from ``t_s`` the plate is at ``angle`` turning at a
        steady ``rate`` (a consumer that worked out the motion up to ``t_s`` itself)."""
        self._t, self._th, self._w, self._a = [float(t_s)], [float(angle)], [float(rate)], [0.0]
        self._arrays = None
        self._built_valid = 0

    def forget_before(self, t_s: float) -> None:
        """Drop segments that ended before ``t_s`` (bounded memory in long sessions)."""
        k = bisect.bisect_right(self._t, t_s) - 1
        if k > 0:
            del self._t[:k], self._th[:k], self._w[:k], self._a[:k]
            self._arrays = None
            self._built_valid = 0

    def at_rest_from(self) -> float:
        """When the last command's motion ends: the start of the final segment if the
        plate holds still there (a position move's arrival), else ``math.inf``."""
        if self._w[-1] == 0.0 and self._a[-1] == 0.0:
            return self._t[-1]
        return math.inf

    def still_segment(self, t0_s: float, t1_s: float) -> int | None:
        """The index (into :meth:`segments`) of the one segment over which the plate
        holds still from ``t0_s`` to ``t1_s``, or None if it moves (or a segment starts)
        in between."""
        k = max(0, bisect.bisect_right(self._t, t0_s) - 1)
        if k + 1 < len(self._t) and self._t[k + 1] <= t1_s:
            return None
        return k if self._w[k] == 0.0 and self._a[k] == 0.0 else None

    def segments(self) -> tuple[np.ndarray, ...]:
        """The nominal trajectory as arrays ``(t, angle, rate, accel)``: segment ``k``
        starts at ``t[k]`` and holds ``accel[k]`` until ``t[k + 1]`` (the last one for
        ever). The same tuple object until the trajectory changes, so a consumer that
        derives something from it (the world's backlash model) can tell when to redo it."""
        if self._arrays is None:
            n = self._built_valid
            self._arrays = tuple(
                np.concatenate([old[:n], np.asarray(new[n:], dtype=float)])
                for old, new in zip(self._built, (self._t, self._th, self._w, self._a), strict=True)
            )
            self._built, self._built_valid = self._arrays, len(self._t)
        return self._arrays

    # -- evaluation -----------------------------------------------------------------
    def at(self, t_s: float) -> tuple[float, float, float, float, float]:
        """One time in plain floats (a servo emulator's reads, 100 a second): the true
        (rippled) angle, rate and acceleration, and the nominal angle and rate."""
        self._run_watchers()
        k = max(0, bisect.bisect_right(self._t, t_s) - 1)
        dt = t_s - self._t[k]
        a = self._a[k]
        th_n = self._th[k] + self._w[k] * dt + 0.5 * a * dt * dt
        w_n = self._w[k] + a * dt
        eps, n = self.ripple_fraction, self.ripple_order
        s, c = math.sin(n * th_n), math.cos(n * th_n)
        return (
            th_n + (eps / n) * s,
            w_n * (1.0 + eps * c),
            a * (1.0 + eps * c) - eps * n * w_n * w_n * s,
            th_n,
            w_n,
        )

    def state(self, t_s: np.ndarray | float) -> PlateState:
        """True (rippled) angle, rate and angular acceleration at times ``t_s``."""
        self._run_watchers()
        if np.ndim(t_s) == 0:  # one time (the servo's 100 Hz reads): plain floats
            return self._state_at(float(t_s))
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        T, TH, W, A = self.segments()
        k = np.maximum(np.searchsorted(T, t, side="right") - 1, 0)
        dt = t - T[k]
        th_n = TH[k] + W[k] * dt + 0.5 * A[k] * dt * dt
        w_n = W[k] + A[k] * dt
        a_n = A[k]
        eps, n = self.ripple_fraction, self.ripple_order
        s, c = np.sin(n * th_n), np.cos(n * th_n)
        angle = th_n + (eps / n) * s
        rate = w_n * (1.0 + eps * c)
        accel = a_n * (1.0 + eps * c) - eps * n * w_n * w_n * s
        return PlateState(t_s=t, angle=angle, rate=rate, accel=accel)

    def _state_at(self, t: float) -> PlateState:
        k = max(0, bisect.bisect_right(self._t, t) - 1)
        dt = t - self._t[k]
        th_n = self._th[k] + self._w[k] * dt + 0.5 * self._a[k] * dt * dt
        w_n = self._w[k] + self._a[k] * dt
        eps, n = self.ripple_fraction, self.ripple_order
        s, c = math.sin(n * th_n), math.cos(n * th_n)
        return PlateState(
            t_s=np.array([t]),
            angle=np.array([th_n + (eps / n) * s]),
            rate=np.array([w_n * (1.0 + eps * c)]),
            accel=np.array([self._a[k] * (1.0 + eps * c) - eps * n * w_n * w_n * s]),
        )
