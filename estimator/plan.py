"""The observability plan: what a profile can calibrate on a bench, before anything moves.

The profile's commands are played on the plate model (``common.plate``, the same
profile generator the dry run and the simulator use); the encoders' angles and the
IMUs' sample times follow from it. The estimator's covariance does not depend on
the measured values once its linearisation point is fixed, so running the real
filter on those windows, linearised at the prior mean, gives the sigma each state
would reach: the Cramer-Rao bound of the full model for this profile, this bench and
the chips' datasheet noise. ``bench run --dry-run`` prints it, and the built-in
two-axis scheme was chosen by it (``perf/estimator.py`` compares candidates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import BenchConfig
from common.plate import PlatePlant
from common.profiles import Profile
from common.specs import DPH, G0
from estimator.filter import BiasEstimator
from recordings.blocks import ImuSamples, TurntableSamples

UG = 1e-6 * G0
#: encoder read rate assumed by the plan (the session's turntable_hz)
PLAN_ENCODER_HZ = 100.0
#: the plan covers at most this much of a session (its cost grows with the samples; a
#: bias's sigma has long settled by then, tracking the chip's own wander)
PLAN_MAX_S = 3600.0


@dataclass
class Plan:
    """Per filter: state names, prior and planned sigmas; per sensor the bias sigmas."""

    names: dict[str, list[str]]
    prior_sigma: dict[str, np.ndarray]
    sigma: dict[str, np.ndarray]
    bias_sigma: dict[str, dict[str, np.ndarray]]  # role -> kind -> (3,) SI
    duration_s: float  # what the plan covers
    estimator: BiasEstimator
    session_s: float = 0.0  # the session's length (longer when the plan covers its start)

    def state_sigma(self, kind: str, name: str) -> np.ndarray:
        L = self.estimator._models[kind].L
        return self.sigma[kind][L[name]]

    def table(self) -> str:
        """The plan as a technician reads it: per sensor and axis, prior -> planned."""
        span = f"{self.duration_s:g} s"
        if self.session_s > self.duration_s:
            span = f"the first {self.duration_s:g} s of {self.session_s:g} s"
        lines = [f"observability plan ({span}, datasheet noise, nominal bench):"]
        est = self.estimator
        for role in est.roles():
            for kind, unit, scale in (("accel", "ug", UG), ("gyro", "deg/h", DPH)):
                G = est.bias_selector(role, kind)
                P0 = est.prior[kind][1]
                s0 = np.sqrt(np.diag(G @ P0 @ G.T)) / scale
                s1 = self.bias_sigma[role][kind] / scale
                cells = "  ".join(
                    f"{ax} {a:8.3g} -> {b:<8.3g}" for ax, a, b in zip("xyz", s0, s1, strict=True)
                )
                lines.append(f"  {role:6s} {kind:5s} bias ({unit:5s}): {cells}")
        for kind in ("accel", "gyro"):
            model = est._models[kind]
            for name, blk in model.L.blocks.items():
                if not name.startswith("E_"):
                    continue
                role = "rotor" if name == "E_r" else "stator"
                s0 = self.prior_sigma[kind][blk.sl]
                s1 = self.sigma[kind][blk.sl]
                ratio = s1 / np.where(s0 > 0, s0, 1.0)
                diag = [s1[0], s1[4], s1[8]]
                left = int((ratio > 0.5).sum())
                lines.append(
                    f"  {role:6s} {kind:5s} scale factors (ppm): "
                    + "  ".join(f"{d * 1e6:7.0f}" for d in diag)
                    + (
                        f"   {left} of 9 terms of (I + E) not resolved (kept above half "
                        "their prior: never excited)"
                        if left
                        else f"   all 9 terms of (I + E) resolved (worst {ratio.max():.2f} "
                        "of its prior)"
                    )
                )
        geo = []
        for kind, name, unit, scale in (
            ("accel", "beta", "deg", math.pi / 180),
            ("accel", "backlash", "deg", math.pi / 180),
            ("accel", "lever", "mm", 1e-3),
            ("accel", "lever_z", "mm", 1e-3),
            ("gyro", "dt_enc", "ms", 1e-3),
        ):
            L = est._models[kind].L
            if name in L:
                s0 = self.prior_sigma[kind][L[name]] / scale
                s1 = self.sigma[kind][L[name]] / scale
                geo.append(
                    f"{name} "
                    + ",".join(f"{a:.2g}->{b:.2g}" for a, b in zip(s0, s1, strict=True))
                    + f" {unit}"
                )
        if geo:
            lines.append("  bench geometry (prior -> planned sigma): " + "; ".join(geo))
        return "\n".join(lines)


def nominal_blocks(
    cfg: BenchConfig, profile: Profile, duration_s: float, block_s: float = 1.0
) -> list[object]:
    """IMU and encoder blocks of the profile's nominal motion (sample values are zero:
    the plan needs only the times and the angles)."""
    spin = PlatePlant(ripple_fraction=0.0)
    tilt = PlatePlant(angle0=cfg.tilt.level, ripple_fraction=0.0) if cfg.tilt else None
    for c in profile.commands(duration_s, cfg.turntable.max_accel, cfg.tilt):
        plant = spin
        if getattr(c, "axis", "spin") == "tilt":
            if tilt is None:
                raise ValueError(f"{profile.source}: the profile tilts; the bench has no [tilt]")
            plant = tilt
        if c.kind == "velocity":
            plant.command_velocity(c.t_s, c.rate, c.accel)
        else:
            plant.command_position(c.t_s, c.angle, c.rate, c.accel)
    out: list[object] = []
    n_blocks = int(math.ceil(duration_s / block_s))
    for k in range(n_blocks):
        t0, t1 = k * block_s, min((k + 1) * block_s, duration_s)
        te = np.arange(math.ceil(t0 * PLAN_ENCODER_HZ), math.floor(t1 * PLAN_ENCODER_HZ) + 1)
        te = te / PLAN_ENCODER_HZ
        te = te[(te >= t0) & (te < t1)] if k < n_blocks - 1 else te[te >= t0]
        for axis, plant in (("spin", spin), ("tilt", tilt)):
            if plant is None or te.size == 0:
                continue
            n = te.size
            z = np.zeros(n, np.float32)
            out.append(
                TurntableSamples(
                    t_ns=np.round(te * 1e9).astype(np.int64),
                    latency_ns=np.zeros(n, np.int32),
                    position=np.zeros(n, np.int32),
                    angle=plant.state(te).angle,
                    velocity=z,
                    current=z,
                    voltage=z,
                    temperature=z,
                    hardware_error=np.zeros(n, np.uint8),
                    axis=axis,
                )
            )
        for imu in cfg.imus:
            period = 1.0 / imu.odr_hz
            ks = np.arange(math.ceil(t0 / period), math.ceil(t1 / period))
            if ks.size == 0:
                continue
            n = ks.size
            out.append(
                ImuSamples(
                    name=imu.name,
                    t_ns=np.round(ks * period * 1e9).astype(np.int64),
                    raw_accel=np.zeros((n, 3), np.int16),
                    raw_gyro=np.zeros((n, 3), np.int16),
                    accel_lsb=1.0,
                    gyro_lsb=1.0,
                    temperature=np.full(n, 25.0, np.float32),
                    drain_t_ns=int(round(t1 * 1e9)),
                    overflow=False,
                )
            )
    return out


def observability_plan(
    cfg: BenchConfig,
    profile: Profile,
    duration_s: float,
    model: str = "two-sensor",
    linearize_at: dict[str, np.ndarray] | None = None,
) -> Plan:
    """The sigma every state would reach with this profile on this bench.

    Linearised at the prior mean (a nominal bench: level, no geometry errors) unless
    ``linearize_at`` gives the point (e.g. a finished session's estimate). The model is
    bilinear, so the point matters where a small error meets an unobservable term: a
    two-axis stator's bias, for one, is as uncertain as its geometry along the tilt
    axis (never turned) times gravity's component along that axis (the tilt axis's
    angle off level), about 12 ug per 0.1 degree.
    """
    session_s = duration_s
    duration_s = min(duration_s, PLAN_MAX_S)
    probe = BiasEstimator(cfg, model=model)
    lin = linearize_at or {k: probe.prior[k][0] for k in probe.prior}
    est = BiasEstimator(cfg, model=model, linearize_at=lin)
    for b in nominal_blocks(cfg, profile, duration_s):
        est(b)
    est.finish()
    sig = {k: np.sqrt(np.diag(est.kf[k].P)) for k in est.kf}
    prior = {k: np.sqrt(np.diag(est.prior[k][1])) for k in est.prior}
    bias = {
        role: {kind: np.sqrt(np.diag(est.bias(role, kind)[1])) for kind in ("accel", "gyro")}
        for role in est.roles()
    }
    return Plan(
        names={k: est.state_names(k) for k in est.kf},
        prior_sigma=prior,
        sigma=sig,
        bias_sigma=bias,
        duration_s=duration_s,
        estimator=est,
        session_s=session_s,
    )
