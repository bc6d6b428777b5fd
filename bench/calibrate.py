"""`bench calibrate`: a complete calibration in one command, one step after another.

A two-axis bench (a ``[tilt]`` table) calibrates in one session of its scheme. A
one-axis bench cannot tell an accelerometer's bias from its own scale and cross-axis
errors while gravity keeps one direction along the turntable axis, so it needs two
orientations: the axis as configured, then the bench turned over (up -> down,
north -> south, ...). The workflow plans them, runs the first session, tells the
technician what to do, checks the new orientation from gravity before the next
session (a short still read of an accelerometer through the real drivers), runs
it, and estimates the sessions together, as ``bench replay FIRST SECOND`` does.
In simulation it turns the simulated bench over itself, and the sensors go on
drifting through the pause (``World(elapsed_s=...)``) as real ones do.

Each step's outcome goes into a small state file in the output folder
(``calibrate.json``): an interrupted calibration keeps every finished recording
and goes on where it stopped (``--resume DIR``). The technician is reached only
through :class:`Io` (what to say, what to ask), so tests drive the prompts.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import os
import re
import shlex
import signal
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from bench.devices import BenchDevices, open_bench
from bench.request import check_request
from bench.run import plan_session, run_session, software_version
from bench.session import SessionResult, Status
from common.config import BenchConfig, ConfigError, parse_config
from common.profiles import resolve_profile
from common.site import base_attitude
from common.specs import CHIP_SPECS
from estimator.filter import BiasEstimator, base_model_for
from estimator.replay import replay
from estimator.report import EstimateResult
from recordings.writer import RecordingError

STATE_FILE = "calibrate.json"
STATE_FORMAT = "modbench calibrate 1"
CALIBRATION_FILE = "calibration.toml"
SUMMARY_FILE = "summary.json"
SUMMARY_FORMAT = "modbench calibration summary 1"

#: the other way round: the second orientation of a one-axis bench
FLIP = {"up": "down", "down": "up", "north": "south", "south": "north"}
FLIP |= {"east": "west", "west": "east"}
#: simulation: how long the simulated technician takes to turn the bench over (s)
SIM_PAUSE_S = 120.0
#: the orientation check: a still read this long ...
CHECK_S = 1.0
#: ... whose mean specific force must lie this close to the planned one (deg), plus
#: what the chip's datasheet offset bound can tilt it by (``check_tolerance_deg``): a
#: base set up level with the sensor's mount misalignment is well inside, a bench on
#: the wrong side is 90 or 180 degrees off
CHECK_TOLERANCE_DEG = 5.0


class CalibrateError(ValueError):
    """A calibration request refused before anything moved (one line, exit code 2)."""


class CalibrationInterruptedError(Exception):
    """The technician (Ctrl-C, end of input) or a signal stopped the calibration."""


class CalibrationFaultError(Exception):
    """A device, a session or the estimate failed; finished recordings are kept."""


@dataclass
class Io:
    """How the workflow reaches the technician: ``say`` a line, ``ask`` for one.

    ``ask`` shows its prompt and returns the answer; it raises EOFError when the
    input has ended and KeyboardInterrupt on Ctrl-C (both stop the calibration).
    """

    say: Callable[[str], None]
    ask: Callable[[str], str]


#: builds the devices of a bench file: (config, simulated, sensor time elapsed) -> devices
DevicesFor = Callable[[BenchConfig, bool, float], BenchDevices]


def default_devices(cfg: BenchConfig, sim: bool, elapsed_s: float) -> BenchDevices:
    return open_bench(cfg, sim=sim, elapsed_s=elapsed_s)


# -- the plan ---------------------------------------------------------------------------------
@dataclass
class Step:
    """One session of the calibration, in the orientation ``axis``."""

    index: int  # from 1
    name: str  # "up", "down", ... or the two-axis profile's name
    cfg: BenchConfig  # the bench file as this session runs it
    file: str  # this attempt's recording, inside the folder
    done: bool = False
    record: dict[str, Any] = field(default_factory=dict)  # what happened (state file)
    attempts: list[str] = field(default_factory=list)  # earlier, unfinished recordings

    @property
    def axis(self) -> str:
        return self.cfg.base.axis


@dataclass
class CalibrationPlan:
    steps: list[Step]
    folder: Path
    duration_s: float  # per session
    sim: bool
    seed: int | None  # simulation seed (the recorded configs carry it)
    config_path: Path | None  # the bench file given (None: a built-in bench)
    force: bool = False
    pause_s: float = SIM_PAUSE_S  # simulation: the pause while the bench is turned over
    created_utc: str = ""
    resumed: bool = False
    estimated: bool = False
    #: the chips' noise profile for the joint estimate (`--noise`; not kept for
    #: --resume: give it again)
    noise_path: Path | None = None
    #: the technician's consent to set the servos' persistent settings
    #: (`--fix-servo-settings`; not kept for --resume: give it again)
    fix_servo_settings: bool = False

    @property
    def two_axis(self) -> bool:
        return self.steps[0].cfg.tilt is not None

    @property
    def cfg(self) -> BenchConfig:
        return self.steps[0].cfg

    @property
    def state_path(self) -> Path:
        return self.folder / STATE_FILE

    @property
    def outputs(self) -> list[Path]:
        return [self.folder / CALIBRATION_FILE, self.folder / SUMMARY_FILE]

    def resume_hint(self) -> str:
        return f"bench calibrate --resume {shlex.quote(str(self.folder))}"

    def describe(self) -> list[str]:
        where = "the simulated bench" if self.sim else self.cfg.turntable.port
        n = len(self.steps)
        profile = self.cfg.session.profile
        lines = [
            f"calibration plan: {n} session{'s' if n > 1 else ''} of {self.duration_s:g} s "
            f"({profile}) on {where} -> {self.folder}"
        ]
        for s in self.steps:
            how = {1: "the bench as set up"}.get(s.index, "the bench turned over")
            what = f"axis {s.axis}" + ("" if self.two_axis else f" ({how})")
            if self.two_axis:
                what = f"the {profile} scheme, both axes, spin axis {s.axis} at the level tilt"
            state = "  [done]" if s.done else ""
            lines.append(f"  {s.index}. {what} -> {s.file}{state}")
        est = "the sessions estimated together" if n > 1 else "the estimate"
        lines.append(f"  then {est} -> {CALIBRATION_FILE}, {SUMMARY_FILE}")
        if self.two_axis:
            lines += self._two_axis_plan()
        return lines

    def _two_axis_plan(self) -> list[str]:
        """What one session of the scheme can calibrate (the observability plan), and a
        warning when the session is too short to visit all of the scheme's tilts."""
        from estimator.plan import observability_plan

        profile = resolve_profile(self.cfg.session.profile)
        out = []
        seg = profile.segments[0]
        if seg.kind == "two-axis":
            tilts, dwell = seg.params["tilts_deg"], seg.params["dwell_s"]
            visited = min(len(tilts), math.ceil(self.duration_s / dwell))
            if visited < len(set(tilts)):
                out.append(
                    f"  warning: {self.duration_s:g} s reach {visited} of the scheme's "
                    f"{len(tilts)} tilts ({dwell:g} s each): the accelerometers need every "
                    f"one; give --duration {len(tilts) * dwell:g}s or more"
                )
        plan = observability_plan(self.cfg, profile, self.duration_s)
        out += ["  " + ln for ln in plan.table().splitlines()]
        return out


def flipped(cfg: BenchConfig) -> BenchConfig:
    """The same bench turned over: ``[base] axis`` the other way, all else alike."""
    raw = copy.deepcopy(dict(cfg.raw))
    axis = FLIP[cfg.base.axis]
    raw.setdefault("base", {})["axis"] = axis
    return parse_config(raw, f"{cfg.source} (turned over: axis {axis})")


def with_seed(cfg: BenchConfig, seed: int | None) -> BenchConfig:
    """``cfg`` with another simulation seed, in the parsed config and its raw table."""
    if seed is None:
        return cfg
    raw = copy.deepcopy(dict(cfg.raw))
    raw.setdefault("simulation", {})["seed"] = seed
    return replace(cfg, simulation=replace(cfg.simulation, seed=seed), raw=raw)


def _steps(cfg: BenchConfig) -> list[Step]:
    if cfg.tilt is not None:
        name = Path(cfg.session.profile.split(":")[0]).stem or "two-axis"
        return [Step(1, name, cfg, f"1-{name}.mcap")]
    second = flipped(cfg)
    return [
        Step(1, cfg.base.axis, cfg, f"1-{cfg.base.axis}.mcap"),
        Step(2, second.base.axis, second, f"2-{second.base.axis}.mcap"),
    ]


def plan_calibration(
    cfg: BenchConfig,
    *,
    config_path: Path | None,
    sim: bool,
    duration_s: float | None,
    out: Path | None,
    seed: int | None,
    force: bool,
    fix_servo_settings: bool = False,
) -> CalibrationPlan:
    """Plan a new calibration of ``cfg``; refuse (CalibrateError, ConfigError) before
    anything moves. Nothing is written yet (``run_calibration`` makes the folder).
    ``fix_servo_settings``: the sessions may set the servos' persistent settings."""
    cfg = with_seed(cfg, seed)
    steps = _steps(cfg)
    dur = float(duration_s if duration_s is not None else cfg.session.duration_s)
    if out is None:
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        folder = Path(cfg.session.output_dir) / f"calibrate-{stamp}"
        what = f"{cfg.source}: session.output_dir = {cfg.session.output_dir!r}: {folder}"
    else:
        folder = Path(out)
        what = f"--out {folder}"
    if folder.exists() and not folder.is_dir():
        raise CalibrateError(f"{what}: exists and is not a folder; give a folder for the outputs")
    if folder.is_dir() and any(folder.iterdir()) and not force:
        state = _state_of(folder)
        if state == "complete":
            raise CalibrateError(
                f"{what}: exists and is not empty; it holds a complete calibration; use "
                "--force to replace it or choose another --out"
            )
        more = (
            f", or go on with it: bench calibrate --resume {shlex.quote(str(folder))}"
            if state == "unfinished"
            else ""
        )
        raise CalibrateError(f"{what}: exists and is not empty; use --force to replace{more}")
    plan = CalibrationPlan(
        steps=steps,
        folder=folder,
        duration_s=dur,
        sim=sim or cfg.turntable.simulated,
        seed=cfg.simulation.seed if (sim or cfg.turntable.simulated) else None,
        config_path=config_path,
        force=force,
        created_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        fix_servo_settings=fix_servo_settings,
    )
    _check_plan(plan, what)
    return plan


def _check_plan(plan: CalibrationPlan, what: str) -> None:
    """Everything a session would refuse, refused now: profiles against the limits,
    driver settings, the estimator's view of the benches, the output names."""
    inputs = [p for p in [plan.config_path] if p is not None]
    for s in plan.steps:  # each session's checks, as bench run makes them
        prof = check_request(
            s.cfg,
            duration_s=plan.duration_s,
            estimate=False,  # the joint estimate's preconditions: below
            simulated=plan.sim,
            fix_servo_settings=plan.fix_servo_settings,
        ).profile
        if prof.source != "<built-in>":
            inputs.append(Path(prof.source))
    if plan.cfg.rotor is None:
        raise ConfigError(
            f'{plan.cfg.source}: imu: a calibration needs an [[imu]] with role = "rotor"'
        )
    try:  # the estimator refuses a bench it cannot model now, not after the sessions
        est = BiasEstimator(plan.cfg, base=base_model_for(plan.cfg))
        for s in plan.steps[1:]:
            est.next_session(s.cfg)
    except (ValueError, NotImplementedError) as e:
        raise CalibrateError(
            f"{plan.cfg.source}: the estimator cannot take this bench: {e}"
        ) from None
    outs = [plan.folder / s.file for s in plan.steps] + plan.outputs + [plan.state_path]
    for o in outs:
        for inp in inputs:
            if o.resolve() == inp.resolve():
                raise CalibrateError(f"{what}: {o} would replace the input {inp}; choose --out")
        if o.exists() and not o.is_file():
            raise CalibrateError(f"{what}: {o} exists and is not a regular file")
    probe = plan.folder
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise CalibrateError(f"{what}: cannot be created or written ({probe} is not writable)")


def make_folder(plan: CalibrationPlan) -> None:
    try:
        plan.folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CalibrateError(f"{plan.folder}: cannot be created ({e.strerror})") from None


# -- the state file -------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def state_of(plan: CalibrationPlan) -> dict[str, Any]:
    return {
        "format": STATE_FORMAT,
        "software": f"modbench {software_version()}",
        "created_utc": plan.created_utc,
        "config_source": plan.cfg.source,
        "config_path": str(plan.config_path) if plan.config_path is not None else None,
        "config": plan.cfg.raw,
        "simulated": plan.sim,
        "seed": plan.seed,
        "duration_s": plan.duration_s,
        "pause_s": plan.pause_s,
        "estimated": plan.estimated,
        "steps": [
            {
                "index": s.index,
                "name": s.name,
                "axis": s.axis,
                "file": s.file,
                "done": s.done,
                "attempts": s.attempts,
                **s.record,
            }
            for s in plan.steps
        ],
    }


def write_state(plan: CalibrationPlan) -> None:
    """The plan and what has happened, replaced atomically (a crash leaves the old one)."""
    tmp = plan.state_path.with_name(STATE_FILE + ".tmp")
    tmp.write_text(json.dumps(state_of(plan), indent=2, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, plan.state_path)


def _state_of(folder: Path) -> str | None:
    """What ``folder``'s state file says: "complete" (every session done and the
    estimate made: --resume refuses it), "unfinished" (--resume goes on), or None (no
    state file, or not one --resume would read)."""
    try:
        st = json.loads((folder / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(st, dict) or st.get("format") != STATE_FORMAT:
        return None
    steps = st.get("steps")
    if not isinstance(steps, list) or not all(isinstance(d, dict) for d in steps):
        return None
    done = bool(st.get("estimated", False)) and all(bool(d.get("done")) for d in steps)
    return "complete" if done else "unfinished"


def resume_calibration(folder: Path, *, fix_servo_settings: bool = False) -> CalibrationPlan:
    """The unfinished calibration in ``folder``, from its state file; a foreign or
    damaged folder is refused (CalibrateError). ``fix_servo_settings``: as in
    :func:`plan_calibration` (the consent is not kept: it is given again)."""
    what = f"--resume {folder}"
    if not folder.is_dir():
        raise CalibrateError(f"{what}: no such folder")
    sp = folder / STATE_FILE
    if not sp.is_file():
        raise CalibrateError(
            f"{what}: not a calibration folder (no {STATE_FILE} from `bench calibrate`)"
        )
    try:
        st = json.loads(sp.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CalibrateError(f"{what}: {STATE_FILE} is damaged ({e})") from None
    if not isinstance(st, dict) or st.get("format") != STATE_FORMAT:
        found = st.get("format") if isinstance(st, dict) else type(st).__name__
        raise CalibrateError(
            f"{what}: {STATE_FILE} is not a `bench calibrate` state (format {found!r}, "
            f"expected {STATE_FORMAT!r})"
        )
    try:
        cfg = parse_config(st["config"], str(st["config_source"]))
        duration = float(st["duration_s"])
        pause = float(st["pause_s"])
        sim = bool(st["simulated"])
        steps_st = st["steps"]
        if not (math.isfinite(duration) and duration > 0 and math.isfinite(pause) and pause >= 0):
            raise ValueError("duration_s or pause_s out of range")
        cp = st.get("config_path")
        plan = CalibrationPlan(
            steps=_steps(cfg),
            folder=folder,
            duration_s=duration,
            sim=sim,
            seed=st.get("seed"),
            config_path=Path(cp) if cp else None,
            pause_s=pause,
            created_utc=str(st.get("created_utc", "")),
            resumed=True,
            estimated=bool(st.get("estimated", False)),
        )
        if not isinstance(steps_st, list) or len(steps_st) != len(plan.steps):
            raise ValueError(f"expected {len(plan.steps)} steps")
        for s, d in zip(plan.steps, steps_st, strict=True):
            if d["index"] != s.index or d["axis"] != s.axis:
                raise ValueError(f"step {s.index} does not match its bench")
            name = str(d["file"])
            if Path(name).name != name or not name.endswith(".mcap"):
                raise ValueError(f"step {s.index}: file {name!r} is not a recording name")
            s.file, s.done = name, bool(d["done"])
            s.attempts = [str(a) for a in d.get("attempts", [])]
            s.record = {
                k: v for k, v in d.items() if k not in ("index", "name", "axis", "file", "done")
            }
            s.record.pop("attempts", None)
    except ConfigError as e:
        raise CalibrateError(f"{what}: {STATE_FILE}: its bench config is damaged: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise CalibrateError(f"{what}: {STATE_FILE} is damaged ({type(e).__name__}: {e})") from None
    for s in plan.steps:
        p = folder / s.file
        if s.done:
            if not p.is_file():
                raise CalibrateError(
                    f"{what}: {s.file}, finished in this calibration, is missing; "
                    "start a new calibration"
                )
            if p.stat().st_size != s.record.get("size") or _sha256(p) != s.record.get("sha256"):
                raise CalibrateError(
                    f"{what}: {s.file} has changed since its session finished; "
                    "start a new calibration"
                )
    if plan.estimated and all(s.done for s in plan.steps):
        raise CalibrateError(
            f"{what}: this calibration is complete ({folder / CALIBRATION_FILE}); "
            "`bench replay` its recordings to estimate again"
        )
    # a session cut short left its recording: keep it, the next attempt gets a new name
    for s in plan.steps:
        if not s.done and (folder / s.file).exists():
            s.attempts.append(s.file)
            stem = re.sub(r"-try\d+$", "", s.file.removesuffix(".mcap"))
            k = 2
            while (folder / f"{stem}-try{k}.mcap").exists() or f"{stem}-try{k}.mcap" in s.attempts:
                k += 1
            s.file = f"{stem}-try{k}.mcap"
    plan.fix_servo_settings = fix_servo_settings
    _check_plan(plan, what)
    return plan


def check_same_request(
    plan: CalibrationPlan, cfg: BenchConfig | None, duration_s: float | None, seed: int | None
) -> None:
    """On --resume, what is given again must be what the calibration started with."""
    what = f"--resume {plan.folder}"
    # the recorded config carries the seed a first --seed put into it
    given = with_seed(cfg, seed if seed is not None else plan.seed) if cfg is not None else None
    if given is not None and dict(given.raw) != dict(plan.cfg.raw):
        raise CalibrateError(
            f"{what}: {given.source} is not the bench this calibration started with "
            f"({STATE_FILE} holds it); resume without it, or start a new calibration"
        )
    if duration_s is not None and not math.isclose(duration_s, plan.duration_s):
        raise CalibrateError(
            f"{what}: --duration {duration_s:g} s differs from this calibration's "
            f"{plan.duration_s:g} s per session; resume without --duration"
        )
    if seed is not None and seed != plan.seed:
        raise CalibrateError(
            f"{what}: --seed {seed} differs from this calibration's seed {plan.seed}; "
            "resume without --seed"
        )


# -- the orientation check --------------------------------------------------------------------
def expected_specific_force(cfg: BenchConfig) -> np.ndarray:
    """The unit direction of the specific force at rest (gravity's reaction: up) in B."""
    c_nb = base_attitude(cfg.base.axis, cfg.base.heading_deg, cfg.base.tilt_deg)
    return c_nb.T @ np.array([0.0, 0.0, 1.0])


def read_specific_force(devices: BenchDevices, name: str, seconds: float = CHECK_S) -> np.ndarray:
    """The mean specific force one IMU reads, still, in its own axes (m/s^2).

    Only that chip is connected (reset, configured, its FIFO drained); nothing moves.
    """
    imu = devices.imus[name]
    clock = devices.clock
    try:
        imu.connect()
        clock.sleep(0.1)  # the chip's first samples (still starting) are dropped
        imu.read_block()
        parts = []
        end = clock.now_ns() + int(seconds * 1e9)
        while clock.now_ns() < end:
            clock.sleep(0.02)  # well inside the smallest FIFO (MPU-6050: 85 samples)
            b = imu.read_block()
            if b.n:
                parts.append(b.accel)
    finally:
        with contextlib.suppress(Exception):
            imu.close()
        for bus in devices.buses.values():
            with contextlib.suppress(Exception):
                bus.close()
    a = np.concatenate(parts) if parts else np.zeros((0, 3))
    a = a[np.all(np.isfinite(a), axis=1)]
    if a.shape[0] < 10:
        raise CalibrationFaultError(
            f"{name}: only {a.shape[0]} samples in {seconds:g} s of reading"
        )
    return a.mean(axis=0)


def offset_tilt_deg(chip: str) -> float:
    """The angle the chip's turn-on offset bounds (every axis at its own bound: the
    MPU-6050's Z is wider than its X and Y) can tilt the gravity it reads by: an
    uncalibrated sensor on a level base reads that much."""
    bound_mg = np.linalg.norm(CHIP_SPECS[chip].per_axis("accel_turn_on_mg"))
    return math.degrees(math.atan(float(bound_mg) * 1e-3))


def check_tolerance_deg(chip: str) -> float:
    """How far from the plan a still read may point: the base's few degrees plus the
    angle the chip's turn-on offset bound can tilt gravity by."""
    return CHECK_TOLERANCE_DEG + offset_tilt_deg(chip)


def _pointing(cos_up: float) -> str:
    """Where the turntable axis points, from the cosine of its angle to up."""
    return "up" if cos_up > 0.7 else ("down" if cos_up < -0.7 else "horizontal")


@dataclass
class OrientationCheck:
    sensor: str
    measured: np.ndarray  # unit specific force in B (stator) or T (rotor)
    expected: np.ndarray  # unit, same frame
    error_deg: float
    found: str  # where the axis points: up, down, horizontal
    ok: bool
    message: str

    def to_json(self) -> dict[str, Any]:
        return {
            "sensor": self.sensor,
            "measured_dir": [round(float(x), 6) for x in self.measured],
            "expected_dir": [round(float(x), 6) for x in self.expected],
            "error_deg": round(self.error_deg, 3),
            "found": self.found,
            "ok": self.ok,
        }


def check_orientation(cfg: BenchConfig, devices: BenchDevices) -> OrientationCheck:
    """Does the bench stand as ``cfg`` says? Gravity, read by the stator (or rotor).

    With the stator the whole direction of gravity in B is compared (the axis, and
    for a horizontal axis the encoder zero x_B up); with only a rotor, whose plate
    angle is not read here, just the axis's angle to gravity. Which way a horizontal
    axis points (north or south) gravity cannot tell.
    """
    imu = cfg.stator or cfg.rotor
    assert imu is not None
    a = read_specific_force(devices, imu.name)
    f = imu.mount_matrix @ a  # into B (stator) or T (rotor; z_T is the axis)
    g = float(np.linalg.norm(f))
    if g < 5.0:
        raise CalibrationFaultError(
            f"{imu.name}: reads {g:.2f} m/s^2 at rest, not gravity; check the sensor"
        )
    measured = f / g
    expected = expected_specific_force(cfg)
    if imu.role == "stator":
        err = math.degrees(math.acos(float(np.clip(measured @ expected, -1, 1))))
    else:  # the axis's angle to gravity only
        ang_m = math.degrees(math.acos(float(np.clip(measured[2], -1, 1))))
        ang_e = math.degrees(math.acos(float(np.clip(expected[2], -1, 1))))
        err = abs(ang_m - ang_e)
    found, want = _pointing(measured[2]), _pointing(expected[2])
    planned = cfg.base.axis
    tol = check_tolerance_deg(imu.chip)
    ok = err <= tol
    if ok:
        message = (
            f"orientation checked: the axis points {planned} "
            f"(gravity {err:.1f} deg from the plan as the {imu.name} accelerometer reads it, "
            f"{CHECK_S:g} s still; allowed {tol:.1f} deg: before calibration the chip's "
            f"offsets and mount errors read as a tilt of their own, up to "
            f"{offset_tilt_deg(imu.chip):.1f} deg from its offset bound alone)"
        )
    elif found != want:
        if want == "horizontal":
            todo = f"lay the bench on its side so the axis points {planned}"
        elif found == "horizontal":
            todo = f"stand the bench so the axis points {planned}"
        else:
            todo = "turn the bench over"
        shown = planned if want != "horizontal" else f"horizontal ({planned})"
        message = f"the axis points {found}, not {shown}: {todo} and press Enter"
    else:
        what = "the base's x_B up" if want == "horizontal" else "the base level"
        message = (
            f"the bench is {err:.1f} deg off the planned orientation (axis {planned}, {what}; "
            f"allowed {tol:.1f} deg): set it right and press Enter"
        )
    return OrientationCheck(imu.name, measured, expected, err, found, ok, message)


def instruction(prev: BenchConfig, nxt: BenchConfig) -> str:
    """What the technician must do between two sessions of a one-axis bench."""
    a, b = prev.base.axis, nxt.base.axis
    if a in ("up", "down"):
        how = f"Turn the bench over so the turntable axis points {b}"
    else:
        how = (
            f"Turn the bench around so the turntable axis points {b} "
            "(still horizontal, the base's x_B up)"
        )
    return f"{how}, then press Enter (the turntable is stopped, torque off)"


def wait_for_orientation(
    step: Step,
    prev: Step | None,
    io: Io,
    devices_for: DevicesFor,
    *,
    sim: bool,
    elapsed_s: float = 0.0,
) -> OrientationCheck:
    """Get the bench into ``step``'s orientation and check it from gravity.

    On a real bench the technician is told what to do (before every step after the
    first) and asked again, with what the check found, until the check passes.
    A simulated bench is turned over by the workflow itself; its check must pass.
    """
    prompt = None
    if prev is not None and prev.axis != step.axis:
        if sim:
            io.say(
                f"simulation: turned the simulated bench over (axis {prev.axis} -> {step.axis}) "
                f"in a {SIM_PAUSE_S:g} s pause; the sensors went on drifting meanwhile"
            )
        else:
            prompt = instruction(prev.cfg, step.cfg)
    while True:
        if prompt is not None:
            try:
                io.ask(prompt)
            except (EOFError, KeyboardInterrupt) as e:
                why = "end of input" if isinstance(e, EOFError) else "Ctrl-C"
                raise CalibrationInterruptedError(f"stopped at the prompt ({why})") from None
        try:
            devices = devices_for(step.cfg, sim, elapsed_s)
            check = check_orientation(step.cfg, devices)
        except (CalibrationFaultError, CalibrationInterruptedError, KeyboardInterrupt):
            raise
        except Exception as e:  # a device that does not answer: a fault, not a refusal
            raise CalibrationFaultError(f"orientation check: {type(e).__name__}: {e}") from None
        if check.ok:
            if sim:
                tilt = step.cfg.base.tilt_deg
                io.say(
                    f"{check.message}; simulation: the base stands as configured (tilt "
                    f"{tilt[0]:g}, {tilt[1]:g} deg), the angle read is the simulated chip's "
                    "drawn offset, cross-axis and mount errors"
                )
            else:
                io.say(check.message)
            return check
        if sim:
            raise CalibrationFaultError(
                f"orientation check on the simulated bench: {check.message}"
            )
        prompt = check.message  # what was found and what to do: ask again


# -- running it -----------------------------------------------------------------------------
@dataclass
class Outcome:
    plan: CalibrationPlan
    estimate: EstimateResult
    calibration: Path
    summary: Path
    #: the joint estimate's track after each window of its first pass, per (file index,
    #: kind): what the report draws (the sessions ran without a live estimator)
    tracks: dict[tuple[int, str], list] = field(default_factory=dict)


def _raise_stop(signum: int, _frame: Any) -> None:
    raise CalibrationInterruptedError(f"{signal.Signals(signum).name}")


def _world_time(devices: BenchDevices) -> float | None:
    w = devices.world
    if w is None:
        return None
    return float(w.elapsed_s + w.now_s() - w.t_start_s)


def _session_record(result: SessionResult, path: Path, world_end_s: float | None) -> dict:
    rec: dict[str, Any] = {
        "stop_reason": result.stop_reason,
        "elapsed_s": round(result.elapsed_s, 6),
        "samples": {n: s.samples for n, s in result.imu.items()},
        "gaps": {n: s.gaps for n, s in result.imu.items()},
        "plate_stopped": result.plate_stopped,
    }
    if world_end_s is not None:
        rec["world_end_s"] = world_end_s
    if path.is_file():
        rec["size"] = path.stat().st_size
        rec["sha256"] = _sha256(path)
    return rec


def run_calibration(
    plan: CalibrationPlan,
    io: Io,
    *,
    devices_for: DevicesFor = default_devices,
    on_status: Callable[[Status], None] | None = None,
    on_session_end: Callable[[Step, SessionResult], None] | None = None,
) -> Outcome:
    """Run what is left of ``plan``: each session after its orientation check, then
    the joint estimate, the calibration file and the summary.

    Raises CalibrationInterruptedError (Ctrl-C, SIGTERM, SIGHUP, end of input) or
    CalibrationFaultError; every finished recording is kept and the state file says
    what is done, so ``resume_calibration`` goes on from there.
    """
    make_folder(plan)
    write_state(plan)
    old = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):  # between sessions; a session has its own
        with contextlib.suppress(ValueError):  # not the main thread
            old[sig] = signal.signal(sig, _raise_stop)
    try:
        for i, step in enumerate(plan.steps):
            if step.done:
                io.say(f"session {step.index} (axis {step.axis}): done before -> {step.file}")
                continue
            prev = plan.steps[i - 1] if i else None
            elapsed = pause = None
            if plan.sim and prev is not None:
                elapsed = float(prev.record.get("world_end_s", 0.0)) + plan.pause_s
                pause = plan.pause_s
            if not plan.two_axis:
                check = wait_for_orientation(
                    step,
                    prev,
                    io,
                    devices_for,
                    sim=plan.sim,
                    elapsed_s=(elapsed or 0.0) - (pause or 0.0) / 2,
                )
                step.record["orientation_check"] = check.to_json()
            _run_step(plan, step, io, devices_for, elapsed or 0.0, pause, on_status, on_session_end)
        io.say("estimating the sessions together..." if len(plan.steps) > 1 else "estimating...")
        tracks: dict[tuple[int, str], list] = {}

        def keep(idx: int, kind: str, t_ns: int, names, x, sigma) -> None:
            tracks.setdefault((idx, kind), []).append((t_ns, names, x, sigma))

        try:
            est = replay(
                [plan.folder / s.file for s in plan.steps],
                noise=plan.noise_path,
                on_estimate=keep,
            )
        except KeyboardInterrupt:
            raise
        except Exception as e:
            raise CalibrationFaultError(
                f"the recordings are complete, but the estimate failed: {type(e).__name__}: {e}"
            ) from None
        cal, summ = plan.outputs
        cal.write_text(est.calibration_toml(), encoding="utf-8")
        summ.write_text(json.dumps(summary_of(plan, est), indent=2) + "\n", encoding="utf-8")
        plan.estimated = True
        write_state(plan)
        return Outcome(plan, est, cal, summ, tracks)
    except KeyboardInterrupt:
        raise CalibrationInterruptedError("Ctrl-C") from None
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _run_step(
    plan: CalibrationPlan,
    step: Step,
    io: Io,
    devices_for: DevicesFor,
    elapsed_s: float,
    pause_s: float | None,
    on_status: Callable[[Status], None] | None,
    on_session_end: Callable[[Step, SessionResult], None] | None,
) -> None:
    try:  # checked with the plan; only a change in the folder meanwhile lands here
        rp = plan_session(
            step.cfg,
            profile=None,
            duration_s=plan.duration_s,
            out=plan.folder / step.file,
            seed=None,  # already in the config
            sim=plan.sim,
            realtime=False,
            force=plan.force,
            estimate=False,  # the estimate that counts is the joint one at the end
            elapsed_s=elapsed_s,
            pause_s=pause_s,
            fix_servo_settings=plan.fix_servo_settings,
        )
    except (ConfigError, RecordingError) as e:
        raise CalibrationFaultError(f"session {step.index}: {e}") from None
    io.say(
        f"session {step.index} (axis {step.axis}): {rp.profile.name} for "
        f"{rp.duration_s:g} s -> {rp.out}"
    )
    devices = devices_for(step.cfg, plan.sim, elapsed_s)
    step.record.pop("world_end_s", None)
    result, _ = run_session(rp, estimate=False, on_status=on_status, devices=devices)
    done = result.ok and result.stop_reason == "completed"
    step.record.update(_session_record(result, rp.out, _world_time(devices)))
    step.done = done
    write_state(plan)
    if on_session_end is not None:
        on_session_end(step, result)
    if result.late_signal:
        raise CalibrationInterruptedError(f"{result.late_signal} as session {step.index} finished")
    if not done:
        if result.stop_reason.startswith("interrupted"):
            raise CalibrationInterruptedError(f"session {step.index} {result.stop_reason}")
        raise CalibrationFaultError(f"session {step.index}: {result.stop_reason}")


def summary_of(plan: CalibrationPlan, est: EstimateResult) -> dict[str, Any]:
    """The calibration's summary file: what ran, how it ended, what it found."""
    return {
        "format": SUMMARY_FORMAT,
        "software": f"modbench {software_version()}",
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "started_utc": plan.created_utc,
        "bench": plan.cfg.source,
        "two_axis": plan.two_axis,
        "simulated": plan.sim,
        "seed": plan.seed,
        "duration_s": plan.duration_s,
        "pause_s": plan.pause_s if plan.sim and len(plan.steps) > 1 else None,
        "sessions": [
            {
                "index": s.index,
                "axis": s.axis,
                "file": s.file,
                "earlier_attempts": s.attempts,
                **{k: v for k, v in s.record.items() if k not in ("sha256",)},
            }
            for s in plan.steps
        ],
        "calibration": CALIBRATION_FILE,
        "estimate": est.to_json(),
    }
