"""Plates the servo does not drive: passive modulation's simulated benches.

The seed's section 4.1: the modulation need only be known, not commanded. Two benches
whose servo holds torque off (its encoder still reads, as a Dynamixel's does with
torque off) while something else turns the plate:

* ``spring``: the rotor on a torsion spring, a lightly damped oscillator about its
  rest angle (the encoder's zero), excited by the bench's low-frequency motion. The
  excitation is a seeded random angular acceleration (Gauss-Markov, 2 Hz corner),
  scaled so the angle's RMS is ``SPRING_RMS_DEG``; it stands for the floor's and the
  bench's motion near the resonance (the ``[base]`` vibration, 5-80 Hz, lies far above
  it and barely moves a spring of a few seconds' period), and does not enter the
  accelerometers.
* ``pushed``: a free plate on its bearing, pushed by hand now and then: a push is a
  short push at ``PUSH_ACCEL`` in a random direction, then Coulomb friction brakes the
  plate to rest; pushes come at random (exponential gaps of mean ``PUSH_EVERY_S``).

Both keep the plate still for the first ``STILL_S`` seconds (the sessions' clock
fit). Their motion is stored as piecewise-constant-acceleration segments (the spring's
at a 2 ms step, integrated semi-implicitly), so angle, rate and acceleration agree
exactly: the gyro integrates to the angle the encoder reads. ``state`` has the
interface of :class:`common.plate.PlatePlant`'s evaluation, and the servo emulator
reads it as it reads a driven plate (``at``: Present Position and Velocity with torque
off, as the e-manual has them); a goal with torque on raises
:class:`UndrivenPlateError` (the emulator cannot hold such a plate, and a session on it
must never try). The segments are made as far ahead as anyone asks, in chunks.
"""

from __future__ import annotations

import math

import numpy as np

from common.plate import PlateState, Watched

STILL_S = 2.0
#: the torsion spring: natural period (s), damping ratio, RMS of the angle (degrees)
SPRING_PERIOD_S = 3.0
SPRING_DAMPING = 0.05
SPRING_RMS_DEG = 45.0
SPRING_STEP_S = 2e-3
#: the excitation's band: a first-order (Gauss-Markov) angular acceleration with this
#: corner (rad/s), so the plate's acceleration is smooth, not white
SPRING_FORCING_CORNER = 2 * math.pi * 2.0
#: a hand's push: acceleration (rad/s^2) and how long (s), mean time between pushes (s);
#: the bearing's friction brakes a free plate (rad/s^2)
PUSH_ACCEL = 6.0
PUSH_S = 0.4
PUSH_EVERY_S = 25.0
FRICTION_DECEL = 0.25
#: how far ahead segments are made when a time beyond them is asked for (s)
CHUNK_S = 120.0

PASSIVE_PLATES = ("spring", "pushed")


class UndrivenPlateError(RuntimeError):
    """A servo tried to drive a simulated plate that a hand or a spring turns."""


class SegmentPlate(Watched):
    """Piecewise-constant-acceleration motion, generated on demand (subclasses); its
    watchers are run before each evaluation, as PlatePlant's are (the servo emulator's
    update: its watchdog acts only with torque on, which nothing here turns on)."""

    def __init__(self, rng: np.random.Generator, t0_s: float = 0.0) -> None:
        super().__init__()
        self._rng = rng
        self.t0_s = float(t0_s)
        self._t = [self.t0_s]
        self._th = [0.0]
        self._w = [0.0]
        self._a = [0.0]
        self._until = self.t0_s  # segments are known up to here
        self._arrays: tuple[np.ndarray, ...] | None = None

    def _extend(self, t_end: float) -> None:
        raise NotImplementedError

    def _ensure(self, t_max: float) -> None:
        if t_max >= self._until:
            self._extend(max(t_max, self._until) + CHUNK_S)
            self._arrays = None

    def segments(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            self._arrays = tuple(
                np.asarray(v, dtype=float) for v in (self._t, self._th, self._w, self._a)
            )
        return self._arrays

    # -- what the servo emulator asks of its plant (common.plate.PlatePlant's interface) --
    def at(self, t_s: float) -> tuple[float, float, float, float, float]:
        """One time in plain floats: angle, rate, acceleration, and the same angle and
        rate as the "nominal" ones (nothing is commanded: the motion is what it is)."""
        st = self.state(float(t_s))
        th, w, a = float(st.angle[0]), float(st.rate[0]), float(st.accel[0])
        return th, w, a, th, w

    def torque_off(self, t_s: float) -> None:
        """Torque off: nothing changes, the servo never drove this plate."""

    def command_velocity(self, t_s: float, rate: float, accel_limit: float) -> None:
        raise UndrivenPlateError(
            f"a velocity goal reached the servo with torque on at t = {t_s:.3f} s, but this "
            "simulated plate is turned by a hand or a spring (simulation.plate): a session "
            "on it must leave torque off"
        )

    def command_position(self, t_s: float, angle: float, rate: float, accel: float) -> None:
        raise UndrivenPlateError(
            f"a position goal reached the servo with torque on at t = {t_s:.3f} s, but this "
            "simulated plate is turned by a hand or a spring (simulation.plate): a session "
            "on it must leave torque off"
        )

    def at_rest_from(self) -> float:
        return math.inf

    def state(self, t_s) -> PlateState:
        self._run_watchers()
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.size:
            self._ensure(float(t.max()))
        T, TH, W, A = self.segments()
        k = np.maximum(np.searchsorted(T, t, side="right") - 1, 0)
        dt = t - T[k]
        return PlateState(
            t_s=t,
            angle=TH[k] + W[k] * dt + 0.5 * A[k] * dt * dt,
            rate=W[k] + A[k] * dt,
            accel=A[k].copy(),
        )

    def _push_segment(self, t: float, a: float) -> None:
        """Append a segment starting at t with acceleration a (from the last one's end)."""
        t0, th0, w0, a0 = self._t[-1], self._th[-1], self._w[-1], self._a[-1]
        d = t - t0
        self._t.append(t)
        self._th.append(th0 + w0 * d + 0.5 * a0 * d * d)
        self._w.append(w0 + a0 * d)
        self._a.append(a)


class SpringPlate(SegmentPlate):
    """A rotor on a torsion spring, excited at random about its rest angle (0)."""

    def __init__(self, rng: np.random.Generator, t0_s: float = 0.0) -> None:
        super().__init__(rng, t0_s)
        self.wn = 2 * math.pi / SPRING_PERIOD_S
        # forcing of spectral density S at the resonance gives var(theta) = S / (4 zeta
        # wn^3); a Gauss-Markov forcing of variance q and corner lam has S(w) = 2 q lam /
        # (lam^2 + w^2)
        s = 4 * SPRING_DAMPING * self.wn**3 * math.radians(SPRING_RMS_DEG) ** 2
        lam = SPRING_FORCING_CORNER
        self._u_sigma = math.sqrt(s * (lam * lam + self.wn**2) / (2 * lam))
        self._u = 0.0
        self._push_segment(self.t0_s + STILL_S, 0.0)
        self._until = self.t0_s + STILL_S

    def _extend(self, t_end: float) -> None:
        h = SPRING_STEP_S
        n = int(math.ceil((t_end - self._until) / h))
        xi = self._rng.normal(0.0, 1.0, size=n)
        alpha = math.exp(-SPRING_FORCING_CORNER * h)
        kick = self._u_sigma * math.sqrt(1 - alpha * alpha)
        wn, z = self.wn, SPRING_DAMPING
        u = self._u
        t, th, w, a = self._t[-1], self._th[-1], self._w[-1], self._a[-1]
        ts, ths, ws, acs = [], [], [], []
        for k in range(n):
            # state at the end of the current segment, then its successor's acceleration
            th, w = th + w * h + 0.5 * a * h * h, w + a * h
            t = t + h
            u = alpha * u + kick * xi[k]
            a = -wn * wn * th - 2 * z * wn * w + u
            ts.append(t)
            ths.append(th)
            ws.append(w)
            acs.append(a)
        self._t += ts
        self._th += ths
        self._w += ws
        self._a += acs
        self._u = u
        self._until = t


class PushedPlate(SegmentPlate):
    """A free plate on its bearing, pushed by hand now and then, braked by friction."""

    def __init__(self, rng: np.random.Generator, t0_s: float = 0.0) -> None:
        super().__init__(rng, t0_s)
        self._next_push = self.t0_s + STILL_S + float(rng.exponential(0.2 * PUSH_EVERY_S))
        self._until = self.t0_s

    def _extend(self, t_end: float) -> None:
        while self._next_push < t_end:
            tp = self._next_push
            direction = 1.0 if self._rng.random() < 0.5 else -1.0
            self._push_segment(tp, direction * PUSH_ACCEL)
            self._push_segment(tp + PUSH_S, 0.0)
            self._next_push = tp + PUSH_S + float(self._rng.exponential(PUSH_EVERY_S))
            self._coast(self._next_push)
        self._until = self._next_push

    def _coast(self, t_stop: float) -> None:
        """The last segment (from the end of a push): friction brakes the plate to rest,
        unless the next push (``t_stop``) comes first."""
        w = self._w[-1]
        if w == 0.0:
            return
        self._a[-1] = -math.copysign(FRICTION_DECEL, w)
        t_rest = self._t[-1] + abs(w) / FRICTION_DECEL
        if t_rest < t_stop:
            self._push_segment(t_rest, 0.0)
            self._w[-1] = 0.0  # round-off: at rest


def passive_plate(kind: str, rng: np.random.Generator, t0_s: float = 0.0) -> SegmentPlate:
    if kind == "spring":
        return SpringPlate(rng, t0_s)
    if kind == "pushed":
        return PushedPlate(rng, t0_s)
    raise ValueError(f"plate {kind!r}: allowed: driven, {', '.join(PASSIVE_PLATES)}")
