"""`bench export`: a calibration in the files other tools read, and a recording as ROS 2.

* Kalibr ``imu.yaml``: the noise densities and bias random walks (Kalibr's units).
* OpenVINS ``kalibr_imu_chain.yaml``: the same noise, and the intrinsics ``Tw``,
  ``R_IMUtoGYRO``, ``Ta``, ``R_IMUtoACC`` (``model: kalibr``, upper-triangular T).
* imucal: a ``TurntableCalibrationInfo`` JSON (``imucal.load_calibration_info``).
* ROS 2: a recording's samples as ``sensor_msgs/msg/Imu``, one message per sample.

Noise figures: the calibration file's ``[<role>.noise]`` table where a noise
analysis wrote one, else the chip's datasheet figures (``common.specs``; the export
says which, figure by figure).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.calibration import Calibration, CalibrationError, SensorCalibration, load_calibration
from common.specs import CHIP_SPECS

FORMATS = ("kalibr", "openvins", "imucal")
#: Kalibr's keys: (our noise-figure name, unit as Kalibr writes it, what it is)
KALIBR_KEYS = {
    "accelerometer_noise_density": ("accel_noise_density", "m/s^2/sqrt(Hz)", "white noise"),
    "accelerometer_random_walk": ("accel_random_walk", "m/s^3/sqrt(Hz)", "bias diffusion"),
    "gyroscope_noise_density": ("gyro_noise_density", "rad/s/sqrt(Hz)", "white noise"),
    "gyroscope_random_walk": ("gyro_random_walk", "rad/s^2/sqrt(Hz)", "bias diffusion"),
}


@dataclass(frozen=True)
class NoiseFigure:
    value: float  # SI
    source: str  # "measured (...)" or "datasheet default (...)"


#: `bench noise --json` terms -> ours
NOISE_TERMS = {"white_noise_density": "noise_density", "rate_random_walk": "random_walk"}


def load_noise_profile(path: str | Path) -> dict[str, Any]:
    """A `bench noise --json` file (format ``modbench noise 1``)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such noise file") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CalibrationError(f"{p}: not a noise profile (bench noise --json): {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != "modbench noise 1":
        fmt = doc.get("format") if isinstance(doc, dict) else None
        raise CalibrationError(
            f"{p}: format: {fmt!r} is not allowed; allowed: 'modbench noise 1' (bench noise --json)"
        )
    doc["_source"] = str(p)
    return doc


def _profile_figures(profile: dict[str, Any], role: str, name: str) -> dict[str, NoiseFigure]:
    """What a noise profile measured of this sensor: per figure, the largest of the axes
    whose term it resolved (a conservative scalar, as Kalibr takes one per triad)."""
    sensors = profile.get("sensors", {})
    entry = sensors.get(role)
    if entry is None:
        entry = next((v for v in sensors.values() if v.get("name") == name), None)
    out: dict[str, NoiseFigure] = {}
    if not isinstance(entry, dict):
        return out
    for kind in ("accel", "gyro"):
        k = entry.get(kind)
        if not isinstance(k, dict):
            continue
        for term, ours in NOISE_TERMS.items():
            vals, res = k.get(term, []), k.get(f"{term}_resolved", [])
            good = [
                float(v)
                for v, r in zip(vals, res, strict=False)
                if r and isinstance(v, int | float) and math.isfinite(v) and v > 0
            ]
            if good:
                out[f"{kind}_{ours}"] = NoiseFigure(
                    max(good), f"measured (bench noise, {profile['_source']}; largest axis)"
                )
    return out


def noise_figures(
    cal: Calibration, s: SensorCalibration, profile: dict[str, Any] | None = None
) -> dict[str, NoiseFigure]:
    """The four noise figures of one sensor, SI, each with where it came from: a noise
    profile (`bench noise --json`) where it resolved the term, else the calibration's
    ``[<role>.noise]``, else the datasheet."""
    measured = s.noise
    from_profile = _profile_figures(profile, s.role, s.name) if profile is not None else {}
    out: dict[str, NoiseFigure] = {}
    spec = CHIP_SPECS.get(s.chip or "")
    for ours, _unit, _what in KALIBR_KEYS.values():
        if ours in from_profile:
            out[ours] = from_profile[ours]
            continue
        if ours in measured:
            out[ours] = NoiseFigure(measured[ours], f"measured ({cal.source})")
            continue
        if spec is None:
            raise CalibrationError(
                f"{cal.source}: [{s.role}] chip: {s.chip!r} has no datasheet figures and the "
                f"file no noise; allowed chips: {', '.join(CHIP_SPECS)}"
            )
        if "random_walk" in ours:  # K: the bias's sigma grows as K sqrt(t), as Kalibr's
            value, how = spec.si()[ours], "assumed figure"
        else:  # the datasheet's one-sided density ND: Kalibr's continuous-time sigma is
            # ND / sqrt(2) (one sample's sigma ND sqrt(ODR / 2); the Allan deviation at 1 s)
            value, how = spec.si()[ours] / math.sqrt(2), "datasheet ND / sqrt(2)"
        out[ours] = NoiseFigure(value, f"datasheet default ({spec.name}; {how}, common/specs.py)")
    return out


def rq(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = T R: T upper triangular with a positive diagonal, R orthonormal."""
    P = np.eye(3)[::-1]
    Q, Rr = np.linalg.qr((P @ A).T)
    T = P @ Rr.T @ P
    R = P @ Q.T
    D = np.diag(np.sign(np.diag(T)))
    return T @ D, D @ R


def _yaml_matrix(m: np.ndarray, indent: str) -> list[str]:
    return [f"{indent}- [{', '.join(f'{x:.12g}' for x in row)}]" for row in np.asarray(m)]


def _header(cal: Calibration, s: SensorCalibration, what: str) -> list[str]:
    ident = f"{s.name} ({s.role}" + (f", serial {s.serial}" if s.serial else "") + ")"
    return [
        f"# {what} of {ident}, {s.chip or 'chip not recorded'}",
        f"# from {cal.source} (modbench calibration format {cal.format}, {cal.software or '?'},"
        f" {cal.created_utc or 'time not recorded'})",
        "# frame: the sensor's nominal axes",
    ]


def kalibr_yaml(cal: Calibration, s: SensorCalibration, topic: str, profile=None) -> str:
    noise = noise_figures(cal, s, profile)
    out = _header(cal, s, "Kalibr imu.yaml")
    out.append(f"rostopic: {topic}")
    out.append(f"update_rate: {s.odr_hz or 1000.0:g}  # Hz")
    out.append("")
    for key, (ours, unit, what) in KALIBR_KEYS.items():
        f = noise[ours]
        out.append(f"{key}: {f.value:.6g}  # [{unit}] ({what}); {f.source}")
    return "\n".join(out) + "\n"


def openvins_yaml(cal: Calibration, s: SensorCalibration, topic: str, profile=None) -> str:
    noise = noise_figures(cal, s, profile)
    out = ["%YAML:1.0", *_header(cal, s, "OpenVINS kalibr_imu_chain.yaml")]
    estimated = bool(np.any(s.accel.E) or np.any(s.gyro.E))
    out.append(
        "# intrinsics: T R = I + E of the modbench model (z = (I + E) v + b);"
        + ("" if estimated else " this calibration estimated no E (a one-axis bench): identity")
    )
    out.append("# biases are estimated online by OpenVINS; modbench's, for its initial guess:")
    out.append(f"#   accel bias m/s^2 {np.round(s.accel.bias, 9).tolist()}")
    out.append(f"#   gyro bias rad/s  {np.round(s.gyro.bias, 9).tolist()}")
    out.append("")
    out.append("imu0:")
    out.append("  T_i_b:")
    out += _yaml_matrix(np.eye(4), "    ")
    for key, (ours, unit, what) in KALIBR_KEYS.items():
        f = noise[ours]
        out.append(f"  {key}: {f.value:.6g}  # [{unit}] ({what}); {f.source}")
    out.append(f"  rostopic: {topic}")
    out.append("  time_offset: 0.0")
    out.append(f"  update_rate: {s.odr_hz or 1000.0:g}")
    out.append('  model: "kalibr"')
    Tw, Rw = rq(np.eye(3) + s.gyro.E)
    Ta, Ra = rq(np.eye(3) + s.accel.E)
    for name, m in (("Tw", Tw), ("R_IMUtoGYRO", Rw), ("Ta", Ta), ("R_IMUtoACC", Ra)):
        out.append(f"  {name}:")
        out += _yaml_matrix(m, "    ")
    out.append("  Tg:  # g-sensitivity: not estimated")
    out += _yaml_matrix(np.zeros((3, 3)), "    ")
    return "\n".join(out) + "\n"


#: imucal's calibration-file format this writes (imucal.calibration_info)
IMUCAL_FORMAT_VERSION = "2.0.0"


def imucal_json(cal: Calibration, s: SensorCalibration, topic: str = "", profile=None) -> str:
    """imucal's TurntableCalibrationInfo: acc = R_a^-1 K_a^-1 (acc - b_a), likewise the
    gyro (deg/s, imucal's own unit) with K_ga = 0; K R = I + E, K the row norms."""
    deg = 180 / math.pi

    def split(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A = np.eye(3) + E
        k = np.linalg.norm(A, axis=1)
        return np.diag(k), A / k[:, None]

    Ka, Ra = split(s.accel.E)
    Kg, Rg = split(s.gyro.E)
    ident = s.name + (f", serial {s.serial}" if s.serial else "")
    doc = {
        "acc_unit": "m/s^2",
        "gyr_unit": "deg/s",
        "from_acc_unit": "m/s^2",
        "from_gyr_unit": "deg/s",
        "comment": (
            f"modbench calibration of {ident} ({s.role}, {s.chip}) from {cal.source}, "
            f"{cal.created_utc}; input: raw counts x LSB (SI), gyro in deg/s; the sensor's "
            "nominal axes; biases: the measured part only (docs/calibration.md)"
        ),
        "K_a": Ka.tolist(),
        "R_a": Ra.tolist(),
        "b_a": s.accel.bias.tolist(),
        "K_g": Kg.tolist(),
        "R_g": Rg.tolist(),
        "K_ga": np.zeros((3, 3)).tolist(),
        "b_g": (s.gyro.bias * deg).tolist(),
        "cal_type": "Turntable",
        "_format_version": IMUCAL_FORMAT_VERSION,
    }
    return json.dumps(doc, indent=4) + "\n"


WRITERS: dict[str, tuple[Callable[..., str], str]] = {
    "kalibr": (kalibr_yaml, "imu-{name}.yaml"),
    "openvins": (openvins_yaml, "kalibr_imu_chain-{name}.yaml"),
    "imucal": (imucal_json, "imucal-{name}.json"),
}


def export_calibration(
    cal_path: str | Path,
    fmt: str,
    *,
    sensor: str | None = None,
    out: Path | None = None,
    topic: str | None = None,
    noise: str | Path | None = None,
) -> tuple[str, SensorCalibration]:
    """The text of one sensor's calibration in ``fmt`` (default sensor: the rotor, else
    the only one)."""
    if fmt not in WRITERS:
        raise CalibrationError(f"--format {fmt!r}: allowed: {', '.join(FORMATS)}")
    cal = load_calibration(cal_path)
    if sensor is None:
        sensor = "rotor" if "rotor" in cal.sensors else next(iter(cal.sensors))
    s = cal.sensor(sensor)
    if noise is None and cal.noise_profile:  # the profile the estimate itself used
        noise = _beside(cal.noise_profile, Path(cal_path))
    profile = load_noise_profile(noise) if noise is not None else None
    return WRITERS[fmt][0](cal, s, topic or f"/{s.name}/imu/data_raw", profile), s


def _beside(recorded: str, cal_path: Path) -> Path:
    """A path a calibration recorded: as written (from where the estimate ran), else
    beside the calibration file; refused, naming both, when neither exists."""
    p = Path(recorded)
    for cand in (p, cal_path.parent / p, cal_path.parent / p.name):
        if cand.is_file():
            return cand
    raise CalibrationError(
        f"{cal_path}: noise_profile: {recorded!r} is neither there nor beside the "
        "calibration; give it with --noise FILE"
    )


def write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with open(tmp, "x", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


@dataclass
class Ros2Result:
    out: Path
    messages: dict[str, int]
    topics: dict[str, str]
    corrected: bool
    noise_source: dict[str, str]


def export_ros2(
    recording: str | Path,
    out: str | Path,
    *,
    calibration: str | Path | None = None,
    force: bool = False,
    noise: str | Path | None = None,
) -> Ros2Result:
    """Every IMU sample of a recording as a ``sensor_msgs/msg/Imu`` message on
    ``/<name>/imu/data_raw`` (frame ``<name>``), stamped on the wall clock (the
    session's start plus the sample's time since it), with per-sample covariances
    from the noise figures; with ``calibration``, the corrected values."""
    from bench.apply import sensor_identity
    from recordings.blocks import ImuSamples
    from recordings.derived import DerivedWriter
    from recordings.reader import Recording, iter_blocks
    from recordings.ros2_imu import SCHEMA_NAME, SCHEMA_TEXT, encode_imu

    cal = load_calibration(calibration) if calibration is not None else None
    profile = load_noise_profile(noise) if noise is not None else None
    rec_path = Path(recording)
    state = Recording(rec_path)
    res = Ros2Result(Path(out), {}, {}, cal is not None, {})
    per: dict[str, tuple[SensorCalibration | None, np.ndarray, np.ndarray]] = {}
    offset: int | None = None

    def setup(name: str):
        role, serial = sensor_identity(state, name)
        s = cal.for_imu(name, role, serial) if cal is not None else None
        odr = _recorded(state, name, "odr_hz", 1000.0)
        measured = _profile_figures(profile, role, name) if profile is not None else {}
        if s is not None and cal is not None:
            nf = noise_figures(cal, s, profile)
            src = nf["gyro_noise_density"].source
            gnd, and_ = nf["gyro_noise_density"].value, nf["accel_noise_density"].value
        elif "gyro_noise_density" in measured and "accel_noise_density" in measured:
            src = measured["gyro_noise_density"].source
            gnd = measured["gyro_noise_density"].value
            and_ = measured["accel_noise_density"].value
        else:
            chip = _recorded(state, name, "chip", "")
            spec = CHIP_SPECS.get(chip)
            if spec is None:
                raise CalibrationError(
                    f"{rec_path}: IMU {name!r} chip {chip!r}: no datasheet noise figures; "
                    f"allowed: {', '.join(CHIP_SPECS)}"
                )
            si = spec.si()
            gnd = si["gyro_noise_density"] / math.sqrt(2)
            and_ = si["accel_noise_density"] / math.sqrt(2)
            src = f"datasheet default ({spec.name}; ND / sqrt(2))"
        res.noise_source[name] = src
        # one sample's variance: the continuous-time density squared times the rate
        gcov = np.eye(3).reshape(9) * gnd**2 * odr
        acov = np.eye(3).reshape(9) * and_**2 * odr
        per[name] = (s, gcov, acov)
        return per[name]

    with DerivedWriter(out, force=force, profile="ros2") as w:
        start_t: int | None = None
        for b in iter_blocks(rec_path, state, truth=False):
            if isinstance(b, dict) and b.get("kind") == "start" and start_t is None:
                start_t = int(b.get("t_ns", 0))
            if not isinstance(b, ImuSamples) or b.n == 0:
                continue
            if offset is None:
                offset = _wall_offset(state, int(b.t_ns[0]) if start_t is None else start_t)
            s, gcov, acov = per.get(b.name) or setup(b.name)
            if s is not None:
                a, g = s.apply_raw(b.raw_accel, b.accel_lsb, b.raw_gyro, b.gyro_lsb)
            else:
                a, g = b.accel, b.gyro
            topic = f"/{b.name}/imu/data_raw"
            res.topics[b.name] = topic
            ch = w.channel(topic, SCHEMA_NAME, "ros2msg", SCHEMA_TEXT, "cdr")
            stamps = b.t_ns + offset
            rows = encode_imu(stamps, b.name, g, a, gcov, acov)
            for t, row in zip(stamps.tolist(), rows, strict=True):
                w.put(ch, t, row.tobytes())
            res.messages[b.name] = res.messages.get(b.name, 0) + b.n
        w.metadata(
            "modbench_export",
            {
                "recording": str(rec_path),
                "calibration": str(calibration) if calibration is not None else "",
                "corrected": cal is not None,
                "stamps": "the session's wall-clock start plus each sample's time since it",
                "noise": res.noise_source,
            },
        )
    return res


def _recorded(state, name: str, key: str, default):
    try:
        return json.loads(state.metadata["sensors"][name]).get(key, default)
    except (KeyError, ValueError, TypeError, AttributeError):
        return default


def _wall_offset(state, start_t_ns: int) -> int:
    """Session clock -> wall clock (ns): the recorded wall-clock start is the session's
    start event (or, in a file without one, its first sample)."""
    try:
        wall = int(state.metadata["session"]["wall_time_ns"])
    except (KeyError, ValueError):
        return 0
    return wall - start_t_ns
