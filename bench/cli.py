"""The `bench` command line: what a lab technician types.

Mistakes in what was asked (config, profile, paths) end in one line on stderr and
exit code 2, before anything moves; a device failing mid-session ends with exit
code 1 after the plate is stopped. No tracebacks for either.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

import click

from bench.user_errors import (  # noqa: F401 - the CLI's vocabulary, also from here
    EXIT_FAULT,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    UserError,
    check_writable_file,
)
from common.config import (
    DEFAULT_BENCH_TOML,
    HORIZONTAL_AXES,
    ConfigError,
    default_bench_toml,
    load_config,
)


class BenchGroup(click.Group):
    """Turns the project's own error types into one-line messages."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        from common.locks import LockedError
        from recordings.reader import NotARecordingError
        from recordings.writer import RecordingError

        try:
            return super().invoke(ctx)
        except (ConfigError, RecordingError, NotARecordingError, LockedError) as e:
            raise UserError(str(e)) from None
        except BrokenPipeError:
            # a reader that stopped reading (`bench profiles | head`) is not an error:
            # the rest of the output has nowhere to go, drop it quietly
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            raise click.exceptions.Exit(0) from None


@click.group(cls=BenchGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="modbench")
def main() -> None:
    """modbench: calibrate inertial sensors by turning one relative to another.

    Run `bench COMMAND --help` for each command. With no hardware, add --sim (or use
    port "sim" in the config) to run on the built-in simulated bench.
    """


@main.group("config")
def config_group() -> None:
    """Bench configuration files: a template, and a strict check."""


@config_group.command("default")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), help="write it here")
@click.option("--force", is_flag=True, help="replace an existing file")
@click.option("--two-axis", is_flag=True, help="the built-in two-axis bench (a [tilt] servo)")
def config_default(out: Path | None, force: bool, two_axis: bool) -> None:
    """Print the built-in simulated bench, a template for your own."""
    text = default_bench_toml(True) if two_axis else DEFAULT_BENCH_TOML
    if out is None:
        click.echo(text, nl=False)
        return
    check_writable_file(out, force, "--out", not_one_of=[])
    out.write_text(text, encoding="utf-8")
    click.echo(f"wrote {out}")


@config_group.command("check")
@click.argument("config", type=click.Path(path_type=Path), required=False)
@click.option("--no-estimate", is_flag=True, help="for sessions run with --no-estimate")
def config_check(config: Path | None, no_estimate: bool) -> None:
    """Validate CONFIG (or the built-in bench) and summarise it.

    It makes every check `bench run CONFIG` makes before anything moves (the
    profile against the limits, the chips' settings, the estimator's needs, the
    session folder), so a file it passes is one the run will not refuse.
    """
    from bench.request import check_output_folder, check_request

    cfg = load_config(config)
    req = check_request(cfg, estimate=not no_estimate)
    check_output_folder(Path(cfg.session.output_dir), cfg.source, create=False)
    t = cfg.turntable
    click.echo(f"{cfg.source}: ok")
    zero = ""
    if cfg.tilt is None and cfg.base.axis in HORIZONTAL_AXES:
        b = cfg.base
        zero = (
            f" (encoder zero {b.encoder_zero_deg:g} +- {b.encoder_zero_sigma_deg:g} deg from up)"
            if b.encoder_zero_known
            else f" (encoder zero {b.encoder_zero_deg:g} deg, sigma "
            f"{b.encoder_zero_sigma_deg:g} (unknown): found from gravity)"
        )
    click.echo(
        f"  site: {cfg.site.name}, latitude {cfg.site.latitude_deg} deg, "
        f"height {cfg.site.height_m} m; axis {cfg.base.axis}{zero}, base {cfg.base.motion}"
    )
    wrap = "slip ring" if t.slip_ring else f"cable wrap +/-{t.cable_wrap_turns} turns"
    click.echo(
        f"  turntable: {t.model} id {t.servo_id} on {t.port} at {t.baud} baud, "
        f"<= {t.max_rate_rpm} rpm, <= {t.max_accel_rpm_s} rpm/s, {wrap}"
    )
    if cfg.tilt is not None:
        tl = cfg.tilt
        span = (
            f"cable wrap +/-{tl.cable_wrap_turns} turns"
            if tl.continuous
            else f"range {tl.range_deg[0]:g} to {tl.range_deg[1]:g} deg"
        )
        click.echo(
            f"  tilt: {tl.model} id {tl.servo_id} on the same bus, <= {tl.max_rate_rpm} rpm, "
            f"<= {tl.max_accel_rpm_s} rpm/s, {span}, level at {tl.level_deg:g} deg"
        )
    for imu in cfg.imus:
        click.echo(
            f"  imu {imu.name} ({imu.role}): {imu.chip} at 0x{imu.address:02x} on bus {imu.bus}, "
            f"{imu.odr_hz} Hz, +/-{imu.accel_range_g} g, +/-{imu.gyro_range_dps} dps"
        )
    click.echo(
        f"  session: {req.profile.name} for {req.duration_s:g} s "
        f"(peak {req.dry_run.max_rate * 60 / (2 * math.pi):.2f} rpm), into "
        f"{cfg.session.output_dir}"
    )


MAX_DURATION_S = 7 * 86400.0


def parse_duration(text: str) -> float:
    """'90', '90.5', '90s', '10m', '1h', '1h30m', '7d', '1d12h' -> seconds (0.1 s to
    7 days)."""
    import re

    t = text.strip().lower()
    bad = UserError(f"--duration {text!r}: expected seconds or a value like 90s, 10m, 1h30m, 1d12h")
    if not t.isascii():
        raise bad
    if re.fullmatch(r"\d+(\.\d+)?", t):
        value = float(t)
    else:
        num = r"(\d+(?:\.\d+)?)"
        m = re.fullmatch(f"(?:{num}d)?(?:{num}h)?(?:{num}m)?(?:{num}s)?", t)
        if not t or m is None:
            raise bad
        parts = [(v, u) for v, u in zip(m.groups(), "dhms", strict=True) if v is not None]
        value = sum(float(a) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[b] for a, b in parts)
    if not 0.1 <= value <= MAX_DURATION_S:
        raise UserError(f"--duration {text!r}: out of range; allowed: 0.1 s to 7 days")
    return value


def _clock(seconds: float) -> str:
    m, sec = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def live_eta(elapsed_s: float, duration_s: float, wall_s: float, first_s: float) -> str:
    """The wall time left of a session at its pace so far: session seconds since its
    first status (``first_s``) over the wall seconds since (``wall_s``); a simulated
    session's pace is said beside it ("12x real time"). Empty until there is a pace."""
    done_s = elapsed_s - first_s
    left_s = duration_s - elapsed_s
    if done_s <= 0 or wall_s <= 0 or left_s <= 0:
        return ""
    pace = done_s / wall_s
    left = left_s / pace
    text = f"{left:.1f} s" if left < 10 else f"{left:.0f} s" if left < 60 else _clock(left)
    if not 0.8 < pace < 1.25:
        text += f" ({pace:.1f}x real time)" if pace < 10 else f" ({pace:.0f}x real time)"
    return text


class _Live:
    """The live line: elapsed, samples, drops, plate angle; a bar when on a terminal."""

    def __init__(self, quiet: bool, clock: Callable[[], float] | None = None) -> None:
        import time

        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last_wall = 0.0
        self.last_pct = -10
        self._time = clock or time.monotonic
        #: the first status's wall time and session time: the pace is measured from
        #: there (not from the set-up before the session's first second)
        self.start: tuple[float, float] | None = None

    def __call__(self, st) -> None:
        if self.quiet:
            return
        pct = 100.0 * st.elapsed_s / st.duration_s if st.duration_s else 100.0
        now = self._time()
        samples = ", ".join(f"{k} {v}" for k, v in st.samples.items())
        bar_n = int(pct / 5)
        line = (
            f"[{'#' * bar_n}{'.' * (20 - bar_n)}] {st.elapsed_s:7.1f}/{st.duration_s:.0f} s"
            f"  samples: {samples}  gaps {st.gaps}  overflows {st.drops}"
            f"  late {st.late_max_ms:.0f} ms  FIFO {st.fill_max_pct:.0f} %"
            f"  plate {st.angle_deg:9.1f} deg"
            f" {st.rate_rpm:+6.2f} rpm" + (f"  {st.note}" if st.note else "")
        )
        if self.start is None:
            self.start = (now, st.elapsed_s)
        eta = live_eta(st.elapsed_s, st.duration_s, now - self.start[0], self.start[1])
        if eta:
            line += f"  ETA {eta}"
        if self.tty:
            if now - self.last_wall >= 0.2:
                click.echo("\r" + line, nl=False, err=True)
                self.last_wall = now
        elif pct - self.last_pct >= 10:
            click.echo(line, err=True)
            self.last_pct = pct

    def done(self) -> None:
        if self.tty and not self.quiet:
            click.echo("", err=True)


@main.command("profiles")
def profiles_cmd() -> None:
    """List the built-in rotation profiles, their parameters and defaults."""
    from common.profiles import COMMON, KINDS

    click.echo("Built-in profiles (use --profile NAME or NAME:key=value,key=value,")
    click.echo("or a TOML file of [[segment]] tables; see common/profiles.py):\n")
    for kind, params in KINDS.items():
        default = " (default)" if kind == "carousel" else ""
        click.echo(f"{kind}{default}")
        for key, (dflt, lo, hi, unit, meaning) in {**params, **COMMON}.items():
            d = (
                {"duration_s": "session's", "tilt_deg": "previous segment's (0: level)"}.get(
                    key, "turntable limit"
                )
                if dflt is None
                else dflt
            )
            click.echo(f"    {key:16s} {meaning}; default {d}; {lo:g} to {hi:g} {unit}")


#: `bench run` and `bench calibrate` write the HTML report unless told not to
NO_REPORT = click.option(
    "--no-report",
    is_flag=True,
    envvar="MODBENCH_NO_REPORT",
    help="no HTML report beside the recording (also MODBENCH_NO_REPORT=1)",
)


def _write_report(
    files: list[Path], out: Path, result, quiet: bool, say=click.echo, tracks=None
) -> None:
    """The report after a session; a report that cannot be made is a note, not a fault
    (the recording and the calibration are what count)."""
    from bench.progress import Progress
    from bench.report_html import ReportError, make_report

    prog = Progress("report", quiet=quiet)
    try:
        rep = make_report(files, out, result=result, force=True, progress=prog, tracks=tracks)
    except (ReportError, OSError, ValueError) as e:
        prog.done()
        click.echo(f"note: no report ({e}); bench report {' '.join(map(str, files))}", err=True)
        return
    prog.done()
    say(f"report: {rep.out}")


def _record_history(result, calibration: Path | None, configured: str = "") -> None:
    """Every calibration goes into the history store; a store that cannot be written
    is a note (the calibration file was written)."""
    from bench.history import HistoryError, default_path, record

    path = default_path(configured)
    try:
        record(path, result, calibration_file=calibration, simulated=bool(result.truth))
    except (HistoryError, OSError) as e:
        click.echo(f"note: not recorded in the calibration history: {e}", err=True)


@main.command("run")
@click.argument("config", type=click.Path(path_type=Path), required=False)
@click.option("--sim", is_flag=True, help="run on the simulated bench (no hardware)")
@click.option("--profile", help="built-in profile (NAME or NAME:k=v,...) or a profile .toml")
@click.option("--duration", help="session length: seconds, or 90s, 10m, 1h30m, 1d12h (up to 7d)")
@click.option("--out", type=click.Path(path_type=Path), help="output .mcap file")
@click.option(
    "--seed",
    type=click.IntRange(0, 2**63 - 1),
    help="simulation seed, 0 to 2^63-1 (overrides the config's)",
)
@click.option("--realtime", is_flag=True, help="pace a simulated session at wall-clock speed")
@click.option(
    "--rt",
    is_flag=True,
    help="real-time priority (SCHED_FIFO) and a core of its own for the acquisition loop",
)
@click.option("--force", is_flag=True, help="replace an existing output file")
@click.option("--calibration", type=click.Path(path_type=Path), help="write a calibration TOML")
@click.option("--no-estimate", is_flag=True, help="record only, no live estimator")
@click.option("--quiet", "-q", is_flag=True, help="no live line")
@click.option("--dry-run", is_flag=True, help="check and print the plan; move nothing")
@click.option(
    "--fix-servo-settings",
    is_flag=True,
    help="set the servos' persistent settings (Drive Mode, Secondary ID, Velocity Limit, "
    "Return Delay Time) if they are wrong for this session",
)
@click.option(
    "--noise", type=click.Path(path_type=Path), help="the chips' noise profile (bench noise --json)"
)
@NO_REPORT
def run_cmd(
    config,
    sim,
    profile,
    duration,
    out,
    seed,
    realtime,
    rt,
    force,
    calibration,
    no_estimate,
    quiet,
    dry_run,
    fix_servo_settings,
    noise,
    no_report,
) -> None:
    """Run a calibration session: turn the plate through a profile, record to MCAP.

    With no CONFIG and --sim it runs the built-in simulated bench.
    """
    from dataclasses import replace

    from bench.run import plan_session, run_session
    from estimator.noise_profile import load_noise_profile

    if config is None and not sim:
        raise UserError("give a bench CONFIG file, or --sim for the built-in simulated bench")
    cfg = load_config(config)
    plan = plan_session(
        cfg,
        profile=profile,
        duration_s=parse_duration(duration) if duration is not None else None,
        out=out,
        seed=seed,
        sim=sim,
        realtime=realtime,
        force=force,
        estimate=not no_estimate,
        create_folder=not dry_run,
        rt=rt,
        fix_servo_settings=fix_servo_settings,
    )
    plan.fix_servo_settings = fix_servo_settings
    if noise is not None:
        if no_estimate:
            raise UserError("--noise is for the estimator; drop --no-estimate")
        plan = replace(plan, noise=load_noise_profile(noise, plan.cfg))
        for line in plan.noise.warnings:
            click.echo(f"warning: {line}", err=True)
    inputs = [p for p in (config, Path(plan.profile.source), noise) if p is not None and p.exists()]
    for inp in inputs:
        if plan.out.resolve() == inp.resolve():
            raise UserError(
                f"--out {plan.out}: is the input {inp}; give the recording its own name"
            )
    if calibration is not None:
        if no_estimate:
            raise UserError("--calibration needs the estimator; drop --no-estimate")
        check_writable_file(calibration, force, "--calibration", not_one_of=[plan.out, *inputs])
    report = None if no_report or no_estimate or dry_run else plan.out.with_suffix(".html")
    if report is not None:
        others = [plan.out, *inputs, *([calibration] if calibration is not None else [])]
        check_writable_file(report, force, "the report", not_one_of=others)
    where = "simulated bench" if plan.sim else f"{cfg.turntable.port}"
    if dry_run:
        d = plan.dry_run
        rpm = 60 / (2 * 3.141592653589793)
        click.echo(f"dry run: {plan.profile.name} for {plan.duration_s:g} s on the {where}")
        click.echo(f"  segments: {plan.profile.describe()}")
        sent = (
            "0 commands sent (undriven plate)"
            if cfg.simulation.undriven
            else f"{d.commands} commands"
        )
        click.echo(
            f"  {sent}; peak rate {d.max_rate * rpm:.2f} rpm "
            f"(limit {cfg.turntable.max_rate_rpm:g}), peak acceleration "
            f"{d.max_accel * rpm:.1f} rpm/s (limit {cfg.turntable.max_accel_rpm_s:g}),"
        )
        click.echo(
            f"  turns from the start {d.min_turns:+.2f} to {d.max_turns:+.2f} (cable wrap "
            + ("slip ring" if cfg.turntable.slip_ring else f"+/-{cfg.turntable.cable_wrap_turns:g}")
            + "): within limits"
        )
        if d.tilt_max_rate is not None and cfg.tilt is not None:
            tl = cfg.tilt
            span = (
                f"cable wrap +/-{tl.cable_wrap_turns:g} turns"
                if tl.continuous
                else f"range {tl.range_deg[0]:g} to {tl.range_deg[1]:g} deg"
            )
            click.echo(
                f"  tilt: {d.tilt_moves} moves, servo angle {math.degrees(d.tilt_min_angle):+.1f}"
                f" to {math.degrees(d.tilt_max_angle):+.1f} deg ({span}), peak rate "
                f"{d.tilt_max_rate * rpm:.2f} rpm (limit {tl.max_rate_rpm:g}), peak acceleration "
                f"{d.tilt_max_accel * rpm:.1f} rpm/s (limit {tl.max_accel_rpm_s:g}): within limits"
            )
        if cfg.simulation.undriven:
            click.echo(
                f"  the plate is not driven (simulation.plate = {cfg.simulation.plate!r}): the "
                "session sends no command and leaves torque off; the plan below is for a plate "
                "that stays still: what a hand or a spring turns it through is not known ahead"
            )
        if not no_estimate:
            from estimator.plan import observability_plan

            obs = observability_plan(cfg, plan.profile, plan.duration_s)
            click.echo("  " + obs.table().replace("\n", "\n  "))
            if cfg.tilt is not None and cfg.stator is not None:
                click.echo(
                    "  (a level tilt axis; the stator's accelerometer bias loses about 12 ug "
                    "per 0.1 degree the tilt axis is off level)"
                )
        click.echo(f"  would record to {plan.out}; nothing moved")
        return
    click.echo(
        f"session: {plan.profile.name} for {plan.duration_s:g} s on the {where} -> {plan.out}"
    )
    live = _Live(quiet)
    result, est = run_session(plan, estimate=not no_estimate, on_status=live)
    live.done()
    if result.rt_message:
        click.echo(result.rt_message)
    if result.refused:
        kept = f"the old {plan.out} was kept" if result.kept_old_file else None
        raise UserError(
            f"{result.refused} (nothing moved; {kept or f'{plan.out} records the refusal'})"
        )
    click.echo(f"stop: {result.stop_reason}; turntable: {result.stop_report}")
    for name, st in result.imu.items():
        click.echo(
            f"  {name}: {st.samples} samples, {st.gaps} gaps, {st.overflows} overflows"
            + (f" ({st.samples_lost} samples lost)" if st.samples_lost else "")
            + ", "
            f"{st.rate_hz:.3f} Hz (fitted ODR {st.odr_hz:.3f} Hz)"
        )
    click.echo(
        f"  turntable: {result.turntable_reads} reads, {result.commands} commands, "
        f"{result.comm_retries} retries; final angle {result.final_angle_deg:.1f} deg"
        + (f"; tilt: {result.tilt_reads} reads" if cfg.tilt is not None else "")
    )
    from recordings.info import timing_line

    for dev, t in result.timing.items():
        click.echo(f"  timing {dev}: {timing_line(t)}")
    click.echo(f"  duration {result.elapsed_s:.2f} s of session time in {result.wall_s:.2f} s")
    click.echo(
        f"  file: {plan.out}"
        + (" (the old file, kept: this session recorded nothing)" if result.kept_old_file else "")
    )
    if est is not None:
        click.echo("")
        click.echo(est.table())
        if calibration is not None:
            calibration.write_text(est.calibration_toml(), encoding="utf-8")
            click.echo(f"calibration: {calibration}")
            _record_history(est, calibration, cfg.session.history)
        if report is not None and result.ok and not result.late_signal:
            _write_report([plan.out], report, est, quiet)
    if result.recording_error:
        plate = (
            "plate stopped"
            if result.plate_stopped
            else f"the plate could not be stopped by the host ({result.stop_report})"
        )
        click.echo(
            f"Error: {result.recording_error}; {plate}; the file holds "
            f"{result.file_holds_s or 0.0:.1f} s",
            err=True,
        )
        raise click.exceptions.Exit(EXIT_FAULT)
    if result.late_signal:
        click.echo(
            f"Error: {result.late_signal} came while the session was finishing; the "
            "plate was already stopped and the recording is complete",
            err=True,
        )
        raise click.exceptions.Exit(EXIT_INTERRUPTED)
    if result.estimate_error:
        click.echo(
            f"Error: the recording is complete, but the estimate failed: {result.estimate_error}",
            err=True,
        )
        raise click.exceptions.Exit(EXIT_FAULT)
    if not result.ok:
        interrupted = result.stop_reason.startswith("interrupted")
        raise click.exceptions.Exit(EXIT_INTERRUPTED if interrupted else EXIT_FAULT)


@main.command("info")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def info_cmd(file: Path, as_json: bool) -> None:
    """Summarise a session file (also an unfinished one)."""
    import json

    from recordings.info import human, info

    s = info(file)
    click.echo(json.dumps(s, indent=2, allow_nan=False) if as_json else human(s))


@main.command("replay")
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="machine-readable output (SI units)")
@click.option("--model", type=click.Choice(["two-sensor", "single-sensor"]), default="two-sensor")
@click.option(
    "--base",
    type=click.Choice(["still", "moving"]),
    default=None,
    help="still-bench knowledge or none (default: what the bench file says)",
)
@click.option(
    "--passive",
    is_flag=True,
    help="use no encoder: the rotor's turn integrated from the two gyros (passive modulation)",
)
@click.option("--calibration", type=click.Path(path_type=Path), help="write a calibration TOML")
@click.option("--force", is_flag=True, help="replace an existing calibration file")
@click.option(
    "--accept-damaged",
    is_flag=True,
    help="a damaged or unfinished file: estimate on what is clean and exit 0",
)
@click.option(
    "--accel-unit", type=click.Choice(["auto", "ug", "mg"]), default="auto",
    help="the table's accelerometer unit (auto: by size)",
)  # fmt: skip
@click.option(
    "--gyro-unit", type=click.Choice(["auto", "deg/h", "deg/s"]), default="auto",
    help="the table's gyro unit (auto: by size)",
)  # fmt: skip
@click.option(
    "--noise", type=click.Path(path_type=Path), help="the chips' noise profile (bench noise --json)"
)
def replay_cmd(
    files,
    as_json: bool,
    model: str,
    base: str,
    passive,
    calibration,
    force,
    accept_damaged,
    accel_unit,
    gyro_unit,
    noise,
) -> None:
    """Estimate the biases from a recording (the live estimator, fed from the file).

    Several FILES of the same sensors, each a session with the bench set up
    differently (e.g. the axis up, then down), are estimated together: that
    separates what one orientation cannot. A damaged file is estimated on its
    clean part before the damage, an unfinished one on what was written: the
    output says so (JSON: "recording_problems") and the exit code is 1, and no
    calibration is written, unless --accept-damaged.
    """
    import json

    from estimator.replay import replay
    from recordings.info import finite

    if calibration is not None:
        check_writable_file(calibration, force, "--calibration", not_one_of=list(files))
    from bench.progress import Progress

    problems: list[str] = []
    notes: list[str] = []  # the noise profile's unresolved terms
    prog = Progress("replay", quiet=not sys.stderr.isatty())  # a CI log: the result only
    try:
        res = replay(
            list(files),
            model=model,
            base=base,
            passive=passive,
            progress=prog,
            problems=problems,
            noise=noise,
            notes=notes,
        )
    finally:
        prog.done()
    for line in notes:
        click.echo(f"warning: {line}", err=True)
    units = {"accel": accel_unit, "gyro": gyro_unit}
    if as_json:
        out = res.to_json()
        if problems:  # (a sound file's output is the estimate alone)
            out["recording_problems"] = problems
        if notes:
            out["noise_profile_warnings"] = notes
        click.echo(json.dumps(finite(out), indent=2, allow_nan=False))
    else:
        click.echo(res.table(units))
        for line in problems:
            click.echo(f"WARNING: {line}")
    if problems and not accept_damaged:
        click.echo(
            f"Error: {problems[0]}"
            + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")
            + "; no calibration written; --accept-damaged takes this estimate",
            err=True,
        )
        raise click.exceptions.Exit(EXIT_FAULT)
    if calibration is not None:
        calibration.write_text(res.calibration_toml(), encoding="utf-8")
        if not as_json:
            click.echo(f"calibration: {calibration}")
        _record_history(res, calibration)


@main.command("noise")
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="machine-readable output (SI units)")
@click.option("--plot", type=click.Path(path_type=Path), help="write the Allan deviations (.png)")
@click.option("--force", is_flag=True, help="replace an existing --plot file")
@click.option(
    "--ci-level",
    type=click.FloatRange(0.5, 0.999),
    default=0.95,
    show_default=True,
    help="two-sided confidence level of the intervals",
)
def noise_cmd(files, as_json: bool, plot: Path | None, force: bool, ci_level: float) -> None:
    """Allan deviation and IEEE noise terms of every sensor, from still data.

    Uses the stator and every still stretch of the rotor (a stationary session,
    `bench run --profile stationary --duration 3h`, is best). Several FILES of the
    same sensors are pooled. --json gives a noise profile for `--noise`.
    """
    import json

    from estimator.noise import analyse_recordings, format_noise, noise_result, plot_noise

    if plot is not None:
        if plot.suffix.lower() != ".png":
            raise UserError(f"--plot {plot}: give a .png file name")
        check_writable_file(plot, force, "--plot", not_one_of=list(files))
    from bench.progress import Progress

    prog = Progress("noise", quiet=not sys.stderr.isatty())  # a CI log: the result only
    try:
        sensors, truth, warnings = analyse_recordings(list(files), ci_level, progress=prog)
    except RuntimeError as e:  # allantools missing
        raise UserError(str(e)) from None
    finally:
        prog.done()
    if as_json:
        res = noise_result(sensors, truth, warnings, [str(f) for f in files], ci_level=ci_level)
        click.echo(json.dumps(res, indent=2))
    else:
        click.echo(format_noise(sensors, truth, warnings, ci_level))
    if plot is not None:
        plot_noise(sensors, plot, ci_level)
        if not as_json:
            click.echo(f"plot: {plot}")


@main.command("calibrate")
@click.argument("config", type=click.Path(path_type=Path), required=False)
@click.option("--sim", is_flag=True, help="run on the simulated bench (no hardware)")
@click.option("--two-axis", is_flag=True, help="with no CONFIG: the built-in two-axis bench")
@click.option(
    "--duration",
    help="per session: seconds, or 90s, 10m, 1h30m, 1d12h, up to 7d (default: the config's)",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="folder for the recordings, calibration and summary (default: a new one)",
)
@click.option(
    "--seed",
    type=click.IntRange(0, 2**63 - 1),
    help="simulation seed, 0 to 2^63-1 (overrides the config's)",
)
@click.option("--json", "as_json", is_flag=True, help="print the estimate as replay --json does")
@click.option(
    "--resume", type=click.Path(path_type=Path), help="go on with the calibration in this folder"
)
@click.option("--force", is_flag=True, help="replace the files of an existing --out folder")
@click.option("--quiet", "-q", is_flag=True, help="no live line")
@click.option(
    "--noise", type=click.Path(path_type=Path), help="the chips' noise profile (bench noise --json)"
)
@click.option(
    "--fix-servo-settings",
    is_flag=True,
    help="set the servos' persistent settings (as bench run --fix-servo-settings)",
)
@NO_REPORT
def calibrate_cmd(
    config,
    sim,
    two_axis,
    duration,
    out,
    seed,
    as_json,
    resume,
    force,
    quiet,
    noise,
    fix_servo_settings,
    no_report,
):
    """A complete calibration: every session the bench needs, then the estimate.

    A two-axis bench ([tilt]) runs one session of its scheme. A one-axis bench runs
    one session with the axis as configured and one with the bench turned over
    (the technician is told what to do, and the new orientation is checked from
    gravity); in simulation the bench turns itself over. Both sessions are then
    estimated together (as `bench replay FIRST SECOND`). The folder gets the
    recordings, calibration.toml and summary.json; Ctrl-C keeps every finished
    recording, and --resume DIR goes on where it stopped.
    """
    import json

    from bench import calibrate as cal

    dur = parse_duration(duration) if duration is not None else None
    cfg = None
    if config is not None:
        cfg = load_config(config)
        if two_axis and cfg.tilt is None:
            raise UserError(f"--two-axis: {config} has no [tilt] table; it is a one-axis bench")
    elif two_axis or sim:
        cfg = load_config(None, two_axis=two_axis)
    say_err = as_json  # stdout carries only the JSON then

    def say(line: str) -> None:
        click.echo(line, err=say_err)

    def ask(prompt: str) -> str:
        click.echo(prompt + " ", nl=False, err=True)
        line = sys.stdin.readline()
        if not line:
            click.echo("", err=True)
            raise EOFError
        return line

    try:
        if resume is not None:
            if out is not None or force:
                raise UserError("--resume goes on in its own folder; drop --out and --force")
            plan = cal.resume_calibration(resume, fix_servo_settings=fix_servo_settings)
            if sim and not plan.sim:
                raise UserError(
                    f"--resume {resume}: this calibration runs on a real bench; drop --sim"
                )
            cal.check_same_request(
                plan, cfg if (config is not None or two_axis) else None, dur, seed
            )
        else:
            if cfg is None:
                raise UserError(
                    "give a bench CONFIG file, or --sim for the built-in simulated bench "
                    "(--two-axis for the two-axis one)"
                )
            plan = cal.plan_calibration(
                cfg,
                config_path=config,
                sim=sim,
                duration_s=dur,
                out=out,
                seed=seed,
                force=force,
                fix_servo_settings=fix_servo_settings,
            )
    except cal.CalibrateError as e:
        raise UserError(str(e)) from None
    if noise is not None:  # checked against the bench before anything moves
        from estimator.noise_profile import load_noise_profile

        for line in load_noise_profile(noise, plan.cfg).warnings:
            click.echo(f"warning: {line}", err=True)
        plan.noise_path = noise
    for line in plan.describe():
        say(line)
    live = _Live(quiet)

    def session_end(step, result) -> None:
        live.done()
        per = ", ".join(f"{n} {s.samples} samples {s.gaps} gaps" for n, s in result.imu.items())
        say(
            f"session {step.index}: {result.stop_reason}, {result.elapsed_s:.1f} s; {per}; "
            f"turntable: {result.stop_report}"
        )

    try:
        outcome = cal.run_calibration(
            plan, cal.Io(say=say, ask=ask), on_status=live, on_session_end=session_end
        )
    except cal.CalibrateError as e:
        raise UserError(str(e)) from None
    except (cal.CalibrationInterruptedError, cal.CalibrationFaultError) as e:
        live.done()
        stopped = isinstance(e, cal.CalibrationInterruptedError)
        done = [s.file for s in plan.steps if s.done]
        kept = (
            f"finished recordings kept in {plan.folder}: {', '.join(done)}"
            if done
            else (f"no session finished yet ({plan.folder})")
        )
        click.echo(
            f"{'Stopped' if stopped else 'Error'}: {e}; {kept}; to go on: {plan.resume_hint()}",
            err=True,
        )
        raise click.exceptions.Exit(EXIT_INTERRUPTED if stopped else EXIT_FAULT) from None
    if as_json:
        click.echo(json.dumps(outcome.estimate.to_json(), indent=2))
    else:
        click.echo("")
        click.echo(outcome.estimate.table())
    say(f"calibration: {outcome.calibration}")
    say(f"summary: {outcome.summary}")
    _record_history(outcome.estimate, outcome.calibration, plan.cfg.session.history)
    if not no_report:
        files = [plan.folder / s.file for s in plan.steps if s.done]
        _write_report(
            files, plan.folder / "report.html", outcome.estimate, quiet, say, outcome.tracks
        )


def _register_optional() -> None:
    """Attach the command groups that live in their own modules."""
    import importlib.util

    if importlib.util.find_spec("bench.turntable_cli") is None:  # not built yet
        return
    from bench import turntable_cli

    main.add_command(turntable_cli.turntable)
    main.add_command(turntable_cli.devices)


def _register_calibration() -> None:
    from bench import calibration_cli

    for name in ("apply_cmd", "export_cmd", "report_cmd", "history_cmd"):
        cmd = getattr(calibration_cli, name, None)
        if cmd is not None:
            main.add_command(cmd)


_register_optional()
_register_calibration()


def run() -> None:  # pragma: no cover - console entry point helper
    sys.exit(main())
