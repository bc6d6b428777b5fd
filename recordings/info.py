"""`bench info`: what a session file holds, even when it was never finished."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from recordings.blocks import TurntableSamples
from recordings.reader import NotARecordingError, Recording, read_recording
from recordings.timing import count_gaps, lateness_summary


def gaps_in(t_ns: np.ndarray) -> int:
    """Gaps: steps longer than 1.5 sample periods (the median step), as sessions count them."""
    return count_gaps(t_ns)


def _read_rate(tt: TurntableSamples) -> float:
    """Reads per second over the span of the reads."""
    span = (int(tt.t_ns[-1]) - int(tt.t_ns[0])) * 1e-9 if tt.n >= 2 else 0.0
    if span <= 0:
        return 0.0
    return round(float((tt.n - 1) / span), 3)


def _sensors(rec: Recording) -> tuple[dict[str, Any], str | None]:
    """The recorded sensors by name (a foreign or damaged record: none, and why)."""
    try:
        sensors = {k: rec.meta_json("sensors", k) for k in rec.metadata.get("sensors", {})}
    except NotARecordingError as e:
        return {}, str(e)
    bad = [k for k, v in sensors.items() if not isinstance(v, dict)]
    if bad:
        return {}, f"metadata sensors.{bad[0]} is not a JSON object"
    return sensors, None


def summarize(rec: Recording) -> dict[str, Any]:
    imu: dict[str, Any] = {}
    sensors, meta_problem = _sensors(rec)
    t_lo, t_hi = [], []
    for name, b in rec.imu.items():
        role = sensors.get(name, {}).get("role", name)
        if not isinstance(role, str) or role in imu:
            role = name
        span = (int(b.t_ns[-1]) - int(b.t_ns[0])) * 1e-9 if b.n > 1 else 0.0
        rate = (b.n - 1) / span if span > 0 else 0.0
        imu[role] = {
            "name": name,
            "samples": int(b.n),
            "gaps": gaps_in(b.t_ns),
            "overflows": rec.overflows.get(name, 0),
            "rate_hz": round(float(rate), 4),
            "temperature_c": [float(b.temperature.min()), float(b.temperature.max())]
            if b.n
            else None,
        }
        if b.n:
            t_lo.append(int(b.t_ns[0]))
            t_hi.append(int(b.t_ns[-1]))
    for tt in (rec.turntable, rec.tilt):
        if tt is not None and tt.n:
            t_lo.append(int(tt.t_ns[0]))
            t_hi.append(int(tt.t_ns[-1]))
    duration = (max(t_hi) - min(t_lo)) * 1e-9 if t_lo else 0.0
    stop = rec.stop_event
    out: dict[str, Any] = {
        "file": str(rec.path),
        "size_bytes": rec.file_size,
        "complete": rec.complete,
        "recovered": not rec.complete,
        "read_error": rec.error,
        "damage": rec.damage,
        "foreign_channels": dict(sorted(rec.foreign.items())),
        "metadata_problem": meta_problem,
        "duration_s": round(duration, 6),
        "stop_reason": stop["message"] if stop else None,
        "imu": imu,
        "turntable": None,
        "tilt": None,
        "messages": dict(sorted(rec.message_counts.items())),
        "events": [
            {k: e[k] for k in ("t_ns", "kind", "message")}
            for e in rec.events
            if e["kind"] in ("start", "warning", "fault", "stop")
        ][:50],
        "metadata": {k: sorted(v) for k, v in rec.metadata.items()},
    }
    if rec.turntable is not None and rec.turntable.n:
        tt = rec.turntable
        out["turntable"] = {
            "reads": int(tt.n),
            "rate_hz": _read_rate(tt),
            "turns_range": [
                float(tt.angle.min() / (2 * np.pi)),
                float(tt.angle.max() / (2 * np.pi)),
            ],
        }
    if rec.tilt is not None and rec.tilt.n:
        tl = rec.tilt
        out["tilt"] = {
            "reads": int(tl.n),
            "rate_hz": _read_rate(tl),
            "angle_range_deg": [
                float(np.degrees(tl.angle.min())),
                float(np.degrees(tl.angle.max())),
            ],
        }
    # the scheduler's timing per device (files from before it was recorded: none)
    out["timing"] = {
        dev: lateness_summary(t.late_ns, t.fill, t.capacity) for dev, t in rec.timing.items()
    }
    if "session" in rec.metadata:
        s = rec.metadata["session"]
        out["session"] = {
            k: s[k]
            for k in ("software", "started_utc", "profile", "clock", "simulated", "seed")
            if k in s
        }
    return out


def info(path: str | Path) -> dict[str, Any]:
    return finite(summarize(read_recording(path, truth=False)))


def finite(obj: Any) -> Any:
    """The summary with every non-finite number as None (JSON has no inf or NaN)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    return obj


def _no_stop_reason(s: dict[str, Any]) -> str:
    """What a missing stop record means: past the damage (not read), or never written."""
    if s.get("damage"):
        return "none read (a stop record past the damage was not read)"
    if not s["complete"]:
        return "none recorded (the session did not end cleanly)"
    return "none recorded"


def human(s: dict[str, Any]) -> str:
    lines = [
        f"file:        {s['file']} ({s['size_bytes'] / 1e6:.2f} MB)",
        "complete:    "
        + (
            "yes"
            if s["complete"]
            else f"NO: DAMAGED, read up to the damage only; {s['damage']}"
            if s.get("damage")
            else f"NO (recovered what was written; {s['read_error']})"
        ),
        f"stop reason: {s['stop_reason'] or _no_stop_reason(s)}",
        f"duration:    {s['duration_s']:.3f} s",
    ]
    if "session" in s:
        ss = s["session"]
        lines.append(
            f"session:     {ss.get('profile')} on {ss.get('started_utc')}, "
            f"{'simulated' if ss.get('simulated') == 'true' else 'hardware'}, "
            f"{ss.get('software')}"
        )
    for role, d in s["imu"].items():
        lines.append(
            f"imu {role:7s} {d['name']}: {d['samples']} samples at {d['rate_hz']:.3f} Hz,"
            f" {d['gaps']} gaps, {d['overflows']} overflows"
        )
    if s["turntable"]:
        t = s["turntable"]
        lines.append(
            f"turntable:   {t['reads']} reads at {t['rate_hz']:.1f} Hz, turns "
            f"{t['turns_range'][0]:+.2f} to {t['turns_range'][1]:+.2f}"
        )
    if s.get("tilt"):
        t = s["tilt"]
        lines.append(
            f"tilt:        {t['reads']} reads at {t['rate_hz']:.1f} Hz, angle "
            f"{t['angle_range_deg'][0]:+.1f} to {t['angle_range_deg'][1]:+.1f} deg"
        )
    for dev, t in s.get("timing", {}).items():
        lines.append(f"timing {dev:6s} {timing_line(t)}")
    lines.append("messages:    " + ", ".join(f"{k} {v}" for k, v in s["messages"].items()))
    for topic, why in s.get("foreign_channels", {}).items():
        lines.append(f"skipped:     {topic}: {why}")
    if s.get("metadata_problem"):
        lines.append(f"metadata:    {s['metadata_problem']}")
    return "\n".join(lines)


def timing_line(t: dict[str, Any]) -> str:
    """One device's timing in words (``bench info``, ``bench run``'s summary)."""
    if not t.get("count"):
        return "no drains or reads recorded"
    line = (
        f"{t['count']} {'drains' if t.get('capacity') else 'reads'}, late p50 "
        f"{t['late_p50_ms']:.2f} / p99 {t['late_p99_ms']:.2f} / max {t['late_max_ms']:.1f} ms"
    )
    if t.get("capacity"):
        line += (
            f"; FIFO at most {t['worst_fill']} of {t['capacity']} samples "
            f"({t['worst_fill_pct']:.0f} %), {t['near_full']} drains within 25 % of overflow"
        )
    return line
