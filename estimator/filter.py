"""The bias estimator: windows in, estimates with honest uncertainty out.

One :class:`BiasEstimator` holds the two filters (accelerometers, gyros) and a
:class:`~estimator.windows.WindowBuilder`. It is a subscriber: the scheduler calls
it with every block live, and replay calls it with the same blocks from the file,
so both give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common.config import HORIZONTAL_AXES, BenchConfig
from estimator.kalman import ExtendedKalmanFilter, numerical_jacobian
from estimator.models import AccelModel, GyroModel
from estimator.moving_base import BaseMotionTrack
from estimator.noise_profile import NoiseProfile
from estimator.passive import (
    GyroAngleTrack,
    PassiveAccelModel,
    PassiveGyroModel,
    check_whole_turns,
    refuse_passive,
)
from estimator.two_axis import TwoAxisAccelModel, TwoAxisGyroModel
from estimator.windows import Window, WindowBuilder
from recordings.blocks import TurntableSamples

DEFAULT_WINDOW_S = 1.0
#: time between two sessions of a multi-session estimate when nothing says (s)
DEFAULT_GAP_S = 300.0
#: per filter, the state blocks that belong to one session's bench set-up (its base
#: attitude and motion, the encoder boundary): a new session starts them afresh;
#: everything else (biases, sensor geometry, lever arm) belongs to the sensors
SESSION_BLOCKS = {"accel": ("tilt", "g", "f", "zero"), "gyro": ("w", "e")}
#: the final passes (a horizontal axis, whose encoder zero is a state): pass 2 and on
#: go again, each linearised at the last one's estimate, until the zero moves less than
#: this between passes, or there have been MAX_PASSES
ZERO_TOLERANCE = math.radians(0.05)
MAX_PASSES = 4
#: a pass-1 zero this far from the windows' own coarse estimate was linearised too far
#: from the truth to be a point: pass 2 starts from the coarse zero and the prior instead
ZERO_RESTART = math.radians(1.0)


@dataclass
class Snapshot:
    """Filter state at the end of one window (what /estimate records)."""

    t_ns: int
    x: np.ndarray
    sigma: np.ndarray


@dataclass
class FilterTrack:
    t_ns: list[int] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    sigma: list[np.ndarray] = field(default_factory=list)


def models_for(
    cfg: BenchConfig,
    base: str,
    single: bool,
    passive: bool = False,
    noise: NoiseProfile | None = None,
) -> tuple[AccelModel, GyroModel]:
    """The accelerometer and gyro models of a bench: one axis, or two with [tilt];
    ``passive``: without the encoder (``estimator.passive``); ``noise``: a chip's
    noise profile (else the datasheet figures)."""
    if passive:
        refuse_passive(cfg, single)
        return (
            PassiveAccelModel(cfg, base, single, noise),
            PassiveGyroModel(cfg, base, single, noise),
        )
    if cfg.tilt is not None:
        return (
            TwoAxisAccelModel(cfg, base, single, noise),
            TwoAxisGyroModel(cfg, base, single, noise),
        )
    return AccelModel(cfg, base, single, noise), GyroModel(cfg, base, single, noise)


def window_builder(cfg: BenchConfig, window_s: float, sensors: set[str]) -> WindowBuilder:
    level = cfg.tilt.level if cfg.tilt is not None else None
    return WindowBuilder(window_s, {cfg.rotor.name}, sensors, tilt_level=level)


def base_model_for(cfg: BenchConfig) -> str:
    """The estimator's base model a bench file implies: a tilting base is not still."""
    return "moving" if cfg.base.motion in ("tilting", "cart") else "still"


class BiasEstimator:
    """Two EKFs over windows; subscribe it to a session or feed it a recording."""

    def __init__(
        self,
        cfg: BenchConfig,
        model: str = "two-sensor",
        base: str = "still",
        window_s: float = DEFAULT_WINDOW_S,
        on_estimate: Callable[[str, int, list[str], np.ndarray, np.ndarray], None] | None = None,
        linearize_at: dict[str, np.ndarray] | None = None,
        passive: bool = False,
        noise: NoiseProfile | None = None,
        on_base_motion: Callable[[str, int, int, np.ndarray, np.ndarray], None] | None = None,
    ) -> None:
        """``passive``: use no encoder; the rotor's turn is integrated from the two gyros
        (``estimator.passive``), so any recording can be estimated both ways.
        ``noise``: a chip's noise profile (``estimator.noise_profile``, `--noise`): the
        white noise, flicker and random walk of each sensor, per axis; without one,
        the datasheet's figures.
        ``on_base_motion(kind, t0_ns, t1_ns, value, sigma)``: on a moving base, each
        window's bias-corrected base motion (``specific_force`` or ``rate``, in B), live
        (``estimator.moving_base``)."""
        if model not in ("two-sensor", "single-sensor"):
            raise ValueError(f"model {model!r}: allowed: two-sensor, single-sensor")
        if base not in ("still", "moving"):
            raise ValueError(f"base {base!r}: allowed: still, moving")
        single = model == "single-sensor" or cfg.stator is None
        self.cfg = cfg
        self._first_cfg = cfg
        self.model_name = "single-sensor" if single else "two-sensor"
        self.base = base
        self.passive = passive
        self.window_s = window_s
        self.noise = noise
        self.accel, self.gyro = models_for(cfg, base, single, passive, noise)
        xa, Pa = self.accel.prior()
        xg, Pg = self.gyro.prior()
        self.prior = {"accel": (xa.copy(), Pa.copy()), "gyro": (xg.copy(), Pg.copy())}
        self.kf = {"accel": ExtendedKalmanFilter(xa, Pa), "gyro": ExtendedKalmanFilter(xg, Pg)}
        names = {imu.name for _, imu in self.accel.sensors()}
        self.builder = window_builder(cfg, window_s, names)
        self.track = GyroAngleTrack(cfg.rotor, cfg.stator) if passive else None
        self.on_estimate = on_estimate
        self.on_base_motion = on_base_motion
        #: a moving base's corrected motion per window (the final pass's after finish)
        self.base_motion = BaseMotionTrack()
        self.windows = 0
        self.last_t_ns: int | None = None
        self.rates_seen: list[float] = []  # mean plate rate per window (profile content)
        self.nis: dict[str, list[float]] = {"accel": [], "gyro": []}
        self._temps: dict[str, float] = {}
        #: linearisation point of each filter (pass 1: the prior mean). A given point
        #: (``linearize_at``, e.g. the simulator's truth for a Cramer-Rao bound) is
        #: used for a single pass.
        self._lin = {k: self.prior[k][0].copy() for k in self.prior}
        self._fixed_lin = linearize_at is not None
        if linearize_at is not None:
            self._lin.update(
                {k: np.asarray(v, dtype=float).copy() for k, v in linearize_at.items()}
            )
        if linearize_at is not None and "zero" in self.accel.L:
            self.gyro.zero_rad = float(self._lin["accel"][self.accel.L["zero"]][0])
        self._history: list[Window | tuple[BenchConfig, float]] = []
        self.sessions = 1
        #: nominal gravity direction in B of each session (pass 1 and 2 alike)
        self.gravity_dirs: list[np.ndarray] = [self.accel.f0_dir]
        self._session_lin: list[dict[str, np.ndarray]] = []  # pass 1, end of each session
        self._bases: dict[tuple[str, str, int], tuple[np.ndarray, np.ndarray]] = {}
        self.passes = 1
        #: a horizontal axis: the last session's coarse zero (``coarse_zero``), rad
        self.coarse_zero: float | None = None
        self.finished = False

    # -- the subscriber ------------------------------------------------------------------
    def __call__(self, block: object) -> None:
        if self.finished:
            raise RuntimeError("the estimator has finished; start a new one")
        if self.track is not None:  # passive: the encoder is not used; the gyros say
            if isinstance(block, TurntableSamples):
                return
            for w in self.builder.push(block):
                self._step(w)
            for reads in self.track.push(block):
                for w in self.builder.push(reads):
                    self._step(w)
            return
        for w in self.builder.push(block):
            self._step(w)

    def finish(self, relinearize: bool = True) -> None:
        """Take in the last windows; then, by default, the final pass.

        Pass 1 (live) is a Kalman filter linearised at the prior mean. The final
        numbers come from pass 2: the same windows again from the prior, linearised
        at pass 1's estimate of the static states (one Gauss-Newton step), so the
        covariance is that of the model near the truth, not near the nominal.
        """
        if self.finished:
            return
        for w in self.builder.finish():
            self._step(w)
        if self.passive:  # raises PassiveNotApplicableError when the plate only swung
            check_whole_turns([r * self.window_s for r in self.rates_seen])
        self._session_lin.append({k: self.kf[k].x.copy() for k in self.kf})
        if relinearize and self._history and not self._fixed_lin:
            final = {k: self.kf[k].x.copy() for k in self.kf}
            history, self._history = self._history, []
            points = [self._relinearization_point(final, e) for e in self._session_lin]
            points = self._with_coarse_zero(history, points)
            while True:
                final, ends = self._run_pass(history, points)
                self.passes += 1
                if "zero" not in self.accel.L or self.passes >= MAX_PASSES:
                    break
                new = [self._relinearization_point(final, e) for e in ends]
                sl = self.accel.L["zero"]
                moved = max(
                    abs(float(n["accel"][sl][0] - p["accel"][sl][0]))
                    for n, p in zip(new, points, strict=True)
                )
                if moved < ZERO_TOLERANCE:
                    break
                points = new
        self.finished = True

    def _run_pass(
        self, history: list, points: list[dict[str, np.ndarray]]
    ) -> tuple[dict[str, np.ndarray], list[dict[str, np.ndarray]]]:
        """One more pass over the windows from the prior, each session linearised at its
        point; (the states at the end, at each session's end)."""
        self._use_session(self._first_cfg)
        self._history = []  # this pass's windows (what the last pass saw, at the end)
        self.kf = {k: ExtendedKalmanFilter(*(a.copy() for a in self.prior[k])) for k in self.prior}
        self.nis = {"accel": [], "gyro": []}
        self.windows = 0
        self.rates_seen = []
        self.base_motion = BaseMotionTrack()
        session = 0
        self._use_point(points[0])
        ends = []
        for item in history:
            if isinstance(item, Window):
                self._step(item, live=False)
            else:
                ends.append({k: self.kf[k].x.copy() for k in self.kf})
                session += 1
                self._switch_session(*item)
                self._use_point(points[session])
        ends.append({k: self.kf[k].x.copy() for k in self.kf})
        return {k: self.kf[k].x.copy() for k in self.kf}, ends

    def _use_point(self, point: dict[str, np.ndarray]) -> None:
        """Linearise at ``point``; the gyros take its encoder zero (the accelerometers'
        state: gravity shows the zero, Earth rate hardly does)."""
        self._lin = point
        self._bases = {}
        if "zero" in self.accel.L:
            self.gyro.zero_rad = float(point["accel"][self.accel.L["zero"]][0])

    def _with_coarse_zero(
        self, history: list, points: list[dict[str, np.ndarray]]
    ) -> list[dict[str, np.ndarray]]:
        """Where pass 1's zero is far from the windows' own coarse estimate (a bench
        file's zero that is wrong or missing: pass 1 was linearised far from the truth),
        start the accelerometers' point afresh: each session's prior, its zero the
        coarse one."""
        if "zero" not in self.accel.L:
            return points
        sl = self.accel.L["zero"]
        cfgs = [self._first_cfg] + [i[0] for i in history if not isinstance(i, Window)]
        runs: list[list[Window]] = [[]]
        for item in history:
            if isinstance(item, Window):
                runs[-1].append(item)
            else:
                runs.append([])
        coarse = [coarse_zero(self.accel, run) for run in runs]
        self.coarse_zero = coarse[-1]
        far = False
        for p, c in zip(points, coarse, strict=True):
            if c is not None:
                lin = float(p["accel"][sl][0])
                d = math.remainder(c - lin, 2 * math.pi)
                far = far or abs(d) > ZERO_RESTART
        if not far:
            return points
        single = self.model_name == "single-sensor"
        out = []
        for p, c, cfg in zip(points, coarse, cfgs, strict=True):
            x0 = models_for(cfg, self.base, single, self.passive, self.noise)[0].prior()[0]
            lin = float(p["accel"][sl][0])
            if c is not None:
                x0[sl] = lin + math.remainder(c - lin, 2 * math.pi)
            else:
                x0[sl] = lin
            out.append({"accel": x0, "gyro": p["gyro"]})
        return out

    # -- several sessions of the same sensors ------------------------------------------------
    def next_session(self, cfg: BenchConfig, gap_s: float = DEFAULT_GAP_S) -> None:
        """Go on with another session of the same sensors, set up differently.

        The bench may be turned over, tilted or re-levelled between sessions (its
        ``[base]`` differs); the sensors, their mounts on the base and plate, and
        their biases carry over, the biases drifting for ``gap_s`` in between. Two
        sessions with gravity along and against the axis (``axis = "up"`` then
        ``"down"``) separate an accelerometer's bias from its own scale and
        cross-axis errors, which one vertical-axis session cannot.
        """
        if self.finished:
            raise RuntimeError("the estimator has finished; start a new one")
        self._check_same_sensors(cfg)  # before anything changes
        for w in self.builder.finish():
            self._step(w)
        self._session_lin.append({k: self.kf[k].x.copy() for k in self.kf})
        self._history.append((cfg, gap_s))
        self.sessions += 1
        self._switch_session(cfg, gap_s)
        self.gravity_dirs.append(self.accel.f0_dir)
        for k in self._lin if not self._fixed_lin else []:
            # pass 1 linearises each session at its own prior (a fixed point stays)
            x0 = self._models[k].prior()[0]
            for name in SESSION_BLOCKS[k]:
                if name in self._models[k].L:
                    self._lin[k][self._models[k].L[name]] = x0[self._models[k].L[name]]
        self._bases = {}

    @property
    def _models(self):
        return {"accel": self.accel, "gyro": self.gyro}

    def _check_same_sensors(self, cfg: BenchConfig) -> None:
        def sensors(c: BenchConfig) -> list[tuple]:
            # what makes them the same sensors on the same mounts: everything of the
            # [[imu]] tables, and in simulation the seed that drew the chips
            return sorted(
                (i.name, i.role, i.chip, i.bus, i.address, i.mount, i.lever_arm_m) for i in c.imus
            )

        if (self.cfg.tilt is None) != (cfg.tilt is None):
            raise ValueError(
                f"{cfg.source}: {'a two-axis' if cfg.tilt else 'a one-axis'} bench after "
                f"{'a two-axis' if self.cfg.tilt else 'a one-axis'} one: a multi-session "
                "estimate needs the same bench kind in every session"
            )
        new_zero = self.accel.ENCODER_ZERO and cfg.base.axis in HORIZONTAL_AXES
        if cfg.tilt is None and new_zero != self.accel.has_zero:
            kinds = ("vertical", "horizontal")
            raise ValueError(
                f"{cfg.source}: a {kinds[new_zero]} axis after a {kinds[self.accel.has_zero]} "
                "one: a multi-session estimate mixing the two (a horizontal axis's encoder "
                "zero is a state) is not built yet"
            )
        if sensors(self.cfg) != sensors(cfg):
            raise ValueError(
                f"{cfg.source}: its [[imu]] tables differ from {self.cfg.source}'s: a "
                "multi-session estimate needs the same sensors on the same mounts"
            )
        if (
            cfg.turntable.simulated
            and self.cfg.turntable.simulated
            and cfg.simulation.seed != self.cfg.simulation.seed
        ):
            raise ValueError(
                f"{cfg.source}: simulated with seed {cfg.simulation.seed}, "
                f"{self.cfg.source} with seed {self.cfg.simulation.seed}: those are "
                "different simulated sensors"
            )

    def _use_session(self, cfg: BenchConfig) -> None:
        single = self.model_name == "single-sensor"
        accel, gyro = models_for(cfg, self.base, single, self.passive, self.noise)
        self.cfg, self.accel, self.gyro = cfg, accel, gyro
        self.builder = window_builder(cfg, self.window_s, {imu.name for _, imu in accel.sensors()})
        self.track = GyroAngleTrack(cfg.rotor, cfg.stator) if self.passive else None

    def _switch_session(self, cfg: BenchConfig, gap_s: float) -> None:
        for k, kf in self.kf.items():  # the biases drift while the bench is re-set
            kf.predict(self._models[k].process_noise(gap_s), self._models[k].transition(gap_s))
        self._use_session(cfg)
        for k, kf in self.kf.items():
            x0, P0 = self._models[k].prior()
            for name in SESSION_BLOCKS[k]:
                if name not in self._models[k].L:
                    continue
                sl = self._models[k].L[name]
                kf.x[sl] = x0[sl]
                kf.P[sl, :] = 0.0
                kf.P[:, sl] = 0.0
                kf.P[sl, sl] = P0[sl, sl]

    def _relinearization_point(
        self, final: dict[str, np.ndarray], at_session_end: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """Pass 2's point: the sensors' states at the very end, a session's own base."""
        out = {}
        for k in final:
            x = final[k].copy()
            for name in SESSION_BLOCKS[k]:
                if name in self._models[k].L:
                    sl = self._models[k].L[name]
                    x[sl] = at_session_end[k][sl]
            out[k] = x
        return out

    # -- one window ------------------------------------------------------------------------
    def _step(self, win: Window, live: bool = True) -> None:
        self._history.append(win)
        dt = (win.t1_ns - win.t0_ns) * 1e-9
        rotor = self.cfg.rotor.name
        rw = win.sensors.get(rotor)
        if rw is not None:
            self.rates_seen.append(rw.dtheta / rw.span_s if rw.span_s else 0.0)
        for name, w in win.sensors.items():
            self._temps[name] = w.temperature
        if self.passive:  # its noise of what the rotor sees with unknown phase uses it
            self.accel.lin_point, self.gyro.lin_point = self._lin["accel"], self._lin["gyro"]
        # accelerometers
        kf = self.kf["accel"]
        kf.predict(self.accel.process_noise(dt), self.accel.transition(dt))
        for name in self.accel.renewed(win):
            self._restart_state(kf, "accel", name)
        rows = self.accel.rows(win)
        if rows:
            z, zhat_lin, H, R, x_lin = self._linearized("accel", rows, kf.x.size, win)
            zhat = zhat_lin + H @ (kf.x - x_lin)
            self.nis["accel"].append(kf.update(z, zhat, H, R))
        # gyros: the encoder error at the window's far boundary joins the state
        kf = self.kf["gyro"]
        kf.predict(self.gyro.process_noise(dt), self.gyro.transition(dt))
        rows = self.gyro.rows(win)
        if rows:
            if rw is None or not win.contiguous.get(rotor, False):
                # a gap: the boundary error of the previous window is not this one's
                self._restart_state(kf, "gyro", "e")
            self._update_with_new_boundary(kf, rows, self.gyro.boundaries_renewed(win), win)
        self.windows += 1
        self.last_t_ns = win.t1_ns
        if self.base == "moving" and "f" in self.accel.L and "w" in self.gyro.L:
            ka, kg = self.kf["accel"], self.kf["gyro"]
            fa, fg = self.accel.L["f"], self.gyro.L["w"]
            self.base_motion.add(win.t0_ns, win.t1_ns, (ka.x, ka.P, fa), (kg.x, kg.P, fg))
            if self.on_base_motion and live:
                for name, v, sg in (
                    ("specific_force", self.base_motion.f[-1], self.base_motion.f_sigma[-1]),
                    ("rate", self.base_motion.w[-1], self.base_motion.w_sigma[-1]),
                ):
                    self.on_base_motion(name, win.t0_ns, win.t1_ns, v, sg)
        if self.on_estimate and live:
            for kind in ("accel", "gyro"):
                f = self.kf[kind]
                self.on_estimate(
                    kind, win.t1_ns, self.state_names(kind), f.x.copy(), np.sqrt(np.diag(f.P))
                )

    def _restart_state(self, kf: ExtendedKalmanFilter, kind: str, name: str) -> None:
        """A state starts afresh: its prior value and sigma, correlated with nothing."""
        sl = self._models[kind].L[name]
        x0, P0 = self.prior[kind]
        kf.x[sl] = x0[sl]
        kf.P[sl, :] = 0.0
        kf.P[:, sl] = 0.0
        kf.P[sl, sl] = P0[sl, sl]

    def _basis(
        self, kind: str, r: str, n: int, step: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Value and Jacobian terms of one sensor's model at the linearisation point.

        The model is linear in its per-window regressors (``regressors``), so at a
        fixed point its value and Jacobian are ``rho @ A`` and ``rho . J``: computed
        once from a few synthetic windows, not per window. ``step``: the same at the
        point moved by one unit along the ``step``-th state (a moving base's motion,
        which each window re-points: ``_linearized``).
        """
        key = (kind, r, n, step)
        if key in self._bases:
            return self._bases[key]
        model = self.accel if kind == "accel" else self.gyro
        x_lin = self._lin[kind].copy()
        if step is not None:
            x_lin[step] += 1.0
        sd = np.sqrt(np.diag(self.prior[kind][1]))
        # a state with no prior spread (a noise profile's flicker of 0 on some axis)
        # still needs a difference step; the model is linear in the bias states
        sd = np.where(sd > 0, sd, 1e-3)
        if kind == "gyro":  # augmented with the far boundaries' encoder errors
            names, sigmas = model.BOUNDARIES, model.boundary_sigmas()
            nb = len(names)
            x_lin = np.concatenate([x_lin, np.zeros(nb)])
            for name in names:  # the boundary errors: linearise them at zero
                x_lin[model.L[name]] = 0.0
            sd = np.concatenate([sd, sigmas])

            def p(x, w):
                return model.predict_sensor(x[:-nb], r, w, *x[-nb:])
        else:

            def p(x, w):
                return model.predict_sensor(x, r, w)

        windows = model.unit_windows(r)
        rho = np.array([model.regressors(r, w) for w in windows])
        vals = np.array([p(x_lin, w) for w in windows])
        jacs = np.array(
            [numerical_jacobian(lambda x, w=w: p(x, w), x_lin, 1e-3 * sd) for w in windows]
        )
        inv = np.linalg.inv(rho)
        A = inv @ vals
        J = np.einsum("ij,jkl->ikl", inv, jacs)
        self._bases[key] = (A, J)
        return A, J

    def _linearized(self, kind: str, rows, n: int, win: Window | None = None):
        """(z, h at the linearisation point, H, R, that point) stacked over the window's
        sensors. On a moving base the point's base motion is the window's own
        (``window_motion``); the model is bilinear in it and the geometry, so the terms
        there are the fixed point's plus the unit steps' differences times the shift
        (exact for a bilinear model)."""
        model = self.accel if kind == "accel" else self.gyro
        x_lin = self._lin[kind]
        shift = None
        block = model.moving_block() if win is not None else None
        if block is not None:
            motion = model.window_motion(win, x_lin)
            if motion is not None:
                sl = model.L[block]
                shift = [
                    (i, d)
                    for i, d in zip(range(sl.start, sl.stop), motion - x_lin[sl], strict=True)
                ]
                x_lin = x_lin.copy()
                x_lin[sl] = motion
        zs, hs, Hs, vs = [], [], [], []
        for r, w, var in rows:
            A, J = self._basis(kind, r, n)
            if shift:
                A, J = A.copy(), J.copy()
                for i, d in shift:
                    Ai, Ji = self._basis(kind, r, n, step=i)
                    A += d * (Ai - self._basis(kind, r, n)[0])
                    J += d * (Ji - self._basis(kind, r, n)[1])
            rho = model.regressors(r, w)
            zs.append(model.observation(w))
            hs.append(rho @ A)
            Hs.append(np.tensordot(rho, J, axes=1))
            vs.append(var)
        # one variance for all three axes, or one per axis (a noise profile)
        var = np.concatenate([np.broadcast_to(np.asarray(v, float), 3) for v in vs])
        return (np.concatenate(zs), np.concatenate(hs), np.vstack(Hs), np.diag(var), x_lin)

    def _update_with_new_boundary(
        self, kf: ExtendedKalmanFilter, rows, renewed: tuple[bool, ...], win: Window
    ) -> None:
        n = kf.x.size
        names, sigmas = self.gyro.BOUNDARIES, self.gyro.boundary_sigmas()
        nb = len(names)
        idx = [self.gyro.L[name].start for name in names]
        # augment: x' = [x, new values at the far boundary]
        xa = np.concatenate([kf.x, np.zeros(nb)])
        Pa = np.zeros((n + nb, n + nb))
        Pa[:n, :n] = kf.P
        Pa[n:, n:] = np.diag(np.square(sigmas))
        for k, chained in enumerate(self.gyro.boundaries_chained()):
            if chained:  # the far value is the near one plus an increment of sigma
                i = idx[k]
                xa[n + k] = kf.x[i]
                Pa[n + k, :n] = Pa[:n, n + k] = kf.P[i]
                Pa[n + k, n + k] = kf.P[i, i] + sigmas[k] ** 2
        aug = ExtendedKalmanFilter(xa, Pa)
        z, zhat_lin, H, R, x_lin = self._linearized("gyro", rows, n + nb, win)
        x_lin = np.concatenate([x_lin, np.zeros(nb)])
        x_lin[idx] = 0.0
        zhat = zhat_lin + H @ (aug.x - x_lin)
        self.nis["gyro"].append(aug.update(z, zhat, H, R))
        # a renewed far boundary becomes the near one of the next window (the old one is
        # forgotten); one that was not renewed is the old one still: drop the new copy,
        # which no measurement touched
        order = list(range(n))
        for k, i in enumerate(idx):
            if renewed[k]:
                order[i] = n + k
        kf.x = aug.x[order]
        kf.P = aug.P[np.ix_(order, order)]

    # -- results ---------------------------------------------------------------------------
    def state_names(self, kind: str) -> list[str]:
        m = self.accel if kind == "accel" else self.gyro
        return m.L.names()

    def bias_selector(self, role: str, kind: str) -> np.ndarray:
        """G: the sensor's current bias is G @ x of the ``kind`` filter."""
        if role not in self.roles():
            raise KeyError(f"no {role} in the {self.model_name} model")
        return self._models[kind].bias_selector(role)

    def bias(self, role: str, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """(bias, covariance) of one sensor ('rotor'/'stator'), SI, sensor axes."""
        G = self.bias_selector(role, kind)
        kf = self.kf[kind]
        return G @ kf.x, G @ kf.P @ G.T

    def roles(self) -> list[str]:
        return ["rotor"] + (["stator"] if self.model_name == "two-sensor" else [])

    def temperature(self, role: str) -> float | None:
        imu = self.cfg.imu(role)
        return self._temps.get(imu.name)

    @property
    def reversed_direction(self) -> bool:
        r = np.asarray(self.rates_seen)
        return bool((r > 0.01).any() and (r < -0.01).any())


#: how well ``coarse_zero`` finds the zero (1-sigma, rad): the rotor's own mount about
#: the axis (0.7 deg of prior) and what the fit leaves out (lever arm, geometry)
COARSE_ZERO_SIGMA = math.radians(1.0)


def coarse_zero(model: AccelModel, windows: list[Window]) -> float | None:
    """The encoder zero (rad) from the rotor's accelerometer alone, to about a degree:
    in the plate's plane it reads gravity turned back by the plate's angle, the
    encoder's plus the zero's, plus a constant (its bias), so a complex least-squares
    fit of ``u = a m + b`` over the windows (``u``: its reading across the axis,
    ``m = mean exp(-i theta)``) gives ``a = exp(-i zero) F`` (``F``: gravity across
    the axis in B). None when the plate did not turn enough to tell."""
    if not model.has_zero:
        return None
    name = model.rotor.name
    us, ms = [], []
    for win in windows:
        w = win.sensors.get(name)
        if w is None or w.n == 0:
            continue
        u = model.M_r @ w.accel_mean
        us.append(complex(u[0], u[1]))
        ms.append(complex(w.cos_mean, -w.sin_mean))
    if len(us) < 10:
        return None
    m, u = np.array(ms), np.array(us)
    if float(np.mean(np.abs(m - m.mean()) ** 2)) < 0.2:
        return None  # not turned through enough angle
    A = np.column_stack([m, np.ones_like(m)])
    (a, _b), *_ = np.linalg.lstsq(A, u, rcond=None)
    f = model.gravity * model.f0_dir
    F = complex(f[0], f[1])
    if abs(F) < 0.3 * model.gravity or not 0.5 < abs(a) / abs(F) < 1.5:
        return None
    return float(np.angle(F / a))
