"""`bench turntable ...` and `bench devices`: the technician's turntable commands.

    bench turntable status --port /dev/ttyUSB0 [--baud 57600] [--id 1] [--model XM430-W350]
    bench turntable spin --rpm 6 --seconds 30 --port /dev/ttyUSB0
    bench turntable goto 90 --port /dev/ttyUSB0
    bench turntable stop --port /dev/ttyUSB0
    bench devices [CONFIG] [--port /dev/ttyUSB0] [--scan-bauds]

The port, baud, id and model come from the bench file (``--config``; without it the
built-in bench: port ``sim``, 1,000,000 baud, id 1); the flags override them.

The commands that move (spin, goto) keep the bench's limits, checked before anything
moves: the rate against ``max_rate_rpm``, ``--accel`` against ``max_accel_rpm_s``
(without ``--accel``: that limit), and where the plate ends (a goto's angle; a spin's
present angle plus ``--rpm`` times ``--seconds``) against the cable wrap,
``cable_wrap_turns`` either way from 0 deg unless ``slip_ring = true``. The limits are
the ``--config`` file's (with only ``--port``: the built-in bench's turntable table,
said in the refusal); at the bench's tilt servo id, its ``[tilt]`` table's (rate,
acceleration, ``range_deg`` or, ``continuous``, ``cable_wrap_turns`` from level). A
refusal is one line, exit code 2, naming the limit and its key; the servo is left
still, torque off.

``--port sim`` runs the same commands on an emulated bus (wall clock), to try them
with no hardware: servos at ids 1 and 2 (the built-in two-axis bench's turntable and
tilt servo) and at ``--id``, so ``--id 2`` reaches the tilt servo as on a real
two-axis bench, where ``--id`` picks either servo on the shared U2D2. Every command
leaves the servo it drove stopped and torque off, however it ends (normal end,
Ctrl-C, SIGTERM, an error). Errors are one line on stderr and a non-zero exit code,
no traceback.
"""

from __future__ import annotations

import functools
import math
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
from dynamixel_sdk import PortHandler

from bench.session import hold_signals, restore_signals
from common.clock import WallClock
from common.config import BenchConfig, TiltConfig, TurntableConfig
from common.locks import LockedError, acquire
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoBus, ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler
from drivers.turntable.control_table import BAUD_CODES, CONTROL_TABLES
from drivers.turntable.driver import Turntable
from drivers.turntable.errors import (
    SCAN_BAUDS,
    NoServoError,
    TurntableError,
    TurntableLimitError,
)
from drivers.turntable.scan import FoundServo, scan
from drivers.turntable.state import TurntableState

RPM = 2 * math.pi / 60
SIM_PORT = "sim"


#: the ids ``--port sim`` always emulates: the built-in two-axis bench's two servos
SIM_IDS = (1, 2)


def make_port(port: str, model: str, servo_id: int, baud: int) -> tuple[PortHandler, WallClock]:
    """The port to talk on: a real serial device, or for ``sim`` an emulated bus with
    servos of ``model`` at ids 1 and 2 and at ``servo_id``."""
    if port == SIM_PORT:
        ids = sorted({*SIM_IDS, servo_id})
        return sim_bus_port([(i, model) for i in ids], baud)
    return PortHandler(port), WallClock()


def sim_bus_port(servos: list[tuple[int, str]], baud: int) -> tuple[PortHandler, WallClock]:
    """An emulated bus (wall clock) with a servo of each (id, model), each on its own
    plate at rest."""
    clock = WallClock()
    emulators = [
        ServoEmulator(PlatePlant(t0_s=clock.now_s()), clock, model, servo_id, baud)
        for servo_id, model in servos
    ]
    return EmulatedPortHandler(ServoBus(emulators), SIM_PORT, clock), clock


def _accel_option(f: Any) -> Any:
    """--accel, shared by spin and goto."""
    return click.option(
        "--accel",
        type=float,
        default=None,
        help="rpm/s (default: the bench's max_accel_rpm_s; more is refused)",
        callback=_finite(0.1, 600.0, "rpm/s"),
    )(f)


class _Refused(click.ClickException):
    """A request refused before anything moved (exit code 2, as bench run uses)."""

    exit_code = 2


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM and SIGHUP end the command like Ctrl-C, so the plate is stopped on the way
    out."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread: leave signals alone
            break
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _finite(lo: float, hi: float, unit: str):
    """A click callback: a finite number within [lo, hi]."""

    def check(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
        if value is None:
            return value
        if not math.isfinite(value) or not lo <= value <= hi:
            raise click.BadParameter(f"{value!r} is not allowed; allowed: {lo:g} to {hi:g} {unit}")
        return value

    return check


@contextmanager
def connected(port: str, baud: int, servo_id: int, model: str) -> Iterator[Turntable]:
    """A connected turntable; stopped, torque off and closed on every way out."""
    with (
        _port_lock(port, f"bench turntable (servo id {servo_id})"),
        _connected(port, baud, servo_id, model) as tt,
    ):
        yield tt


@contextmanager
def _port_lock(port: str, purpose: str) -> Iterator[None]:
    """The serial port's exclusive lock (none for ``sim``: each process has its own)."""
    if port == SIM_PORT:
        yield
        return
    try:
        lock = acquire(port, "serial port", f"{purpose} on {port}")
    except LockedError as exc:
        raise _Refused(str(exc)) from None
    try:
        yield
    finally:
        lock.release()


@contextmanager
def _connected(port: str, baud: int, servo_id: int, model: str) -> Iterator[Turntable]:
    port_handler, clock = make_port(port, model, servo_id, baud)
    tt = Turntable(port_handler, servo_id, model, clock=clock)
    silent = False
    interrupted: str | None = None
    try:
        with _sigterm_raises():
            try:
                tt.connect(baud)
            except NoServoError:
                silent = True  # nothing to stop
                raise
            yield tt
    except TurntableLimitError as exc:  # a request the servo cannot do: nothing moved
        raise _Refused(str(exc)) from None
    except TurntableError as exc:
        raise click.ClickException(str(exc)) from None
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP: said below, once stopped
        words = str(exc).split()
        interrupted = (
            signal.Signals(int(words[1])).name
            if len(words) == 2 and words[0] == "signal" and words[1].isdigit()
            else "Ctrl-C"
        )
    finally:
        # a second Ctrl-C, SIGTERM or SIGHUP must not cut the stop short
        held = hold_signals()
        try:
            if port_handler.is_open and not silent:
                report = tt.close()
                if interrupted:
                    click.echo(f"interrupted ({interrupted}): {report.summary()}", err=True)
                elif not report.ok:
                    click.echo(f"warning: stop: {report.summary()}", err=True)
            elif port_handler.is_open:
                port_handler.closePort()
        finally:
            restore_signals(held)
    if interrupted:
        raise click.exceptions.Exit(130)


@dataclass(frozen=True)
class AxisLimits:
    """The bench's limits for the servo a command drives: its ``[turntable]`` table's,
    or at the bench's tilt servo id its ``[tilt]`` table's; ``source`` says whose."""

    axis: TurntableConfig | TiltConfig
    source: str

    @property
    def table(self) -> str:
        return "tilt" if isinstance(self.axis, TiltConfig) else "turntable"

    def _refuse(self, what: str, limit: str, note: str = "") -> _Refused:
        return _Refused(
            f"{what}: over the bench's limit {self.table}.{limit} ({self.source}{note})"
        )

    def check_rate(self, rpm: float, accel_rpm_s: float | None) -> None:
        """Refuse (exit 2) a rate or acceleration over the table's limits."""
        a = self.axis
        if abs(rpm) > a.max_rate_rpm * (1 + 1e-9):
            raise self._refuse(f"--rpm {rpm:g}", f"max_rate_rpm = {a.max_rate_rpm:g}")
        if accel_rpm_s is not None and accel_rpm_s > a.max_accel_rpm_s * (1 + 1e-9):
            raise self._refuse(
                f"--accel {accel_rpm_s:g} rpm/s", f"max_accel_rpm_s = {a.max_accel_rpm_s:g}"
            )

    def check_angle(self, what: str, angle_rad: float) -> None:
        """Refuse (exit 2) a move that ends outside the cable wrap (or the tilt's range),
        as ``TurntableConfig.allows`` / ``TiltConfig.allows`` say."""
        a = self.axis
        deg = math.degrees(angle_rad)
        if isinstance(a, TiltConfig):
            if a.allows(angle_rad, a.level):
                return
            if a.continuous:
                turns = abs(angle_rad - a.level) / (2 * math.pi)
                raise self._refuse(
                    f"{what} ends at {deg:.1f} deg, {turns:.2f} turns from level "
                    f"({a.level_deg:g} deg)",
                    f"cable_wrap_turns = {a.cable_wrap_turns:g}",
                )
            lo, hi = a.range_deg
            raise self._refuse(f"{what} ends at {deg:.1f} deg", f"range_deg = [{lo:g}, {hi:g}]")
        if a.allows(angle_rad, 0.0):
            return
        turns = abs(angle_rad) / (2 * math.pi)
        raise self._refuse(
            f"{what} ends at {deg:.1f} deg, {turns:.2f} turns from 0 deg",
            f"cable_wrap_turns = {a.cable_wrap_turns:g}",
            "; none with slip_ring = true",
        )


def axis_limits(cfg: BenchConfig, config: Path | None, servo_id: int) -> AxisLimits:
    """The limits for the servo at ``servo_id``: the tilt's at the bench's tilt id, else
    the turntable's."""
    source = str(config) if config is not None else "the built-in bench's, no --config given"
    if cfg.tilt is not None and servo_id == cfg.tilt.servo_id:
        return AxisLimits(cfg.tilt, source)
    return AxisLimits(cfg.turntable, source)


def moving_servo_options(f: Any) -> Any:
    """``servo_options`` for a command that moves: it gets the bench's ``limits`` too."""
    return servo_options(f, limits=True)


def servo_options(f: Any, limits: bool = False) -> Any:
    """--config/--port/--baud/--id/--model, shared by the turntable commands.

    The port, baud, id and model come from the bench file given with ``--config`` (or,
    with ``--port`` and no file, the built-in bench's: 1,000,000 baud, id 1); each flag
    given overrides its value. One of ``--config`` and ``--port`` is required: a
    ``stop`` typed in a hurry must never "succeed" on the emulated servo while the
    real plate turns. The command gets them resolved, as ``port``, ``baud``,
    ``servo_id`` and ``model`` (and with ``limits``, its ``AxisLimits``).
    """

    @functools.wraps(f)
    def resolved(
        config: Path | None,
        port: str | None,
        baud: int | None,
        servo_id: int | None,
        model: str | None,
        **kwargs: Any,
    ) -> Any:
        target = resolve_servo(config, port, baud, servo_id, model)
        if limits:
            kwargs["limits"] = axis_limits(_bench(config), config, target[2])
        return f(*target, **kwargs)

    g: Any = resolved
    g = click.option(
        "--model",
        type=click.Choice(sorted(CONTROL_TABLES)),
        help="servo model, checked against what answers (default: the bench file's for "
        "that id, else XM430-W350)",
    )(g)
    g = click.option(
        "--id",
        "servo_id",
        type=click.IntRange(0, 252),
        help="servo id (default: the bench file's turntable servo_id)",
    )(g)
    g = click.option(
        "--baud",
        type=click.Choice([str(b) for b in sorted(BAUD_CODES)]),
        callback=lambda ctx, param, value: None if value is None else int(value),
        help="servo baud rate (default: the bench file's turntable baud)",
    )(g)
    g = click.option(
        "--port",
        help="serial port of the U2D2 (e.g. /dev/ttyUSB0), or 'sim' for an emulated servo "
        "(default: the --config file's turntable port; one of the two is required)",
    )(g)
    return click.option(
        "--config",
        "-c",
        type=click.Path(dir_okay=False, path_type=Path),
        help="bench file to take the port, baud, id and model from (without it: --port, "
        "at the built-in bench's 1000000 baud and id 1)",
    )(g)


def _bench(config: Path | None) -> Any:
    """The bench file (or the built-in bench); a bad one is the one-line error, exit 2."""
    from bench.user_errors import UserError
    from common.config import ConfigError, load_config

    try:
        return load_config(config)
    except ConfigError as e:
        raise UserError(str(e)) from None


def resolve_servo(
    config: Path | None,
    port: str | None,
    baud: int | None,
    servo_id: int | None,
    model: str | None,
) -> tuple[str, int, int, str]:
    """(port, baud, servo id, model): the flags given, the rest from the bench file
    (``config``, or the built-in default bench). The model of a servo at the file's
    tilt id is the tilt servo's; at an id the file does not name, XM430-W350.
    Without ``config`` a ``port`` is required (UserError, exit 2)."""
    if config is None and port is None:
        from bench.user_errors import UserError

        raise UserError(
            "which servo? give --config BENCH.toml (its turntable port, baud and id) or "
            "--port PATH (the U2D2, e.g. /dev/ttyUSB0; --port sim for the emulated servo)"
        )
    cfg = _bench(config)
    t = cfg.turntable
    sid = t.servo_id if servo_id is None else servo_id
    if model is None:
        if sid == t.servo_id:
            model = t.model
        elif cfg.tilt is not None and sid == cfg.tilt.servo_id:
            model = cfg.tilt.model
        else:
            model = "XM430-W350"
    return (port or t.port, t.baud if baud is None else baud, sid, model)


def _line(state: TurntableState) -> str:
    return (
        f"{state.angle_deg:9.2f} deg  {state.rpm:7.2f} rpm  {state.temperature_c:4.0f} degC  "
        f"{state.input_voltage_v:5.1f} V"
    )


def _check_alarm(state: TurntableState, port: str) -> None:
    if state.hardware_errors:
        raise TurntableError(
            f"hardware error: {', '.join(state.hardware_errors)}; fix the cause, then "
            f"`bench turntable reboot --port {port}` clears it"
        )


@click.group("turntable")
def turntable() -> None:
    """Drive the turntable's Dynamixel servo directly (status, spin, goto, stop)."""


@turntable.command("status")
@servo_options
def status(port: str, baud: int, servo_id: int, model: str) -> None:
    """Print who answers and how the plate is."""
    with connected(port, baud, servo_id, model) as tt:
        info = tt.info
        assert info is not None
        state = tt.read_state()
        mode = tt.operating_mode.name.lower().replace("_", " ") if tt.operating_mode else "?"
        torque = "on" if tt.torque_enabled() else "off"
        click.echo(
            f"servo     {info.model} (model {info.model_number}), firmware v{info.firmware}, "
            f"id {info.servo_id} on {info.port} at {info.baud} baud"
        )
        click.echo(
            f"position  {state.angle_deg:.2f} deg ({state.position_counts} counts), "
            f"{state.rpm:.2f} rpm, {'moving' if state.moving else 'still'}"
        )
        click.echo(f"mode      {mode}, torque {torque}")
        load = (
            f"current {state.current_a:.3f} A"
            if state.current_a is not None
            else f"load {state.load_percent:.1f} %"
        )
        click.echo(
            f"supply    {state.input_voltage_v:.1f} V, temperature {state.temperature_c:.0f} degC, "
            f"{load}"
        )
        click.echo(f"watchdog  {tt.watchdog_s:.2f} s (the servo stops if the host goes silent)")
        click.echo(f"errors    {', '.join(state.hardware_errors) or 'none'}")
        try:
            _check_alarm(state, port)
        except TurntableError as exc:
            raise click.ClickException(str(exc)) from None


@turntable.command("spin")
@moving_servo_options
@click.option(
    "--rpm",
    type=float,
    required=True,
    callback=_finite(-1000.0, 1000.0, "rpm"),
    help="rate, rev/min (negative: clockwise)",
)
@click.option(
    "--seconds", type=float, required=True, callback=_finite(0.0, 86400.0, "s"), help="how long"
)
@_accel_option
def spin(
    port: str,
    baud: int,
    servo_id: int,
    model: str,
    rpm: float,
    seconds: float,
    accel: float | None,
    limits: AxisLimits,
) -> None:
    """Spin at --rpm for --seconds, then stop (Ctrl-C stops the plate too); within the
    bench's rate, acceleration and cable-wrap limits."""
    limits.check_rate(rpm, accel)
    accel = limits.axis.max_accel_rpm_s if accel is None else accel
    with connected(port, baud, servo_id, model) as tt:
        here = tt.read_state()
        _check_alarm(here, port)
        limits.check_angle(
            f"spin at {rpm:g} rpm for {seconds:g} s from {here.angle_deg:.1f} deg",
            here.angle_rad + rpm * RPM * seconds,
        )
        tt.spin(rpm * RPM, accel * RPM)
        click.echo(f"spinning at {rpm:g} rpm for {seconds:g} s (Ctrl-C stops)")
        next_print = 0.0
        start = tt.clock.now_ns()
        for state in tt.monitor(seconds, 0.05):
            elapsed = (state.t_ns - start) * 1e-9
            if elapsed >= next_print:
                click.echo(f"  t={elapsed:6.1f} s {_line(state)}")
                next_print += 1.0
            _check_alarm(state, port)
        report = tt.stop()
        final = report.final_state
        where = f" at {final.angle_deg:.2f} deg" if final else ""
        click.echo(f"stopped{where}: {report.summary()}")


@turntable.command("goto", context_settings={"ignore_unknown_options": True})
@moving_servo_options
@click.argument("degrees", type=float, callback=_finite(-360_000.0, 360_000.0, "deg"))
@click.option(
    "--rpm",
    type=float,
    default=None,
    callback=_finite(0.23, 1000.0, "rpm"),
    help="peak rate (default: 10, or the bench's max_rate_rpm if lower; more is refused)",
)
@_accel_option
def goto(
    port: str,
    baud: int,
    servo_id: int,
    model: str,
    degrees: float,
    rpm: float | None,
    accel: float | None,
    limits: AxisLimits,
) -> None:
    """Turn to DEGREES (absolute, multi-turn; negative ones too: goto -90), then torque
    off; within the bench's rate, acceleration and cable-wrap (or tilt range) limits."""
    rpm = min(10.0, limits.axis.max_rate_rpm) if rpm is None else rpm
    limits.check_rate(rpm, accel)
    accel = limits.axis.max_accel_rpm_s if accel is None else accel
    limits.check_angle(f"goto {degrees:g} deg", math.radians(degrees))
    with connected(port, baud, servo_id, model) as tt:
        here = tt.read_state()
        _check_alarm(here, port)
        distance = abs(math.radians(degrees) - here.angle_rad)
        rate, acc = rpm * RPM, accel * RPM
        timeout = distance / rate + 2 * rate / acc + 5.0
        tt.goto(math.radians(degrees), rate, acc)
        click.echo(f"going from {here.angle_deg:.2f} to {degrees:g} deg at <= {rpm:g} rpm")
        state = tt.wait_until_arrived(timeout)
        report = tt.stop()
        click.echo(f"at {state.angle_deg:.2f} deg: {report.summary()}")


@turntable.command("stop")
@servo_options
def stop(port: str, baud: int, servo_id: int, model: str) -> None:
    """Bring the plate to rest and turn torque off."""
    with connected(port, baud, servo_id, model) as tt:
        report = tt.stop()
        if not report.ok:
            raise TurntableError(f"stop: {report.summary()}")
        final = report.final_state
        click.echo(f"stopped{f' at {final.angle_deg:.2f} deg' if final else ''}, torque off")


@turntable.command("reboot")
@servo_options
def reboot(port: str, baud: int, servo_id: int, model: str) -> None:
    """Reboot the servo (clears a latched hardware error once its cause is gone)."""
    with connected(port, baud, servo_id, model) as tt:
        tt.reboot()
        errors = tt.hardware_errors()
        click.echo(f"rebooted; hardware errors: {', '.join(errors) or 'none'}")


# -- bench devices --------------------------------------------------------------------------
#: what a bench file says answers on its port: (what, id, model, baud)
Expected = tuple[str, int, str, int]


def _scan_dynamixel(
    port: str, bauds: list[int], expect: list[Expected], problems: list[str]
) -> None:
    """Print what answers on ``port``; note problems against each expected servo (the
    turntable and, on a two-axis bench, the tilt servo: one broadcast PING finds both)."""
    if port == SIM_PORT:
        if expect:  # the configured servos, at the configured baud
            handler, _ = sim_bus_port([(e[1], e[2]) for e in expect], expect[0][3])
        else:
            handler, _ = make_port(port, "XM430-W350", 1, bauds[0])
    else:
        handler = PortHandler(port)
    try:
        with _port_lock(port, "bench devices (scanning)"):
            found = scan(handler, bauds)
    except TurntableError as exc:
        problems.append(str(exc))
        return
    for servo in found:
        mark = ""
        for what, servo_id, _, baud in expect:
            if (servo.servo_id, servo.baud) == (servo_id, baud):
                mark = f"  <- the configured {what}"
        click.echo(
            f"dynamixel  {port}  {servo.baud:>7} baud  id {servo.servo_id:>3}  {servo.model} "
            f"(model {servo.model_number}), firmware v{servo.firmware}{mark}"
        )
    if not found:
        tried = ", ".join(str(b) for b in bauds)
        hint = (
            "check the 12 V supply and the TTL cable"
            if len(bauds) > 1
            else f"check the 12 V supply and the cable, or scan: bench devices --port {port} "
            "--scan-bauds"
        )
        problems.append(f"no Dynamixel answered on {port} at {tried} baud: {hint}")
        click.echo(f"dynamixel  {port}: nothing answers at {tried} baud")
    for e in expect:
        _check_expected(found, e, port, problems)


def _check_expected(
    found: list[FoundServo], expect: Expected, port: str, problems: list[str]
) -> None:
    what, servo_id, model, baud = expect
    table = "tilt" if what == "tilt servo" else "turntable"
    at_id = [s for s in found if s.servo_id == servo_id]
    exact = [s for s in at_id if s.baud == baud]
    if exact and exact[0].model != model:
        problems.append(
            f"expected {model} at id {servo_id} on {port}, found {exact[0].model} "
            f"(model {exact[0].model_number}): fix [{table}] model in the config"
        )
    elif not exact and at_id:
        problems.append(
            f"the {what} (id {servo_id}) answers at {at_id[0].baud} baud, the config says "
            f"{baud}: set baud = {at_id[0].baud} or change the servo with Dynamixel Wizard"
        )
    elif not exact and found:
        ids = ", ".join(str(s.servo_id) for s in found)
        problems.append(
            f"no {what} at id {servo_id} (found id {ids}): fix [{table}] servo_id in the config"
        )


def _probe_i2c(cfg: Any, problems: list[str]) -> None:
    if cfg.turntable.simulated:
        click.echo("i2c        simulated bench (port sim): the IMUs are emulated, no bus to probe")
        return
    try:
        from smbus2 import SMBus

        from drivers.imu import probe
    except ImportError as exc:  # pragma: no cover - while drivers.imu is being written
        click.echo(f"i2c        cannot probe: {exc}")
        return
    for bus_number in sorted({imu.bus for imu in cfg.imus}):
        configured = {imu.address: imu for imu in cfg.imus if imu.bus == bus_number}
        try:
            bus = SMBus(bus_number)
        except OSError as exc:
            problems.append(
                f"cannot open /dev/i2c-{bus_number} ({exc.strerror or exc}): enable I2C "
                "(raspi-config / device tree) and add yourself to the i2c group"
            )
            click.echo(f"i2c-{bus_number}      cannot open: {exc.strerror or exc}")
            continue
        try:
            for address in sorted(set(configured) | {0x68, 0x69}):
                chip = probe(bus, address)
                imu = configured.get(address)
                note = f"  <- {imu.name} (configured {imu.chip})" if imu else ""
                click.echo(f"i2c-{bus_number}      0x{address:02x}  {chip or 'nothing'}{note}")
                if imu and chip is None:
                    problems.append(
                        f"IMU {imu.name} ({imu.chip}) not found at 0x{address:02x} on "
                        f"i2c-{bus_number}: check its wiring and address pin"
                    )
                elif imu and chip != imu.chip:
                    problems.append(
                        f"IMU {imu.name}: expected {imu.chip} at 0x{address:02x} on "
                        f"i2c-{bus_number}, found {chip}"
                    )
        finally:
            bus.close()


@click.command("devices")
@click.argument("config", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--port", help="serial port to scan (default: the config's turntable port)")
@click.option(
    "--baud",
    type=click.Choice([str(b) for b in sorted(BAUD_CODES)]),
    callback=lambda ctx, param, value: None if value is None else int(value),
    help="baud rate to ping at (default: the bench file's, or the built-in bench's 1000000)",
)
@click.option(
    "--scan-bauds",
    is_flag=True,
    help=f"ping at each of {', '.join(str(b) for b in SCAN_BAUDS)} baud",
)
def devices(config: Path | None, port: str | None, baud: int | None, scan_bauds: bool) -> None:
    """List the Dynamixel servos that answer and the IMUs on the configured I2C buses.

    With CONFIG (or none and no --port: the built-in bench), what answers is checked
    against the configuration: the turntable and, on a two-axis bench, the tilt servo.
    """
    cfg = _bench(config)  # (none: the built-in bench, port sim at 1000000 baud)
    problems: list[str] = []
    port_name = port or cfg.turntable.port
    expect: list[Expected] = []
    if port_name == cfg.turntable.port:
        t = cfg.turntable
        expect.append(("turntable", t.servo_id, t.model, baud or t.baud))
        if cfg.tilt is not None:  # on the same bus, at the same baud
            expect.append(("tilt servo", cfg.tilt.servo_id, cfg.tilt.model, baud or t.baud))
    default_baud = baud or cfg.turntable.baud
    bauds = list(SCAN_BAUDS) if scan_bauds else [default_baud]
    if default_baud not in bauds:
        bauds.insert(0, default_baud)
    _scan_dynamixel(port_name, bauds, expect, problems)
    if config is not None or port is None or port_name == cfg.turntable.port:
        _probe_i2c(cfg, problems)
    if problems:
        raise click.ClickException("; ".join(problems))
