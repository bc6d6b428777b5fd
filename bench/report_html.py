"""`bench report`: one self-contained HTML file a technician can mail.

Everything is inside the file: CSS inline, figures as base64 PNG (matplotlib, the
Agg backend: no display, no network). Sections: the session facts; pass/fail per
sensor against a tolerance file (``bench.spec``); the result table with what is
resolved and what is prior-limited, and the observability in words; per sensor
and triad the bias and its 1-sigma over time (the live filter's track, with the
truth in simulation); residuals (the estimate's error in sigmas, in simulation;
the calibrated stator's |f| - g and |w| - |Earth rate|, always); the plate's angle
and rate (and the tilt's); temperatures; on a simulated cart, free-inertial dead
reckoning from the raw stator, the raw rotor and the modulation-corrected base motion
against the truth (``estimator.navigation``); the Allan deviation of the still data with
the IEEE terms fitted by `bench noise`'s analysis (estimator.noise; without
allantools, the stator's raw curve against its datasheet's white noise). Each figure
step fails soft: one the recordings cannot give (a damaged or odd track) is left out
and the report says which and why (the exception), never a traceback.

matplotlib because it renders static images headless, which is what a mailed
file needs (an interactive library would need its script inline, megabytes of it).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from common.site import earth_rate_enu, normal_gravity
from estimator.navigation import BIAS_PREFIX
from estimator.report import KINDS, EstimateResult, display_unit
from recordings.reader import Recording, read_recording


class ReportError(ValueError):
    """The report cannot be made (matplotlib missing, nothing to show)."""


@dataclass
class Figure:
    id: str
    title: str
    caption: str
    png: bytes


@dataclass
class Report:
    out: Path
    figures: list[Figure] = field(default_factory=list)
    checks: list[Any] = field(default_factory=list)
    #: the figures left out because drawing them failed on these recordings, and why
    #: (``make_report``: each step fails soft; the report says so where they would be)
    skipped: list[str] = field(default_factory=list)


def _plt():
    try:
        import matplotlib
    except ImportError:
        raise ReportError("bench report needs matplotlib: pip install 'modbench[report]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["figure.constrained_layout.use"] = True

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=72)  # constrained layout: no second "tight" pass
    fig.clf()
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


@dataclass
class _Session:
    path: Path
    rec: Recording
    t0_ns: int  # the session's first sample
    offset_s: float  # where it starts on the report's time axis


def _sessions(files: list[Path]) -> list[_Session]:
    out: list[_Session] = []
    offset = 0.0
    for p in files:
        rec = read_recording(p)
        starts = [int(i.t_ns[0]) for i in rec.imu.values() if i.n]
        if not starts:
            raise ReportError(f"{p}: no IMU samples to report on")
        t0 = min(starts)
        ends = [int(i.t_ns[-1]) for i in rec.imu.values() if i.n]
        out.append(_Session(p, rec, t0, offset))
        offset += (max(ends) - t0) * 1e-9 + 1.0
    return out


def _t(s: _Session, t_ns: np.ndarray) -> np.ndarray:
    return (np.asarray(t_ns) - s.t0_ns) * 1e-9 + s.offset_s


def _mark_sessions(ax, sessions: list[_Session]) -> None:
    for s in sessions[1:]:
        ax.axvline(s.offset_s, color="0.5", lw=0.8, ls="--")


def _config(rec: Recording) -> dict[str, Any]:
    try:
        return json.loads(rec.metadata["session"]["config"])
    except (KeyError, ValueError):
        return {}


def _role_of(rec: Recording, name: str) -> str:
    try:
        return json.loads(rec.metadata["sensors"][name]).get("role", name)
    except (KeyError, ValueError, TypeError):
        return name


def convergence_figures(plt, sessions: list[_Session], result: EstimateResult) -> list[Figure]:
    figs = []
    for role, sres in result.sensors.items():
        for kind in KINDS:
            final = sres.bias(kind)
            scale, unit = display_unit(kind, float(np.max(np.abs(final))))
            fig, axes = plt.subplots(3, 1, figsize=(8, 5.2), sharex=True)
            p = BIAS_PREFIX[kind]
            drawn = False
            for s in sessions:
                tr = s.rec.estimates.get(kind)
                if tr is None:
                    continue
                t = _t(s, tr.t_ns)
                for i, ax in enumerate(axes):
                    names = (f"{p}_{role[0]}[{i}]", f"{p}w_{role[0]}[{i}]")
                    if not all(n in tr.names for n in names):
                        continue
                    j, k = (tr.names.index(n) for n in names)
                    v = (tr.x[:, j] + tr.x[:, k]) / scale
                    sg = np.hypot(tr.sigma[:, j], tr.sigma[:, k]) / scale
                    ax.plot(
                        t, v, color="C0", lw=1.2, label="estimate" if s is sessions[0] else None
                    )
                    ax.fill_between(t, v - sg, v + sg, color="C0", alpha=0.25, lw=0)
                    drawn = True
                name = _name_of(s.rec, role)
                truth = s.rec.truth.get(name)
                if truth is not None and truth.n:
                    tt = _t(s, truth.t_ns)
                    b = getattr(truth, f"{kind}_bias") / scale
                    for i, ax in enumerate(axes):
                        ax.plot(
                            tt,
                            b[:, i],
                            color="C3",
                            lw=1,
                            label="truth" if s is sessions[0] else None,
                        )
            for i, ax in enumerate(axes):
                ax.axhline(final[i] / scale, color="k", lw=0.6, ls=":")
                ax.set_ylabel(f"{'xyz'[i]} ({unit})")
                ax.grid(alpha=0.3)
                _mark_sessions(ax, sessions)
            if axes[0].get_legend_handles_labels()[0]:
                axes[0].legend(loc="upper right", fontsize=8)
            axes[-1].set_xlabel("session time (s)")
            what = "accelerometer" if kind == "accel" else "gyro"
            fig.suptitle(f"{role}: {what} bias and 1-sigma over time")
            cap = (
                "The live filter's estimate after each window, with a 1-sigma band (the "
                "constant and wander states' sigmas combined as if independent); dotted: "
                "the final estimate"
                + ("; red: the simulation's truth" if result.truth else "")
                + ("" if drawn else ". (No live track in the file: recorded with --no-estimate.)")
            )
            figs.append(
                Figure(f"fig-convergence-{role}-{kind}", fig.get_suptitle(), cap, _png(fig))
            )
    return figs


def _name_of(rec: Recording, role: str) -> str:
    for name in rec.imu:
        if _role_of(rec, name) == role:
            return name
    return role


def residual_figures(
    plt, sessions: list[_Session], result: EstimateResult, cal_apply: Callable | None
) -> list[Figure]:
    figs = []
    if result.truth:
        fig, axes = plt.subplots(len(result.sensors), 2, figsize=(8, 2.6 * len(result.sensors)),
                                 squeeze=False)  # fmt: skip
        for r, (role, _s) in enumerate(result.sensors.items()):
            for c, kind in enumerate(KINDS):
                ax = axes[r, c]
                p = BIAS_PREFIX[kind]
                for s in sessions:
                    tr = s.rec.estimates.get(kind)
                    truth = s.rec.truth.get(_name_of(s.rec, role))
                    if tr is None or truth is None or not truth.n:
                        continue
                    t = _t(s, tr.t_ns)
                    b = getattr(truth, f"{kind}_bias")
                    for i in range(3):
                        names = (f"{p}_{role[0]}[{i}]", f"{p}w_{role[0]}[{i}]")
                        if not all(n in tr.names for n in names):
                            continue
                        j, k = (tr.names.index(n) for n in names)
                        true_i = np.interp(tr.t_ns, truth.t_ns, b[:, i])
                        sg = np.hypot(tr.sigma[:, j], tr.sigma[:, k])
                        err = (tr.x[:, j] + tr.x[:, k] - true_i) / sg
                        ax.plot(
                            t,
                            err,
                            lw=0.9,
                            color=f"C{i}",
                            label="xyz"[i] if s is sessions[0] else None,
                        )
                ax.axhspan(-2, 2, color="0.85", zorder=0)
                ax.set_ylim(-5, 5)
                ax.set_title(f"{role} {kind}: (estimate - truth) / sigma", fontsize=9)
                ax.grid(alpha=0.3)
                _mark_sessions(ax, sessions)
        if axes[0, 0].get_legend_handles_labels()[0]:
            axes[0, 0].legend(fontsize=7, loc="upper right")
        fig.suptitle("Residuals: the estimate's error in its own sigmas (simulation)")
        figs.append(
            Figure(
                "fig-residual-truth",
                fig.get_suptitle(),
                "Grey: +-2 sigma. An honest filter keeps its error mostly inside.",
                _png(fig),
            )
        )
    if cal_apply is not None:
        fig, axes = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
        drawn = False
        for s in sessions:
            name = _name_of(s.rec, "stator")
            imu = s.rec.imu.get(name)
            if imu is None or not imu.n or "stator" not in result.sensors:
                continue
            cfg = _config(s.rec)
            site = cfg.get("site", {})
            g = site.get("gravity_mps2") or normal_gravity(
                float(site.get("latitude_deg", 0.0)), float(site.get("height_m", 0.0))
            )
            we = float(np.linalg.norm(earth_rate_enu(float(site.get("latitude_deg", 0.0)))))
            a, w = cal_apply("stator", imu.accel, imu.gyro)
            n = max(1, int(round(1e9 / max(np.median(np.diff(imu.t_ns)), 1))))
            m = imu.n // n
            if m < 1:
                continue
            fa = np.linalg.norm(a[: m * n].reshape(m, n, 3).mean(axis=1), axis=1) - g
            fw = np.linalg.norm(w[: m * n].reshape(m, n, 3).mean(axis=1), axis=1) - we
            t = _t(s, imu.t_ns[: m * n : n])
            axes[0].plot(t, fa / (1e-6 * 9.80665), lw=0.8, color="C0")
            axes[1].plot(t, fw / (math.pi / 180 / 3600), lw=0.8, color="C1")
            drawn = True
        axes[0].set_ylabel("|f| - g (ug)")
        axes[1].set_ylabel("|w| - Earth (deg/h)")
        axes[1].set_xlabel("session time (s)")
        for ax in axes:
            ax.grid(alpha=0.3)
            _mark_sessions(ax, sessions)
        fig.suptitle("Residuals: the calibrated stator, 1-s means")
        if drawn:
            figs.append(
                Figure(
                    "fig-residual-stator",
                    fig.get_suptitle(),
                    "The stator corrected by this calibration: its specific force less the "
                    "site's gravity and its rate less Earth rate (the bench is still). A "
                    "prior-limited bias direction shows here as an offset.",
                    _png(fig),
                )
            )
        else:
            import matplotlib.pyplot as plt2

            plt2.close(fig)
    return figs


def plate_figure(plt, sessions: list[_Session]) -> Figure:
    tilt = any(s.rec.tilt is not None for s in sessions)
    fig, axes = plt.subplots(3 if tilt else 2, 1, figsize=(8, 5.5 if tilt else 4), sharex=True)
    for s in sessions:
        tt = s.rec.turntable
        if tt is not None and len(tt.t_ns):
            t = _t(s, tt.t_ns)
            axes[0].plot(t, tt.angle / (2 * math.pi), lw=0.8, color="C0")
            axes[1].plot(t, tt.velocity * 60 / (2 * math.pi), lw=0.8, color="C1")
        if tilt and s.rec.tilt is not None and len(s.rec.tilt.t_ns):
            axes[2].plot(_t(s, s.rec.tilt.t_ns), np.degrees(s.rec.tilt.angle), lw=0.8, color="C2")
    axes[0].set_ylabel("plate (turns)")
    axes[1].set_ylabel("rate (rpm)")
    if tilt:
        axes[2].set_ylabel("tilt (deg)")
    axes[-1].set_xlabel("session time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        _mark_sessions(ax, sessions)
    fig.suptitle("The plate's angle and rate" + (" and the tilt" if tilt else ""))
    return Figure(
        "fig-plate",
        fig.get_suptitle(),
        "From the servos' encoders (the turntable's state reads).",
        _png(fig),
    )


def temperature_figure(plt, sessions: list[_Session]) -> Figure:
    fig, ax = plt.subplots(figsize=(8, 2.6))
    names = []
    for s in sessions:
        for k, (name, imu) in enumerate(s.rec.imu.items()):
            if imu.n:
                step = max(1, imu.n // 2000)
                ax.plot(_t(s, imu.t_ns[::step]), imu.temperature[::step], lw=0.9, color=f"C{k}",
                        label=name if name not in names else None)  # fmt: skip
                names.append(name)
    ax.set_ylabel("degC")
    ax.set_xlabel("session time (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _mark_sessions(ax, sessions)
    fig.suptitle("Temperature")
    return Figure("fig-temperature", "Temperature", "Each chip's own sensor.", _png(fig))


def allan_deviation(x: np.ndarray, rate_hz: float, taus_s: np.ndarray) -> np.ndarray:
    """Overlapping Allan deviation of rate samples x (n, k) at averaging times taus."""
    x = np.asarray(x, dtype=float)
    theta = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)]) / rate_hz
    out = np.full((len(taus_s), x.shape[1]), np.nan)
    n = x.shape[0]
    for i, tau in enumerate(taus_s):
        m = int(round(tau * rate_hz))
        if m < 1 or 2 * m >= n:
            continue
        d = theta[2 * m :] - 2 * theta[m:-m] + theta[: -2 * m]
        out[i] = np.sqrt(np.mean(d**2, axis=0) / (2 * (m / rate_hz) ** 2))
    return out


def fitted_allan_figure(plt, paths: list[Path]) -> Figure | None:
    """The noise analysis of `bench noise` (estimator.noise: still stretches, IEEE terms
    fitted with intervals), where its allantools is installed and there is still data."""
    try:
        from common.noise_model import term_avar
        from estimator.noise import analyse_recordings
    except ImportError:
        return None
    try:
        sensors, _truth, _warnings = analyse_recordings(paths)
    except (RuntimeError, ValueError, ImportError):  # allantools missing, nothing still
        return None
    roles = [r for r, sn in sensors.items() if sn.fits]
    if not roles:
        return None
    fig, axs = plt.subplots(len(roles), 2, figsize=(8, 3.2 * len(roles)), squeeze=False)
    terms_text = []
    for i, role in enumerate(roles):
        sn = sensors[role]
        for j, kind in enumerate(KINDS):
            ax = axs[i][j]
            scale, unit = (1e-6 * 9.80665, "ug") if kind == "accel" else (DPH_, "deg/h")
            for a, (c, fit) in enumerate(zip(sn.curves[kind], sn.fits[kind], strict=True)):
                pts = ax.loglog(c.tau_s, c.adev / scale, "o", ms=2.5, label="xyz"[a])
                ax.loglog(c.tau_s, np.sqrt(term_avar(c.tau_s, fit.coeffs)) / scale, "-",
                          lw=0.9, color=pts[0].get_color())  # fmt: skip
            ax.set_xlabel("tau (s)")
            ax.set_ylabel(f"Allan deviation ({unit})")
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{role} {kind} ({sn.samples / sn.fs:.0f} s still)", fontsize=9)
            for term, (tsc, tunit) in _TERM_UNITS[kind].items():
                vals = [
                    f"{f.coeffs[term] / tsc:.3g}"
                    if f.resolved[term]
                    else f"<= {f.ci[term][1] / tsc:.2g}"
                    for f in sn.fits[kind]
                ]
                terms_text.append(f"{role} {kind} {term} {tunit}: {', '.join(vals)}")
        axs[i][0].legend(fontsize=7)
    fig.suptitle("Allan deviation of the still data, with the fitted IEEE terms")
    return Figure(
        "fig-allan",
        fig.get_suptitle(),
        "Points: overlapping Allan deviation of every still stretch (bench noise); lines: "
        "the fitted terms' sum. Fitted (x, y, z; <= an upper bound: the record did not "
        "resolve the term): " + "; ".join(terms_text),
        _png(fig),
    )


DPH_ = math.pi / 180 / 3600
#: the terms the report lists, in the units people quote
_TERM_UNITS = {
    "accel": {
        "white_noise_density": (1e-6 * 9.80665, "ug/sqrt(Hz)"),
        "bias_instability": (1e-6 * 9.80665, "ug"),
        "rate_random_walk": (1e-6 * 9.80665, "ug/sqrt(s)"),
    },
    "gyro": {
        "white_noise_density": (math.pi / 180 / 60, "deg/sqrt(h)"),
        "bias_instability": (DPH_, "deg/h"),
        "rate_random_walk": (DPH_ / 60, "deg/h/sqrt(h)"),
    },
}


def allan_figure(plt, sessions: list[_Session]) -> Figure | None:
    from common.specs import CHIP_SPECS

    s = sessions[0]
    name = _name_of(s.rec, "stator")
    imu = s.rec.imu.get(name)
    if imu is None or imu.n < 2000:
        return None
    rate = (imu.n - 1) / ((imu.t_ns[-1] - imu.t_ns[0]) * 1e-9)
    dur = imu.n / rate
    taus = np.logspace(math.log10(2 / rate), math.log10(dur / 4), 30)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    try:
        chip = json.loads(s.rec.metadata["sensors"][name]).get("chip", "")
    except (KeyError, ValueError):
        chip = ""
    spec = CHIP_SPECS.get(chip)
    for ax, kind, data, scale, unit in (
        (axes[0], "accel", imu.accel, 1e-6 * 9.80665, "ug"),
        (axes[1], "gyro", imu.gyro, math.pi / 180 / 3600, "deg/h"),
    ):
        ad = allan_deviation(data, rate, taus)
        for i in range(3):
            ax.loglog(taus, ad[:, i] / scale, lw=1, label="xyz"[i])
        if spec is not None:
            n = spec.si()[f"{kind}_noise_density"] / math.sqrt(2)  # one-sided ND -> N
            ax.loglog(taus, n / np.sqrt(taus) / scale, "k--", lw=0.8, label="datasheet N")
        ax.set_xlabel("tau (s)")
        ax.set_ylabel(f"Allan deviation ({unit})")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(f"{name} {kind}", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Allan deviation of the still sensor ({name}), first session")
    return Figure(
        "fig-allan",
        fig.get_suptitle(),
        "Overlapping Allan deviation of the raw samples; dashed: the datasheet's white "
        "noise, N / sqrt(tau) with N = ND / sqrt(2) (ND the datasheet's one-sided "
        "density). No fitted terms: the noise analysis needs allantools (the noise extra).",
        _png(fig),
    )


CSS = """
body{font-family:sans-serif;max-width:60em;margin:1em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #ccc;padding:2px 6px;
text-align:left}pre{font-size:0.75em;overflow-x:auto;background:#f6f6f6;padding:0.5em}
.pass{color:#070;font-weight:bold}.fail{color:#b00;font-weight:bold}
figure{margin:1em 0}figcaption{font-size:0.85em;color:#555}img{max-width:100%}
"""


def _stator_fix(rec: Recording) -> tuple[np.ndarray, ...] | None:
    """The stator's bias (constant + wander) and scale/misalignment E of each filter at
    the estimate's last window of this session (its track), or None without them;
    ValueError when the track's names and values do not go together."""
    from estimator.navigation import state_blocks, stator_fix_of

    blocks = {}
    for kind in KINDS:
        track = rec.estimates.get(kind)
        if track is None or not len(track.t_ns):
            return None
        blocks[kind] = state_blocks(track.names, np.asarray(track.x)[-1])
    return stator_fix_of(blocks)


def navigation_figure(plt, sessions: list[_Session], result: EstimateResult) -> Figure | None:
    """Free-inertial dead reckoning on a simulated cart (``estimator.navigation``): the
    raw stator, the raw rotor turned by the encoder and the modulation-corrected base
    motion, position and heading error against time, with the truth. None unless the
    first session rode a cart with the simulator's truth and both sensors."""
    from estimator.navigation import (
        CORRECTED,
        RAW_ROTOR,
        RAW_STATOR,
        base_inputs,
        dead_reckon,
        nav_grid,
    )
    from estimator.replay import config_of

    s = sessions[0]
    rec = s.rec
    try:
        cfg = config_of(rec.metadata, s.path)
    except ValueError:
        return None
    consts = rec.metadata.get("truth", {})
    if cfg.base.motion != "cart" or not rec.truth or cfg.tilt is not None:
        return None
    if cfg.stator is None or cfg.rotor is None or "stator" not in result.sensors:
        return None
    st, ro = rec.imu.get(cfg.stator.name), rec.imu.get(cfg.rotor.name)
    tt = rec.turntable
    if st is None or ro is None or st.n < 2 or ro.n < 2 or tt is None or tt.t_ns.size < 2:
        return None
    try:
        t0 = float(json.loads(consts["base_t0_s"])) if "base_t0_s" in consts else None
        gravity = float(json.loads(consts.get("gravity_mps2", "nan")))
    except (TypeError, ValueError):
        return None
    clock = rec.metadata.get("session", {}).get("clock", "")
    if t0 is None:  # recorded before the world's zero was: a virtual clock's is 0
        t0 = 0.0 if clock.startswith("virtual") else None
    if t0 is None or not math.isfinite(gravity):
        return None
    grid = nav_grid(int(s.t0_ns), int(min(st.t_ns[-1], ro.t_ns[-1], tt.t_ns[-1])))
    if grid.size < 100:
        return None
    fix = _stator_fix(rec)
    if fix is None:
        return None
    inputs = base_inputs(cfg, st, ro, tt.t_ns, tt.angle, fix, grid)
    dr = dead_reckon(cfg, inputs, grid, gravity, t0)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    colours = {RAW_STATOR: "C3", RAW_ROTOR: "C1", CORRECTED: "C0"}
    for name, col in colours.items():
        axes[0].semilogy(dr.t_s, np.maximum(dr.horizontal_m[name], 1e-3), col, label=name)
        axes[1].semilogy(dr.t_s, np.maximum(dr.vertical_m[name], 1e-3), col, label=name)
        axes[2].plot(dr.t_s, dr.heading_deg[name], col, label=name)
    axes[0].semilogy(
        dr.t_s,
        np.maximum(dr.true_distance_m, 1e-3),
        "k--",
        lw=0.8,
        label="truth: distance from the start",
    )
    ax2 = axes[2].twinx()
    ax2.plot(dr.t_s, dr.true_heading_deg, "k--", lw=0.8)
    ax2.set_ylabel("true heading (deg, dashed)")
    axes[0].set_ylabel("horizontal error (m)")
    axes[1].set_ylabel("vertical error (m)")
    axes[2].set_ylabel("heading error (deg)")
    axes[2].set_xlabel("time since the navigator's start (s)")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle("Free-inertial dead reckoning on the cart")
    span = float(dr.t_s[-1])
    at = min(60.0, span)
    h = {n: dr.at(n, at) for n in inputs}
    caption = (
        "A strapdown navigator started at the true state integrates each input over the "
        f"recording (truth: the cart's trajectory). After {at:.0f} s horizontally: raw "
        f"stator {h[RAW_STATOR][0]:.3g} m, raw rotor turned by the encoder "
        f"{h[RAW_ROTOR][0]:.3g} m, modulation-corrected {h[CORRECTED][0]:.3g} m "
        f"({h[RAW_STATOR][0] / max(h[CORRECTED][0], 1e-9):.0f}x smaller than the raw "
        "stator). Across the axis the modulation separates the base's motion from both "
        "sensors' biases; along it (vertical on this bench) only their difference is "
        "seen, so the vertical specific force and the yaw rate keep the bias prior: the "
        f"heading drifts as with the raw stator ({h[CORRECTED][2]:.2f} against "
        f"{h[RAW_STATOR][2]:.2f} deg), most of what is left of the corrected horizontal "
        "error, and the vertical channel, unstable in any free-inertial navigator, grows "
        f"from its accelerometer bias ({h[CORRECTED][1]:.3g} m)."
    )
    return Figure("fig-navigation", "Dead reckoning on the cart", caption, _png(fig))


def _facts(sessions: list[_Session], result: EstimateResult) -> list[tuple[str, str]]:
    rows = []
    first = sessions[0].rec.metadata.get("session", {})
    rows.append(("software", first.get("software", "?")))
    for k, s in enumerate(sessions, 1):
        m = s.rec.metadata.get("session", {})
        end = s.rec.metadata.get("session_end", {})
        sim = json.loads(m.get("simulated", "false"))
        rows.append(
            (
                f"session {k}",
                f"{s.path.name}: {m.get('started_utc', '?')}, profile {m.get('profile', '?')}, "
                f"{float(json.loads(end.get('elapsed_s', m.get('duration_s', '0')) or 0)):.0f} s, "
                f"stop: {end.get('stop_reason', 'not finished')}"
                + (f", simulated (seed {m.get('seed')})" if sim else f", host {m.get('host', '?')}")
                + ("" if s.rec.complete else " (file not finished)"),
            )
        )
    cfg = _config(sessions[0].rec)
    site = cfg.get("site", {})
    base = cfg.get("base", {})
    rows.append(
        (
            "bench",
            f"{first.get('config_source', '?')}; site {site.get('name', '?')}, latitude "
            f"{site.get('latitude_deg', '?')} deg; axis {base.get('axis', 'up')}"
            + ("; two-axis (tilt)" if "tilt" in cfg else ""),
        )
    )
    for role, s in result.sensors.items():
        rows.append(
            (
                f"sensor {role}",
                f"{s.name}, {s.chip}"
                + (f", serial {s.serial}" if s.serial else ", no serial")
                + (f", {s.temperature_c:.1f} degC at the end" if s.temperature_c else ""),
            )
        )
    rows.append(("estimate", f"{result.model}, base {result.base}, {result.windows} windows"))
    return rows


def render_html(
    title: str,
    facts: list[tuple[str, str]],
    checks: list[Any] | None,
    result: EstimateResult,
    figures: list[Figure],
    skipped: list[str] | None = None,
) -> str:
    e = html.escape
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{e(title)}</title>",
        f"<style>{CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{e(title)}</h1>",
        f"<p>Made {e(datetime.now(UTC).isoformat(timespec='seconds'))} by modbench; "
        "everything is inside this file.</p>",
        '<h2 id="facts">Session</h2>',
        "<table>",
    ]
    out += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in facts]
    out.append("</table>")
    out.append('<h2 id="pass-fail">Pass / fail</h2>')
    if checks is None:
        out.append("<p>No tolerance file given (<code>--spec FILE</code>).</p>")
    else:
        sensors = sorted({c.sensor for c in checks})
        out.append("<table><tr><th>sensor</th><th>result</th><th>checks</th></tr>")
        for sname in sensors:
            cs = [c for c in checks if c.sensor == sname]
            ok = all(c.ok for c in cs)
            detail = "; ".join(f"{c.what}: {'ok' if c.ok else 'FAIL'} ({c.detail})" for c in cs)
            cls = "pass" if ok else "fail"
            out.append(
                f'<tr><td>{e(sname)}</td><td class="{cls}">{"PASS" if ok else "FAIL"}</td>'
                f"<td>{e(detail)}</td></tr>"
            )
        out.append("</table>")
    out.append('<h2 id="result">Result</h2>')
    out.append(f"<pre>{e(result.table())}</pre>")
    out.append('<h2 id="observability">What the sessions could and could not see</h2>')
    if result.unobservable:
        out.append("<ul>" + "".join(f"<li>{e(u)}</li>" for u in result.unobservable) + "</ul>")
    else:
        out.append("<p>Every bias direction of every sensor was resolved by the sessions.</p>")
    if result.notes:
        out.append("<ul>" + "".join(f"<li>{e(n)}</li>" for n in result.notes) + "</ul>")
    out.append('<h2 id="figures">Figures</h2>')
    if skipped:
        out.append(
            '<ul id="figures-skipped">'
            + "".join(f"<li>Figure of {e(w)}</li>" for w in skipped)
            + "</ul>"
        )
    for f in figures:
        data = base64.b64encode(f.png).decode("ascii")
        out.append(
            f'<figure id="{e(f.id)}"><img alt="{e(f.title)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{e(f.title)}. {e(f.caption)}</figcaption></figure>"
        )
    out += ["</body>", "</html>", ""]
    return "\n".join(out)


def _attach_tracks(sessions: list[_Session], tracks: dict[tuple[int, str], list]) -> None:
    from recordings.reader import EstimateTrack

    for (idx, kind), rows in tracks.items():
        if idx < len(sessions) and kind not in sessions[idx].rec.estimates:
            sessions[idx].rec.estimates[kind] = EstimateTrack(
                t_ns=np.array([r[0] for r in rows], dtype=np.int64),
                names=list(rows[0][1]),
                x=np.array([r[2] for r in rows]),
                sigma=np.array([r[3] for r in rows]),
            )


def _fail_soft(
    plt, what: str, step: Callable[[], list[Figure]], skipped: list[str]
) -> list[Figure]:
    """One optional figure step: what it draws, or nothing and a line in ``skipped``
    (the exception's type and message) when these recordings make it fail (a damaged
    or odd track): the rest of the report is still made, without a traceback."""
    try:
        return step()
    except Exception as e:  # noqa: BLE001 - any failure of one figure skips that figure
        plt.close("all")  # (a figure half drawn)
        why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        skipped.append(f"{what}: left out ({why})")
        return []


def make_report(
    files: list[str | Path],
    out: str | Path,
    *,
    result: EstimateResult | None = None,
    spec_path: str | Path | None = None,
    force: bool = False,
    progress: Callable[[str, float], None] | None = None,
    tracks: dict[tuple[int, str], list] | None = None,
) -> Report:
    """Write the HTML report of one calibration's recordings to ``out``."""
    from bench.spec import evaluate, load_spec
    from recordings.writer import check_output_path

    out = check_output_path(out, force)
    spec = load_spec(spec_path) if spec_path is not None else None
    plt = _plt()
    paths = [Path(p) for p in files]
    say = progress or (lambda what, frac: None)
    say("reading the recordings", 0.0)
    sessions = _sessions(paths)
    if tracks:  # the estimate's own track, from whoever estimated (bench calibrate)
        _attach_tracks(sessions, tracks)
    if result is None or not any(s.rec.estimates for s in sessions):
        # no result given, or no live track in the files (`bench calibrate` estimates
        # after its sessions): the replay's first pass is the track
        from estimator.replay import replay

        say("estimating (replay)", 0.1)
        kept: dict[tuple[int, str], list] = {}

        def keep(idx: int, kind: str, t_ns: int, names, x, sigma) -> None:
            kept.setdefault((idx, kind), []).append((t_ns, names, x, sigma))

        replayed = replay(paths, on_estimate=keep)
        result = result if result is not None else replayed
        _attach_tracks(sessions, kept)
    rep = Report(Path(out))
    checks = evaluate(spec, result) if spec is not None else None
    rep.checks = checks or []

    def apply(role: str, a: np.ndarray, g: np.ndarray):
        r = result.sensors[role]
        ra, rg = r.resolution("accel"), r.resolution("gyro")
        E = {k: q.value for k, q in result.sensor_geometry.get(role, {}).items()}
        Ea = E.get("accel_scale_misalignment", np.zeros((3, 3)))
        Eg = E.get("gyro_scale_misalignment", np.zeros((3, 3)))
        return (
            np.linalg.solve(np.eye(3) + Ea, (a - ra.applied).T).T,
            np.linalg.solve(np.eye(3) + Eg, (g - rg.applied).T).T,
        )

    steps: list[tuple[str, Callable[[], list[Figure]]]] = [
        ("the bias convergence", lambda: convergence_figures(plt, sessions, result)),
        ("the residuals", lambda: residual_figures(plt, sessions, result, apply)),
        ("the plate's angle and rate", lambda: [plate_figure(plt, sessions)]),
        ("the temperatures", lambda: [temperature_figure(plt, sessions)]),
        (
            "the dead reckoning on the cart",
            lambda: [f for f in [navigation_figure(plt, sessions, result)] if f is not None],
        ),
        (
            "the Allan deviation",
            lambda: [
                f
                for f in [fitted_allan_figure(plt, paths) or allan_figure(plt, sessions)]
                if f is not None
            ],
        ),
    ]
    for k, (what, step) in enumerate(steps):
        say("drawing the figures", 0.3 + 0.65 * k / len(steps))
        rep.figures += _fail_soft(plt, what, step, rep.skipped)
    title = "modbench calibration report: " + ", ".join(p.name for p in paths)
    text = render_html(title, _facts(sessions, result), checks, result, rep.figures, rep.skipped)
    tmp = rep.out.with_name(f".{rep.out.name}.{os.getpid()}.part")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, rep.out)
    finally:
        if tmp.exists():
            tmp.unlink()
    say("done", 1.0)
    return rep
