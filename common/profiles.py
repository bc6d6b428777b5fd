"""Rotation profiles: plans as data, checked against the turntable's limits.

A profile is a sequence of segments; each segment expands to a timeline of servo
commands (velocity-mode rates or position-mode moves). A profile can be listed,
dry-run and checked without hardware: :func:`analyse` plays the timeline through
the same profile-generator model the simulator uses (``common.plate``) and
reduces its segments, as they are finished, to the largest rate, acceleration and
net turns (exactly: the model's motion is piecewise constant acceleration; a sine
segment's 50 Hz steps are worked out in closed form as arrays), which
:func:`check_limits` compares with the bench's limits before anything moves. Its
cost is the profile's commands, not the session's length: a 7-day carousel is
~20,000 commands. :func:`dry_run` samples the motion on a time grid (for plots and
tests).

Built in by name (``bench profiles`` lists them):

* ``stationary``: the plate holds still (a reference: biases are not separable);
* ``constant``: one rate, one direction;
* ``carousel`` (the default): constant-rate legs alternating CW/CCW, swinging
  between -amplitude and +amplitude turns: respects cable wrap and separates gyro
  bias from scale-factor and axis errors (they flip sign with the rate, bias does not);
* ``sine``: sinusoidal oscillation of the angle;
* ``flips``: dwell at a list of angles in turn (the seed paper's 0/180 degrees);
* ``two-axis`` (the default of a two-axis bench): dwell at a cycle of tilt angles
  (0, 90, 180, 90, 0, -90 degrees), a CW/CCW carousel at each, so every sensor axis
  is put along, against and across gravity while spinning both ways; by default the
  spin keeps turning through each tilt move (``spin_through_moves``), so the tilt
  turns the rotor about an axis that sweeps the plate's plane.

Tilt (a bench with a ``[tilt]`` servo): every segment may carry ``tilt_deg``, the
tilt angle ``phi`` from level (the tilt servo's goal is ``level + phi``); without it a
segment stays at the tilt the previous one left (0 at the session start; when a
profile repeats, wherever its last segment left it). A segment that changes the
tilt first brings the spin to rest at the turntable's acceleration limit (a
``two-axis`` dwell only with ``spin_through_moves = 0``), then
moves the tilt at the ``[tilt]`` rate and acceleration limits, waits for the move
plus ``TILT_SETTLE_S``, and runs its own spin commands for the rest of its duration:
the move counts inside the segment, as a ``flips`` dwell includes its move, and a
segment too short to hold it is refused. A profile that tilts is refused on a bench
without ``[tilt]``.

A profile file (TOML) is a sequence of those with their parameters::

    name = "warm-up then carousel"
    [[segment]]
    kind = "stationary"
    duration_s = 60
    [[segment]]
    kind = "carousel"
    duration_s = 540
    rate_rpm = 6
    tilt_deg = 90            # two-axis benches: run this segment with the axis tilted

The session runs for its duration: a shorter profile repeats from the start, a
longer one is cut at the end. Every way out stops the plate.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError, TiltConfig, TurntableConfig
from common.plate import PlatePlant
from common.textfile import TextFileError, read_small_text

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
    "two-axis": {
        "tilts_deg": (
            [0.0, 90.0, 180.0, 90.0, 0.0, -90.0],
            -3600.0,
            3600.0,
            "deg",
            "tilt angles (from level) to dwell at, in turn",
        ),
        "dwell_s": (
            90.0,
            1.0,
            3600.0,
            "s",
            "time at each tilt, including the tilt move and its settling",
        ),
        "rate_rpm": (6.0, 0.1, 60.0, "rpm", "carousel rate at each tilt"),
        "amplitude_turns": (
            1.0,
            0.05,
            1000.0,
            "turns",
            "the spin swings between +/- this from the session's start angle",
        ),
        "spin_through_moves": (
            1.0,
            0.0,
            1.0,
            "0/1",
            "1: the carousel keeps turning through each tilt move, so the tilt turns the "
            "rotor about an axis that sweeps its plane (the gyros' 3x3 geometry needs "
            "that); 0: the spin stops first",
        ),
    },
}
COMMON = {
    "duration_s": (None, 0.1, 7 * 86400.0, "s", "segment length (default: the whole session)"),
    "accel_rpm_s": (None, 0.1, 600.0, "rpm/s", "ramp rate (default: the turntable's limit)"),
    "tilt_deg": (
        None,
        -3600.0,
        3600.0,
        "deg",
        "tilt from level for this segment (default: where the previous one left it; "
        "needs a [tilt] servo; not for two-axis)",
    ),
}
#: the Dynamixel X series' Goal Velocity / Profile Velocity unit (e-manual: 0.229 rpm);
#: a nonzero rate below half of it cannot be commanded
SERVO_VELOCITY_STEP_RPM = 0.229
SINE_UPDATE_HZ = 50.0  # velocity-command rate of a sine segment
#: after a tilt move the spin waits this long before its own commands (the tilt's
#: structure rings down; the move's own time comes from the plant model)
TILT_SETTLE_S = 0.5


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
class SineBlock:
    """A sine segment's ``n`` velocity commands, made on demand: command ``j`` at
    ``t0_s + j / SINE_UPDATE_HZ`` ramps to the rate of the angle
    ``amplitude (1 - cos(omega t))`` at the middle of its step, at ``accel`` (rad/s^2);
    a rate below half the servo's velocity step is 0 (the servo can only be told 0)."""

    t0_s: float
    n: int
    amplitude: float  # rad
    omega: float  # rad/s
    accel: float
    segment: int
    axis: str = "spin"

    def times(self, j0: int = 0, j1: int | None = None) -> np.ndarray:
        return self.t0_s + np.arange(j0, self.n if j1 is None else j1) / SINE_UPDATE_HZ

    def rates(self, j0: int = 0, j1: int | None = None) -> np.ndarray:
        k = np.arange(j0, self.n if j1 is None else j1)
        r = self.amplitude * self.omega * np.sin(self.omega * (k + 0.5) / SINE_UPDATE_HZ)
        r[np.abs(r) < SERVO_VELOCITY_STEP_RPM * RPM / 2] = 0.0
        return r

    def iter_commands(
        self, j0: int = 0, j1: int | None = None, *, shift_s: float = 0.0, chunk: int = 4096
    ) -> Iterator[Command]:
        """Commands ``j0`` to ``j1`` (default: the last) as Command objects on this block's
        axis, ``shift_s`` later, made ``chunk`` at a time (a 7-day sine holds 30 million):
        the one place a sine block's commands are made."""
        end = self.n if j1 is None else min(j1, self.n)
        for k0 in range(j0, end, chunk):
            k1 = min(k0 + chunk, end)
            for t, r in zip(self.times(k0, k1), self.rates(k0, k1), strict=True):
                yield Command(
                    float(t) + shift_s,
                    "velocity",
                    float(r),
                    accel=self.accel,
                    segment=self.segment,
                    axis=self.axis,
                )

    def expand(self) -> list[Command]:
        return list(self.iter_commands())


@dataclass(frozen=True)
class Segment:
    kind: str
    params: dict[str, Any]
    duration_s: float | None = None
    accel_rpm_s: float | None = None
    tilt_deg: float | None = None  # tilt from level (None: where the previous one left it)

    def describe(self) -> str:
        ps = ", ".join(f"{k}={v}" for k, v in self.params.items())
        d = f"{self.duration_s:g} s" if self.duration_s else "rest of session"
        tilt = f" at tilt {self.tilt_deg:g} deg" if self.tilt_deg is not None else ""
        return f"{self.kind}({ps}) for {d}{tilt}"

    @property
    def tilts(self) -> bool:
        """Whether this segment asks for the tilt servo."""
        return self.tilt_deg is not None or self.kind == "two-axis"


@dataclass(frozen=True)
class Profile:
    name: str
    segments: tuple[Segment, ...]
    source: str = "<built-in>"

    def describe(self) -> str:
        return "; ".join(s.describe() for s in self.segments)

    @property
    def tilts(self) -> bool:
        """Whether the profile needs a tilt servo (a two-axis bench)."""
        return any(s.tilts for s in self.segments)

    @property
    def origin(self) -> str:
        """Where the profile came from, for error messages."""
        return self.source if self.source != "<built-in>" else f"profile {self.name!r}"

    def commands(
        self, duration_s: float, max_accel: float, tilt: TiltConfig | None = None
    ) -> list[Command]:
        """The command timeline as Command objects (see :meth:`timeline`)."""
        out: list[Command] = []
        for c in self.timeline(duration_s, max_accel, tilt):
            out += c.expand() if isinstance(c, SineBlock) else [c]
        return out

    def timeline(
        self, duration_s: float, max_accel: float, tilt: TiltConfig | None = None
    ) -> list[Command | SineBlock]:
        """The command timeline for a session of ``duration_s``.

        ``max_accel``: the turntable's acceleration limit (rad/s^2); ``tilt``: the
        bench's ``[tilt]`` servo, needed by a profile that tilts (ConfigError without
        it, or when a segment is too short to hold its tilt move). A profile that
        does not tilt gives the same commands with or without ``tilt``. A sine segment
        is one :class:`SineBlock` here (its 50 Hz commands as arrays: a 7-day session
        holds 30 million), which :meth:`commands` expands into Command objects.
        """
        tl = _Tilting(self, max_accel, tilt) if self.tilts else None
        out: list[Command | SineBlock] = []
        t = 0.0
        while t < duration_s - 1e-9:
            start_cycle = t
            for i, seg in enumerate(self.segments):
                if t >= duration_s - 1e-9:
                    break
                length = seg.duration_s if seg.duration_s is not None else duration_s - t
                length = min(length, duration_s - t)
                acc = seg.accel_rpm_s * RPM if seg.accel_rpm_s else max_accel
                if tl is None:
                    out += _expand(seg, t, length, acc, i)
                else:
                    out += tl.expand(seg, t, length, acc, i)
                t += length
            if t - start_cycle <= 1e-9:
                break
        return out


def _expand(
    seg: Segment, t0: float, length: float, acc: float, idx: int
) -> list[Command | SineBlock]:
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
        # angle a (1 - cos(om t)): starts at rest, swings from the start angle to 2a and
        # back; the rate staircase is sampled mid-step so it follows the curve; near its
        # turning points the rate is below half the servo's velocity step: the servo can
        # only be told 0 there (the driver refuses a rate it would round to 0)
        a = math.radians(p["amplitude_deg"])
        om = 2 * math.pi / p["period_s"]
        n = max(1, int(length * SINE_UPDATE_HZ))
        return [SineBlock(t0, n, a, om, acc, idx)]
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


class _Tilting:
    """Expands the segments of a profile that tilts, tracking both axes' motion.

    The spin's commanded motion is played through a ripple-free plant as the
    timeline grows, so a tilt move knows how long the spin takes to come to rest,
    and the two-axis carousel knows where the spin is; the tilt's own plant gives
    each move's time-optimal duration (the same model the simulator and the dry run
    use).
    """

    def __init__(self, profile: Profile, max_accel: float, tilt: TiltConfig | None) -> None:
        if tilt is None:
            i, seg = next((i, s) for i, s in enumerate(profile.segments) if s.tilts)
            raise ConfigError(
                f"{profile.origin}: segment[{i}] ({seg.kind}): this profile tilts; "
                "the bench has no [tilt] servo (add a [tilt] table to the bench file, or "
                "use a profile without tilt_deg or two-axis)"
            )
        self.profile = profile
        self.max_accel = max_accel
        self.cfg = tilt
        self.spin = PlatePlant(ripple_fraction=0.0)
        self.tilt = PlatePlant(angle0=tilt.level, ripple_fraction=0.0)
        self.phi_deg = 0.0  # the tilt (from level) the last move went to
        self.last_leg = -1.0  # direction of the two-axis carousel's last leg

    def _play(self, cmds: list[Command | SineBlock]) -> None:
        for c in cmds:
            plant = self.tilt if c.axis == "tilt" else self.spin
            if isinstance(c, SineBlock):
                play_sine(plant, c)  # (it keeps only the motion from its last command)
                continue
            _command(plant, c)
            plant.forget_before(c.t_s)

    def _tilt_to(
        self, phi_deg: float, t0: float, idx: int, stop_spin: bool = True
    ) -> tuple[list[Command], float, str]:
        """Stop the spin (unless not ``stop_spin``), move the tilt: the commands, when
        the spin may go on, and how that time is made up (for errors)."""
        cmds: list[Command] = []
        _, w = self.spin.nominal(t0)
        t_stop = 0.0
        if stop_spin and (w != 0.0 or t0 < self.spin.at_rest_from()):
            cmds.append(Command(t0, "velocity", 0.0, accel=self.max_accel, segment=idx))
            t_stop = abs(w) / self.max_accel
        t1 = t0 + t_stop
        goal = self.cfg.level + math.radians(phi_deg)
        cmds.append(
            Command(
                t1,
                "position",
                self.cfg.max_rate,
                angle=goal,
                accel=self.cfg.max_accel,
                segment=idx,
                axis="tilt",
            )
        )
        self._play(cmds)
        t_move = self.tilt.at_rest_from() - t1
        self.phi_deg = phi_deg
        parts = f"spin stop {t_stop:.2f} s, tilt move {t_move:.2f} s, settle {TILT_SETTLE_S:g} s"
        return cmds, t1 + t_move + TILT_SETTLE_S, parts

    def _too_short(self, idx: int, seg: Segment, what: str, need: float, parts: str) -> None:
        raise ConfigError(
            f"{self.profile.origin}: segment[{idx}] ({seg.kind}): {what} is too short to hold "
            f"its tilt move: it needs more than {need:.2f} s ({parts})"
        )

    def expand(self, seg: Segment, t0: float, length: float, acc: float, idx: int):
        end = t0 + length
        if seg.kind == "two-axis":
            return self._two_axis(seg, t0, end, acc, idx)
        out: list[Command | SineBlock] = []
        start = t0
        if seg.tilt_deg is not None and seg.tilt_deg != self.phi_deg:
            cmds, start, parts = self._tilt_to(seg.tilt_deg, t0, idx)
            if seg.duration_s is not None and start - t0 > seg.duration_s + 1e-9:
                what = f"duration_s = {seg.duration_s:g} at tilt_deg = {seg.tilt_deg:g}"
                self._too_short(idx, seg, what, start - t0, parts)
            out += [c for c in cmds if c.t_s < end - 1e-9]
        if start < end - 1e-9:
            own = _expand(seg, start, end - start, acc, idx)
            self._play(own)
            out += own
        return out

    def _two_axis(self, seg: Segment, t0: float, end: float, acc: float, idx: int):
        p = seg.params
        tilts, dwell = p["tilts_deg"], p["dwell_s"]
        out: list[Command] = []
        t, k = t0, 0
        while t < end - 1e-9:
            phi = tilts[k % len(tilts)]
            start = t
            if phi != self.phi_deg:
                keep = p["spin_through_moves"] >= 0.5
                cmds, start, parts = self._tilt_to(phi, t, idx, stop_spin=not keep)
                if start - t > dwell + 1e-9:
                    what = f"dwell_s = {dwell:g} (the move to {phi:g} deg)"
                    self._too_short(idx, seg, what, start - t, parts)
                out += [c for c in cmds if c.t_s < end - 1e-9]
            stop = min(t + dwell, end)
            if start < stop - 1e-9:
                out += self._carousel(
                    start, stop, p["rate_rpm"] * RPM, p["amplitude_turns"], acc, idx
                )
            t, k = t + dwell, k + 1
        return out

    def _carousel(self, t0: float, t1: float, w: float, turns: float, acc: float, idx: int):
        """CW/CCW legs between -turns and +turns from the session's start angle, the
        first from wherever the spin is, against the previous dwell's last leg."""
        amp = turns * 2 * math.pi
        angle, _ = self.spin.nominal(t0)
        sign = -self.last_leg
        if sign * (sign * amp - angle) <= 0:  # already beyond that bound: the other way
            sign = -sign
        # reverse when full speed would reach the bound; the ramps' overshoot beyond
        # the reversal point makes up for the start from rest, as in ``carousel``
        t = t0 + abs(sign * amp - angle) / w
        cmds = [Command(t0, "velocity", sign * w, accel=acc, segment=idx)]
        while t < t1 - 1e-9:
            sign = -sign
            cmds.append(Command(t, "velocity", sign * w, accel=acc, segment=idx))
            t += 2 * amp / w
        self.last_leg = sign
        self._play(cmds)
        return cmds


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
            if unit == "0/1" and v not in (0, 1):
                raise ConfigError(f"{where}.{key}: {v!r}: allowed: 0 or 1")
        params[key] = [float(v) for v in val] if isinstance(default, list) else float(val)
    for key, (default, *_rest) in KINDS[kind].items():
        params.setdefault(key, default)
    dur = params.pop("duration_s", None)
    acc = params.pop("accel_rpm_s", None)
    tilt = params.pop("tilt_deg", None)
    if kind == "two-axis" and tilt is not None:
        raise ConfigError(f"{where}.tilt_deg: not a parameter of two-axis; its tilts are tilts_deg")
    return Segment(kind=kind, params=params, duration_s=dur, accel_rpm_s=acc, tilt_deg=tilt)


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
        listed = isinstance(KINDS.get(name, {}).get(key.strip(), (None,))[0], list)
        try:
            raw[key.strip()] = (
                [float(x) for x in val.split("/")] if "/" in val or listed else float(val)
            )
        except ValueError:
            raise ConfigError(f"profile {spec!r}: {key}: {val!r} is not a number") from None
    return Profile(name=spec, segments=(_segment(raw, f"profile {name}"),))


def load_profile(path: str | Path) -> Profile:
    p = Path(path)
    try:
        doc = tomllib.loads(read_small_text(p, "profile file"))
    except TextFileError as e:
        raise ConfigError(str(e)) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    except (RecursionError, MemoryError, ValueError) as e:  # (huge integers: ValueError)
        why = "nested too deeply" if isinstance(e, RecursionError) else str(e) or "too large"
        raise ConfigError(f"{p}: not a profile tomllib can read ({why})") from None
    extra = sorted(set(doc) - {"name", "segment"})
    if extra:
        raise ConfigError(f"{p}: {extra[0]}: unknown key; allowed: name, segment")
    segs = doc.get("segment")
    if not isinstance(segs, list) or not segs:
        raise ConfigError(f"{p}: segment: expected one or more [[segment]] tables")
    out = tuple(_segment(s, f"{p}: segment[{i}]") for i, s in enumerate(segs))
    return Profile(name=str(doc.get("name", p.stem)), segments=out, source=str(p))


def _is_file(spec: str) -> bool:
    try:
        return Path(spec).is_file()
    except (OSError, ValueError):  # a name too long for the file system, a NUL
        return False


def resolve_profile(spec: str) -> Profile:
    """A profile by built-in name (with optional parameters) or from a TOML file."""
    if spec.endswith(".toml") or _is_file(spec):
        return load_profile(spec)
    if spec.partition(":")[0] not in KINDS:
        raise ConfigError(
            f"profile {spec!r}: not a built-in profile or a .toml file; "
            f"built in: {', '.join(KINDS)}"
        )
    return builtin_profile(spec)


# -- playing a timeline on the plate model, segment by segment ----------------------------
#: a sine block's steps are worked out this many at a time (bounded memory)
_CHUNK = 1 << 20


class Extremes:
    """Running extremes of a ripple-free piecewise-constant-acceleration motion over
    ``[0, end_s]``, exact: the rate is linear in each segment (largest at an end), the
    angle a parabola (extreme at an end or where the rate passes 0)."""

    def __init__(self, end_s: float) -> None:
        self.end_s = end_s
        self.max_rate = 0.0
        self.max_accel = 0.0
        self.min_angle = math.inf
        self.max_angle = -math.inf

    def add_points(self, angles: np.ndarray, max_rate: float, max_accel: float) -> None:
        """Extremes worked out by the caller: every angle the motion's extremes can be at,
        its largest rate and acceleration."""
        if angles.size:
            self.min_angle = min(self.min_angle, float(angles.min()))
            self.max_angle = max(self.max_angle, float(angles.max()))
        self.max_rate = max(self.max_rate, max_rate)
        self.max_accel = max(self.max_accel, max_accel)

    def add(self, T, TH, W, A, T1) -> None:
        """Segments ``k``: from ``T[k]`` at angle ``TH[k]``, rate ``W[k]``, acceleration
        ``A[k]``, until ``T1[k]`` (arrays)."""
        T, TH, W, A, T1 = (np.asarray(x, dtype=float) for x in (T, TH, W, A, T1))
        t0 = np.clip(T, 0.0, self.end_s)
        t1 = np.clip(T1, 0.0, self.end_s)
        inside = (self.end_s >= T) & (T1 >= 0.0) & (t1 >= t0)
        if not inside.any():
            return
        T, TH, W, A, t0, t1 = (x[inside] for x in (T, TH, W, A, t0, t1))
        d0, d1 = t0 - T, t1 - T
        w0, w1 = W + A * d0, W + A * d1
        th0 = TH + W * d0 + 0.5 * A * d0 * d0
        th1 = TH + W * d1 + 0.5 * A * d1 * d1
        self.max_rate = max(self.max_rate, float(np.abs(w0).max()), float(np.abs(w1).max()))
        moving = (t1 > t0) & (A != 0.0)
        if moving.any():
            self.max_accel = max(self.max_accel, float(np.abs(A[moving]).max()))
        lo, hi = np.minimum(th0, th1), np.maximum(th0, th1)
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = np.where(A != 0.0, -W / A, np.nan)
        turn = (tv > d0) & (tv < d1)
        if turn.any():
            v = TH[turn] + W[turn] * tv[turn] + 0.5 * A[turn] * tv[turn] ** 2
            lo[turn] = np.minimum(lo[turn], v)
            hi[turn] = np.maximum(hi[turn], v)
        self.min_angle = min(self.min_angle, float(lo.min()))
        self.max_angle = max(self.max_angle, float(hi.max()))


class _Stream:
    """One axis's commands played on a ripple-free plant, its finished segments handed to
    :class:`Extremes` and forgotten as the timeline goes on (bounded memory)."""

    def __init__(self, plant: PlatePlant, end_s: float) -> None:
        self.plant = plant
        self.ext = Extremes(end_s)
        self.commands = 0
        self._since_flush = 0

    def _flush(self, t_s: float, *, through: bool = False) -> None:
        """Hand over the segments that end by ``t_s`` (``through``: also the one running
        at ``t_s``, cut there) and forget them."""
        T, TH, W, A = self.plant.segments()
        k = max(0, int(np.searchsorted(T, t_s, side="right")) - 1)
        ends = np.r_[T[1:], math.inf]
        if through:
            ends = ends.copy()
            ends[k] = t_s
            k += 1
        if k:
            self.ext.add(T[:k], TH[:k], W[:k], A[:k], ends[:k])
            self.plant.forget_before(t_s)

    def play(self, c: Command | SineBlock) -> None:
        if isinstance(c, SineBlock):
            self.commands += c.n
            play_sine(self.plant, c, self)
            return
        self.commands += 1
        _command(self.plant, c)
        self._since_flush += 1
        if self._since_flush >= 256:
            self._flush(c.t_s)
            self._since_flush = 0

    def finish(self) -> Extremes:
        self._flush(math.inf)
        T, TH, W, A = self.plant.segments()
        self.ext.add(T, TH, W, A, np.r_[T[1:], math.inf])
        return self.ext


def _command(plant: PlatePlant, c: Command) -> None:
    if c.kind == "velocity":
        plant.command_velocity(c.t_s, c.rate, c.accel)
    else:
        plant.command_position(c.t_s, c.angle, c.rate, c.accel)


def play_sine(plant: PlatePlant, b: SineBlock, stream: _Stream | None = None) -> None:
    """Play a sine block on ``plant`` as its commands one by one would, in chunks of
    arrays: once a ramp has reached its rate within its step (the rest of the block's
    steps too: the sine asks for no more than the acceleration limit gives), each step
    is a ramp from the last rate to the new one and a hold, worked out in closed form.
    A sine faster than that (the plate lags its commands) is played command by command.
    ``stream``: the dry run's, which takes the motion's segments."""
    dt = 1.0 / SINE_UPDATE_HZ
    j = 0
    for c in b.iter_commands(chunk=64):  # the first commands, from whatever the plate did
        _command(plant, c)
        j += 1
        if j == b.n or plant.nominal(c.t_s + dt)[1] == c.rate:
            break
    if j >= b.n:
        return
    # steps j-1 .. n-2 go from each command to the next; command n-1 is played last
    prev = float(b.rates(j - 1, j)[0])
    t_j = float(b.times(j, j + 1)[0])
    theta = plant.nominal(t_j)[0]
    if stream is not None:  # what the plant holds up to here is final
        stream._flush(t_j, through=True)
    plant.reset_to(t_j, theta, prev)
    t_last = t_j
    for i0 in range(j, b.n, _CHUNK):
        i1 = min(i0 + _CHUNK, b.n)
        tc, rc = b.times(i0, i1), b.rates(i0, i1)
        last = i1 == b.n
        steps = rc.size - (1 if last else 0)  # command i (< n-1) steps to command i+1
        pr = np.r_[prev, rc[:-1]]  # the rate each step starts from
        h = np.r_[np.diff(tc), float(b.times(i1, i1 + 1)[0]) - tc[-1] if not last else dt]
        dr = rc - pr
        if np.any(np.abs(dr[:steps]) > b.accel * h[:steps] * (1 - 1e-12)):
            # the plate cannot follow: command by command from here (exact, slower)
            plant.reset_to(float(tc[0]), theta, prev)
            for c in b.iter_commands(i0):
                if stream is not None:
                    stream.commands -= 1  # (counted with the block)
                    stream.play(c)
                else:
                    _command(plant, c)
            return
        tau = np.abs(dr) / b.accel
        mid = theta + np.r_[0.0, np.cumsum((0.5 * (pr + rc) * tau + rc * (h - tau))[:-1])]
        if last:  # (the last command is played on the plant below)
            prev, theta, t_last = float(pr[-1]), float(mid[-1]), float(tc[-1])
            ends = mid
        else:
            prev = float(rc[-1])
            theta = float(mid[-1] + 0.5 * (pr[-1] + rc[-1]) * tau[-1] + rc[-1] * (h[-1] - tau[-1]))
            ends = np.r_[mid, theta]
        if stream is not None and steps:
            # each step is a ramp from pr to rc, then a hold at rc: the angle's extremes
            # are at the steps' ends, or in a ramp where the rate passes 0
            cross = pr[:steps] * rc[:steps] < 0
            turn = mid[:steps][cross] + pr[:steps][cross] * np.abs(pr[:steps][cross]) / (
                2 * b.accel
            )
            stream.ext.add_points(
                np.r_[ends, turn],
                max(float(np.abs(pr[:steps]).max()), float(np.abs(rc[:steps]).max())),
                b.accel if np.any(dr[:steps] != 0) else 0.0,
            )
    plant.reset_to(t_last, theta, prev)
    (c_last,) = b.iter_commands(b.n - 1)
    _command(plant, c_last)


# -- dry run and limits -----------------------------------------------------------------
@dataclass(frozen=True)
class DryRun:
    duration_s: float
    commands: int
    max_rate: float  # rad/s
    max_accel: float  # rad/s^2
    min_turns: float
    max_turns: float
    # the motion sampled every dt (dry_run); None from check_limits, which works the
    # extremes out segment by segment, exactly, at a cost that does not grow with time
    t_s: np.ndarray | None = field(default=None, repr=False)
    angle: np.ndarray | None = field(default=None, repr=False)
    rate: np.ndarray | None = field(default=None, repr=False)
    # the tilt servo (None when the bench has no [tilt])
    tilt_moves: int = 0
    tilt_max_rate: float | None = None  # rad/s
    tilt_max_accel: float | None = None  # rad/s^2
    tilt_min_angle: float | None = None  # rad, the tilt servo's own angle (level + phi)
    tilt_max_angle: float | None = None  # rad
    tilt_angle: np.ndarray | None = field(default=None, repr=False)  # servo angle at t_s
    #: the largest rate a command asks of each servo (a goal velocity, or a position
    #: move's velocity limit), rad/s: what its Velocity Limit must allow (analyse only)
    max_command_rate: float | None = None
    tilt_max_command_rate: float | None = None


def dry_run(
    profile: Profile,
    duration_s: float,
    max_accel: float,
    dt: float = 0.01,
    tilt: TiltConfig | None = None,
) -> DryRun:
    """Play the command timeline through the plate model; nothing moves.

    With ``tilt`` (the bench's ``[tilt]`` servo) the tilt commands go through a plant
    of their own, starting at the level angle, and the tilt figures are filled in.
    """
    return _dry_run(profile, duration_s, max_accel, dt, tilt)[0]


def _dry_run(
    profile: Profile, duration_s: float, max_accel: float, dt: float, tilt: TiltConfig | None
) -> tuple[DryRun, list[Command]]:
    plant = PlatePlant(ripple_fraction=0.0)
    tplant = PlatePlant(angle0=tilt.level, ripple_fraction=0.0) if tilt is not None else None
    cmds = profile.commands(duration_s, max_accel, tilt)
    for c in cmds:
        p = tplant if c.axis == "tilt" else plant
        assert p is not None  # commands() refuses a tilting profile without a tilt servo
        if c.kind == "velocity":
            p.command_velocity(c.t_s, c.rate, c.accel)
        else:
            p.command_position(c.t_s, c.angle, c.rate, c.accel)
    t = np.arange(0.0, duration_s + dt / 2, dt)
    s = plant.state(t)
    turns = s.angle / (2 * math.pi)
    extra: dict[str, Any] = {}
    if tplant is not None:
        ts = tplant.state(t)
        extra = dict(
            tilt_moves=sum(c.axis == "tilt" for c in cmds),
            tilt_max_rate=float(np.abs(ts.rate).max()),
            tilt_max_accel=float(np.abs(ts.accel).max()),
            tilt_min_angle=float(ts.angle.min()),
            tilt_max_angle=float(ts.angle.max()),
            tilt_angle=ts.angle,
        )
    d = DryRun(
        duration_s=duration_s,
        commands=len(cmds),
        max_rate=float(np.abs(s.rate).max()),
        max_accel=float(np.abs(s.accel).max()),
        min_turns=float(turns.min()),
        max_turns=float(turns.max()),
        t_s=t,
        angle=s.angle,
        rate=s.rate,
        **extra,
    )
    return d, cmds


def analyse(
    profile: Profile, duration_s: float, max_accel: float, tilt: TiltConfig | None = None
) -> tuple[DryRun, list[Command]]:
    """The dry run's figures, exact and segment by segment (no samples): the timeline
    is played on ripple-free plants whose finished segments are reduced to their
    extremes as it goes; a sine segment is worked out in closed form step by step
    (:func:`play_sine`). Cost: the profile's commands (a 7-day carousel, ~20,000), the
    sine's 50 Hz steps as arrays. Also returns the Command objects (not a sine's)."""
    spin = _Stream(PlatePlant(ripple_fraction=0.0), duration_s)
    tstream = (
        _Stream(PlatePlant(angle0=tilt.level, ripple_fraction=0.0), duration_s)
        if tilt is not None
        else None
    )
    cmds: list[Command] = []
    asked = {"spin": 0.0, "tilt": 0.0}
    for c in profile.timeline(duration_s, max_accel, tilt):
        stream = tstream if c.axis == "tilt" else spin
        assert stream is not None  # timeline() refuses a tilting profile without a tilt
        stream.play(c)
        if isinstance(c, Command):
            cmds.append(c)
            asked[c.axis] = max(asked[c.axis], abs(c.rate))
        else:
            asked[c.axis] = max(asked[c.axis], c.amplitude * c.omega)
    e = spin.finish()
    extra: dict[str, Any] = {}
    if tstream is not None:
        te = tstream.finish()
        extra = dict(
            tilt_moves=tstream.commands,
            tilt_max_rate=te.max_rate,
            tilt_max_accel=te.max_accel,
            tilt_min_angle=te.min_angle,
            tilt_max_angle=te.max_angle,
            tilt_max_command_rate=asked["tilt"],
        )
    turn = 2 * math.pi
    d = DryRun(
        duration_s=duration_s,
        commands=spin.commands + (tstream.commands if tstream else 0),
        max_rate=e.max_rate,
        max_accel=e.max_accel,
        min_turns=e.min_angle / turn,
        max_turns=e.max_angle / turn,
        max_command_rate=asked["spin"],
        **extra,
    )
    return d, cmds


def check_limits(
    profile: Profile,
    duration_s: float,
    tt: TurntableConfig,
    where: str,
    tilt: TiltConfig | None = None,
) -> DryRun:
    """Refuse a profile that would exceed the bench's limits (before anything moves).

    ``tilt``: the bench's ``[tilt]`` servo (``BenchConfig.tilt``); a profile that
    tilts is refused without one, and its tilt moves are checked against its range
    (or cable wrap), rate and acceleration limits.
    """
    if profile.tilts and tilt is None:
        i, seg = next((i, s) for i, s in enumerate(profile.segments) if s.tilts)
        raise ConfigError(
            f"{where}: profile {profile.name!r} segment[{i}] ({seg.kind}): this profile "
            "tilts; the bench has no [tilt] servo (add a [tilt] table, or use a profile "
            "without tilt_deg or two-axis)"
        )
    for seg in profile.segments:
        if seg.accel_rpm_s is not None and seg.accel_rpm_s > tt.max_accel_rpm_s:
            raise ConfigError(
                f"{where}: {seg.kind}: accel_rpm_s = {seg.accel_rpm_s:g} exceeds the turntable "
                f"limit max_accel_rpm_s = {tt.max_accel_rpm_s:g}"
            )
    d, cmds = analyse(profile, duration_s, tt.max_accel, tilt)
    for c in cmds:
        if c.rate != 0 and abs(c.rate) < SERVO_VELOCITY_STEP_RPM * RPM / 2:
            seg = profile.segments[c.segment]
            raise ConfigError(
                f"{where}: profile {profile.name!r} segment[{c.segment}] ({seg.kind}) asks for "
                f"{abs(c.rate) / RPM:.3f} rpm; the servo's velocity step is "
                f"{SERVO_VELOCITY_STEP_RPM} rpm: ask for 0 or at least "
                f"{SERVO_VELOCITY_STEP_RPM / 2:.4f} rpm"
            )
    if d.max_rate > tt.max_rate * (1 + 1e-9):
        raise ConfigError(
            f"{where}: profile {profile.name!r} reaches {d.max_rate / RPM:.2f} rpm; the turntable "
            f"limit is max_rate_rpm = {tt.max_rate_rpm:g}"
        )
    asked = d.max_command_rate or 0.0
    if asked > tt.max_rate * (1 + 1e-9):
        raise ConfigError(
            f"{where}: profile {profile.name!r} commands {asked / RPM:.2f} rpm (its goals' peak; "
            f"the plate reaches {d.max_rate / RPM:.2f} rpm); the turntable limit is "
            f"max_rate_rpm = {tt.max_rate_rpm:g}"
        )
    wrap = max(abs(d.min_turns), abs(d.max_turns))
    if not tt.slip_ring and wrap > tt.cable_wrap_turns + 1e-6:
        raise ConfigError(
            f"{where}: profile {profile.name!r} winds the cable {wrap:.2f} turns from the start; "
            f"the limit is cable_wrap_turns = {tt.cable_wrap_turns:g} (or set slip_ring = true)"
        )
    if tilt is not None:
        _check_tilt(profile, d, cmds, tilt, where)
    return d


def _check_tilt(
    profile: Profile, d: DryRun, cmds: list[Command], tilt: TiltConfig, where: str
) -> None:
    """The tilt moves against the [tilt] table: range (or cable wrap), rate, acceleration."""
    for c in cmds:
        if c.axis != "tilt" or tilt.allows(c.angle, tilt.level):
            continue
        seg = profile.segments[c.segment]
        phi = math.degrees(c.angle - tilt.level)
        head = (
            f"{where}: profile {profile.name!r} segment[{c.segment}] ({seg.kind}) tilts to "
            f"{phi:g} deg from level (tilt servo angle {math.degrees(c.angle):g} deg)"
        )
        if tilt.continuous:
            turns = abs(c.angle - tilt.level) / (2 * math.pi)
            raise ConfigError(
                f"{head}, {turns:.2f} turns from level; the limit is "
                f"tilt.cable_wrap_turns = {tilt.cable_wrap_turns:g}"
            )
        lo, hi = tilt.range_deg
        raise ConfigError(f"{head}; the allowed range is tilt.range_deg = [{lo:g}, {hi:g}]")
    assert d.tilt_max_rate is not None and d.tilt_max_accel is not None
    if d.tilt_max_rate > tilt.max_rate * (1 + 1e-9):
        raise ConfigError(
            f"{where}: profile {profile.name!r} tilts at {d.tilt_max_rate / RPM:.2f} rpm; the "
            f"limit is tilt.max_rate_rpm = {tilt.max_rate_rpm:g}"
        )
    asked = d.tilt_max_command_rate or 0.0
    if asked > tilt.max_rate * (1 + 1e-9):
        raise ConfigError(
            f"{where}: profile {profile.name!r} commands the tilt at {asked / RPM:.2f} rpm (its "
            f"goals' peak; the tilt reaches {d.tilt_max_rate / RPM:.2f} rpm); the limit is "
            f"tilt.max_rate_rpm = {tilt.max_rate_rpm:g}"
        )
    if d.tilt_max_accel > tilt.max_accel * (1 + 1e-6):
        raise ConfigError(
            f"{where}: profile {profile.name!r} tilts at {d.tilt_max_accel / RPM:.1f} rpm/s; "
            f"the limit is tilt.max_accel_rpm_s = {tilt.max_accel_rpm_s:g}"
        )
