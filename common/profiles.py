"""Rotation profiles: plans as data, checked against the turntable's limits.

A profile is a sequence of segments; each segment expands to a timeline of servo
commands (velocity-mode rates or position-mode moves). A profile can be listed,
dry-run and checked without hardware: :func:`dry_run` plays the timeline through
the same profile-generator model the simulator uses (``common.plate``) and
reports the largest rate, acceleration and net turns, which :func:`check_limits`
compares with the bench's limits before anything moves.

Built in by name (``bench profiles`` lists them):

* ``stationary``: the plate holds still (a reference: biases are not separable);
* ``constant``: one rate, one direction;
* ``carousel`` (the default): constant-rate legs alternating CW/CCW, swinging
  between -amplitude and +amplitude turns: respects cable wrap and separates gyro
  bias from scale-factor and axis errors (they flip sign with the rate, bias does not);
* ``sine``: sinusoidal oscillation of the angle;
* ``flips``: dwell at a list of angles in turn (the seed paper's 0/180 degrees).

A profile file (TOML) is a sequence of those with their parameters::

    name = "warm-up then carousel"
    [[segment]]
    kind = "stationary"
    duration_s = 60
    [[segment]]
    kind = "carousel"
    duration_s = 540
    rate_rpm = 6

The session runs for its duration: a shorter profile repeats from the start, a
longer one is cut at the end. Every way out stops the plate.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError, TurntableConfig
from common.plate import PlatePlant

RPM = 2 * math.pi / 60  # rad/s per rpm

#: built-in segment kinds: parameter -> (default, lo, hi, unit, meaning)
KINDS: dict[str, dict[str, tuple[Any, float, float, str, str]]] = {
    "stationary": {},
    "constant": {
        "rate_rpm": (6.0, -60.0, 60.0, "rpm", "plate rate, + is counter-clockwise seen from above"),
    },
    "carousel": {
        "rate_rpm": (6.0, 0.1, 60.0, "rpm", "rate of each leg"),
        "amplitude_turns": (1.5, 0.05, 1000.0, "turns", "the plate swings between +/- this"),
    },
    "sine": {
        "amplitude_deg": (
            90.0,
            1.0,
            3600.0,
            "deg",
            "swing from the start angle to 2x this, and back",
        ),
        "period_s": (20.0, 0.5, 3600.0, "s", "period of the oscillation"),
    },
    "flips": {
        "angles_deg": ([0.0, 180.0], -3600.0, 3600.0, "deg", "angles to dwell at, in turn"),
        "dwell_s": (10.0, 0.5, 3600.0, "s", "time at each angle, including the move"),
        "move_rate_rpm": (10.0, 0.1, 60.0, "rpm", "velocity limit of the moves"),
    },
}
COMMON = {
    "duration_s": (None, 0.1, 7 * 86400.0, "s", "segment length (default: the whole session)"),
    "accel_rpm_s": (None, 0.1, 600.0, "rpm/s", "ramp rate (default: the turntable's limit)"),
}
SINE_UPDATE_HZ = 50.0  # velocity-command rate of a sine segment


@dataclass(frozen=True)
class Command:
    """One servo command at a time relative to the session start."""

    t_s: float
    kind: str  # "velocity" | "position"
    rate: float = 0.0  # rad/s goal (velocity), or velocity limit (position)
    angle: float = 0.0  # rad goal (position)
    accel: float = 0.0  # rad/s^2
    segment: int = 0
    axis: str = "spin"  # "spin" (the turntable) | "tilt" (the tilt servo)


@dataclass(frozen=True)
class Segment:
    kind: str
    params: dict[str, Any]
    duration_s: float | None = None
    accel_rpm_s: float | None = None

    def describe(self) -> str:
        ps = ", ".join(f"{k}={v}" for k, v in self.params.items())
        d = f"{self.duration_s:g} s" if self.duration_s else "rest of session"
        return f"{self.kind}({ps}) for {d}"


@dataclass(frozen=True)
class Profile:
    name: str
    segments: tuple[Segment, ...]
    source: str = "<built-in>"

    def describe(self) -> str:
        return "; ".join(s.describe() for s in self.segments)

    def commands(self, duration_s: float, max_accel: float) -> list[Command]:
        """The command timeline for a session of ``duration_s``."""
        out: list[Command] = []
        t = 0.0
        while t < duration_s - 1e-9:
            start_cycle = t
            for i, seg in enumerate(self.segments):
                if t >= duration_s - 1e-9:
                    break
                length = seg.duration_s if seg.duration_s is not None else duration_s - t
                length = min(length, duration_s - t)
                acc = seg.accel_rpm_s * RPM if seg.accel_rpm_s else max_accel
                out += _expand(seg, t, length, acc, i)
                t += length
            if t - start_cycle <= 1e-9:
                break
        return out


def _expand(seg: Segment, t0: float, length: float, acc: float, idx: int) -> list[Command]:
    p = seg.params
    if seg.kind == "stationary":
        return [Command(t0, "velocity", 0.0, accel=acc, segment=idx)]
    if seg.kind == "constant":
        return [Command(t0, "velocity", p["rate_rpm"] * RPM, accel=acc, segment=idx)]
    if seg.kind == "carousel":
        w = p["rate_rpm"] * RPM
        leg = 2 * p["amplitude_turns"] * 2 * math.pi / w  # seconds per full swing
        cmds = [Command(t0, "velocity", w, accel=acc, segment=idx)]
        t, sign = t0 + leg / 2, -1.0  # the first leg is a half: start at 0, swing symmetric
        while t < t0 + length - 1e-9:
            cmds.append(Command(t, "velocity", sign * w, accel=acc, segment=idx))
            t, sign = t + leg, -sign
        return cmds
    if seg.kind == "sine":
        a = math.radians(p["amplitude_deg"])
        om = 2 * math.pi / p["period_s"]
        n = max(1, int(length * SINE_UPDATE_HZ))
        ts = t0 + np.arange(n) / SINE_UPDATE_HZ
        # angle a (1 - cos(om t)): starts at rest, swings from the start angle to 2a and
        # back; the rate staircase is sampled mid-step so it follows the curve
        rates = a * om * np.sin(om * (ts - t0 + 0.5 / SINE_UPDATE_HZ))
        return [
            Command(float(t), "velocity", float(r), accel=acc, segment=idx)
            for t, r in zip(ts, rates, strict=True)
        ]
    if seg.kind == "flips":
        cmds = []
        angles = [math.radians(a) for a in p["angles_deg"]]
        t, k = t0, 0
        while t < t0 + length - 1e-9:
            cmds.append(
                Command(
                    t,
                    "position",
                    p["move_rate_rpm"] * RPM,
                    angle=angles[k % len(angles)],
                    accel=acc,
                    segment=idx,
                )
            )
            t, k = t + p["dwell_s"], k + 1
        return cmds
    raise ValueError(seg.kind)


# -- building profiles ------------------------------------------------------------------
def _segment(raw: dict[str, Any], where: str) -> Segment:
    kind = raw.get("kind")
    if kind not in KINDS:
        raise ConfigError(
            f"{where}.kind: {kind!r} is not a profile kind; allowed: {', '.join(KINDS)}"
        )
    spec = {**KINDS[kind], **COMMON}
    params: dict[str, Any] = {}
    for key, val in raw.items():
        if key == "kind":
            continue
        if key not in spec:
            raise ConfigError(
                f"{where}.{key}: unknown parameter for {kind}; allowed: {', '.join(spec)}"
            )
        default, lo, hi, unit, _ = spec[key]
        vals = val if isinstance(default, list) else [val]
        if isinstance(default, list) and (not isinstance(val, list) or not val):
            raise ConfigError(f"{where}.{key}: expected a non-empty list of numbers ({unit})")
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ConfigError(f"{where}.{key}: expected a number ({unit}), found {v!r}")
            if not lo <= v <= hi:
                raise ConfigError(
                    f"{where}.{key}: {v!r} is out of range; allowed: {lo} to {hi} {unit}"
                )
        params[key] = [float(v) for v in val] if isinstance(default, list) else float(val)
    for key, (default, *_rest) in KINDS[kind].items():
        params.setdefault(key, default)
    dur = params.pop("duration_s", None)
    acc = params.pop("accel_rpm_s", None)
    return Segment(kind=kind, params=params, duration_s=dur, accel_rpm_s=acc)


def builtin_profile(spec: str) -> Profile:
    """A built-in profile: ``NAME`` or ``NAME:key=value,key=value``."""
    name, _, args = spec.partition(":")
    raw: dict[str, Any] = {"kind": name}
    if spec.endswith(":"):
        raise ConfigError(f"profile {spec!r}: nothing after the colon; give key=value,...")
    for item in args.split(",") if args else []:
        key, eq, val = item.partition("=")
        if not eq or not key.strip() or not val.strip():
            raise ConfigError(f"profile {spec!r}: {item!r} is not key=value")
        if key.strip() in raw:
            raise ConfigError(f"profile {spec!r}: {key.strip()} is given twice")
        try:
            raw[key.strip()] = (
                [float(x) for x in val.split("/")]
                if "/" in val or key.strip() == "angles_deg"
                else float(val)
            )
        except ValueError:
            raise ConfigError(f"profile {spec!r}: {key}: {val!r} is not a number") from None
    return Profile(name=spec, segments=(_segment(raw, f"profile {name}"),))


def load_profile(path: str | Path) -> Profile:
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such profile file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text file (byte {e.start} is not UTF-8)") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read profile file ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    extra = sorted(set(doc) - {"name", "segment"})
    if extra:
        raise ConfigError(f"{p}: {extra[0]}: unknown key; allowed: name, segment")
    segs = doc.get("segment")
    if not isinstance(segs, list) or not segs:
        raise ConfigError(f"{p}: segment: expected one or more [[segment]] tables")
    out = tuple(_segment(s, f"{p}: segment[{i}]") for i, s in enumerate(segs))
    return Profile(name=str(doc.get("name", p.stem)), segments=out, source=str(p))


def resolve_profile(spec: str) -> Profile:
    """A profile by built-in name (with optional parameters) or from a TOML file."""
    if spec.endswith(".toml") or Path(spec).is_file():
        return load_profile(spec)
    if spec.partition(":")[0] not in KINDS:
        raise ConfigError(
            f"profile {spec!r}: not a built-in profile or a .toml file; "
            f"built in: {', '.join(KINDS)}"
        )
    return builtin_profile(spec)


# -- dry run and limits -----------------------------------------------------------------
@dataclass(frozen=True)
class DryRun:
    duration_s: float
    commands: int
    max_rate: float  # rad/s
    max_accel: float  # rad/s^2
    min_turns: float
    max_turns: float
    t_s: np.ndarray = field(repr=False)
    angle: np.ndarray = field(repr=False)
    rate: np.ndarray = field(repr=False)


def dry_run(profile: Profile, duration_s: float, max_accel: float, dt: float = 0.01) -> DryRun:
    """Play the command timeline through the plate model; nothing moves."""
    plant = PlatePlant(ripple_fraction=0.0)
    cmds = profile.commands(duration_s, max_accel)
    for c in cmds:
        if c.kind == "velocity":
            plant.command_velocity(c.t_s, c.rate, c.accel)
        else:
            plant.command_position(c.t_s, c.angle, c.rate, c.accel)
    t = np.arange(0.0, duration_s + dt / 2, dt)
    s = plant.state(t)
    turns = s.angle / (2 * math.pi)
    return DryRun(
        duration_s=duration_s,
        commands=len(cmds),
        max_rate=float(np.abs(s.rate).max()),
        max_accel=float(np.abs(s.accel).max()),
        min_turns=float(turns.min()),
        max_turns=float(turns.max()),
        t_s=t,
        angle=s.angle,
        rate=s.rate,
    )


def check_limits(profile: Profile, duration_s: float, tt: TurntableConfig, where: str) -> DryRun:
    """Refuse a profile that would exceed the bench's limits (before anything moves)."""
    for seg in profile.segments:
        if seg.accel_rpm_s is not None and seg.accel_rpm_s > tt.max_accel_rpm_s:
            raise ConfigError(
                f"{where}: {seg.kind}: accel_rpm_s = {seg.accel_rpm_s:g} exceeds the turntable "
                f"limit max_accel_rpm_s = {tt.max_accel_rpm_s:g}"
            )
    d = dry_run(profile, duration_s, tt.max_accel)
    if d.max_rate > tt.max_rate * (1 + 1e-9):
        raise ConfigError(
            f"{where}: profile {profile.name!r} reaches {d.max_rate / RPM:.2f} rpm; the turntable "
            f"limit is max_rate_rpm = {tt.max_rate_rpm:g}"
        )
    wrap = max(abs(d.min_turns), abs(d.max_turns))
    if not tt.slip_ring and wrap > tt.cable_wrap_turns + 1e-6:
        raise ConfigError(
            f"{where}: profile {profile.name!r} winds the cable {wrap:.2f} turns from the start; "
            f"the limit is cable_wrap_turns = {tt.cable_wrap_turns:g} (or set slip_ring = true)"
        )
    return d
