"""What the estimator concludes: biases, honest sigmas, and what the session could not see.

Observability is read off the filter's own information: the data's information
is the posterior's minus the prior's, so the filter can say what the biases would
be known to had the guessed priors (biases, sensor geometry, level) been four times
looser. A bias direction whose sigma would then grow by more than a factor of
two was pinned by a prior, not by the session; such directions are reported by
name (along the turntable axis, or all directions) with the physical reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from common.specs import DPH, G0
from estimator.filter import COARSE_ZERO_SIGMA, BiasEstimator
from estimator.moving_base import base_motion_notes
from estimator.passive import passive_notes, passive_unobservable

KINDS = ("accel", "gyro")
UNITS = {"accel": (1e-3 * G0, "mg"), "gyro": (DPH, "deg/h")}


@dataclass
class SensorResult:
    role: str
    accel_bias: np.ndarray
    accel_cov: np.ndarray
    gyro_bias: np.ndarray
    gyro_cov: np.ndarray
    temperature_c: float | None
    #: the sensor's identity and nominal mount M (columns: the sensor's axes in the bench's
    #: frame; a bench vector v reads M^T v in the sensor's axes)
    name: str = ""
    serial: str | None = None
    chip: str = ""
    odr_hz: float | None = None
    mount: np.ndarray = field(default_factory=lambda: np.eye(3))
    #: the biases' prior covariance, and the directions (unit rows, sensor axes) the
    #: session left prior-limited (see ``prior_limited_directions``)
    accel_prior_cov: np.ndarray | None = None
    gyro_prior_cov: np.ndarray | None = None
    accel_unresolved: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    gyro_unresolved: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: the gyro directions known only as well as Earth rate's horizontal part, which
    #: rests on the heading prior (``prior_limited_directions(heading_is_prior=True)``;
    #: the unobservable report names them): the table says so, the calibration applies
    #: them (known far better than the turn-on bound)
    gyro_heading_limited: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def sigma(self, kind: str) -> np.ndarray:
        return np.sqrt(np.diag(self.cov(kind)))

    def bias(self, kind: str) -> np.ndarray:
        return self.accel_bias if kind == "accel" else self.gyro_bias

    def cov(self, kind: str) -> np.ndarray:
        return self.accel_cov if kind == "accel" else self.gyro_cov

    def prior_cov(self, kind: str) -> np.ndarray:
        p = self.accel_prior_cov if kind == "accel" else self.gyro_prior_cov
        return self.cov(kind) if p is None else p

    def unresolved(self, kind: str) -> np.ndarray:
        return self.accel_unresolved if kind == "accel" else self.gyro_unresolved

    def resolution(self, kind: str, frame: str = "sensor") -> Resolution:
        """What the session measured of this bias, in the sensor's or the bench's axes."""
        return resolution_of(
            self.bias(kind),
            self.cov(kind),
            self.prior_cov(kind),
            self.unresolved(kind),
            self.mount if frame == "bench" else None,
        )


#: an axis whose bias sigma the session shrank to less than this fraction of its
#: prior's, and that no prior-limited direction leans on, is resolved
RESOLVED_RATIO = 0.5
#: ... a prior-limited direction leans on an axis when its component there is above
LEANS = 0.3


@dataclass
class Resolution:
    """A bias split into what the session measured and what its priors held.

    ``applied`` is the measured part (zero along each prior-limited direction): what a
    calibration file carries and ``bench apply`` subtracts. ``estimate`` is the
    filter's whole estimate, prior-pulled directions included (not a measurement).
    ``sigma``/``cov`` are those of the error left after applying ``applied``: the
    posterior's where resolved, the prior's along the prior-limited directions.
    ``ratio`` is posterior over prior sigma per axis; ``status`` per axis is
    "resolved" or "prior-limited". ``directions`` are the prior-limited unit
    directions in the same axes.
    """

    estimate: np.ndarray
    applied: np.ndarray
    cov: np.ndarray
    ratio: np.ndarray
    status: tuple[str, ...]
    directions: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))


def resolution_of(
    b: np.ndarray,
    P: np.ndarray,
    P0: np.ndarray,
    U: np.ndarray,
    mount: np.ndarray | None = None,
) -> Resolution:
    """Split bias ``b`` (posterior P, prior P0, prior-limited rows U, sensor axes);
    with ``mount`` (M: the sensor's axes as its columns, in the bench frame) in the
    bench's axes."""
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    if mount is not None:
        M = np.asarray(mount, dtype=float)
        b, P, P0 = M @ b, M @ P @ M.T, M @ P0 @ M.T
        U = U @ M.T
    Pi = np.eye(3) - U.T @ U  # projector on the resolved subspace (U orthonormal rows)
    Pi[np.abs(Pi) < 1e-12] = 0.0  # all directions unresolved: exactly nothing applied
    UU = U.T @ U
    applied = Pi @ b
    cov = Pi @ P @ Pi + UU @ P0 @ UU
    ratio = np.sqrt(np.diag(P) / np.diag(P0))
    lean = np.sqrt(np.sum(U**2, axis=0)) if len(U) else np.zeros(3)
    status = tuple(
        "resolved" if r < RESOLVED_RATIO and w < LEANS else "prior-limited"
        for r, w in zip(ratio, lean, strict=True)
    )
    return Resolution(np.asarray(b).copy(), applied, cov, ratio, status, U)


#: the table's status of an axis the calibration calls resolved but that leans on a
#: direction known only through the heading prior (``SensorResult.gyro_heading_limited``)
HEADING_PRIOR = "heading-prior"


def table_status(s: SensorResult, kind: str, frame: str = "sensor") -> tuple[str, ...]:
    """Per axis the table's status: the calibration's ("resolved", "prior-limited"), or
    HEADING_PRIOR for a resolved gyro axis that leans on a heading-limited direction."""
    status = s.resolution(kind, frame).status
    U = s.gyro_heading_limited if kind == "gyro" else np.zeros((0, 3))
    if not len(U):
        return status
    if frame == "bench":
        U = U @ s.mount.T
    lean = np.sqrt(np.sum(U**2, axis=0))
    return tuple(
        HEADING_PRIOR if st == "resolved" and w >= LEANS else st
        for st, w in zip(status, lean, strict=True)
    )


#: the units the table may be asked for (``bench replay --accel-unit/--gyro-unit``)
DISPLAY_UNITS = {"ug": 1e-6 * G0, "mg": 1e-3 * G0, "deg/h": DPH, "deg/s": math.pi / 180}


def display_unit(kind: str, magnitude: float) -> tuple[float, str]:
    """The unit people read a bias in, by its size: micro-g below 1 mg, else mg; deg/h
    below 5 deg/s (18000 deg/h), else deg/s (the MPU-6050's large offsets)."""
    if kind == "accel":
        return (1e-6 * G0, "ug") if magnitude < 1e-3 * G0 else (1e-3 * G0, "mg")
    return (DPH, "deg/h") if magnitude < 5 * math.pi / 180 else (math.pi / 180, "deg/s")


def table_decimals(sigmas: np.ndarray, digits: int = 3) -> int:
    """Decimals that show the smallest of ``sigmas`` (in the table's unit) to ``digits``
    significant digits: 3 for 1.41 deg/h, 6 for 0.000392 deg/s (at least 3, at most 9)."""
    x = np.asarray(sigmas, dtype=float)
    x = x[np.isfinite(x) & (x > 0)]
    if not len(x):
        return 3
    return int(min(9, max(3, digits - 1 - math.floor(math.log10(float(x.min()))))))


@dataclass
class Quantity:
    """One estimated quantity beyond the biases: value, 1-sigma, truth (simulation)."""

    value: np.ndarray
    sigma: np.ndarray
    unit: str  # SI
    truth: np.ndarray | None = None
    #: what the bench file said (value, 1-sigma), where it says something
    configured: tuple[float, float] | None = None
    #: whether the bench file trusts its value (False: a starting point only, the sigma
    #: "unknown"; for the encoder zero, ``BaseConfig.encoder_zero_known``)
    configured_known: bool = True

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "value": np.asarray(self.value).tolist(),
            "sigma": np.asarray(self.sigma).tolist(),
            "unit": self.unit,
        }
        if self.truth is not None:
            out["truth"] = np.asarray(self.truth).tolist()
        if self.configured is not None:
            out["configured"], out["configured_sigma"] = self.configured
        return out


#: the sensor geometry each filter carries: E in ``z = (I + E) M^T v + bias``
GEOMETRY_MATRICES = {"accel": "accel_scale_misalignment", "gyro": "gyro_scale_misalignment"}
#: the bench's geometry states reported (filter, state, JSON name, SI unit)
BENCH_STATES = (
    ("accel", "beta", "nonperpendicularity", "rad"),
    # the gyros see the play where the spin reverses (the plate stands while its horn
    # crosses it); the accelerometers see the plate's angle behind its encoder while it
    # turns: the play less the encoders' latency times the rate (one number to them)
    ("gyro", "backlash", "spin_backlash_half_play", "rad"),
    ("accel", "backlash", "spin_lag_while_turning", "rad"),
    ("gyro", "tilt_backlash", "tilt_backlash_half_play", "rad"),
    ("accel", "lever", "lever_arm_xy", "m"),
    ("accel", "lever_z", "lever_arm_z", "m"),
    ("accel", "tilt", "gravity_direction_in_base", "rad"),
    ("gyro", "dt_enc", "encoder_time_offset", "s"),
)


@dataclass
class EstimateResult:
    model: str
    base: str
    windows: int
    sensors: dict[str, SensorResult]
    unobservable: list[str]
    truth: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    session: str = ""
    sessions: int = 1
    #: role -> name -> Quantity (the sensors' scale/misalignment matrices)
    sensor_geometry: dict[str, dict[str, Quantity]] = field(default_factory=dict)
    #: name -> Quantity (the bench's geometry: two-axis benches)
    bench_geometry: dict[str, Quantity] = field(default_factory=dict)
    #: what limits a result and what the technician can do about it
    notes: list[str] = field(default_factory=list)
    #: estimated without the encoder (``estimator.passive``)
    passive: bool = False
    #: kind -> the joint covariance of every reported bias (``bias_covariance_of``)
    bias_covariance: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the unobservable directions as data (``unobservable_entries``)
    unobservable_entries: list[dict[str, Any]] = field(default_factory=list)
    #: the host time (ns) at which the reported biases hold: the last window's end
    valid_at_ns: int | None = None
    #: a moving base: its bias-corrected motion per window (``estimator.moving_base``)
    base_motion: dict[str, Any] | None = None
    #: the noise profile the filter used (``--noise FILE``), else "" (the datasheet's)
    noise_profile: str = ""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "model": self.model,
            "base": self.base,
            "passive": self.passive,
            "windows": self.windows,
            "sessions": self.sessions,
            "session": self.session,
            "sensors": {},
        }
        for role, s in self.sensors.items():
            out["sensors"][role] = {
                "accel_bias": s.accel_bias.tolist(),
                "accel_bias_sigma": s.sigma("accel").tolist(),
                "gyro_bias": s.gyro_bias.tolist(),
                "gyro_bias_sigma": s.sigma("gyro").tolist(),
                "accel_bias_cov": s.accel_cov.tolist(),
                "gyro_bias_cov": s.gyro_cov.tolist(),
                "temperature_c": s.temperature_c,
                "name": s.name,
                "serial": s.serial,
                "chip": s.chip,
            }
            out["sensors"][role].update(_resolution_json(s))
            for name, q in self.sensor_geometry.get(role, {}).items():
                out["sensors"][role][name] = q.to_json()
        if self.bench_geometry:
            out["geometry"] = {k: q.to_json() for k, q in self.bench_geometry.items()}
        if self.notes:
            out["notes"] = list(self.notes)
        out["unobservable"] = list(self.unobservable)
        out["unobservable_entries"] = self.unobservable_entries
        if self.bias_covariance:
            out["bias_covariance"] = self.bias_covariance
        out["valid_at_ns"] = self.valid_at_ns
        if self.base_motion is not None:
            out["base_motion"] = self.base_motion
        if self.truth:
            out["truth"] = {
                role: {k: np.asarray(v).tolist() for k, v in t.items()}
                for role, t in self.truth.items()
            }
        out["units"] = {"accel_bias": "m/s^2", "gyro_bias": "rad/s", "axes": "each sensor's own"}
        return out

    def table(self, units: dict[str, str] | None = None) -> str:
        """The human table: bias and 1-sigma in mg and deg/h, truth when known."""
        lines = []
        has_truth = bool(self.truth)
        head = (
            f"{'sensor':7s} {'quantity':14s} {'axis':4s} {'bias':>10s} {'1-sigma':>9s}"
            f" {'status':13s} {'post/prior':>10s}"
        )
        if has_truth:
            head += f" {'true':>10s} {'error/sigma':>11s}"
        lines.append(head)
        for role, s in self.sensors.items():
            for kind in KINDS:
                lines += self._bias_rows(role, s, kind, "sensor", units)
                if _needs_bench_rows(s, kind):
                    lines += self._bias_rows(role, s, kind, "bench", units)
        lines.append(
            "(status: resolved by the session, or prior-limited: held by the datasheet "
            "prior, not measured, and not applied by a calibration file"
            + (
                "; heading-prior: measured and applied, but known only as well as Earth "
                "rate's horizontal part, which rests on the heading prior (see below)"
                if any(
                    HEADING_PRIOR
                    in table_status(s, "gyro", "sensor") + table_status(s, "gyro", "bench")
                    for s in self.sensors.values()
                )
                else ""
            )
            + "; post/prior: the sigma's ratio to the prior's"
            + (
                "; axes x_T.., x_B..: the bench's frame"
                if any(_needs_bench_rows(s, k) for s in self.sensors.values() for k in KINDS)
                else ""
            )
            + ")"
        )
        if self.sensor_geometry:
            lines.append("")
            lines.append(
                "scale factor and cross-axis/misalignment, E in z = (I + E) M^T v + bias "
                "(ppm; row: sensor axis)"
            )
            for role, qs in self.sensor_geometry.items():
                for name, q in qs.items():
                    for i, ax in enumerate("xyz"):
                        cells = []
                        for j in range(3):
                            v, sg = q.value[i, j] * 1e6, q.sigma[i, j] * 1e6
                            c = f"{v:8.0f} +-{sg:5.0f}"
                            if q.truth is not None:
                                c += f" ({(q.value[i, j] - q.truth[i, j]) / q.sigma[i, j]:+5.1f}s)"
                            cells.append(c)
                        lines.append(f"{role:7s} {name.split('_')[0]:6s} {ax}  " + "  ".join(cells))
        if self.bench_geometry:
            lines.append("")
            lines.append("bench geometry:")
            for name, q in self.bench_geometry.items():
                scale, unit = _display_unit(q.unit, name)
                vals = ", ".join(
                    f"{v / scale:.4g} +- {sg / scale:.2g}"
                    + (f" (true {t / scale:.4g})" if q.truth is not None else "")
                    for v, sg, t in zip(
                        np.atleast_1d(q.value),
                        np.atleast_1d(q.sigma),
                        np.atleast_1d(q.truth if q.truth is not None else q.value),
                        strict=True,
                    )
                )
                if q.configured is not None:
                    c_val, c_sig = q.configured
                    vals += (
                        f" (bench file {c_val / scale:.4g} +- {c_sig / scale:.3g})"
                        if q.configured_known
                        else f" (bench file {c_val / scale:.4g}, sigma {c_sig / scale:.3g} "
                        "(unknown): found from gravity)"
                    )
                lines.append(f"  {name:28s} {vals} {unit}")
        if self.notes:
            lines.append("")
            lines += [f"note: {n}" for n in self.notes]
        if self.unobservable:
            lines.append("")
            which = "this session" if self.sessions == 1 else f"these {self.sessions} sessions"
            lines.append(f"not observable in {which} (sigmas above are the prior's):")
            lines += [f"  - {u}" for u in self.unobservable]
        return "\n".join(lines)

    def _bias_rows(
        self, role: str, s: SensorResult, kind: str, frame: str, units: dict[str, str] | None
    ) -> list[str]:
        r = s.resolution(kind, frame)
        status = table_status(s, kind, frame)
        sg = np.sqrt(
            np.diag(s.cov(kind) if frame == "sensor" else s.mount @ s.cov(kind) @ s.mount.T)
        )
        chosen = (units or {}).get(kind, "auto")
        if chosen in DISPLAY_UNITS:
            scale, unit = DISPLAY_UNITS[chosen], chosen
        else:
            scale, unit = display_unit(kind, float(np.max(np.abs(np.r_[r.estimate, sg]))))
        t = self.truth.get(role, {}).get(f"{kind}_bias")
        if t is not None and frame == "bench":
            t = s.mount @ np.asarray(t)
        label = f"{kind} ({unit})"
        names = "xyz" if frame == "sensor" else _bench_axes(role)
        d = table_decimals(sg / scale)
        rows = []
        for i, ax in enumerate(names):
            row = (
                f"{role:7s} {label:14s} {ax:4s} {r.estimate[i] / scale:10.{d}f} "
                f"{sg[i] / scale:9.{d}f} {status[i]:13s} {r.ratio[i]:10.3f}"
            )
            if t is not None:
                tt = np.asarray(t)[i]
                row += f" {tt / scale:10.{d}f} {(r.estimate[i] - tt) / sg[i]:11.2f}"
            rows.append(row)
        return rows

    def calibration_toml(self) -> str:
        """The calibration file (docs/calibration.md, format 2): SI units in key names;
        per sensor its identity, the measured biases (a prior-limited direction is not
        written as measured: ``*_bias_*`` hold the resolved part, the filter's whole
        estimate is beside them as ``*_bias_estimate_*``), sigmas, covariance, status,
        and on a two-axis bench the scale/misalignment matrices."""
        now = datetime.now(UTC).isoformat(timespec="seconds")
        sessions = [p.strip() for p in self.session.split(",") if p.strip()]
        out = [
            "# modbench calibration (docs/calibration.md): SI units in the key names;",
            "# each sensor's own (nominal) axes; correct a sample z (raw counts x LSB) with",
            "# v = (I + E)^-1 (z - bias), E the scale/misalignment matrix (zero if absent)",
            f"format = {CALIBRATION_FORMAT}",
            f'software = "modbench {_software_version()}"',
            f'created_utc = "{now}"',
            f'session = "{self.session}"',
            "sessions = [" + ", ".join(_q(p) for p in sessions) + "]",
            f'model = "{self.model}"',
            f'base = "{self.base}"',
            f"passive = {'true' if self.passive else 'false'}",
            "unobservable = [" + ", ".join(_q(u) for u in self.unobservable) + "]",
        ]
        if self.noise_profile:  # the filter's noise: `bench export` takes it from there
            out.append(f"noise_profile = {_q(self.noise_profile)}")
        if self.notes:
            out.append("notes = [" + ", ".join(_q(n) for n in self.notes) + "]")
        for role, s in self.sensors.items():
            out.append("")
            out.append(f"[{role}]")
            out.append(f"name = {_q(s.name or role)}")
            if s.serial:
                out.append(f"serial = {_q(s.serial)}")
            if s.chip:
                out.append(f"chip = {_q(s.chip)}")
            if s.odr_hz:
                out.append(f"odr_hz = {s.odr_hz:g}")
            out.append('frame = "sensor"  # the sensor\'s nominal axes; mount M: v_bench = M v')
            out.append(f"mount = {_mat(s.mount)}")
            for kind, unit in (("accel", "mps2"), ("gyro", "rad_s")):
                r = s.resolution(kind)
                out.append(f"{kind}_bias_{unit} = {_vec(r.applied)}")
                out.append(f"{kind}_bias_sigma_{unit} = {_vec(r.sigma)}")
                out.append(f"{kind}_bias_cov_{unit}_sq = {_mat(r.cov)}")
                out.append(f"{kind}_bias_status = [" + ", ".join(_q(x) for x in r.status) + "]")
                out.append(f"{kind}_bias_sigma_ratio = {_vec(r.ratio)}")
                if len(r.directions):
                    out.append(
                        f"# prior-limited: not measured, not in {kind}_bias_{unit}; the "
                        "filter's estimate, prior-pulled, for the record:"
                    )
                    out.append(f"{kind}_bias_unresolved_directions = {_mat(r.directions)}")
                    out.append(f"{kind}_bias_estimate_{unit} = {_vec(r.estimate)}")
                    out.append(f"{kind}_bias_estimate_sigma_{unit} = {_vec(s.sigma(kind))}")
            if s.temperature_c is not None:
                out.append(f"temperature_c = {s.temperature_c:.3f}")
            geo = self.sensor_geometry.get(role, {})
            if geo:
                out.append(
                    "# scale factor and cross-axis/misalignment E (rows: sensor axes): the "
                    "sensor reads z = (I + E) M^T v + bias for v in its mount frame, so"
                )
                out.append("# v = M (I + E)^-1 (z - bias); a term kept at its prior has its sigma")
            for name, q in geo.items():
                out.append(f"{name} = {_mat(q.value)}")
                out.append(f"{name}_sigma = {_mat(q.sigma)}")
        if self.bench_geometry:
            out.append("")
            out.append("[geometry]  # the bench's own, as this session found it")
            for name, q in self.bench_geometry.items():
                unit = {"rad": "rad", "m": "m", "s": "s"}.get(q.unit, q.unit)
                out.append(f"{name}_{unit} = {_vec(np.atleast_1d(q.value))}")
                out.append(f"{name}_sigma_{unit} = {_vec(np.atleast_1d(q.sigma))}")
        return "\n".join(out) + "\n"


#: the calibration file's format number (docs/calibration.md); files without one are 1
CALIBRATION_FORMAT = 2


def _software_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("modbench")
    except metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown"


def _resolution_json(s: SensorResult) -> dict[str, Any]:
    """Per bias: status and posterior/prior ratio per axis, the prior-limited directions
    (sensor and bench axes), and the measured part a calibration applies (SI)."""
    out: dict[str, Any] = {}
    for kind in KINDS:
        r, rb = s.resolution(kind), s.resolution(kind, "bench")
        out[f"{kind}_bias_status"] = list(r.status)
        out[f"{kind}_bias_sigma_ratio"] = r.ratio.tolist()
        out[f"{kind}_bias_applied"] = r.applied.tolist()
        out[f"{kind}_bias_applied_sigma"] = r.sigma.tolist()
        out[f"{kind}_bias_unresolved_directions"] = r.directions.tolist()
        out[f"{kind}_bias_bench"] = {
            "axes": list(_bench_axes(s.role)),
            "value": rb.estimate.tolist(),
            "sigma": np.sqrt(np.diag(s.mount @ s.cov(kind) @ s.mount.T)).tolist(),
            "status": list(rb.status),
            "sigma_ratio": rb.ratio.tolist(),
            "unresolved_directions": rb.directions.tolist(),
        }
    return out


def _bench_axes(role: str) -> tuple[str, str, str]:
    """The axes of the frame a sensor is mounted in: the plate's (T) or the base's (B)."""
    f = "T" if role == "rotor" else "B"
    return (f"x_{f}", f"y_{f}", f"z_{f}")


def _needs_bench_rows(s: SensorResult, kind: str) -> bool:
    """A prior-limited direction that is not a sensor axis smears over every sensor axis;
    in the bench's axes it is one row, and the resolved ones show."""
    U = s.unresolved(kind)
    if not 0 < len(U) < 3:  # none, or all directions: the sensor's axes say it all
        return False
    along_sensor_axis = all(np.max(np.abs(u)) > 0.99 for u in U)
    return not along_sensor_axis


def _display_unit(si: str, name: str) -> tuple[float, str]:
    if si == "rad":
        return math.pi / 180, "deg"
    if si == "m":
        return 1e-3, "mm"
    if si == "s":
        return 1e-3, "ms"
    return 1.0, si


def _mat(m: np.ndarray) -> str:
    return "[" + ", ".join(_vec(row) for row in np.asarray(m)) + "]"


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.9g}" for x in v) + "]"


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _axis_in_sensor(est: BiasEstimator, role: str) -> np.ndarray:
    imu = est.cfg.imu(role)
    return imu.mount_matrix.T @ np.array([0.0, 0.0, 1.0])


#: a bias direction whose sigma would grow by more than PRIOR_LIMITED_GROWTH if the
#: priors of the biases, geometry and level were PRIOR_LOOSENING times looser is
#: limited by those priors (a data-determined direction barely moves)
PRIOR_LOOSENING = 4.0
PRIOR_LIMITED_GROWTH = 1.5
#: ... and it counts only if the session shrank that direction's sigma by less than
#: this factor from the bias's own prior (a direction known to microunits, whose last
#: few percent a better level would sharpen, is resolved, not unobservable)
RESOLVED_SHRINK = 20.0
#: a gyro direction whose sigma grows by at least this fraction of the priors'
#: loosening is prior-limited whatever the data shrank it by
WHOLLY_PRIOR = 0.5
#: states that carry knowledge of the bench rather than a guess (gravity, Earth rate,
#: the measured lever arm, the encoder's resolution, the chips' bias-instability
#: process): their priors stay
KNOWLEDGE = {"g", "lever", "lever_z", "w", "e", "dphi", "dw_r", "dw_s", "bw_r", "bw_s"}


def _loosened(
    est: BiasEstimator, kind: str, heading_is_prior: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(posterior P, P had the bias and geometry priors been 10x looser), normalised;
    ``heading_is_prior``: Earth rate's heading-dependent part loosened too."""
    model = est.accel if kind == "accel" else est.gyro
    P0 = est.prior[kind][1]
    P = est.kf[kind].P
    d = np.sqrt(np.diag(P0))
    d[d == 0] = 1.0
    Pn = P / np.outer(d, d)
    P0n = P0 / np.outer(d, d)
    info_data = np.linalg.inv(Pn) - np.linalg.inv(P0n)
    loose = np.ones(len(d))
    for name, blk in model.L.blocks.items():
        if name not in KNOWLEDGE:
            loose[blk.sl] = PRIOR_LOOSENING
    P0l = P0n * np.outer(loose, loose)
    if heading_is_prior and kind == "gyro" and est.base == "still" and est.cfg.tilt is None:
        # Earth rate's horizontal part rests on a heading nobody measured (its prior
        # is as wide as itself): not knowledge. Loosen it too, the vertical part
        # (latitude) stays, so a bias seen only through it is named unobservable.
        sl = model.L["w"]
        c = model.C_NB
        level = c @ P0[sl, sl] @ c.T
        widen = np.diag([PRIOR_LOOSENING, PRIOR_LOOSENING, 1.0])
        P0l[sl, sl] = (c.T @ widen @ level @ widen @ c) / np.outer(d[sl], d[sl])
    Pl = np.linalg.inv(info_data + np.linalg.inv(P0l))
    return Pn * np.outer(d, d), Pl * np.outer(d, d)


def prior_limited_directions(
    est: BiasEstimator, kind: str, role: str, heading_is_prior: bool = False
) -> list[tuple[float, np.ndarray]]:
    """The bias directions (sensor axes) of one sensor that its priors, not the
    session, determined: (growth of the variance had the priors been looser, direction).

    ``heading_is_prior``: count Earth rate's heading-dependent part as a prior too (the
    unobservable report does: the gyro along a horizontal axis is known only through
    it; the calibration's resolved/prior-limited status does not, since that bias is
    still known far better than its turn-on bound and is worth applying)."""
    model = est.accel if kind == "accel" else est.gyro
    P, Pl = _loosened(est, kind, heading_is_prior)
    G = model.bias_selector(role)
    Pb, Plb = G @ P @ G.T, G @ Pl @ G.T
    P0b = G @ est.prior[kind][1] @ G.T
    Lc = np.linalg.cholesky(Pb)
    Li = np.linalg.inv(Lc)
    lam, U = np.linalg.eigh(Li @ Plb @ Li.T)
    dirs = []
    for i in range(3):
        v = Lc @ U[:, i]
        shrink = math.sqrt(float(v @ P0b @ v) / float(v @ Pb @ v))
        # prior-limited: grows with looser priors and was not shrunk far by the data;
        # or grows at least half as fast as the priors loosen, however far the data
        # shrank it (the gyro along a horizontal axis: known only as well as Earth
        # rate's heading-dependent part, though that is 100x the turn-on bound)
        wholly = (
            heading_is_prior and kind == "gyro" and lam[i] > (WHOLLY_PRIOR * PRIOR_LOOSENING) ** 2
        )
        if lam[i] > PRIOR_LIMITED_GROWTH**2 and (shrink < RESOLVED_SHRINK or wholly):
            dirs.append((float(lam[i]), v))
    return dirs


def _orthonormal(dirs: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """The prior-limited directions as orthonormal rows (the subspace they span)."""
    if not dirs:
        return np.zeros((0, 3))
    Q, _ = np.linalg.qr(np.array([v / np.linalg.norm(v) for _, v in dirs]).T)
    return Q.T.copy()


def unobservable_directions(est: BiasEstimator) -> list[str]:
    """Name each bias direction the session could not pin down beyond its priors.

    The test: with the priors of the biases and of the sensor geometry ten times
    looser, would the bias's sigma in that direction grow by more than
    PRIOR_LIMITED_GROWTH, and had the session shrunk it by less than RESOLVED_SHRINK?
    Then the data did not determine it; the prior did. The text of
    ``unobservable_entries`` (one computation: the sigmas are the same numbers).
    """
    return unobservable_text(unobservable_entries(est))


def unobservable_text(entries: list[dict[str, Any]]) -> list[str]:
    """One line per prior-limited direction of ``unobservable_entries``, one per sensor
    and kind when all three are, or when the two across the turntable axis are for one
    reason (its sigma: the largest of them)."""
    out: list[str] = []
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for e in entries:
        groups.setdefault((e["kind"], e["sensor"]), []).append(e)
    for (kind, role), group in groups.items():
        scale, unit = UNITS[kind]
        what = "accelerometer" if kind == "accel" else "gyro"
        if len(group) == 3:
            sig = max(e["sigma"] for e in group) / scale
            out.append(
                f"{role} {what} bias, all directions (sigma up to {sig:.3g} {unit}, "
                f"prior-limited): {group[0]['reason']}"
            )
            continue
        across = [e for e in group if not e["along_turntable_axis"]]
        if len(across) == 2 and across[0]["reason"] == across[1]["reason"]:
            sig = max(e["sigma"] for e in across) / scale
            out.append(
                f"{role} {what} bias across the turntable axis (sigma up to {sig:.3g} "
                f"{unit}, prior-limited): {across[0]['reason']}"
            )
            group = [e for e in group if e["along_turntable_axis"]]
        for e in group:
            where = (
                "along the turntable axis"
                if e["along_turntable_axis"]
                else "direction [" + ", ".join(f"{c:+.2f}" for c in e["direction"]) + "]"
            )
            out.append(
                f"{role} {what} bias {where} (sigma {e['sigma'] / scale:.3g} {unit}, "
                f"prior-limited): {e['reason']}"
            )
    return out


def _reason(
    est: BiasEstimator,
    role: str,
    kind: str,
    gravity_along_axis: bool,
    *,
    all_dirs: bool,
    along: bool = False,
    heading_only: bool = False,
) -> str:
    if kind == "accel":
        if gravity_along_axis:
            return (
                "gravity lies along the turntable axis, so turning the plate does not "
                "modulate it and the bias cannot be told from the sensor's own scale, "
                "cross-axis and mount errors times g; bench calibrate adds a session with "
                "the axis the other way up and estimates both (or bench replay UP.mcap "
                "DOWN.mcap); a bench with a tilt axis ([tilt]) resolves it in one session"
            )
        if along:
            return (
                "the specific force along the axis is not modulated by turning; only "
                "|f| = g and the level prior constrain it"
            )
        return "limited by the mount and scale-factor prior"
    if est.passive and along and role == "rotor":
        return (
            "passive (no encoder): the rotor's along-axis rate is spent on the plate's "
            "turn, so its bias only makes the integrated angle drift, which nothing "
            "demodulated here shows"
        )
    if est.passive and role == "stator" and not along:
        return (
            "passive (no encoder): the stator's bias across the axis rests on the heading "
            "prior of the horizontal Earth rate: without the plate's angle it is not found "
            "by gyrocompassing (the active estimate's encoder gives the angle)"
        )
    if est.base != "still" and along:
        return "no Earth-rate knowledge (moving base): the rate along the axis is unknown"
    if not est.reversed_direction and along:
        return (
            "the plate turned one way only, so the bias cannot be told from the axis "
            "scale factor; the plate must reverse within the session (the carousel "
            "profile, CW/CCW, run for longer than its first leg)"
        )
    if along:
        return (
            "the base rate along the axis is not known well enough (Earth rate's "
            "horizontal part depends on the unknown heading)"
        )
    if role == "stator":
        return "the stator is not modulated; its bias is tied to the base rate and its mount"
    if heading_only:
        return (
            "known only as well as Earth rate's horizontal part, which rests on the "
            "heading prior (nobody measured the heading): the plate must turn the sensor "
            "to modulate it"
        )
    return "too short a session to move it far from the prior"


def result_from(
    est: BiasEstimator, truth: dict[str, dict[str, np.ndarray]] | None = None, session: str = ""
) -> EstimateResult:
    sensors = {}
    for role in est.roles():
        ab, aP = est.bias(role, "accel")
        gb, gP = est.bias(role, "gyro")
        imu = est.cfg.imu(role)
        priors = {}
        for kind in KINDS:
            G = (est.accel if kind == "accel" else est.gyro).bias_selector(role)
            priors[kind] = G @ est.prior[kind][1] @ G.T
        sensors[role] = SensorResult(
            role,
            ab,
            aP,
            gb,
            gP,
            est.temperature(role),
            name=imu.name,
            serial=imu.serial,
            chip=imu.chip,
            odr_hz=float(imu.odr_hz),
            mount=imu.mount_matrix,
            accel_prior_cov=priors["accel"],
            gyro_prior_cov=priors["gyro"],
            accel_unresolved=_orthonormal(prior_limited_directions(est, "accel", role)),
            gyro_unresolved=_orthonormal(prior_limited_directions(est, "gyro", role)),
            gyro_heading_limited=_orthonormal(
                prior_limited_directions(est, "gyro", role, heading_is_prior=True)
            ),
        )
    truth = truth or {}
    sensor_geometry: dict[str, dict[str, Quantity]] = {}
    bench_geometry: dict[str, Quantity] = {}
    if est.cfg.tilt is not None:  # a full calibration: say what the geometry came to
        for role in est.roles():
            sensor_geometry[role] = {}
            for kind, name in GEOMETRY_MATRICES.items():
                sl = est._models[kind].L[f"E_{role[0]}"]
                kf = est.kf[kind]
                t = truth.get(role, {}).get(f"{kind}_E")
                sensor_geometry[role][name] = Quantity(
                    kf.x[sl].reshape(3, 3),
                    np.sqrt(np.diag(kf.P)[sl]).reshape(3, 3),
                    "1",
                    None if t is None else np.asarray(t, dtype=float).reshape(3, 3),
                )
        for kind, state, name, unit in BENCH_STATES:
            L = est._models[kind].L
            if state not in L:
                continue
            kf = est.kf[kind]
            t = truth.get("bench", {}).get(name)
            bench_geometry[name] = Quantity(
                kf.x[L[state]].copy(),
                np.sqrt(np.diag(kf.P)[L[state]]),
                unit,
                None if t is None else np.atleast_1d(np.asarray(t, dtype=float)),
            )
    entries = unobservable_entries(est)
    notes = _stator_level_note(est) if est.cfg.tilt is not None else []
    if "zero" in est.accel.L:  # a horizontal axis: where gravity put the encoder's zero
        q = encoder_zero_of(est, truth.get("bench", {}).get("encoder_zero"))
        bench_geometry["encoder_zero"] = q
        notes += _encoder_zero_note(est, q)
    if est.passive:
        notes += passive_notes(est)
    if len(est.base_motion) and est.model_name == "two-sensor":
        notes += base_motion_notes(est.base_motion, np.array([0.0, 0.0, 1.0]))
    return EstimateResult(
        model=est.model_name,
        base=est.base,
        windows=est.windows,
        sessions=est.sessions,
        sensors=sensors,
        unobservable=unobservable_text(entries)
        + (passive_unobservable(est) if est.passive and not _stator_gyro_across(entries) else []),
        truth=truth,
        session=session,
        sensor_geometry=sensor_geometry,
        bench_geometry=bench_geometry,
        notes=notes,
        passive=est.passive,
        bias_covariance=bias_covariance_of(est),
        unobservable_entries=entries,
        valid_at_ns=est.last_t_ns,
        base_motion=est.base_motion.to_json() if len(est.base_motion) else None,
        noise_profile=est.noise.source if getattr(est, "noise", None) is not None else "",
    )


#: the encoder zero's estimate is reported as a discrepancy when it is this many of its
#: sigmas from the bench file's value
ZERO_DISCREPANCY_SIGMAS = 3.0


def encoder_zero_of(est: BiasEstimator, truth: float | None = None) -> Quantity:
    """The encoder zero's estimate (a horizontal axis): its angle from up (x_B) about the
    turntable axis, rad, wrapped to +-pi, with the bench file's value beside it."""
    sl = est.accel.L["zero"]
    kf = est.kf["accel"]
    value = math.remainder(float(kf.x[sl][0]), 2 * math.pi)
    b = est.cfg.base
    return Quantity(
        np.array([value]),
        np.sqrt(np.diag(kf.P)[sl]),
        "rad",
        None if truth is None else np.atleast_1d(np.asarray(truth, dtype=float)),
        configured=(math.radians(b.encoder_zero_deg), math.radians(b.encoder_zero_sigma_deg)),
        configured_known=b.encoder_zero_known,
    )


def _encoder_zero_note(est: BiasEstimator, q: Quantity) -> list[str]:
    """Say where the zero is when the bench file did not say, or said otherwise."""
    value, sigma = float(q.value[0]), float(q.sigma[0])
    assert q.configured is not None
    cfg_value, cfg_sigma = q.configured
    off = math.remainder(value - cfg_value, 2 * math.pi)
    d = math.degrees
    where = f"{d(value):.2f} +- {d(sigma):.2f} deg from up about the turntable axis"
    # (twice its sigma: the zero and the rotor's own mount about the axis are one
    # rotation to the data, so the sigma is the mount prior's, counted once here)
    fix = (
        f"set [base] encoder_zero_deg = {d(value):.1f} and encoder_zero_sigma_deg = "
        f"{max(2 * d(sigma), 1.0):.1f} in the bench file"
    )
    if not q.configured_known:
        return [
            f"the encoder's zero is {where}, found from gravity (the bench file gives "
            f"{d(cfg_value):g} deg, sigma {d(cfg_sigma):g} (unknown), [base] "
            f"encoder_zero_deg and encoder_zero_sigma_deg: a starting point only); the "
            f"estimate accounts for it; {fix}"
        ]
    coarse = getattr(est, "coarse_zero", None)
    if coarse is not None:
        c_off = math.remainder(coarse - cfg_value, 2 * math.pi)
        held = abs(math.remainder(coarse - value, 2 * math.pi))
        if held > ZERO_DISCREPANCY_SIGMAS * math.hypot(sigma, COARSE_ZERO_SIGMA):
            # the file's sigma was too tight for the filter to move it: the biases (the
            # stator's above all) took the difference up; say so rather than trust them
            return [
                f"the bench file's encoder zero, {d(cfg_value):g} +- {d(cfg_sigma):g} deg "
                f"([base] encoder_zero_deg), disagrees with gravity: the rotor's readings "
                f"put it at {d(coarse):.1f} deg ({d(c_off):+.1f} deg off, to about "
                f"{d(COARSE_ZERO_SIGMA):g} deg); the estimate held to the file's value, so "
                "the biases (the stator's above all) carry the difference and their sigmas "
                "are not to be trusted; set encoder_zero_deg to it, or widen "
                "encoder_zero_sigma_deg (180: unknown), and replay"
            ]
    if abs(off) <= ZERO_DISCREPANCY_SIGMAS * sigma:
        return []
    return [
        f"the encoder's zero is {where}, {d(off):+.2f} deg from the bench file's "
        f"{d(cfg_value):g} +- {d(cfg_sigma):g} deg ([base] encoder_zero_deg): found from "
        f"gravity and corrected for in this estimate; {fix}"
    ]


def bias_covariance_of(est: BiasEstimator) -> dict[str, dict[str, Any]]:
    """Per kind, the joint covariance of every reported bias, rotor and stator together
    (they are strongly correlated on several benches: each is measured against the
    other), SI, each sensor's own axes, in the order of ``order``."""
    out = {}
    for kind in KINDS:
        G = np.vstack([est.bias_selector(role, kind) for role in est.roles()])
        C = G @ est.kf[kind].P @ G.T
        out[kind] = {
            "order": [f"{role} {ax}" for role in est.roles() for ax in "xyz"],
            "matrix": ((C + C.T) / 2).tolist(),
            "unit": "(m/s^2)^2" if kind == "accel" else "(rad/s)^2",
        }
    return out


def _stator_gyro_across(entries: list[dict[str, Any]]) -> bool:
    """Whether ``entries`` already name a stator gyro direction across the axis."""
    return any(
        e["sensor"] == "stator" and e["kind"] == "gyro" and not e["along_turntable_axis"]
        for e in entries
    )


def unobservable_entries(est: BiasEstimator) -> list[dict[str, Any]]:
    """``unobservable_directions`` as data: per prior-limited direction its sensor,
    kind, unit direction (the sensor's own axes), sigma (SI) and the reason."""
    out: list[dict[str, Any]] = []
    gravity_along_axis = est.cfg.tilt is None and all(abs(d[2]) > 0.9 for d in est.gravity_dirs)
    for kind in KINDS:
        model = est.accel if kind == "accel" else est.gyro
        P = _loosened(est, kind)[0]
        for role in est.roles():
            dirs = prior_limited_directions(est, kind, role, heading_is_prior=True)
            if not dirs:
                continue
            axis = _axis_in_sensor(est, role)
            G = model.bias_selector(role)
            Pb = G @ P @ G.T
            # prior-limited only because Earth rate's heading part counts as a prior
            without = _orthonormal(prior_limited_directions(est, kind, role))
            for _lam, v in dirs:
                v = v / np.linalg.norm(v)
                along = len(dirs) < 3 and abs(float(v @ axis)) > 0.9
                heading_only = float(np.linalg.norm(without @ v)) < 0.5
                out.append(
                    {
                        "sensor": role,
                        "kind": kind,
                        "direction": v.tolist(),
                        "along_turntable_axis": bool(abs(float(v @ axis)) > 0.9),
                        "sigma": math.sqrt(float(v @ Pb @ v)),
                        "unit": "m/s^2" if kind == "accel" else "rad/s",
                        "reason": _reason(
                            est,
                            role,
                            kind,
                            gravity_along_axis,
                            all_dirs=len(dirs) == 3,
                            along=along,
                            heading_only=heading_only,
                        ),
                    }
                )
    return out


def _stator_level_note(est: BiasEstimator) -> list[str]:
    """On a two-axis bench the stator turns about the tilt axis only: its response to a
    force along that axis (E_s[:, y]) is never excited, and gravity's small component
    along a tilt axis off level makes that a bias. Say so when it costs much."""
    if est.model_name != "two-sensor" or "tilt" not in est.accel.L:
        return []
    L = est.accel.L
    kf = est.kf["accel"]
    G = est.bias_selector("stator", "accel")
    ycol = np.arange(L["E_s"].start, L["E_s"].stop)[[1, 4, 7]]
    Pbb = G @ kf.P @ G.T
    PbE = G @ kf.P[:, ycol]
    PEE = kf.P[np.ix_(ycol, ycol)]
    known = Pbb - PbE @ np.linalg.solve(PEE, PbE.T)
    s_now = math.sqrt(float(np.max(np.diag(Pbb))))
    s_known = math.sqrt(max(float(np.max(np.diag(known))), 0.0))
    if s_now < 1.5 * s_known:
        return []
    f = est.accel.specific_force(kf.x)
    elev = math.degrees(math.asin(float(f[1] / np.linalg.norm(f))))
    ug = 1e-6 * G0
    return [
        f"the stator's accelerometer bias is limited to {s_now / ug:.0f} ug (it would be "
        f"{s_known / ug:.0f} ug) by its response along the tilt axis, which the tilt never "
        f"excites, times gravity's component along that axis: the tilt axis is "
        f"{abs(elev):.2f} deg off level; level it (shim the tilt servo's bracket) to "
        "better than 0.1 deg"
    ]
