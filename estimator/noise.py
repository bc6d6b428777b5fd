"""`bench noise`: each sensor's Allan deviation and IEEE noise terms from recordings.

Which samples: the sensor must hold still. The stator of a one-axis bench always
does; on a two-axis bench it rides the tilt, so it is still while the tilt encoder
is. The rotor is still while the spin encoder (and the tilt's, on a two-axis bench)
is: consecutive reads within ``STILL_COUNTS`` counts, for at least ``MIN_STILL_S``,
less ``SETTLE_S`` at each end (the plate settling, the servo's holding jitter).
A gap in a sensor's samples (a lost FIFO block) ends a stretch too. The stretches
of every file given are pooled (``estimator.allan``).

The result (:func:`noise_result`, ``bench noise --json``) is the layout in
docs/estimator-model.md: ``sensors`` -> role -> ``accel`` / ``gyro`` -> each term as a
3-list (SI) with ``<term>_ci`` (3 x [low, high]) and ``<term>_resolved``, plus the
Allan curve; ``truth`` in simulation (from the recording's ``truth`` metadata).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import BenchConfig, ConfigError
from common.noise_model import DATASHEET_PER_IEEE, FLICKER_FLOOR, TERMS
from estimator.allan import CI_LEVEL, AllanCurve, TermFit, allan_curve, fit_terms
from recordings.blocks import ImuSamples, TurntableSamples

FORMAT = "modbench noise 1"
#: a still plate: consecutive encoder reads at most this many counts apart
STILL_COUNTS = 1
MIN_STILL_S = 20.0
SETTLE_S = 2.0
#: below this much still data per sensor the long-tau terms cannot be seen at all
SHORT_RECORD_S = 2 * 3600.0

KINDS = ("accel", "gyro")
AXES = "xyz"
#: SI unit of each term, per kind
UNITS = {
    "accel": {
        "quantisation": "m/s",
        "white_noise_density": "m/s^2/sqrt(Hz)",
        "bias_instability": "m/s^2",
        "rate_random_walk": "m/s^3/sqrt(Hz)",
        "rate_ramp": "m/s^3",
    },
    "gyro": {
        "quantisation": "rad",
        "white_noise_density": "rad/s/sqrt(Hz)",
        "bias_instability": "rad/s",
        "rate_random_walk": "rad/s^2/sqrt(Hz)",
        "rate_ramp": "rad/s^2",
    },
}
_G = 9.80665
_D = 180.0 / math.pi
#: the customary unit of each term, and the factor from SI to it
CUSTOMARY = {
    "accel": {
        "quantisation": ("ug*s", 1e6 / _G),
        "white_noise_density": ("ug/sqrt(Hz)", 1e6 / _G),
        "bias_instability": ("ug", 1e6 / _G),
        "rate_random_walk": ("ug/sqrt(s)", 1e6 / _G),
        "rate_ramp": ("ug/s", 1e6 / _G),
    },
    "gyro": {
        "quantisation": ("deg", _D),
        "white_noise_density": ("deg/sqrt(h)", _D * 60.0),
        "bias_instability": ("deg/h", _D * 3600.0),
        "rate_random_walk": ("deg/h/sqrt(h)", _D * 3600.0 * 60.0),
        "rate_ramp": ("deg/h^2", _D * 3600.0**2),
    },
}
CONVENTIONS = {
    "white_noise_density": "IEEE 952 N: the Allan deviation's -1/2 line at tau = 1 s "
    "(two-sided PSD; one sample's sigma is N sqrt(rate); a datasheet's one-sided noise "
    "density is sqrt(2) N)",
    "bias_instability": "IEEE 952 B of flicker noise: the Allan deviation's floor / 0.664 "
    "(some tools quote the floor itself)",
    "rate_random_walk": "IEEE 952 K: the +1/2 line at tau = 3 s",
    "quantisation": "IEEE 952 Q: the -1 line at tau = sqrt(3) s",
    "rate_ramp": "IEEE 952 R: the +1 line at tau = sqrt(2) s",
    "ci": "two-sided at ci_level, chi-square with Greenhall EDF, at the tau each term is "
    "best seen (<term>_read_at_tau_s); a term whose low end is 0 is not resolved",
}


@dataclass
class SensorNoise:
    """One sensor's still data and its fitted terms."""

    role: str
    name: str
    chip: str
    fs: float = 0.0
    stretches: list[tuple[int, int]] = field(default_factory=list)  # (t0_ns, t1_ns)
    samples: int = 0
    total_samples: int = 0
    curves: dict[str, list[AllanCurve]] = field(default_factory=dict)  # kind -> per axis
    fits: dict[str, list[TermFit]] = field(default_factory=dict)


def still_intervals(tt: TurntableSamples | None, min_s: float = MIN_STILL_S) -> list[tuple]:
    """(t0_ns, t1_ns) where the servo held still, trimmed by SETTLE_S at both ends.

    Still: consecutive reads at most ``STILL_COUNTS`` apart, and within
    ``STILL_COUNTS`` of the run's median (a plate creeping a count at a time, as at
    the ends of a move, is not still)."""
    if tt is None or tt.n < 2:
        return []
    t, pos = tt.t_ns, tt.position.astype(np.int64)
    cuts = np.nonzero(np.abs(np.diff(pos)) > STILL_COUNTS)[0]
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts, [t.size - 1]])
    out = []
    settle = int(SETTLE_S * 1e9)
    for a, b in zip(starts, ends, strict=True):
        run = pos[a : b + 1]
        if run.max() - run.min() > 2 * STILL_COUNTS:
            # a run that creeps (a move's first and last counts): its longest part
            # within STILL_COUNTS of where it spent most of its time
            near = np.abs(run - np.median(run)) <= STILL_COUNTS
            edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(int), [0]])))
            lengths = edges[1::2] - edges[::2]
            i = int(np.argmax(lengths))
            a, b = a + int(edges[2 * i]), a + int(edges[2 * i + 1]) - 1
        t0, t1 = int(t[a]) + settle, int(t[b]) - settle
        if t1 - t0 >= min_s * 1e9:
            out.append((t0, t1))
    return out


def _intersect(a: list[tuple], b: list[tuple]) -> list[tuple]:
    out = []
    for a0, a1 in a:
        for b0, b1 in b:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo:
                out.append((lo, hi))
    return out


def sample_stretches(
    imu: ImuSamples, windows: list[tuple] | None, min_s: float = MIN_STILL_S
) -> tuple[list[slice], float]:
    """Index slices of contiguous still samples (``windows`` None: all are still), and
    the sampling rate from the timestamps."""
    t = imu.t_ns
    if t.size < 3:
        return [], 0.0
    dt = np.diff(t)
    period = float(np.median(dt))
    breaks = np.nonzero(dt > 1.5 * period)[0] + 1
    runs = np.split(np.arange(t.size), breaks)
    spans = [(int(r[0]), int(r[-1]) + 1) for r in runs if r.size]
    if windows is not None:
        cut = []
        for i0, i1 in spans:
            for w0, w1 in windows:
                j0 = int(np.searchsorted(t, w0, side="left"))
                j1 = int(np.searchsorted(t, w1, side="right"))
                lo, hi = max(i0, j0), min(i1, j1)
                if hi > lo:
                    cut.append((lo, hi))
        spans = cut
    n_min = int(min_s / (period * 1e-9))
    return [slice(a, b) for a, b in spans if b - a >= max(n_min, 3)], 1e9 / period


def analyse_sensor(
    role: str,
    name: str,
    chip: str,
    blocks: list[tuple[ImuSamples, list[tuple] | None]],
    ci_level: float = CI_LEVEL,
) -> SensorNoise:
    """Fit one sensor from its samples in one or more records, each with its still
    windows (None: still throughout)."""
    out = SensorNoise(role, name, chip)
    used: list[tuple[ImuSamples, list[slice]]] = []
    rates = []
    for imu, windows in blocks:
        sl, fs = sample_stretches(imu, windows)
        out.total_samples += imu.n
        if not sl:
            continue
        rates.append(fs)
        used.append((imu, sl))
        for s in sl:
            out.stretches.append((int(imu.t_ns[s.start]), int(imu.t_ns[s.stop - 1])))
            out.samples += s.stop - s.start
    if not rates:
        return out
    out.fs = float(np.mean(rates))
    for kind in KINDS:
        out.curves[kind] = []
        for ax in range(3):  # one axis in SI at a time: hours of samples are large
            parts = [
                getattr(imu, f"raw_{kind}")[s, ax] * getattr(imu, f"{kind}_lsb")
                for imu, sl in used
                for s in sl
            ]
            out.curves[kind].append(allan_curve(parts, out.fs))
        out.fits[kind] = [fit_terms(c, out.fs, ci_level) for c in out.curves[kind]]
    return out


def _rec_config(rec) -> BenchConfig:
    from estimator.replay import config_of

    return config_of(rec.metadata, rec.path)


def analyse_recordings(
    paths: list[Path],
    ci_level: float = CI_LEVEL,
    progress: Callable[[str, float], None] | None = None,
) -> tuple[dict[str, SensorNoise], dict, list[str]]:
    """Every sensor of the recordings: (by role, truth from the first file, warnings).
    ``progress(what, fraction)`` is told how far it is: reading counts for the first
    half, the Allan analysis of each sensor for the second."""
    from recordings.reader import NotARecordingError, read_recording

    if not paths:
        raise ConfigError("bench noise: no recording given")
    seen: dict[Path, Path] = {}
    for p in paths:
        r = Path(p).resolve()
        if r in seen:
            raise ConfigError(f"{p}: given twice (as {seen[r]}): a session counts once")
        seen[r] = Path(p)
    per_role: dict[str, list] = {}
    ident: dict[str, tuple[str, str, Path]] = {}
    truth: dict[str, Any] = {}
    warnings: list[str] = []
    for i, p in enumerate(paths):
        if progress is not None:
            progress(f"reading {Path(p).name}", 0.5 * i / len(paths))
        rec = read_recording(p, truth=False)
        if not rec.imu:
            why = f" ({rec.error})" if rec.error else ""
            raise NotARecordingError(f"{p}: no IMU samples{why}")
        cfg = _rec_config(rec)
        spin_still = still_intervals(rec.turntable)
        tilt_still = still_intervals(rec.tilt) if cfg.tilt is not None else None
        if cfg.tilt is not None and rec.tilt is None:
            raise NotARecordingError(
                f"{p}: a two-axis recording without tilt reads: nothing tells when it was still"
            )
        consts = rec.metadata.get("truth", {})
        for imu_cfg in cfg.imus:
            samples = rec.imu.get(imu_cfg.name)
            if samples is None:
                warnings.append(f"{p}: no samples of {imu_cfg.name}")
                continue
            key = imu_cfg.role
            if key in ident and ident[key][:2] != (imu_cfg.name, imu_cfg.chip):
                raise ConfigError(
                    f"{p}: the {key} is {imu_cfg.name} ({imu_cfg.chip}), but in "
                    f"{ident[key][2]} it is {ident[key][0]} ({ident[key][1]}): "
                    "not the same sensor"
                )
            ident.setdefault(key, (imu_cfg.name, imu_cfg.chip, Path(p)))
            if imu_cfg.role == "rotor":
                if rec.turntable is None:
                    warnings.append(f"{p}: no turntable reads: the rotor's stillness is unknown")
                    windows: list[tuple] | None = []
                else:
                    windows = spin_still
                    if tilt_still is not None:
                        windows = _intersect(windows, tilt_still)
            else:
                windows = tilt_still  # None on one axis: the stator is still throughout
            per_role.setdefault(key, []).append((samples, windows))
            if imu_cfg.name in consts and key not in truth:
                try:
                    allan = json.loads(consts[imu_cfg.name]).get("allan")
                except (TypeError, ValueError, AttributeError):
                    allan = None
                if allan:
                    truth[key] = allan
    out = {}
    for j, (role, blocks) in enumerate(per_role.items()):
        if progress is not None:
            progress(f"Allan deviation of the {role}", 0.5 + 0.5 * j / len(per_role))
        name, chip, _p = ident[role]
        out[role] = analyse_sensor(role, name, chip, blocks, ci_level)
    if progress is not None:
        progress("done", 1.0)
    warnings += sensor_warnings(out)
    return out, truth, warnings


def sensor_warnings(sensors: dict[str, SensorNoise]) -> list[str]:
    """What the still data could not show."""
    w = []
    for role, s in sensors.items():
        if not s.fits:
            w.append(f"{role}: no still stretch of {MIN_STILL_S:.0f} s or more: nothing fitted")
            continue
        still_s = s.samples / s.fs
        if still_s < SHORT_RECORD_S:
            w.append(
                f"{role}: {still_s:.0f} s of still data: bias instability and rate random "
                f"walk need hours (at least {SHORT_RECORD_S / 3600:.0f} h; a stationary "
                "session: bench run --profile stationary --duration 3h)"
            )
        for kind in KINDS:
            for term in ("white_noise_density", "bias_instability", "rate_random_walk"):
                axes = [AXES[i] for i, f in enumerate(s.fits[kind]) if not f.resolved[term]]
                if axes:
                    w.append(
                        f"{role} {kind}: {term} not resolved on axis {', '.join(axes)} by "
                        f"{still_s:.0f} s of still data: its interval reaches 0, only the "
                        "upper bound means something"
                    )
    return w


def noise_result(
    sensors: dict[str, SensorNoise],
    truth: dict[str, Any],
    warnings: list[str],
    files: list[str],
    with_curves: bool = True,
    ci_level: float = CI_LEVEL,
) -> dict[str, Any]:
    """The JSON object of ``bench noise --json``."""
    out: dict[str, Any] = {
        "format": FORMAT,
        "files": files,
        "ci_level": ci_level,
        "conventions": CONVENTIONS,
        "units": UNITS,
        "sensors": {},
    }
    for role, s in sensors.items():
        d: dict[str, Any] = {
            "name": s.name,
            "chip": s.chip,
            "sample_rate_hz": s.fs,
            "samples_used": s.samples,
            "samples_total": s.total_samples,
            "still_s": s.samples / s.fs if s.fs else 0.0,
            "stretches_ns": [list(x) for x in s.stretches],
        }
        for kind, fits in s.fits.items():
            k: dict[str, Any] = {}
            for term in TERMS:
                k[term] = [float(f.coeffs[term]) for f in fits]
                k[f"{term}_ci"] = [[float(v) for v in f.ci[term]] for f in fits]
                k[f"{term}_resolved"] = [bool(f.resolved[term]) for f in fits]
                k[f"{term}_read_at_tau_s"] = [f.read_at_s[term] for f in fits]
            if with_curves:
                curves = s.curves[kind]
                k["allan"] = {
                    "tau_s": [c.tau_s.tolist() for c in curves],
                    "adev": [c.adev.tolist() for c in curves],
                    "edf": [
                        [None if not math.isfinite(e) else float(e) for e in c.edf] for c in curves
                    ],
                }
            d[kind] = k
        out["sensors"][role] = d
    if truth:
        out["truth"] = truth
    out["warnings"] = warnings
    return out


def format_noise(
    sensors: dict[str, SensorNoise], truth: dict[str, Any], warnings, ci_level: float = CI_LEVEL
) -> str:
    """The table people read: each term per axis in SI and customary units."""
    lines = []
    for role, s in sensors.items():
        still = s.samples / s.fs if s.fs else 0.0
        lines.append(
            f"{role} ({s.name}, {s.chip}): {s.samples} of {s.total_samples} samples used, "
            f"{len(s.stretches)} still stretch(es), {still:.0f} s, {s.fs:.1f} Hz"
        )
        for kind, fits in s.fits.items():
            for term in ("white_noise_density", "bias_instability", "rate_random_walk"):
                unit, f = CUSTOMARY[kind][term]
                cells = []
                for ax, fit in enumerate(fits):
                    lo, hi = fit.ci[term]
                    v = fit.coeffs[term]
                    mark = "" if fit.resolved[term] else " (<=)"
                    cells.append(f"{AXES[ax]} {v * f:.3g} [{lo * f:.3g}, {hi * f:.3g}]{mark}")
                tr = truth.get(role, {}).get(kind, {}).get(term)
                t = f"   truth {tr[0] * f:.3g}" if tr else ""
                lines.append(f"  {kind:5s} {term:20s} {unit:14s} " + "  ".join(cells) + t)
            gm = truth.get(role, {}).get(kind, {}).get("gauss_markov") or {}
            if gm.get("sigma"):
                unit, f = CUSTOMARY[kind]["bias_instability"]
                lines.append(
                    f"  {kind:5s} truth also holds a Gauss-Markov wander of sigma "
                    f"{gm['sigma'] * f:.3g} {unit}, correlation {gm['correlation_s']:g} s "
                    "(no IEEE term: it shows as part white noise, bias instability and "
                    "random walk)"
                )
            n = [fit.coeffs["white_noise_density"] * DATASHEET_PER_IEEE for fit in fits]
            unit, f = CUSTOMARY[kind]["white_noise_density"]
            ds = "ug/sqrt(Hz)" if kind == "accel" else "mdps/sqrt(Hz)"
            fd = 1e6 / _G if kind == "accel" else _D * 1e3
            lines.append(
                f"  {kind:5s} as a datasheet's one-sided density: "
                + ", ".join(f"{AXES[i]} {v * fd:.3g}" for i, v in enumerate(n))
                + f" {ds}; Allan floor {FLICKER_FLOOR:.3f} B"
            )
    lines.append(
        f"intervals: {ci_level:.0%}; (<=) not resolved, only the upper bound means something"
    )
    lines += [f"warning: {w}" for w in warnings]
    return "\n".join(lines)


def fit_line(curve: AllanCurve, fit: TermFit, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """The fitted terms' Allan deviation over the taus the plot shows points at (those
    with an interval: ``edf`` finite), not beyond the data it was fitted to."""
    from common.noise_model import term_avar

    shown = curve.tau_s[np.isfinite(curve.edf)]
    if not len(shown):
        return np.zeros(0), np.zeros(0)
    tau = np.geomspace(shown.min(), shown.max(), n)
    return tau, np.sqrt(term_avar(tau, fit.coeffs))


def plot_noise(sensors: dict[str, SensorNoise], path: Path, ci_level: float = CI_LEVEL) -> None:
    """Allan deviation of every sensor and kind, the points with their intervals and the
    fitted terms' sum, one panel per sensor and kind."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plot needs matplotlib: pip install 'modbench[noise]'") from None
    from allantools import confidence_interval

    roles = [r for r, s in sensors.items() if s.fits]
    if not roles:
        raise ConfigError(
            f"{path}: nothing to plot: no sensor had a still stretch long enough to fit"
        )
    fig, axs = plt.subplots(len(roles), 2, figsize=(11, 4 * len(roles)), squeeze=False)
    for i, role in enumerate(roles):
        s = sensors[role]
        for j, kind in enumerate(KINDS):
            ax = axs[i][j]
            for a, (c, fit) in enumerate(zip(s.curves[kind], s.fits[kind], strict=True)):
                ok = np.isfinite(c.edf)
                lo = np.array(
                    [
                        confidence_interval(v, e, ci_level)[0]
                        for v, e in zip(c.adev[ok], c.edf[ok], strict=True)
                    ]
                )
                hi = np.array(
                    [
                        confidence_interval(v, e, ci_level)[1]
                        for v, e in zip(c.adev[ok], c.edf[ok], strict=True)
                    ]
                )
                line = ax.errorbar(
                    c.tau_s[ok],
                    c.adev[ok],
                    yerr=[c.adev[ok] - lo, hi - c.adev[ok]],
                    fmt="o",
                    ms=3,
                    label=f"{AXES[a]}",
                )
                ax.plot(*fit_line(c, fit), "-", color=line[0].get_color(), lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("tau (s)")
            ax.set_ylabel(f"Allan deviation ({'m/s^2' if kind == 'accel' else 'rad/s'})")
            ax.set_title(f"{role} ({s.chip}) {kind}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
