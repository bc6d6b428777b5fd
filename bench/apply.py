"""`bench apply`: a calibration applied to a recording's samples (docs/calibration.md).

The recording is streamed block by block (no whole-file arrays); each IMU's raw
counts are scaled by their LSB and corrected by its calibration entry, matched by
serial when both carry one, else by name or role. The output (an MCAP of
``/imu/<name>/corrected`` channels, or a CSV) is written under a temporary name and
moved into place when complete.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.calibration import Calibration, SensorCalibration, load_calibration
from recordings.blocks import ImuSamples
from recordings.derived import DerivedWriter
from recordings.reader import Recording, iter_blocks
from recordings.schemas import IMU_CORRECTED_BLOCK, topic_corrected
from recordings.writer import check_output_path

CSV_HEADER = (
    "sensor,t_ns,accel_x_mps2,accel_y_mps2,accel_z_mps2,"
    "gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,temperature_c"
)


@dataclass
class ApplyResult:
    out: Path
    samples: dict[str, int] = field(default_factory=dict)
    matched: dict[str, str] = field(default_factory=dict)  # IMU name -> calibration table
    complete: bool = True


def sensor_identity(rec: Recording, name: str) -> tuple[str, str | None]:
    """(role, serial) of a recorded IMU, from the file's `sensors` metadata."""
    try:
        meta = json.loads(rec.metadata["sensors"][name])
    except (KeyError, ValueError, TypeError):
        return name, None
    return str(meta.get("role", name)), meta.get("serial") or None


class _Matcher:
    def __init__(self, cal: Calibration, state: Recording) -> None:
        self.cal, self.state = cal, state
        self.by_name: dict[str, SensorCalibration] = {}

    def __call__(self, name: str) -> SensorCalibration:
        s = self.by_name.get(name)
        if s is None:
            role, serial = sensor_identity(self.state, name)
            s = self.by_name[name] = self.cal.for_imu(name, role, serial)
        return s


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def apply_calibration(
    cal_path: str | Path,
    recording: str | Path,
    out: str | Path,
    *,
    csv: bool = False,
    frame: str = "sensor",
    force: bool = False,
) -> ApplyResult:
    """Correct every IMU sample of ``recording`` with the calibration; write ``out``."""
    cal = load_calibration(cal_path)
    rec_path = Path(recording)
    out = check_output_path(out, force)
    state = Recording(rec_path)
    match = _Matcher(cal, state)
    res = ApplyResult(out)
    blocks = (b for b in iter_blocks(rec_path, state, truth=False) if isinstance(b, ImuSamples))
    if csv:
        tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
        try:
            with open(tmp, "x", encoding="utf-8") as f:
                f.write(CSV_HEADER + "\n")
                for b in blocks:
                    a, g = _correct(match, b, frame, res)
                    buf = io.StringIO()
                    np.savetxt(buf, np.column_stack([a, g, b.temperature]), "%.9g", ",")
                    label = b.name.replace(",", "_")
                    rows = buf.getvalue().splitlines()
                    pairs = zip(b.t_ns.tolist(), rows, strict=True)
                    f.write("".join(f"{label},{t},{r}\n" for t, r in pairs))
            os.replace(tmp, out)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
    else:
        with DerivedWriter(out, force=force, profile="modbench-corrected") as w:
            for b in blocks:
                a, g = _correct(match, b, frame, res)
                ch = w.channel(
                    topic_corrected(b.name),
                    IMU_CORRECTED_BLOCK.name,
                    "ros2msg",
                    IMU_CORRECTED_BLOCK.text,
                    "cdr",
                )
                data = IMU_CORRECTED_BLOCK.encode(
                    {"t_ns": b.t_ns, "accel": a, "gyro": g, "temperature": b.temperature}
                )
                w.put(ch, b.drain_t_ns, data, int(b.t_ns[0]) if b.n else b.drain_t_ns)
            w.metadata(
                "corrected",
                {
                    "recording": str(rec_path),
                    "recording_sha256": _sha256(rec_path),
                    "recording_complete": state.complete,
                    "calibration": str(cal_path),
                    "calibration_toml": Path(cal_path).read_text(encoding="utf-8"),
                    "frame": frame,
                    "matched": res.matched,
                    "formula": "v = (I + E)^-1 (raw * lsb - bias)"
                    + ("; then mount @ v (the bench's frame)" if frame == "bench" else ""),
                },
            )
    res.complete = state.complete
    return res


def _correct(
    match: _Matcher, b: ImuSamples, frame: str, res: ApplyResult
) -> tuple[np.ndarray, np.ndarray]:
    s = match(b.name)
    res.matched[b.name] = s.role
    res.samples[b.name] = res.samples.get(b.name, 0) + b.n
    return s.apply_raw(b.raw_accel, b.accel_lsb, b.raw_gyro, b.gyro_lsb, frame)
