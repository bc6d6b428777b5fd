"""`bench info`: what a session file holds, even when it was never finished."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from recordings.blocks import TurntableSamples
from recordings.reader import Recording, read_recording
from recordings.timing import count_gaps, lateness_summary


def gaps_in(t_ns: np.ndarray) -> int:
    """Gaps: steps longer than 1.5 sample periods (the median step), as sessions count them."""
    return count_gaps(t_ns)


def _read_rate(tt: TurntableSamples) -> float:
    """Reads per second over the span of the reads."""
    if tt.n < 2:
        return 0.0
    return round(float((tt.n - 1) / ((tt.t_ns[-1] - tt.t_ns[0]) * 1e-9)), 3)


def summarize(rec: Recording) -> dict[str, Any]:
    imu: dict[str, Any] = {}
    sensors = {}
    if "sensors" in rec.metadata:
        sensors = {k: rec.meta_json("sensors", k) for k in rec.metadata["sensors"]}
    t_lo, t_hi = [], []
    for name, b in rec.imu.items():
        role = sensors.get(name, {}).get("role", name)
        rate = (b.n - 1) / ((b.t_ns[-1] - b.t_ns[0]) * 1e-9) if b.n > 1 else 0.0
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
    return summarize(read_recording(path, truth=False))


def human(s: dict[str, Any]) -> str:
    lines = [
        f"file:        {s['file']} ({s['size_bytes'] / 1e6:.2f} MB)",
        "complete:    "
        + ("yes" if s["complete"] else f"NO (recovered what was written; {s['read_error']})"),
        f"stop reason: {s['stop_reason'] or 'none recorded (the session did not end cleanly)'}",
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
