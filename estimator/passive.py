"""Passive modulation: the estimator without the encoder (Hammond 2021, section 4.1).

The seed's point: the modulation need not be commanded, only known, and a sensor
reports its own motion. Here the rotor's turn relative to the stator is integrated
from the two gyros instead of read from the encoder:

    theta_g(t) = int ( u_r . w_r  -  u_s . w_s ) dt

with ``u_r``, ``u_s`` the nominal turntable axis in each sensor's axes. Its error
against the true turn grows with the rotor's along-axis bias (less the stator's), the
rotor's scale factor along the axis and the gyros' noise. That error is carried as a
state, the gyro filter's boundary error ``e`` (active: the encoder's quantisation at
a window edge, new in every window; passive: the track's accumulated angle error,
chained from window to window with a free increment). The rotor's along-axis reading
is thereby spent on the turn, as it must be: only what is left of it informs the
biases.

What the track cannot give is the absolute angle: nothing on a still vertical-axis
bench shows the angle's drift except the 9 deg/h horizontal Earth rate, and the drift
(the rotor's along-axis bias, up to 0.5 deg/s at turn-on) spins the track round many
times in a session. So the passive models use no ``cos``/``sin`` of the angle: what
the rotor sees across the axis of the base's rate and specific force (horizontal
Earth rate, a base tilt's share of gravity) is taken as a signal of unknown phase,
added to the rotor's measurement noise (``rows``), never demodulated. The plate's
rate, its square (centripetal) and its acceleration come from the track and carry
no angle. What passive modulation resolves then, and what not (docs/estimator-model.md):

* resolved: the rotor's gyro bias across the spin axis (the turning modulates it;
  CW/CCW separates it from the axis direction); the stator's bias along the axis
  (still base: Earth rate's vertical part is known);
* not resolved: the rotor's gyro bias along the axis (it only makes the angle
  drift); the stator's horizontal gyro bias stays tied to the horizontal Earth
  rate, whose heading nothing demodulates (the report's note says so); what the
  accelerometers could tell of the angle (gravity across a tilted or horizontal
  axis) is not used: the two filters share no state.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import BenchConfig, ImuConfig
from common.specs import DPH
from estimator.models import LEVEL_SIGMA, AccelModel, GyroModel, _window
from estimator.windows import SensorWindow, Window
from recordings.blocks import ImuSamples, TurntableSamples

#: one-sigma of the passive track's angle error at the first window edge (rad): where
#: the plate was against the stator is not known without the encoder
PASSIVE_START_SIGMA = 1.0
#: one-sigma of the track error's increment over one second (rad): far above any true
#: increment (a 0.5 deg/s bias difference gives 0.009 rad, a 1 % axis scale times a
#: turn of 0.6 rad/s 0.006 rad), so it lends the biases no information: the rotor's
#: along-axis reading decides the increment
PASSIVE_TURN_SIGMA = 1.0
#: the encoder's time offset has no meaning without an encoder: held at zero
NO_ENCODER_DELAY_SIGMA = 1e-9
#: a window in which the plate turned less than this (rad) gives the rotor's rows no
#: weight: what it sees across the axis then hardly changes from the last window, an
#: unknown offset as good as its bias (a plate at rest between pushes), not the
#: quickly decorrelating signal the noise model stands for
PASSIVE_MIN_TURN = 0.5
#: passive needs the plate's one-way runs to add up to this many whole turns: a plate
#: that only swings (a spring) never averages out what it sees across the axis
PASSIVE_MIN_WHOLE_TURNS = 3


class PassiveNotApplicableError(ValueError):
    """The session's motion does not allow a passive estimate (see whole_turns)."""


def whole_turns(turns: list[float]) -> int:
    """Whole turns the plate made one way before turning back, summed over its runs
    (``turns``: the windows' angle changes, rad). A swing of less than a turn counts
    nothing however often it repeats."""
    count, run = 0, 0.0
    for d in turns:
        if abs(d) < 1e-3:
            continue
        if run and (d > 0) != (run > 0):
            count += int(abs(run) // (2 * math.pi))
            run = 0.0
        run += d
    return count + int(abs(run) // (2 * math.pi))


def longest_run(turns: list[float]) -> float:
    """The largest angle (rad) the plate turned one way before turning back."""
    best, run = 0.0, 0.0
    for d in turns:
        if abs(d) < 1e-3:
            continue
        if run and (d > 0) != (run > 0):
            best, run = max(best, abs(run)), 0.0
        run += d
    return max(best, abs(run))


def check_whole_turns(turns: list[float]) -> None:
    """Refuse a passive estimate the plate's motion cannot carry, saying per state why."""
    n = whole_turns(turns)
    if n < PASSIVE_MIN_WHOLE_TURNS:
        swing = math.degrees(longest_run(turns))
        raise PassiveNotApplicableError(
            f"passive mode: the plate made {n} whole turns one way before turning back (it "
            f"needs {PASSIVE_MIN_WHOLE_TURNS}; its longest one-way run was {swing:.0f} deg): "
            "a plate that only swings, as on a spring, never averages out what the rotor "
            "sees across the axis (the horizontal Earth rate turned by the unknown angle), so "
            "the rotor's gyro bias across the axis cannot be told from it; along the axis it "
            "is spent on the turn, and the stator's across the axis stays at the heading "
            "prior; only the stator's along the axis (Earth rate's vertical part) would be "
            "resolved, as the active estimate resolves it too. The active estimate on the "
            "same file (the encoder reads with torque off) resolves them all; a passive "
            "model of a spring's plate (its angle centred on the rest position) is not built"
        )


_Z = np.array([0.0, 0.0, 1.0])


def axis_only() -> np.ndarray:
    """What of a base vector the rotor sees whatever its angle: the axis component."""
    return np.diag([0.0, 0.0, 1.0])


def refuse_passive(cfg: BenchConfig, single: bool) -> None:
    """Passive mode needs a one-axis bench with both sensors: say why not otherwise."""
    if cfg.tilt is not None:
        raise ValueError(
            "passive mode (no encoder) is built for one-axis benches; this one has [tilt]: "
            "its calibration demodulates gravity and Earth rate across the spin axis with "
            "the tilt's and the spin's angles, which the gyros give only up to a drift "
            "(passively that signal is noise, so the accelerometers and the tilt's geometry "
            "would stay at their priors); a passive two-axis model is not built yet"
        )
    if single or cfg.stator is None:
        raise ValueError(
            "passive mode needs the stator: the rotor's turn is its gyro's rate less the "
            "base's rate, which only the stator measures"
        )


class GyroAngleTrack:
    """The rotor's angle relative to the stator, integrated from the two gyros.

    Fed the IMU blocks (any order of sensors, each in time order), it returns plate
    "reads" (:class:`~recordings.blocks.TurntableSamples`, ``axis="spin"``) at the end
    of each rotor sample's interval, as far as the stator's samples reach. Each
    sensor's integral is the sum of its samples times the sample period (the same sum
    the windows' gyro integral is), so the window's angle change over a gyro span is
    that span's ``u_r . int w_r - u_s . int w_s``. No bias or scale correction: the
    estimator carries the track's error as a state.
    """

    def __init__(self, rotor: ImuConfig, stator: ImuConfig) -> None:
        self.names = (rotor.name, stator.name)
        self.u = {rotor.name: rotor.mount_matrix.T @ _Z, stator.name: stator.mount_matrix.T @ _Z}
        #: per sensor: (interval-end times in ns as float, cumulative integral), kept
        #: from the last emitted read on
        self._t: dict[str, np.ndarray] = {n: np.zeros(0) for n in self.names}
        self._cum: dict[str, np.ndarray] = {n: np.zeros(0) for n in self.names}
        self._total = {n: 0.0 for n in self.names}
        self._period: dict[str, float | None] = {n: None for n in self.names}
        self._emitted_until = -math.inf

    def push(self, block: object) -> list[TurntableSamples]:
        if not isinstance(block, ImuSamples) or block.name not in self.u or block.n == 0:
            return []
        name = block.name
        t = block.t_ns.astype(np.float64)
        if block.n > 1:
            period = float(np.median(np.diff(t)))
            self._period[name] = period
        else:
            period = self._period[name] or 1e6
        rate = block.gyro @ self.u[name]
        cum = self._total[name] + np.cumsum(rate) * period * 1e-9
        ends = t + 0.5 * period
        if self._t[name].size == 0:  # the integral starts at the first sample's start
            ends = np.concatenate([[t[0] - 0.5 * period], ends])
            cum = np.concatenate([[self._total[name]], cum])
        self._total[name] = float(cum[-1])
        self._t[name] = np.concatenate([self._t[name], ends])
        self._cum[name] = np.concatenate([self._cum[name], cum])
        return self._emit()

    def _emit(self) -> list[TurntableSamples]:
        rotor, stator = self.names
        tr, ts = self._t[rotor], self._t[stator]
        if tr.size == 0 or ts.size == 0:
            return []
        upto = ts[-1]
        sel = (tr > self._emitted_until) & (tr <= upto)
        if not sel.any():
            return []
        t = tr[sel]
        angle = self._cum[rotor][sel] - np.interp(t, ts, self._cum[stator])
        self._emitted_until = float(t[-1])
        # keep what the next reads still interpolate in
        keep_r = tr > self._emitted_until
        self._t[rotor], self._cum[rotor] = tr[keep_r], self._cum[rotor][keep_r]
        k = max(int(np.searchsorted(ts, self._emitted_until)) - 1, 0)
        self._t[stator], self._cum[stator] = ts[k:], self._cum[stator][k:]
        n = t.size
        z32 = np.zeros(n, np.float32)
        return [
            TurntableSamples(
                t_ns=np.round(t).astype(np.int64),
                latency_ns=np.zeros(n, np.int32),
                position=np.zeros(n, np.int32),
                angle=angle,
                velocity=z32,
                current=z32,
                voltage=z32,
                temperature=z32,
                hardware_error=np.zeros(n, np.uint8),
                axis="spin",
            )
        ]


def _perp(v: np.ndarray) -> np.ndarray:
    return v - (v @ _Z) * _Z


class PassiveAccelModel(AccelModel):
    """The accelerometer model without the plate's angle: the rotor sees the base's
    specific force along the axis (and the lever arm's terms, which need only the
    rate); across the axis it sees a vector of unknown phase, taken as noise."""

    ENCODER_ZERO = False  # no encoder: the plate's phase is not used at all

    lin_point: np.ndarray | None = None  # set by the filter: its linearisation point

    def predict_sensor(self, x: np.ndarray, r: str, w: SensorWindow) -> np.ndarray:
        if r == "s":
            return super().predict_sensor(x, r, w)
        L = self.L
        f = self.specific_force(x)
        E = x[L[f"E_{r}"]].reshape(3, 3)
        rx, ry = x[L["lever"]]
        lever = w.accel_mean_plate * np.array([-ry, rx, 0.0]) - w.rate2_mean * np.array(
            [rx, ry, 0.0]
        )
        v = self.M_r.T @ (axis_only() @ f + lever)
        return v + E @ v + self.bias_value(x, r)

    def across_axis_power(self, win: Window) -> float:
        """E|f across the axis|^2 (m/s^2)^2: what the rotor sees with unknown phase."""
        x = self.lin_point if self.lin_point is not None else self.prior()[0]
        if "f" in self.L:  # a moving base: what the stator measures, less its bias
            s = win.sensors.get(self.stator.name) if self.stator is not None else None
            if s is None:
                return float(np.sum(_perp(x[self.L["f"]]) ** 2)) + 2 * (self.gravity) ** 2
            v = self.M_s @ (s.accel_mean - self.bias_value(x, "s"))
            on = self.turn_on_sigmas(self.stator)
            return float(np.sum(_perp(v) ** 2)) + float(np.sum(on**2))
        return (
            float(np.sum(_perp(self.specific_force(x)) ** 2))
            + 2 * (self.gravity * LEVEL_SIGMA) ** 2
        )

    def rows(self, win: Window) -> list[tuple[str, SensorWindow, float]]:
        rows = super().rows(win)
        if not rows:
            return rows
        extra = 0.5 * self.across_axis_power(win)  # per sensor axis, over the unknown phase
        return [
            (r, w, var + extra if r == "r" else var)
            for r, w, var in rows
            if r != "r" or abs(w.dtheta) >= PASSIVE_MIN_TURN
        ]


class PassiveGyroModel(GyroModel):
    """The gyro model with the turn from the gyros: ``e`` is the track's angle error
    at the window edge (chained), no encoder delay, and the base rate across the axis
    seen by the rotor with unknown phase, as noise."""

    ENCODER_ZERO = False  # no encoder: the plate's phase is not used at all

    lin_point: np.ndarray | None = None

    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        x, P = super().prior()
        L = self.L
        P[L["e"], L["e"]] = PASSIVE_START_SIGMA**2
        P[L["dt_enc"], L["dt_enc"]] = NO_ENCODER_DELAY_SIGMA**2
        return x, P

    def predict_sensor(self, x: np.ndarray, r: str, w: SensorWindow, e_new: float) -> np.ndarray:
        if r == "s":
            return super().predict_sensor(x, r, w, e_new)
        L = self.L
        om = x[L["w"]]
        E = x[L[f"E_{r}"]].reshape(3, 3)
        dth = w.dtheta - e_new + x[L["e"]][0]
        v = self.M_r.T @ (axis_only() @ om * w.span_s + np.array([0.0, 0.0, dth]))
        return v + E @ v + self.bias_value(x, r) * w.span_s

    def regressors(self, r: str, w: SensorWindow) -> np.ndarray:
        if r == "s":
            return super().regressors(r, w)
        return np.array([1.0, w.span_s, w.dtheta])

    def unit_windows(self, r: str) -> list[SensorWindow]:
        if r == "s":
            return super().unit_windows(r)
        return [_window(span=0.0), _window(span=1.0), _window(span=0.0, dtheta=1.0)]

    def across_axis_power(self, win: Window) -> float:
        """E|base rate across the axis|^2 ((rad/s)^2)."""
        x = self.lin_point if self.lin_point is not None else self.prior()[0]
        if self.base == "still":  # Earth rate: its size across the axis is known
            return float(np.sum(_perp(self.prior()[0][self.L["w"]]) ** 2)) + (0.1 * DPH) ** 2
        s = win.sensors.get(self.stator.name) if self.stator is not None else None
        on = self._bias_figures(self.stator)[0] if self.stator is not None else 0.0
        if s is None or s.span_s <= 0:
            return math.radians(1.0) ** 2 * 2
        v = self.M_s @ (s.gyro_integral / s.span_s - self.bias_value(x, "s"))
        return float(np.sum(_perp(v) ** 2)) + 3 * on**2

    def rows(self, win: Window) -> list[tuple[str, SensorWindow, float]]:
        rows = super().rows(win)
        if not rows:
            return rows
        power = self.across_axis_power(win)
        return [
            (r, w, var + 0.5 * power * w.span_s**2 if r == "r" else var)
            for r, w, var in rows
            if r != "r" or abs(w.dtheta) >= PASSIVE_MIN_TURN
        ]

    def boundary_sigmas(self) -> tuple[float, ...]:
        """The track's error increment over a window (free: see PASSIVE_TURN_SIGMA)."""
        return (PASSIVE_TURN_SIGMA,)

    def boundaries_chained(self) -> tuple[bool, ...]:
        """The far edge's error is the near one's plus the increment (not a new draw)."""
        return (True,)


def passive_notes(est) -> list[str]:
    """What a passive estimate could not do, in numbers (``EstimateResult.notes``).

    ``est`` is a finished :class:`~estimator.filter.BiasEstimator` in passive mode.
    """
    out = []
    gyro = est.gyro
    P = est.kf["gyro"].P
    u_r = est.cfg.rotor.mount_matrix.T @ _Z
    G = gyro.bias_selector("rotor")
    drift = math.sqrt(float(u_r @ G @ P @ G.T @ u_r))
    span_s = est.windows * est.window_s
    lost = math.degrees(drift * span_s)
    angle = "any angle" if lost > 180 else f"{lost:.3g} deg"
    out.append(
        "passive (no encoder): the rotor's turn was integrated from the two gyros; it "
        f"drifts with the rotor's along-axis gyro bias, known to {drift / DPH:.3g} deg/h, "
        f"so over the {span_s:.0f} s the angle is uncertain by {angle}; nothing the "
        "rotor sees across the axis (the horizontal Earth rate, a tilt's share of "
        "gravity) was demodulated, only taken as noise"
    )
    across, tilt, leak = across_spin_axis(est)
    out.append(
        "passive (no encoder): across the spin axis as the estimate found it in the "
        f"rotor's axes ({tilt:.2f} deg from the nominal axis: the mount's and the "
        f"sensor's own misalignment) the rotor's gyro bias is known to {across / DPH:.3g} "
        "deg/h; the bench-frame rows x_T, y_T are the nominal axes, which carry "
        f"sin({tilt:.2f} deg) of the along-axis prior (up to {leak / DPH:.3g} deg/h): their "
        "sigmas are larger by that, not by a weaker estimate"
    )
    return out


def across_spin_axis(est) -> tuple[float, float, float]:
    """(the rotor's gyro-bias sigma across its weakest direction, rad/s; that direction's
    angle from the nominal axis, degrees; what the along-axis sigma leaks into a nominal
    axis across it, rad/s). Passively the weakest direction is the spin axis as the
    estimate found it (the bias along it only drifts the track)."""
    P = est.kf["gyro"].P
    G = est.gyro.bias_selector("rotor")
    w, V = np.linalg.eigh(G @ P @ G.T)
    u = est.cfg.rotor.mount_matrix.T @ _Z
    tilt = math.acos(min(1.0, abs(float(V[:, 2] @ u))))
    return (
        math.sqrt(max(w[1], 0.0)),
        math.degrees(tilt),
        math.sin(tilt) * math.sqrt(max(w[2], 0.0)),
    )


def passive_unobservable(est) -> list[str]:
    """The direction a passive estimate leaves at a prior that the loosened-prior test of
    ``estimator.report`` cannot see (it is pinned by the heading prior of the horizontal
    Earth rate, which that test counts as knowledge): the stator's gyro bias across the
    axis."""
    if "stator" not in est.roles() or est.base != "still":
        return []
    P = est.kf["gyro"].P
    Gs = est.gyro.bias_selector("stator")
    u_s = est.cfg.stator.mount_matrix.T @ _Z
    Q = np.eye(3) - np.outer(u_s, u_s)
    w, _ = np.linalg.eigh(Q @ (Gs @ P @ Gs.T) @ Q)
    return [
        "stator gyro bias across the turntable axis (sigma "
        f"{math.sqrt(max(w[-1], 0.0)) / DPH:.3g} deg/h, the heading prior of the horizontal "
        "Earth rate): passive (no encoder): without the plate's angle the horizontal Earth "
        "rate is not found by gyrocompassing (the active estimate's encoder gives the angle)"
    ]
