"""A calibration file, loaded and applied to sample arrays (docs/calibration.md).

The model, per sensor and per triad (accelerometer, gyro), in the sensor's nominal
axes: the sensor reads ``z = (I + E) v + b`` (``z`` raw counts times the LSB, SI),
so the corrected value is ``v = (I + E)^-1 (z - b)``; ``mount`` M (its columns: the
sensor's axes in the bench's frame) turns ``v`` into the bench's frame, ``M v``.
``b`` holds only what the sessions measured: a prior-limited direction is not in it (the file's
``*_bias_estimate_*`` keys keep the filter's whole estimate for the record).

Format 1 files (before the format key: the biases, sigmas and, from a two-axis
bench, ``*_scale_misalignment``) still load.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError

#: formats this reader understands
FORMATS = (1, 2)
UNITS = {"accel": "mps2", "gyro": "rad_s"}
#: the noise figures a calibration may carry (SI; the white-noise densities are the
#: continuous-time ones, the Allan deviation at 1 s; the random walks the bias's)
NOISE_KEYS = ("accel_noise_density", "accel_random_walk", "gyro_noise_density", "gyro_random_walk")


class CalibrationError(ConfigError):
    """A calibration file that cannot be used: names the file, the key, what is allowed."""


@dataclass(frozen=True)
class TriadCalibration:
    """One triad's correction: bias (SI), its 1-sigma and covariance, E (3x3)."""

    bias: np.ndarray
    sigma: np.ndarray
    cov: np.ndarray
    E: np.ndarray
    E_sigma: np.ndarray | None
    status: tuple[str, ...]

    def correct(self, z: np.ndarray) -> np.ndarray:
        """(n, 3) SI readings -> (n, 3) corrected, sensor axes: (I + E)^-1 (z - b)."""
        z = np.asarray(z, dtype=float)
        A = np.eye(3) + self.E
        return np.linalg.solve(A, (z - self.bias).T).T

    def distort(self, v: np.ndarray) -> np.ndarray:
        """The inverse: what the sensor reads for the true value v, (I + E) v + b."""
        return np.asarray(v, dtype=float) @ (np.eye(3) + self.E).T + self.bias


@dataclass(frozen=True)
class SensorCalibration:
    role: str
    name: str
    serial: str | None
    chip: str | None
    odr_hz: float | None
    mount: np.ndarray
    accel: TriadCalibration
    gyro: TriadCalibration
    temperature_c: float | None
    #: measured noise figures (``[<role>.noise]``, SI, Kalibr's conventions), if any
    noise: dict[str, float] = field(default_factory=dict)

    def triad(self, kind: str) -> TriadCalibration:
        return self.accel if kind == "accel" else self.gyro

    def apply(
        self, accel: np.ndarray, gyro: np.ndarray, frame: str = "sensor"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Correct (n, 3) SI accelerometer and gyro samples; ``frame="bench"`` turns the
        result into the bench's frame (the plate's for the rotor, the base's for the stator)."""
        a, g = self.accel.correct(accel), self.gyro.correct(gyro)
        if frame == "bench":
            return a @ self.mount.T, g @ self.mount.T
        if frame != "sensor":
            raise ValueError(f"frame {frame!r}: allowed: sensor, bench")
        return a, g

    def apply_raw(
        self,
        raw_accel: np.ndarray,
        accel_lsb: float,
        raw_gyro: np.ndarray,
        gyro_lsb: float,
        frame: str = "sensor",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Correct raw counts (n, 3) given their LSB (SI per count)."""
        return self.apply(
            np.asarray(raw_accel, dtype=float) * accel_lsb,
            np.asarray(raw_gyro, dtype=float) * gyro_lsb,
            frame,
        )


@dataclass(frozen=True)
class Calibration:
    source: str
    format: int
    created_utc: str
    software: str
    sessions: tuple[str, ...]
    model: str
    base: str
    sensors: dict[str, SensorCalibration]
    unobservable: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    geometry: dict[str, list[float]] = field(default_factory=dict)
    #: the `bench noise --json` profile the estimate used, as written (else "")
    noise_profile: str = ""

    def sensor(self, key: str) -> SensorCalibration:
        """By role, name or serial."""
        for s in self.sensors.values():
            if key in (s.role, s.name, s.serial):
                return s
        allowed = ", ".join(
            sorted({x for s in self.sensors.values() for x in (s.role, s.name, s.serial) if x})
        )
        raise CalibrationError(f"{self.source}: no sensor {key!r}; allowed: {allowed}")

    def for_imu(self, name: str, role: str, serial: str | None) -> SensorCalibration:
        """The entry for a recorded IMU: by serial when both carry one, else by name/role;
        a serial that differs is refused (that calibration is another sensor's)."""
        for s in self.sensors.values():
            if serial and s.serial and s.serial == serial:
                return s
        for s in self.sensors.values():
            if name in (s.name, s.role) or role == s.role:
                if serial and s.serial and s.serial != serial:
                    raise CalibrationError(
                        f"{self.source}: [{s.role}] serial {s.serial!r} is not the recorded "
                        f"IMU {name!r}'s serial {serial!r}: another sensor's calibration"
                    )
                return s
        raise CalibrationError(
            f"{self.source}: no calibration for IMU {name!r} (role {role}); "
            f"has: {', '.join(self.sensors)}"
        )


def load_calibration(path: str | Path) -> Calibration:
    """Read and check a calibration file (format 1 or 2)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such calibration file") from None
    except UnicodeDecodeError:
        raise CalibrationError(f"{p}: not a calibration file (not UTF-8 text)") from None
    except OSError as e:
        raise CalibrationError(f"{p}: cannot be read ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{p}: not a calibration file (TOML: {e})") from None
    return parse_calibration(doc, str(p))


def parse_calibration(doc: dict[str, Any], source: str) -> Calibration:
    fmt = doc.get("format", 1)
    if fmt not in FORMATS:
        raise CalibrationError(
            f"{source}: format: {fmt!r} is not allowed; allowed: "
            f"{', '.join(map(str, FORMATS))} (a newer modbench wrote it?)"
        )
    sensors: dict[str, SensorCalibration] = {}
    for role, t in doc.items():
        if not isinstance(t, dict) or role == "geometry":
            continue
        if "accel_bias_mps2" not in t and "gyro_bias_rad_s" not in t:
            continue
        sensors[role] = _sensor(role, t, source)
    if not sensors:
        raise CalibrationError(
            f"{source}: no sensor table with accel_bias_mps2 / gyro_bias_rad_s: "
            "not a modbench calibration file"
        )
    sess = doc.get("sessions")
    if sess is None:
        sess = [x.strip() for x in str(doc.get("session", "")).split(",") if x.strip()]
    geometry = {
        k: [float(x) for x in np.atleast_1d(v)]
        for k, v in doc.get("geometry", {}).items()
        if isinstance(v, list | int | float)
    }
    return Calibration(
        source=source,
        format=int(fmt),
        created_utc=str(doc.get("created_utc", "")),
        software=str(doc.get("software", "")),
        sessions=tuple(str(x) for x in sess),
        model=str(doc.get("model", "")),
        base=str(doc.get("base", "")),
        sensors=sensors,
        unobservable=tuple(str(x) for x in doc.get("unobservable", [])),
        notes=tuple(str(x) for x in doc.get("notes", [])),
        geometry=geometry,
        noise_profile=str(doc.get("noise_profile", "")),
    )


def _array(t: dict[str, Any], key: str, shape: tuple[int, ...], where: str, default=None):
    v = t.get(key, default)
    if v is None:
        raise CalibrationError(f"{where}.{key}: missing (required)")
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}.{key}: expected numbers of shape {shape}") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise CalibrationError(
            f"{where}.{key}: expected finite numbers of shape {shape}, found {v!r}"
        )
    return a


def _sensor(role: str, t: dict[str, Any], source: str) -> SensorCalibration:
    where = f"{source}: {role}"
    triads = {}
    for kind, unit in UNITS.items():
        b = _array(t, f"{kind}_bias_{unit}", (3,), where, [0.0, 0.0, 0.0])
        sg = _array(t, f"{kind}_bias_sigma_{unit}", (3,), where)
        cov = (
            _array(t, f"{kind}_bias_cov_{unit}_sq", (3, 3), where)
            if f"{kind}_bias_cov_{unit}_sq" in t
            else np.diag(sg**2)
        )
        name = f"{kind}_scale_misalignment"
        E = _array(t, name, (3, 3), where) if name in t else np.zeros((3, 3))
        Es = _array(t, f"{name}_sigma", (3, 3), where) if f"{name}_sigma" in t else None
        if np.any(np.abs(E) > 0.5):
            raise CalibrationError(
                f"{where}.{name}: terms up to {np.max(np.abs(E)):.3g}; allowed: below 0.5 "
                "(a scale or misalignment error, not a matrix of the sensor's axes)"
            )
        status = tuple(str(x) for x in t.get(f"{kind}_bias_status", ["resolved"] * 3))
        triads[kind] = TriadCalibration(b, sg, cov, E, Es, status)
    mount = _array(t, "mount", (3, 3), where) if "mount" in t else np.eye(3)
    temp = t.get("temperature_c")
    noise_t = t.get("noise", {})
    if not isinstance(noise_t, dict):
        raise CalibrationError(f"{where}.noise: expected a table [{role}.noise]")
    noise = {}
    for k, v in noise_t.items():
        if k not in NOISE_KEYS:
            raise CalibrationError(
                f"{where}.noise.{k}: unknown key; allowed: {', '.join(NOISE_KEYS)}"
            )
        ok = isinstance(v, int | float) and not isinstance(v, bool)
        if not ok or not math.isfinite(v) or v <= 0:
            raise CalibrationError(f"{where}.noise.{k}: expected a number above 0, found {v!r}")
        noise[k] = float(v)
    return SensorCalibration(
        role=role,
        name=str(t.get("name", role)),
        serial=str(t["serial"]) if "serial" in t else None,
        chip=str(t["chip"]) if "chip" in t else None,
        odr_hz=float(t["odr_hz"]) if isinstance(t.get("odr_hz"), int | float) else None,
        mount=mount,
        accel=triads["accel"],
        gyro=triads["gyro"],
        temperature_c=float(temp) if isinstance(temp, int | float) else None,
        noise=noise,
    )
