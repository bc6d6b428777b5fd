"""One calibration session, start to finish: check, record, estimate, summarise.

Everything that can be refused is refused before anything moves: the config, the
profile against the turntable's limits, the output path, the driver settings.
Then the scheduler runs with the recorder and the live estimator subscribed, each
on a thread of its own behind a bounded queue (``recordings.background``), so the
loop that drains the FIFOs never waits on the disk or on an estimator window; every
way out stops the plate, and the file is closed with a stop record (or, when the
disk failed, salvaged up to the last chunk that reached it).
"""

from __future__ import annotations

import copy
import getpass
import json
import math
import os
import platform
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from bench.devices import BenchDevices, open_bench
from bench.request import check_output_folder, check_request, peak_command_rates
from bench.session import (
    Session,
    SessionInterruptedError,
    SessionResult,
    SessionSettings,
    Status,
    hold_signals,
    restore_signals,
)
from common.config import BenchConfig, ConfigError
from common.profiles import DryRun, Profile
from common.specs import CHIP_SPECS, DPH
from estimator.filter import BiasEstimator, base_model_for
from estimator.noise_profile import NoiseProfile
from estimator.report import EstimateResult, result_from
from estimator.truth import truth_of
from recordings.background import BackgroundRecorder, BackgroundWorker, log_time_ns
from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples
from recordings.schemas import FORMAT_VERSION
from recordings.writer import SessionRecorder, check_output_path

#: how far (session seconds) the recorder may fall behind before a real-time session
#: stops (the disk cannot keep up); what is queued is still written
WRITER_BACKLOG_S = 5.0
#: how far the live estimator may fall behind before a real-time session gives up
#: its live estimate (the recording goes on; replay the file for the estimate)
ESTIMATOR_BACKLOG_S = 30.0


def software_version() -> str:
    try:
        return importlib_metadata.version("modbench")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover - source tree
        return "unknown"


@dataclass
class RunPlan:
    cfg: BenchConfig
    profile: Profile
    duration_s: float
    out: Path
    sim: bool
    realtime: bool
    force: bool
    dry_run: DryRun
    #: simulation: sensor time since an earlier session of this seed began (its
    #: length plus the pause), so the sensors go on drifting; 0 for a fresh world
    elapsed_s: float = 0.0
    #: the pause since the previous session ended, when known (a simulated bench
    #: turned over by `bench calibrate`); recorded for replay's gap between sessions
    pause_s: float | None = None
    #: ask for real-time priority for the acquisition loop (``--rt``)
    rt: bool = False
    #: the technician's consent to set the servos' persistent settings (Drive Mode,
    #: Secondary ID) when they would change what the commands mean
    fix_servo_settings: bool = False
    #: the chips' noise profile for the live estimator (`--noise`), or None: datasheet
    noise: NoiseProfile | None = None


def plan_session(
    cfg: BenchConfig,
    *,
    profile: str | None,
    duration_s: float | None,
    out: str | Path | None,
    seed: int | None,
    sim: bool,
    realtime: bool,
    force: bool,
    estimate: bool = True,
    create_folder: bool = True,
    elapsed_s: float = 0.0,
    pause_s: float | None = None,
    rt: bool = False,
    fix_servo_settings: bool = False,
) -> RunPlan:
    """Resolve and check everything; raises ConfigError/RecordingError, moves nothing.

    ``create_folder=False`` (a dry run) checks the output folder could be made
    without making it. ``elapsed_s`` and ``pause_s``: see :class:`RunPlan`.
    """
    if seed is not None:
        # the recorded config must be the one that ran: the seed goes into it too
        raw = copy.deepcopy(dict(cfg.raw))
        raw.setdefault("simulation", {})["seed"] = seed
        cfg = replace(cfg, simulation=replace(cfg.simulation, seed=seed), raw=raw)
    if rt and (sim or cfg.turntable.simulated) and not realtime:
        raise ConfigError(
            "--rt: a simulated session runs on a virtual clock, where priority means "
            "nothing; add --realtime to pace it on the wall clock"
        )
    req = check_request(
        cfg,
        profile=profile,
        duration_s=duration_s,
        estimate=estimate,
        simulated=sim or cfg.turntable.simulated,
        fix_servo_settings=fix_servo_settings,
    )
    prof, dur, dry = req.profile, req.duration_s, req.dry_run
    if out is None:
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        folder = Path(cfg.session.output_dir)
        out = folder / f"{stamp}-{prof.name.split(':')[0]}.mcap"
        check_output_folder(folder, cfg.source, create_folder)
        if not create_folder and not folder.exists():
            return RunPlan(
                cfg, prof, dur, Path(out), sim or cfg.turntable.simulated, realtime, force, dry
            )
    path = check_output_path(out, force)
    return RunPlan(
        cfg,
        prof,
        dur,
        path,
        sim or cfg.turntable.simulated,
        realtime,
        force,
        dry,
        elapsed_s=float(elapsed_s),
        pause_s=pause_s,
        rt=rt,
    )


def _metadata(plan: RunPlan, clock_kind: str, world: Any) -> dict[str, dict[str, Any]]:
    cfg = plan.cfg
    meta: dict[str, dict[str, Any]] = {
        "session": {
            "format": FORMAT_VERSION,
            "software": f"modbench {software_version()}",
            "started_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "wall_time_ns": str(time.time_ns()),
            "clock": clock_kind,
            "profile": plan.profile.name,
            "profile_segments": plan.profile.describe(),
            "duration_s": plan.duration_s,
            "simulated": plan.sim,
            "seed": cfg.simulation.seed if plan.sim else None,
            "config_source": cfg.source,
            "config": cfg.raw,
            "host": socket.gethostname(),
            "user": _user(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "site": {
            "name": cfg.site.name,
            "latitude_deg": cfg.site.latitude_deg,
            "height_m": cfg.site.height_m,
            "gravity_mps2": cfg.site.gravity_mps2,
            "base_axis": cfg.base.axis,
            "base_motion": cfg.base.motion,
        },
        "sensors": {
            imu.name: {
                "role": imu.role,
                "chip": imu.chip,
                "bus": imu.bus,
                "address": imu.address,
                "odr_hz": imu.odr_hz,
                "accel_range_g": imu.accel_range_g,
                "gyro_range_dps": imu.gyro_range_dps,
                "mount": imu.mount,
                "lever_arm_m": imu.lever_arm_m,
                "serial": imu.serial,
                "spec": CHIP_SPECS[imu.chip].__dict__,
            }
            for imu in cfg.imus
        },
    }
    if plan.pause_s is not None:
        meta["session"]["pause_before_s"] = plan.pause_s
    if plan.noise is not None:  # the live estimate's noise model (replay takes --noise)
        meta["session"]["noise_profile"] = plan.noise.source
    if world is not None:
        meta["session"]["world_elapsed_s"] = world.elapsed_s
        from drivers.mock.world import describe_truth_constants

        meta["truth"] = describe_truth_constants(world)
    return meta


def _user() -> str:
    """The user's name; with no passwd entry (containers) ``uid N`` instead."""
    try:
        return getpass.getuser()
    except (KeyError, OSError, ImportError):  # getpwuid(): uid not found
        return f"uid {os.getuid()}" if hasattr(os, "getuid") else "unknown"


def run_session(
    plan: RunPlan,
    *,
    estimate: bool = True,
    on_status: Callable[[Status], None] | None = None,
    on_event: Callable[[int, str, str, dict], None] | None = None,
    extra_subscribers: list[Callable[[Any], None]] | None = None,
    devices: BenchDevices | None = None,
    recorder: SessionRecorder | None = None,
    wrap_estimator: Callable[[Callable[[Any], None]], Callable[[Any], None]] | None = None,
) -> tuple[SessionResult, EstimateResult | None]:
    """Run a planned session: record it, estimate live, close the file with its reason.

    ``devices`` may be given already built (tests reach the simulated devices that
    way to inject faults); by default they are built from the plan. ``recorder``
    likewise (tests hand one writing through a faulty file); ``wrap_estimator`` wraps
    the live estimator's intake on its thread (tests slow it down).
    """
    # from here on an ending signal (Ctrl-C, SIGTERM, SIGHUP) is held until the session
    # has its own handlers; one that came meanwhile ends the session at once, cleanly
    # (the file says so), instead of killing the process over a file just created
    early = hold_signals()
    try:
        if devices is None:
            devices = open_bench(
                plan.cfg, sim=plan.sim, realtime=plan.realtime, elapsed_s=plan.elapsed_s
            )
        devices.fix_servo_settings = plan.fix_servo_settings
        # the servos' Velocity Limits must allow what this session asks (checked at connect):
        # the profile's commands, and the tilt's move to level
        devices.peak_rates = peak_command_rates(plan.cfg, plan.dry_run)
        # a virtual clock stands still while the loop waits: there a full queue waits
        virtual = _is_virtual(devices)
        if recorder is None:
            recorder = SessionRecorder(plan.out, force=plan.force)
        _signal_point("recorder-created")
        # (on a virtual clock nothing can be late: the work is done in the loop's thread,
        # which costs less CPU than two threads taking turns, and stays deterministic)
        # (inline, a signal's exception raised inside a worker's work is the session's)
        signals = (KeyboardInterrupt, SystemExit, SessionInterruptedError)
        rec = BackgroundRecorder(
            recorder,
            max_backlog_s=WRITER_BACKLOG_S,
            wait_when_full=virtual,
            inline=virtual,
            passthrough=signals,
        )
    except BaseException:
        restore_signals(early)
        raise
    est_worker: BackgroundWorker | None = None
    try:
        clock_kind = (
            "virtual (simulated, ns)"
            if plan.sim and not plan.realtime
            else "host monotonic (time.monotonic_ns)"
        )
        meta = _metadata(plan, clock_kind, devices.world)
        for name, data in meta.items():
            rec.metadata(name, data)

        def on_estimate(kind: str, t_ns: int, names: list[str], x, sigma) -> None:
            rec.estimate(kind, [t_ns], names, x, sigma)

        def on_base_motion(kind: str, t0_ns: int, t1_ns: int, value, sigma) -> None:
            rec.base_motion(kind, [t0_ns], [t1_ns], value, sigma)

        estimator = (
            BiasEstimator(
                plan.cfg,
                base=base_model_for(plan.cfg),
                on_estimate=on_estimate,
                noise=plan.noise,
                on_base_motion=on_base_motion,
            )
            if estimate
            else None
        )
        if estimator is not None:
            est_worker = BackgroundWorker(
                "live estimator",
                estimator if wrap_estimator is None else wrap_estimator(estimator),
                max_backlog_s=ESTIMATOR_BACKLOG_S,
                wait_when_full=virtual,
                inline=virtual,
                passthrough=signals,
            )
        truth_last: dict[str, TruthSamples] = {}

        def keep_last_truth(block: Any) -> None:
            if isinstance(block, TruthSamples):
                truth_last[block.name] = block

        def event(t_ns: int, kind: str, message: str, data: dict) -> None:
            rec.event(t_ns, kind, message, data)
            if on_event:
                on_event(t_ns, kind, message, data)

        subs: list[Callable[[Any], None]] = [rec, keep_last_truth]
        if est_worker is not None:
            worker = est_worker

            def to_estimator(block: Any) -> None:
                if not isinstance(block, ImuSamples | TurntableSamples):
                    return  # (all the estimator takes)
                if worker.put(block, log_time_ns(block)) or worker.abandoned or worker.error:
                    return
                # real time, and the estimator fell too far behind: the recording
                # goes on, the live estimate is given up (replay gives it)
                why = (
                    f"the live estimator fell {worker.lag_ns() * 1e-9:.0f} s behind (limit "
                    f"{ESTIMATOR_BACKLOG_S:g} s); it was given up, the recording goes on: "
                    f"bench replay {plan.out} gives the estimate"
                )
                worker.abandon(why)
                event(devices.clock.now_ns(), "warning", why, {})

            subs.append(to_estimator)
        subs += extra_subscribers or []
        settings = SessionSettings(duration_s=plan.duration_s, profile=plan.profile, rt=plan.rt)
        status_cb = on_status
        if estimator is not None and est_worker is not None and on_status is not None:
            notes = {"last": ""}
            ew = est_worker

            def sigma_note() -> str:
                _, P = estimator.bias("rotor", "gyro")
                return f"rotor gyro bias sigma {math.sqrt(P.trace() / 3) / DPH:.1f} deg/h"

            def status_cb(st: Status) -> None:
                # the estimator's state, read only between its steps (never waiting)
                notes["last"] = ew.try_locked(sigma_note, notes["last"])
                lag = ew.lag_ns() * 1e-9
                st.note = notes["last"] + (f" ({lag:.0f} s behind)" if lag >= 2 else "")
                on_status(st)

        def command(t_ns: int, c: Any) -> None:
            fields = {"rate_rad_s": c.rate, "accel_rad_s2": c.accel}
            if c.kind == "position":
                fields["angle_rad"] = c.angle
            if c.axis != "spin":  # (the tilt servo of a two-axis bench)
                fields["axis"] = c.axis
            rec.command(t_ns, c.kind, **fields)

        session = Session(
            devices, settings, subs, on_status=status_cb, on_event=event, on_command=command
        )
        session.held_before = early  # (it takes over the held signals)
        _signal_point("session-starting")
        result = session.run(keep_holding=True)  # stops the plate on every way out
    except BaseException:
        # the session never ran (it stops its own plate otherwise): nothing moved
        if est_worker is not None:
            est_worker.abandon("the session could not start")
            est_worker.finish()
        rec.close("fault: the session could not start", devices.clock.now_ns())
        restore_signals(early)
        raise
    _signal_point("session-ended")
    # the plate is at rest and the ending signals are still held: finish the estimate
    # and the file first, then honour a signal that came meanwhile
    held = result.held if result.held is not None else hold_signals()
    try:
        est_result = None
        # the writer first catches up with the session's data: a write failure it hits
        # there fails the session too (no estimate for a file that lacks its data)
        rec.worker.wait_until_idle()
        if rec.failed is not None and result.ok:
            result.ok, result.fault = False, f"{type(rec.failed).__name__}: {rec.failed}"
            result.stop_reason = f"fault: {rec.failed}"
        if est_worker is not None:
            if not result.ok or held.arrived:
                est_worker.abandon("the session did not complete")
            est_worker.finish()  # (catches up with what it was handed)
            result.estimator_max_lag_s = est_worker.max_lag_s
            if result.ok and not held.arrived and est_worker.abandoned:
                result.estimate_error = est_worker.abandoned
            elif result.ok and not held.arrived and est_worker.error is not None:
                e = est_worker.error
                result.estimate_error = f"{type(e).__name__}: {e}"
        if (
            estimator is not None
            and result.ok
            and not held.arrived
            and result.estimate_error is None
        ):
            try:
                estimator.finish()
                truth = truth_at_end(plan.cfg, truth_last)
                if "truth" in meta:  # simulation: the geometry's truth too
                    truth = truth_of(estimator, meta["truth"], truth)
                est_result = result_from(estimator, truth, session=str(plan.out))
                rec.metadata("estimate", est_result.to_json())
            except Exception as e:  # the recording is good; say the estimate is not
                result.estimate_error = f"{type(e).__name__}: {e}"
        if result.estimate_error is not None:
            rec.event(
                devices.clock.now_ns(), "warning", f"estimator failed: {result.estimate_error}"
            )
        if held.arrived:
            result.late_signal = signal.Signals(held.arrived[0]).name
        result.writer_max_lag_s = rec.worker.max_lag_s
        rec.close(result.stop_reason, devices.clock.now_ns(), summary_of(result))
        result.kept_old_file = recorder.kept_old
        _signal_point("file-closed")
        if held.arrived and result.late_signal is None:  # (came while the file closed)
            result.late_signal = signal.Signals(held.arrived[0]).name
        failed = rec.failed
        if failed is not None:
            result.recording_error = str(failed)
            result.file_holds_s = recorder.durable_s()
            if result.ok:  # (the last writes failed after the session's end)
                result.ok, result.fault = False, f"{type(failed).__name__}: {failed}"
                result.stop_reason = f"fault: {failed}"
    finally:
        result.held = None
        restore_signals(held)
    return result, est_result


#: a fault-injection hook for tests: at the named point of run_session the process
#: sends itself the signal named by MODBENCH_SIGNAL (signals in every window)
ENV_SIGNAL_AT, ENV_SIGNAL = "MODBENCH_SIGNAL_AT", "MODBENCH_SIGNAL"


def _signal_point(name: str) -> None:
    if os.environ.get(ENV_SIGNAL_AT) == name:
        signal.raise_signal(signal.Signals[os.environ.get(ENV_SIGNAL, "SIGTERM")])


def _is_virtual(devices: BenchDevices) -> bool:
    from common.clock import VirtualClock

    return isinstance(devices.clock, VirtualClock)


def truth_at_end(cfg: BenchConfig, last: dict[str, TruthSamples]) -> dict[str, dict[str, Any]]:
    """Each sensor's true bias at its last truth sample, by role."""
    out = {}
    for imu in cfg.imus:
        t = last.get(imu.name)
        if t is not None and t.n:
            out[imu.role] = {"accel_bias": t.accel_bias[-1], "gyro_bias": t.gyro_bias[-1]}
    return out


def summary_of(r: SessionResult) -> dict[str, Any]:
    return {
        "elapsed_s": round(r.elapsed_s, 6),
        "wall_s": round(r.wall_s, 3),
        "cpu_s": round(r.cpu_s, 3),
        "imu": {
            n: {
                "samples": s.samples,
                "gaps": s.gaps,
                "overflows": s.overflows,
                "samples_lost": s.samples_lost,
                "rate_hz": round(s.rate_hz, 4),
                "fitted_odr_hz": round(s.odr_hz, 4),
            }
            for n, s in r.imu.items()
        },
        "timing": r.timing,
        "turntable_reads": r.turntable_reads,
        "tilt_reads": r.tilt_reads,
        "commands": r.commands,
        "comm_retries": r.comm_retries,
        "final_angle_deg": round(r.final_angle_deg, 3),
        "fault": r.fault,
        "recording_error": r.recording_error,
        "writer_max_lag_s": round(r.writer_max_lag_s, 3),
        "estimator_max_lag_s": round(r.estimator_max_lag_s, 3),
        "plate_stopped": r.plate_stopped,
        "stop_report": r.stop_report,
    }


def dumps(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=False, default=str)
