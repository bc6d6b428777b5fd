"""The `bench` command line: what a lab technician types.

Mistakes in what was asked (config, profile, paths) end in one line on stderr and
exit code 2, before anything moves; a device failing mid-session ends with exit
code 1 after the plate is stopped. No tracebacks for either.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from bench.config import DEFAULT_BENCH_TOML, ConfigError, load_config

#: exit codes
EXIT_USAGE = 2  # bad config, profile, arguments: nothing moved
EXIT_FAULT = 1  # a device or the session failed; the plate was stopped


class UserError(click.ClickException):
    """A one-line error about what the user asked for (exit code 2)."""

    exit_code = EXIT_USAGE


class BenchGroup(click.Group):
    """Turns the project's own error types into one-line messages."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except ConfigError as e:
            raise UserError(str(e)) from None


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
def config_default(out: Path | None) -> None:
    """Print the built-in simulated bench, a template for your own."""
    if out is None:
        click.echo(DEFAULT_BENCH_TOML, nl=False)
        return
    if out.exists():
        raise UserError(f"{out}: already exists; choose another name or delete it first")
    out.write_text(DEFAULT_BENCH_TOML, encoding="utf-8")
    click.echo(f"wrote {out}")


@config_group.command("check")
@click.argument("config", type=click.Path(path_type=Path), required=False)
def config_check(config: Path | None) -> None:
    """Validate CONFIG (or the built-in bench) and summarise it."""
    cfg = load_config(config)
    t = cfg.turntable
    click.echo(f"{cfg.source}: ok")
    click.echo(
        f"  site: {cfg.site.name}, latitude {cfg.site.latitude_deg} deg, "
        f"height {cfg.site.height_m} m; axis {cfg.base.axis}, base {cfg.base.motion}"
    )
    wrap = "slip ring" if t.slip_ring else f"cable wrap +/-{t.cable_wrap_turns} turns"
    click.echo(
        f"  turntable: {t.model} id {t.servo_id} on {t.port} at {t.baud} baud, "
        f"<= {t.max_rate_rpm} rpm, <= {t.max_accel_rpm_s} rpm/s, {wrap}"
    )
    for imu in cfg.imus:
        click.echo(
            f"  imu {imu.name} ({imu.role}): {imu.chip} at 0x{imu.address:02x} on bus {imu.bus}, "
            f"{imu.odr_hz} Hz, +/-{imu.accel_range_g} g, +/-{imu.gyro_range_dps} dps"
        )


def _register_optional() -> None:
    """Attach the command groups that live in their own modules."""
    from bench import turntable_cli

    main.add_command(turntable_cli.turntable)
    main.add_command(turntable_cli.devices)


try:
    _register_optional()
except ImportError as _e:  # pragma: no cover - only while a module is being written
    _missing = _e


def run() -> None:  # pragma: no cover - console entry point helper
    sys.exit(main())
