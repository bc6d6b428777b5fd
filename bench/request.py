"""The one validation path: every check a session makes before anything moves.

``bench run`` (through :func:`bench.run.plan_session`) and ``bench config check``
both call :func:`check_request`, so a bench file the check passes is one the run
will not refuse: the profile (built-in or a file) against the turntable's and the
tilt servo's limits, each chip's settings against what its driver allows, the
estimator's preconditions (a rotor IMU; models that can be built from the file),
an undriven plate's (``simulation.plate``: the profile must be ``stationary``, one
axis only), and the session folder.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.devices import imu_settings
from common.config import BenchConfig, ConfigError
from common.profiles import DryRun, Profile, check_limits, resolve_profile


@dataclass(frozen=True)
class CheckedRequest:
    profile: Profile
    duration_s: float
    dry_run: DryRun


def check_request(
    cfg: BenchConfig,
    *,
    profile: str | None = None,
    duration_s: float | None = None,
    estimate: bool = True,
    simulated: bool | None = None,
    fix_servo_settings: bool = False,
) -> CheckedRequest:
    """Resolve and check a session's profile, chips and estimator; raises ConfigError.

    ``simulated`` (default: the bench file's port is ``sim``): the servos are emulated,
    at their factory settings, so what connect would refuse of them is refused here
    too, unless ``fix_servo_settings`` (the session will set them)."""
    prof = resolve_profile(profile or cfg.session.profile)
    if cfg.simulation.undriven:
        check_undriven(cfg, prof)
    dur = float(duration_s if duration_s is not None else cfg.session.duration_s)
    where = prof.source if prof.source != "<built-in>" else cfg.source
    dry = check_limits(prof, dur, cfg.turntable, where, tilt=cfg.tilt)
    if (cfg.turntable.simulated if simulated is None else simulated) and not fix_servo_settings:
        check_simulated_servos(cfg, dry)
    imu_settings(cfg)  # the chips' settings, checked against what their drivers allow
    if estimate:
        check_estimator(cfg)
    return CheckedRequest(prof, dur, dry)


def check_simulated_servos(cfg: BenchConfig, dry: DryRun) -> None:
    """What connect checks of a servo's settings (its Velocity Limit against the
    profile, its Return Delay Time against the session's reads), for the simulated
    servos, which start at their factory settings: the check knows them before the run.
    (A real servo's are read at connect.)"""
    from bench.devices import READ_BUDGET
    from bench.session import SessionSettings
    from drivers.turntable.control_table import control_table
    from drivers.turntable.driver import needs_problems

    tt = cfg.turntable
    spin_rate, tilt_rate = peak_command_rates(cfg, dry)
    servos = [("turntable", tt.model, spin_rate)]
    if cfg.tilt is not None:
        servos.append(("tilt", cfg.tilt.model, tilt_rate))
    for table, model, rate in servos:
        items = control_table(model).by_name
        factory = {k: items[k].default for k in ("Velocity Limit", "Return Delay Time")}
        budget = READ_BUDGET / SessionSettings.turntable_hz
        for name, found, want, why in needs_problems(factory, rate, budget, len(servos), tt.baud):
            fix = (
                "ask less of the profile"
                if name == "Velocity Limit"
                else "raise turntable.baud (1000000 recommended)"
            )
            raise ConfigError(
                f"{cfg.source}: [{table}] the simulated {model}'s factory {name} = {found} "
                f"(wanted {want}): {why}; {fix}, or let bench run --fix-servo-settings set it"
            )


def peak_command_rates(cfg: BenchConfig, dry: DryRun) -> tuple[float | None, float | None]:
    """The fastest rate (rad/s) the session asks of the turntable and of the tilt servo,
    what their Velocity Limits must allow: the profile's commands (the dry run's), and
    on a two-axis bench also the tilt's move to level, which the session makes first
    (at ``tilt.max_rate``) whenever the tilt is not level, whatever the profile."""
    from bench.session import level_move_rate

    tilt_rate = dry.tilt_max_command_rate
    if cfg.tilt is not None:
        tilt_rate = max(tilt_rate or 0.0, level_move_rate(cfg.tilt))
    return dry.max_command_rate, tilt_rate


def check_undriven(cfg: BenchConfig, prof: Profile) -> None:
    """A plate a hand or a spring turns (``simulation.plate``): the session leaves the
    servo's torque off and commands nothing, so only the ``stationary`` profile
    describes it; a two-axis bench on it is not built."""
    what = f"{cfg.source}: simulation.plate = {cfg.simulation.plate!r} (the servo holds torque off"
    if cfg.tilt is not None:
        raise ConfigError(
            f"{what}): an undriven plate on a two-axis bench ([tilt]) is not built yet; "
            "allowed with [tilt]: driven"
        )
    if any(seg.kind != "stationary" for seg in prof.segments):
        raise ConfigError(
            f"{what} and commands no motion): the profile {prof.name!r} would turn the "
            "plate; allowed: stationary (--profile stationary, or session.profile)"
        )


def check_estimator(cfg: BenchConfig) -> None:
    """The live estimator can be built for this bench (it is, the same way, at the start)."""
    from estimator.filter import BiasEstimator, base_model_for

    if cfg.rotor is None:
        raise ConfigError(
            f'{cfg.source}: imu: the estimator needs an [[imu]] with role = "rotor"; '
            "add one, or record only with --no-estimate"
        )
    try:
        est = BiasEstimator(cfg, base=base_model_for(cfg))
    except (ValueError, np.linalg.LinAlgError, ArithmeticError) as e:
        raise ConfigError(f"{cfg.source}: the estimator cannot use this bench: {e}") from None
    for kind, (x, P) in est.prior.items():
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ConfigError(
                f"{cfg.source}: the estimator's {kind} prior is not finite; check the "
                "[[imu]] mounts, lever arms and [simulation.imu] values"
            )


def check_output_folder(folder: Path, source: str, create: bool) -> None:
    """The session folder exists (or is made), is a folder, and can be written."""
    where = f"{source}: session.output_dir = {str(folder)!r}"
    try:
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"{where}: exists and is not a folder")
        probe = folder
        while not probe.exists():
            probe = probe.parent
    except (OSError, ValueError) as e:  # a name too long, a NUL in it
        raise ConfigError(f"{where}: cannot be used ({_reason(e)})") from None
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ConfigError(f"{where}: cannot be created or written ({probe} is not writable)")
    if create:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"{where}: cannot be created ({e.strerror})") from None


def _reason(e: BaseException) -> str:
    return e.strerror if isinstance(e, OSError) and e.strerror else str(e)
