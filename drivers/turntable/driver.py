"""The turntable: one Dynamixel X-series servo on dynamixel-sdk, in SI units.

Built on a ``PortHandler`` it is handed (the stock one on /dev/ttyUSB0, a
pseudo-terminal, or :class:`drivers.mock.servo_port.EmulatedPortHandler`); the first
I/O happens in :meth:`Turntable.connect`. Every bus transaction goes through the
SDK's ``Protocol2PacketHandler.txRxPacket``, so the bytes on the wire are the SDK's.

Around it, what a bench needs from a servo driver:

* errors as exceptions that say what the SDK says and what to try
  (:mod:`drivers.turntable.errors`); transient failures (no reply, damaged reply, a
  servo-side CRC error, a stale reply) are retried ``retries`` times and counted in
  ``comm_retries``;
* every reply is checked: id, parameter count, and for :meth:`read_state` the
  servo's Realtime Tick (a late status packet from an earlier request is refused,
  see :mod:`drivers.turntable.freshness`) and position continuity;
* :meth:`read_state` is one READ of addresses 120..146 (27 bytes); Hardware Error
  Status is read only when the status packet's alert bit says it is set;
* the Bus Watchdog is armed at connect, so the servo stops itself if the host dies;
* :meth:`stop` brings the plate to rest and leaves torque off from any state, and
  never raises (a dead port is reported, not thrown).

Not thread-safe: one thread talks to one port.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import suppress

import serial
from dynamixel_sdk import (
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    INST_CLEAR,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_WRITE,
    MAX_ID,
    PacketHandler,
    PortHandler,
)

from common.clock import Clock, WallClock
from drivers.turntable.control_table import (
    ACCELERATION_RAD_S2,
    EXTENDED_POSITION_LIMIT,
    POSITION_MODES,
    POSITION_RAD,
    RETURN_DELAY_S,
    VELOCITY_RAD_S,
    WATCHDOG_S,
    OperatingMode,
    control_table,
    decode_hardware_errors,
    model_name,
)
from drivers.turntable.errors import (
    SCAN_BAUDS,
    CommCorruptError,
    CommError,
    CommTimeoutError,
    ModelMismatchError,
    NoServoError,
    PersistentSettingsError,
    PortError,
    PortLostError,
    ServoStatusError,
    TorqueOnError,
    TurntableError,
    TurntableLimitError,
    alarm,
    comm_error,
    status_error,
)
from drivers.turntable.freshness import ReplyFreshness
from drivers.turntable.state import ServoInfo, StopReport, TurntableState

try:
    import termios

    _PORT_FAILURES: tuple[type[BaseException], ...] = (
        serial.SerialException,
        OSError,
        termios.error,
    )
except ImportError:  # pragma: no cover - not POSIX
    _PORT_FAILURES = (serial.SerialException, OSError)

log = logging.getLogger(__name__)

#: the block read_state reads: Realtime Tick(120) .. Present Temperature(146)
STATE_START, STATE_END = 120, 147
#: the block connect reads: everything up to and including Bus Watchdog(98)
CONFIG_START, CONFIG_END = 0, 99
ERRNUM_CRC = 3
ALERT = 0x80
#: judge_reply's reason for a servo-side CRC error (retried, not logged as a warning)
SERVO_CRC_ERROR = "the servo received a damaged instruction packet"
CLEAR_MULTI_TURN = [0x01, 0x44, 0x58, 0x4C, 0x22]


def _wrap32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31


def _rpm(rad_s: float) -> float:
    return rad_s * 60.0 / (2.0 * math.pi)


def describe_open_failure(port_name: str, exc: BaseException) -> str:
    """One line saying why a serial port did not open, and what to do."""
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    text = str(exc).replace("\n", " ")
    if code == 2 or "No such file" in text:
        return (
            f"serial port {port_name} does not exist: is the U2D2 plugged in? "
            "`ls /dev/ttyUSB*` lists USB serial adapters"
        )
    if code == 13 or "Permission denied" in text:
        return (
            f"no permission to open {port_name}: add yourself to the dialout group "
            "(`sudo usermod -aG dialout $USER`, then log in again)"
        )
    if code == 16 or "busy" in text.lower():
        return f"{port_name} is busy: another program (Dynamixel Wizard, another bench) has it open"
    return f"cannot open {port_name}: {text}"


class Turntable:
    """A Dynamixel X-series servo turning the bench plate.

    ``Turntable(port_handler, servo_id, model, clock=None, retries=3)`` does no I/O;
    :meth:`connect` opens the port, checks the model, reads the configuration and
    arms the Bus Watchdog. Angles are radians (unwrapped, multi-turn), rates rad/s,
    accelerations rad/s^2; see the module doc for what is checked on the wire.
    """

    def __init__(
        self,
        port_handler: PortHandler,
        servo_id: int = 1,
        model: str = "XM430-W350",
        clock: Clock | None = None,
        retries: int = 3,
        *,
        packet_handler: object | None = None,
    ) -> None:
        if not 0 <= servo_id <= MAX_ID:
            raise ValueError(f"servo id {servo_id} outside 0..{MAX_ID}")
        if retries < 0:
            raise ValueError("retries must be >= 0")
        self.port = port_handler
        self.ph = packet_handler if packet_handler is not None else PacketHandler(2.0)
        self.servo_id = servo_id
        self.model = model
        self.table = control_table(model)
        self.clock: Clock = clock if clock is not None else WallClock()
        self.retries = retries
        #: transactions sent again after a transient failure (since construction)
        self.comm_retries = 0
        #: replies refused as stale (a late status packet to an earlier request)
        self.stale_replies = 0
        #: quiet time before a retry (longer than the FTDI latency timer's default 16 ms)
        self.resync_s = 0.02
        self.info: ServoInfo | None = None
        self.watchdog_s = 0.0
        self._mode: OperatingMode | None = None
        self._velocity_limit_raw = 0
        self._position_limits = (0, 4095)
        #: what the caller of connect needs of the servo (see connect)
        self._needs: tuple[float | None, float | None, int, int] = (None, None, 1, 57600)
        #: the most ``fix_settings`` may set Velocity Limit to, rad/s (see connect)
        self._rate_cap: float | None = None
        self._freshness = ReplyFreshness()
        #: reboots the driver did not do, seen as the Realtime Tick starting again (a
        #: supply dip, another program): torque went off, RAM went back to its defaults
        self.unexpected_reboots = 0
        self._last: TurntableState | None = None
        self._turn_offset = 0
        self._rebase_pending = False
        self._jump_seen: tuple[int, int] | None = None
        self._validated: tuple[list[int], dict[str, int]] | None = None
        # SI scales of the state block's items (take_state_reply runs 100 times a second)
        by_name = self.table.by_name
        self._current_scale = (
            by_name["Present Current"].scale if "Present Current" in by_name else None
        )
        self._load_scale = by_name["Present Load"].scale if "Present Load" in by_name else None
        self._pwm_scale = by_name["Present PWM"].scale
        self._volt_scale = by_name["Present Input Voltage"].scale

    # -- context manager ----------------------------------------------------------------
    def __enter__(self) -> Turntable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- where -------------------------------------------------------------------------
    @property
    def port_name(self) -> str:
        return self.port.getPortName()

    def _where(self) -> str:
        return f"id {self.servo_id} on {self.port_name} at {self.port.getBaudRate()} baud"

    @property
    def velocity_limit_rad_s(self) -> float:
        """The servo's Velocity Limit(44), read at connect."""
        return self._velocity_limit_raw * VELOCITY_RAD_S

    @property
    def operating_mode(self) -> OperatingMode | None:
        """The mode last read or set (None before connect)."""
        return self._mode

    # -- connect / close ---------------------------------------------------------------
    def connect(
        self,
        baud: int = 57600,
        *,
        watchdog_s: float = 0.5,
        fix_settings: bool = False,
        max_rate_rad_s: float | None = None,
        read_budget_s: float | None = None,
        servos_read: int = 1,
        rate_cap_rad_s: float | None = None,
    ) -> ServoInfo:
        """Open the port at ``baud``, ping, check the model, read the configuration.

        ``watchdog_s`` arms the Bus Watchdog (0.02..2.54 s; 0 leaves it off): the servo
        stops the plate if no packet comes for that long while torque is on.
        EEPROM settings that would change what commands and readings mean (Drive
        Mode's direction bit, Secondary ID), or break what the caller needs of the
        servo (``max_rate_rad_s``: the fastest rate it will ask for, against Velocity
        Limit; ``read_budget_s``: how long a state read, one READ or a SYNC READ of
        ``servos_read`` servos, may take on the wire, against Return Delay Time) are
        refused with PersistentSettingsError (:meth:`persistent_problems`), or set
        with ``fix_settings`` (the technician's consent). ``rate_cap_rad_s`` (the
        bench's ``max_rate``): ``fix_settings`` never sets Velocity Limit above it
        (rounded up to the 0.229 rpm unit); a rate above it is refused even with consent.
        """
        self._needs = (max_rate_rad_s, read_budget_s, max(1, servos_read), baud)
        self._rate_cap = rate_cap_rad_s
        try:
            opened = self.port.setBaudRate(baud)
        except _PORT_FAILURES as exc:
            raise PortError(describe_open_failure(self.port_name, exc)) from exc
        if not opened:
            raise PortError(
                f"{self.port_name}: dynamixel-sdk cannot set {baud} baud; use one of "
                f"{', '.join(str(b) for b in SCAN_BAUDS)} (the servo's Baud Rate item)"
            )
        try:
            model_number = self.ping()
        except CommTimeoutError as exc:
            raise NoServoError(
                f"no answer from id {self.servo_id} on {self.port_name} at {baud} baud "
                "([TxRxResult] There is no status packet!): check the 12 V supply at the U2D2 "
                "power hub and the TTL cable; the servo may use another id or baud: run "
                f"`bench devices --port {self.port_name} --scan-bauds`",
                exc.result,
            ) from exc
        if model_number != self.table.model_number:
            raise ModelMismatchError(
                f"expected {self.model} (model {self.table.model_number}) at id "
                f"{self.servo_id} on {self.port_name}, found model {model_number} "
                f"({model_name(model_number)}); fix the configured model, or the id"
            )
        config = self.read_block(CONFIG_START, CONFIG_END)
        if config["Status Return Level"] != 2:
            self._restore_status_return_level(config["Status Return Level"])
        config = self._check_persistent(config, fix_settings)
        self._mode = OperatingMode(config["Operating Mode"])
        self._velocity_limit_raw = config["Velocity Limit"]
        self._position_limits = (config["Min Position Limit"], config["Max Position Limit"])
        self.info = ServoInfo(
            port=self.port_name,
            baud=baud,
            servo_id=self.servo_id,
            model=self.model,
            model_number=model_number,
            firmware=config["Firmware Version"],
        )
        self._freshness.reset()
        self._last = None
        self._turn_offset = 0
        self._rebase_pending = False
        if config["Hardware Error Status"]:
            errors = decode_hardware_errors(config["Hardware Error Status"])
            log.warning("%s: hardware error latched: %s", self._where(), ", ".join(errors))
        if config["Bus Watchdog"] == -1:
            log.warning(
                "%s: Bus Watchdog had tripped (a host went silent); clearing", self._where()
            )
            self.write_item("Bus Watchdog", 0, alarm_ok=True)
        if watchdog_s:
            if self.info.firmware < 38:
                log.warning(
                    "%s: firmware v%d has no Bus Watchdog (v38+): the servo will not stop "
                    "itself if this host dies",
                    self._where(),
                    self.info.firmware,
                )
            else:
                self.set_watchdog(watchdog_s)
        self.read_state()  # the first reply that cannot be stale: it anchors the checks
        log.info("connected: %s firmware v%d, %s", self.model, self.info.firmware, self._where())
        return self.info

    def persistent_problems(self, config: dict[str, int]) -> list[tuple[str, int, int, str]]:
        """EEPROM settings (kept across power-off, so another program may have left them)
        that would change what the driver's commands and readings mean: (item, found,
        wanted, why) for each one that is not as the driver needs it."""
        max_rate, budget, n_read, baud = self._needs
        out = needs_problems(config, max_rate, budget, n_read, baud)
        if config["Drive Mode"] & 0x01:
            out.append(
                (
                    "Drive Mode",
                    config["Drive Mode"],
                    config["Drive Mode"] & ~0x01,
                    "its direction bit is set (Reverse mode): a positive goal would turn "
                    "the plate clockwise and the rotor's angle would have the wrong sign",
                )
            )
        if config["Drive Mode"] & 0x04:
            out.append(
                (
                    "Drive Mode",
                    config["Drive Mode"],
                    config["Drive Mode"] & ~0x05,
                    "its time-based profile bit is set: Profile Velocity and Acceleration "
                    "would be read as times, not the rate and acceleration limits sent",
                )
            )
        if config["Secondary ID"] != 255:
            out.append(
                (
                    "Secondary ID",
                    config["Secondary ID"],
                    255,
                    f"the servo also obeys writes to id {config['Secondary ID']} (another "
                    "servo's commands could move this plate)",
                )
            )
        return out

    def _check_persistent(self, config: dict[str, int], fix: bool) -> dict[str, int]:
        """Refuse (or, with the technician's consent ``fix``, set) the EEPROM settings
        :meth:`persistent_problems` finds; returns the config as it now is."""
        problems = self.persistent_problems(config)
        if not problems:
            return config
        said = "; ".join(f"{n} = {v} (wanted {w}): {why}" for n, v, w, why in problems)
        if not fix:
            raise PersistentSettingsError(
                f"{self._where()}: {said}. These settings are kept across power-off (another "
                "program left them); give consent to set them (bench run "
                "--fix-servo-settings), or set them with Dynamixel Wizard"
            )
        cap = self._rate_cap
        for name, value, want, _why in problems:
            if name == "Velocity Limit" and cap is not None and want > velocity_limit_raw(cap):
                raise PersistentSettingsError(
                    f"{self._where()}: Velocity Limit = {value} (wanted {want}, "
                    f"{_rpm(want * VELOCITY_RAD_S):.2f} rpm): not set, above the bench's limit "
                    f"of {_rpm(cap):.2f} rpm (max_rate_rpm); ask less of the profile"
                )
        if config["Torque Enable"]:
            self.write_item("Torque Enable", 0, alarm_ok=True)  # (EEPROM: torque off)
        wanted = {}
        for name, _value, want, _why in problems:
            wanted[name] = wanted.get(name, want) & want if name == "Drive Mode" else want
        for name, want in wanted.items():
            log.warning("%s: %s was %d; setting it to %d", self._where(), name, config[name], want)
            self.write_item(name, want, alarm_ok=True)
        return self.read_block(CONFIG_START, CONFIG_END)

    def _restore_status_return_level(self, level: int) -> None:
        """Writes are unacknowledged below level 2; the driver needs every status packet.

        Status Return Level is a RAM item (2 again after a reboot), so only another
        program can have lowered it. The write that restores it gets no status packet.
        """
        log.warning("%s: Status Return Level is %d; setting it to 2", self._where(), level)
        try:
            self.ph.write1ByteTxOnly(self.port, self.servo_id, 68, 2)
        except _PORT_FAILURES as exc:
            self.port.is_using = False
            raise PortLostError(f"set Status Return Level: {self.port_name} failed: {exc}") from exc
        if self.read_item("Status Return Level") != 2:
            raise TurntableError(
                f"{self._where()}: Status Return Level is {level} and could not be set to 2; "
                "set it with Dynamixel Wizard (the driver needs a status packet for every write)"
            )

    def close(self) -> StopReport:
        """Stop the plate (torque off) and close the port. Never raises."""
        report = self.stop()
        if self.port.is_open:
            try:
                self.port.closePort()
            except _PORT_FAILURES as exc:
                report.failures.append(f"closing {self.port_name}: {exc}")
        return report

    # -- the transaction -----------------------------------------------------------------
    def _require_open(self, what: str) -> None:
        if not self.port.is_open or self.port.ser is None:
            raise PortError(f"{what}: {self.port_name} is not open; call connect() first")

    def _transact(
        self,
        instruction: int,
        params: list[int],
        *,
        what: str,
        expect_params: int | None = 0,
        validate: Callable[[list[int], int, int], str | None] | None = None,
        retries: int | None = None,
    ) -> tuple[list[int], int, int, int]:
        """One instruction and its status packet: (params, error byte, t_before, t_after).

        Retries no reply, a damaged reply, a reply of the wrong length or from another
        id, a servo-side CRC error, and what ``validate`` refuses.
        """
        self._require_open(what)
        attempts = (self.retries if retries is None else retries) + 1
        failure: TurntableError | None = None
        for attempt in range(attempts):
            if attempt:
                # let replies still in flight land, so that the SDK's flush before the
                # retry removes them instead of the retry taking one for its answer
                self.clock.sleep(self.resync_s)
                self.comm_retries += 1
            length = len(params) + 3
            tx = [0] * (10 + len(params))
            tx[4], tx[5], tx[6], tx[7] = self.servo_id, length & 0xFF, length >> 8, instruction
            tx[8 : 8 + len(params)] = params
            t_before = self.clock.now_ns()
            try:
                rx, result, _ = self.ph.txRxPacket(self.port, tx)
            except _PORT_FAILURES as exc:
                self.port.is_using = False  # the SDK leaves it set when the port throws
                raise PortLostError(
                    f"{what}: {self.port_name} failed ({str(exc).strip() or type(exc).__name__}): "
                    "the USB adapter was unplugged or reset; reconnect it and start again"
                ) from exc
            t_after = self.clock.now_ns()
            if result != COMM_SUCCESS:
                failure = comm_error(result, what, self._where())
                if result == COMM_PORT_BUSY:
                    self.port.is_using = False
                elif result not in (COMM_RX_TIMEOUT, COMM_RX_CORRUPT):
                    raise failure
                log.debug("%s: %s (attempt %d)", what, failure, attempt + 1)
                continue
            data, error, reason = self.judge_reply(rx, expect_params, validate, t_before, t_after)
            if reason is None:
                return data, error, t_before, t_after
            failure = self.refusal(reason, what)
            if reason is SERVO_CRC_ERROR:
                log.debug("%s: %s (attempt %d)", what, failure, attempt + 1)
            else:
                log.warning("%s (attempt %d of %d)", failure, attempt + 1, attempts)
        assert failure is not None
        if attempts > 1:
            failure.args = (f"{failure.args[0]} [after {attempts} attempts]",)
        raise failure

    def judge_reply(
        self,
        rx: list[int],
        expect_params: int | None,
        validate: Callable[[list[int], int, int], str | None] | None,
        t_before: int,
        t_after: int,
    ) -> tuple[list[int], int, str | None]:
        """A status packet the SDK framed (CRC good): (data, error byte, why it is not
        this servo's reply, or None). ``SERVO_CRC_ERROR``: the servo got a damaged packet.

        The one judge of every reply, whether it came to this servo's own instruction
        or in its turn to a group's (:class:`drivers.turntable.group.TurntableGroup`).
        """
        n_params = (rx[5] | (rx[6] << 8)) - 4
        error = rx[8]
        data = list(rx[9 : 9 + max(n_params, 0)])
        reason = None
        if rx[4] != self.servo_id:
            reason = f"status packet from id {rx[4]}"
        elif expect_params is not None and n_params != expect_params:
            reason = f"status packet with {n_params} data bytes, expected {expect_params}"
        elif error & 0x7F == ERRNUM_CRC:
            reason = SERVO_CRC_ERROR
        elif validate is not None and error & 0x7F == 0:
            reason = validate(data, t_before, t_after)
        return data, error, reason

    def refusal(self, reason: str, what: str, *, count: bool = True) -> TurntableError:
        """The error for a reply ``judge_reply`` refused (``count``: a stale one counts
        in ``stale_replies``)."""
        if reason is SERVO_CRC_ERROR:
            return status_error(ERRNUM_CRC, what, self._where())
        if count and reason.startswith("stale"):
            self.stale_replies += 1
        return CommCorruptError(f"{what}: {reason} from {self._where()}; not taken as the reply")

    def _raise_alarm(self, what: str) -> None:
        """Read Hardware Error Status and raise the ServoAlarm it describes."""
        try:
            bits = self.read_item("Hardware Error Status")
        except TurntableError:
            bits = 0
        raise alarm(decode_hardware_errors(bits), what, self._where())

    # -- low level: items --------------------------------------------------------------
    def ping(self) -> int:
        """PING the servo; returns the model number it answers with."""
        data, _, _, _ = self._transact(INST_PING, [], what="ping", expect_params=3)
        return data[0] | (data[1] << 8)

    def read_raw(self, address: int, length: int, what: str = "read") -> tuple[list[int], int]:
        """Bytes at ``address`` and the status error byte (errors 1..7 raise)."""
        params = [address & 0xFF, address >> 8, length & 0xFF, length >> 8]
        data, error, _, _ = self._transact(INST_READ, params, what=what, expect_params=length)
        if error & 0x7F:
            raise status_error(error & 0x7F, what, self._where())
        return data, error

    def read_item(self, name: str) -> int:
        """The raw (sign-converted) value of one control item."""
        item = self.table[name]
        data, _ = self.read_raw(item.address, item.size, f"read {name}")
        return item.decode(data)

    def read_block(self, start: int, end: int) -> dict[str, int]:
        """Raw values of every item inside [start, end), in one READ."""
        data, _ = self.read_raw(start, end - start, f"read {start}..{end - 1}")
        return self.table.decode_block(start, data)

    def write_item(self, name: str, raw: int, *, alarm_ok: bool = False) -> None:
        """Write one item's raw value; the servo's refusal raises ServoStatusError.

        With the status packet's alert bit set, raises ServoAlarm unless ``alarm_ok``
        (the write itself was carried out if no error number came with it).
        """
        item = self.table[name]
        what = f"write {name} = {raw}"
        try:
            payload = list(item.encode(raw))
        except ValueError as exc:
            raise TurntableLimitError(f"{what}: {exc}") from None
        params = [item.address & 0xFF, item.address >> 8, *payload]
        _, error, _, _ = self._transact(INST_WRITE, params, what=what)
        if error & ALERT and not alarm_ok:
            self._raise_alarm(what)
        if error & 0x7F:
            raise status_error(error & 0x7F, what, self._where())

    # -- state -------------------------------------------------------------------------
    def state_read_begins(self) -> None:
        """A new state read: a position jump that an earlier read saw no longer counts
        as the first of two agreeing replies (see :meth:`check_state_reply`)."""
        self._jump_seen = None

    def check_state_reply(self, data: list[int], t_before: int, t_after: int) -> str | None:
        """None if a state block (addresses 120..146) can be the fresh reply to a request
        sent at ``t_before`` and in by ``t_after``; else why not (stale, or a position
        jump no plate can make). Nothing is updated unless it is then taken
        (:meth:`take_state_reply`)."""
        block = self.table.decode_block(STATE_START, data)
        self._validated = (data, block)  # take_state_reply uses the block if data is taken
        stale = self._freshness.check(block["Realtime Tick"], t_before, t_after)
        if stale:
            return stale
        last = self._last
        if last is None or self._rebase_pending:
            return None
        raw = block["Present Position"]
        dt_s = max(t_after - last.t_before_ns, 0) * 1e-9
        max_rate = 1.5 * max(self._velocity_limit_raw * VELOCITY_RAD_S, 1.0) + 2.0
        allowed = max_rate * dt_s / POSITION_RAD + 8
        jump = _wrap32(raw - last.position_counts)
        if abs(jump) <= allowed:
            return None
        # a second reply agreeing with the first jumped one is the truth (someone
        # rebooted the servo, or moved it by hand at speed): accept it and rebase
        if self._jump_seen is not None and abs(_wrap32(raw - self._jump_seen[0])) <= allowed:
            self._rebase_pending = True
            self._jump_seen = None
            log.warning("%s: Present Position jumped by %d counts; rebased", self._where(), jump)
            return None
        self._jump_seen = (raw, t_after)
        return f"implausible position jump of {jump} counts in {dt_s * 1e3:.1f} ms"

    def read_state(self, *, retries: int | None = None) -> TurntableState:
        """Everything about the plate now, from one READ (27 bytes at address 120).

        Stamped with host time around the transaction (see :class:`TurntableState`).
        Hardware errors are reported in the state, not raised. ``retries`` overrides
        the driver's own count for this read.
        """
        self.state_read_begins()
        data, error, t_before, t_after = self._transact(
            INST_READ,
            [STATE_START, 0, STATE_END - STATE_START, 0],
            what="read state",
            expect_params=STATE_END - STATE_START,
            validate=self.check_state_reply,
            retries=retries,
        )
        return self.take_state_reply(data, error, t_before, t_after)

    def take_state_reply(
        self, data: list[int], error: int, t_before: int, t_after: int
    ) -> TurntableState:
        """The state in a reply :meth:`check_state_reply` passed: decoded, unwrapped,
        and the anchor of the next checks. An error number raises; the alert bit reads
        Hardware Error Status (one more READ) into the state."""
        if error & 0x7F:
            raise status_error(error & 0x7F, "read state", self._where())
        validated, self._validated = self._validated, None
        if validated is not None and validated[0] is data:
            block = validated[1]
        else:
            block = self.table.decode_block(STATE_START, data)
        restarts = self._freshness.restarts
        self._freshness.accept(block["Realtime Tick"], t_before, t_after)
        if self._freshness.restarts != restarts:
            # (the angle stays continuous below; whoever runs a session must know)
            self.unexpected_reboots += 1
        hw_bits = self.read_item("Hardware Error Status") if error & ALERT else 0
        raw = block["Present Position"]
        last = self._last
        if last is None:
            unwrapped = raw + self._turn_offset
        elif self._rebase_pending:
            # the servo reset its turn count: keep the angle continuous
            last_unwrapped = last.position_counts + self._turn_offset
            self._turn_offset = 4096 * round((last_unwrapped - raw) / 4096)
            unwrapped = raw + self._turn_offset
        else:
            unwrapped = (
                last.position_counts + self._turn_offset + _wrap32(raw - last.position_counts)
            )
            self._turn_offset = unwrapped - raw
        self._rebase_pending = False
        current = self._current_scale
        load = self._load_scale
        state = TurntableState(
            t_ns=(t_before + t_after) // 2,
            t_before_ns=t_before,
            t_after_ns=t_after,
            position_counts=raw,
            angle_rad=unwrapped * POSITION_RAD,
            velocity_rad_s=block["Present Velocity"] * VELOCITY_RAD_S,
            current_a=None if current is None else block["Present Current"] * current,
            load_percent=None if load is None else block["Present Load"] * load,
            pwm_percent=block["Present PWM"] * self._pwm_scale,
            input_voltage_v=block["Present Input Voltage"] * self._volt_scale,
            temperature_c=float(block["Present Temperature"]),
            moving=bool(block["Moving"]),
            moving_status=block["Moving Status"],
            hardware_error_bits=hw_bits,
            hardware_errors=decode_hardware_errors(hw_bits),
            trajectory_angle_rad=(block["Position Trajectory"] + self._turn_offset) * POSITION_RAD,
            trajectory_velocity_rad_s=block["Velocity Trajectory"] * VELOCITY_RAD_S,
            realtime_tick_ms=block["Realtime Tick"],
        )
        self._last = state
        return state

    def hardware_errors(self) -> tuple[str, ...]:
        """Names of the latched hardware errors (empty when healthy)."""
        return decode_hardware_errors(self.read_item("Hardware Error Status"))

    # -- configuration -------------------------------------------------------------------
    def torque_enabled(self) -> bool:
        return self.read_item("Torque Enable") == 1

    def set_torque(self, on: bool) -> None:
        """Torque on or off. In velocity mode Goal Velocity is zeroed first, so that
        torque-on never starts the plate with a goal left over from before."""
        if on:
            mode = self._mode if self._mode is not None else self._read_mode()
            if mode == OperatingMode.VELOCITY:
                self.write_item("Goal Velocity", 0)
        self.write_item("Torque Enable", 1 if on else 0, alarm_ok=not on)
        if on and self._mode == OperatingMode.POSITION:
            self._rebase_pending = True  # torque-on resets Present Position to one turn

    def _read_mode(self) -> OperatingMode:
        self._mode = OperatingMode(self.read_item("Operating Mode"))
        return self._mode

    def set_mode(self, mode: OperatingMode | int, force: bool = False) -> None:
        """Set the Operating Mode (1 velocity, 4 extended position, ...).

        Operating Mode is an EEPROM item, locked while torque is on: with torque on
        this is refused (TorqueOnError) unless ``force``, which first stops the plate
        and turns torque off. The servo resets its Profile values on a mode change.
        """
        mode = OperatingMode(mode)
        if mode not in self.table.operating_modes:
            modes = ", ".join(
                OperatingMode(m).name.lower() for m in sorted(self.table.operating_modes)
            )
            raise TurntableLimitError(
                f"{self.model} has no {mode.name.lower()} mode; it has: {modes}"
            )
        current = self._read_mode()
        if current == mode:
            return
        if self.torque_enabled():
            if not force:
                raise TorqueOnError(
                    f"operating mode {current.name.lower()} -> {mode.name.lower()} refused: "
                    "torque is on and Operating Mode is in EEPROM, which the servo locks while "
                    "torque is on; call stop() first, or set_mode(..., force=True) to stop the "
                    "plate and turn torque off"
                )
            report = self.stop()
            if not report.torque_off_confirmed:
                raise TorqueOnError(
                    f"could not turn torque off for the mode change: {report.summary()}"
                )
        self.write_item("Operating Mode", int(mode))
        self._mode = mode
        if mode == OperatingMode.POSITION:
            self._rebase_pending = True

    @staticmethod
    def _accel_raw(acceleration_rad_s2: float | None) -> int:
        if acceleration_rad_s2 is None:
            return 0
        raw = round(acceleration_rad_s2 / ACCELERATION_RAD_S2)
        if not 1 <= raw <= 32767:
            raise TurntableLimitError(
                f"profile acceleration {acceleration_rad_s2:g} rad/s^2 outside "
                f"{ACCELERATION_RAD_S2:.3f}..{32767 * ACCELERATION_RAD_S2:.0f} rad/s^2 "
                "(units of 214.577 rev/min^2; None asks for the servo's maximum)"
            )
        return raw

    def _profile_velocity_raw(self, velocity_rad_s: float | None) -> int:
        if velocity_rad_s is None:
            return 0
        raw = round(abs(velocity_rad_s) / VELOCITY_RAD_S)
        if raw < 1 or raw > self._velocity_limit_raw:
            raise TurntableLimitError(
                f"profile velocity {_rpm(velocity_rad_s):.3f} rpm outside 0.229 rpm .. the "
                f"Velocity Limit {_rpm(self.velocity_limit_rad_s):.1f} rpm"
            )
        return raw

    def set_profile(
        self, acceleration_rad_s2: float | None, velocity_rad_s: float | None = None
    ) -> None:
        """Profile Acceleration / Profile Velocity, applied to the next goal.

        None means 0 on the servo: no acceleration limit / the Velocity Limit.
        Velocity mode uses only the acceleration.
        """
        accel = self._accel_raw(acceleration_rad_s2)
        velocity = self._profile_velocity_raw(velocity_rad_s)
        self.write_item("Profile Acceleration", accel)
        self.write_item("Profile Velocity", velocity)

    def set_watchdog(self, seconds: float) -> None:
        """Arm the Bus Watchdog (0.02..2.54 s in 20 ms steps); 0 disarms it."""
        raw = round(seconds / WATCHDOG_S)
        if seconds and not 1 <= raw <= 127:
            raise TurntableLimitError(
                f"Bus Watchdog {seconds:g} s outside 0.02..2.54 s (20 ms units, 1..127)"
            )
        if self.read_item("Bus Watchdog") == -1:
            self.write_item("Bus Watchdog", 0, alarm_ok=True)  # clear a trip first
        self.write_item("Bus Watchdog", raw, alarm_ok=True)
        self.watchdog_s = raw * WATCHDOG_S

    def watchdog_tripped(self) -> bool:
        """True after the servo stopped itself because the host went silent."""
        return self.read_item("Bus Watchdog") == -1

    def clear_watchdog(self) -> None:
        """Clear a Bus Watchdog trip (goal writes are refused until then) and re-arm."""
        self.write_item("Bus Watchdog", 0, alarm_ok=True)
        if self.watchdog_s:
            self.write_item("Bus Watchdog", round(self.watchdog_s / WATCHDOG_S), alarm_ok=True)

    def reboot(self, timeout_s: float = 3.0) -> None:
        """REBOOT the servo and wait until it answers again.

        A reboot clears latched hardware errors, turns torque off, restores RAM
        defaults (the watchdog is re-armed here) and resets the turn count; the
        driver keeps the angle continuous across it.
        """
        self._transact(INST_REBOOT, [], what="reboot")
        deadline = self.clock.now_ns() + round(timeout_s * 1e9)
        while True:
            self.clock.sleep(0.05)
            try:
                self._transact(INST_PING, [], what="ping after reboot", expect_params=3, retries=0)
                break
            except CommError:
                if self.clock.now_ns() > deadline:
                    raise CommTimeoutError(
                        f"reboot: {self._where()} did not answer within {timeout_s:g} s; "
                        "power-cycle the servo"
                    ) from None
        self._freshness.reset()
        self._rebase_pending = True
        self._read_mode()
        if self.watchdog_s:
            self.write_item("Bus Watchdog", round(self.watchdog_s / WATCHDOG_S), alarm_ok=True)

    def clear_multi_turn(self) -> None:
        """CLEAR: bring Present Position back within one turn (plate must be still).

        The driver's unwrapped angle stays continuous; this only moves the servo's
        own count away from the +-256 turn limit of extended position mode.
        """
        _, error, _, _ = self._transact(INST_CLEAR, CLEAR_MULTI_TURN, what="clear multi-turn")
        if error & 0x7F:
            raise status_error(error & 0x7F, "clear multi-turn", self._where())
        self._rebase_pending = True

    # -- motion --------------------------------------------------------------------------
    def _velocity_raw(self, rate_rad_s: float) -> int:
        raw = round(rate_rad_s / VELOCITY_RAD_S)
        if rate_rad_s != 0 and raw == 0:
            raise TurntableLimitError(
                f"{_rpm(rate_rad_s):.4f} rpm is below the servo's resolution (0.229 rpm); "
                "ask for 0 or at least 0.115 rpm"
            )
        if abs(raw) > self._velocity_limit_raw:
            raise TurntableLimitError(
                f"{_rpm(rate_rad_s):.2f} rpm exceeds the servo's Velocity Limit of "
                f"{_rpm(self.velocity_limit_rad_s):.2f} rpm ({self._velocity_limit_raw} x 0.229 "
                "rpm); ask for less, or raise Velocity Limit (EEPROM, with torque off)"
            )
        return raw

    def set_goal_velocity(self, rate_rad_s: float) -> None:
        """Goal Velocity in rad/s (velocity mode), checked against Velocity Limit."""
        raw = self._velocity_raw(rate_rad_s)
        if self._mode != OperatingMode.VELOCITY:
            name = self._mode.name.lower() if self._mode is not None else "unknown"
            raise TurntableError(
                f"goal velocity needs velocity mode; the servo is in {name} mode: "
                "call set_mode(OperatingMode.VELOCITY) with torque off"
            )
        self.write_item("Goal Velocity", raw)

    def _position_raw(self, angle_rad: float) -> int:
        if self._last is None or self._rebase_pending:
            self.read_state()  # the turn offset between servo counts and our angle
        raw = round(angle_rad / POSITION_RAD) - self._turn_offset
        if self._mode == OperatingMode.POSITION:
            lo, hi = self._position_limits
        else:
            lo, hi = -EXTENDED_POSITION_LIMIT, EXTENDED_POSITION_LIMIT
        if not lo <= raw <= hi:
            raise TurntableLimitError(
                f"goal {math.degrees(angle_rad):.2f} deg is {raw} servo counts, outside "
                f"{lo}..{hi} of {self._mode.name.lower() if self._mode else '?'} mode"
            )
        return raw

    def set_goal_position(self, angle_rad: float) -> None:
        """Goal Position as an unwrapped plate angle (rad), 4096 counts a turn."""
        if self._mode not in POSITION_MODES:
            name = self._mode.name.lower() if self._mode is not None else "unknown"
            raise TurntableError(
                f"goal position needs a position mode; the servo is in {name} mode: call "
                "set_mode(OperatingMode.EXTENDED_POSITION) with torque off"
            )
        self.write_item("Goal Position", self._position_raw(angle_rad))

    def goal_raw(
        self,
        *,
        velocity_rad_s: float | None = None,
        angle_rad: float | None = None,
        acceleration_rad_s2: float | None = None,
        rate_rad_s: float | None = None,
    ) -> tuple[int, int, int, int] | None:
        """Raw (Goal Velocity, Profile Acceleration, Profile Velocity, Goal Position) of
        one goal, addresses 104..119: what a group writes to several servos at once.

        ``velocity_rad_s`` (velocity mode) or ``angle_rad`` (position modes, with
        ``rate_rad_s`` the Profile Velocity); checked as :meth:`set_goal_velocity`,
        :meth:`set_goal_position` and :meth:`set_profile` check them, and the servo
        must be in that mode already. The item the mode ignores is written as the
        servo has it in effect: Goal Velocity 0 in a position mode, Goal Position the
        last Present Position in velocity mode (None if that is outside the goal's
        range after more than 256 turns: then write the goal on its own).
        """
        if (velocity_rad_s is None) == (angle_rad is None):
            raise ValueError("goal_raw: give velocity_rad_s or angle_rad, not both")
        accel = self._accel_raw(acceleration_rad_s2)
        if velocity_rad_s is not None:
            raw = self._velocity_raw(velocity_rad_s)
            if self._mode != OperatingMode.VELOCITY:
                name = self._mode.name.lower() if self._mode is not None else "unknown"
                raise TurntableError(
                    f"goal velocity needs velocity mode; id {self.servo_id} is in {name} mode"
                )
            if self._last is None:
                self.read_state()
            assert self._last is not None
            hold = self._last.position_counts
            if not -EXTENDED_POSITION_LIMIT <= hold <= EXTENDED_POSITION_LIMIT:
                return None
            return raw, accel, 0, hold
        assert angle_rad is not None
        velocity = self._profile_velocity_raw(rate_rad_s)
        if self._mode not in POSITION_MODES:
            name = self._mode.name.lower() if self._mode is not None else "unknown"
            raise TurntableError(
                f"goal position needs a position mode; id {self.servo_id} is in {name} mode"
            )
        return 0, accel, velocity, self._position_raw(angle_rad)

    def spin(self, rate_rad_s: float, acceleration_rad_s2: float | None) -> None:
        """Continuous rotation: velocity mode, ramp to ``rate_rad_s`` and hold it."""
        self._velocity_raw(rate_rad_s)
        self._accel_raw(acceleration_rad_s2)
        self.set_mode(OperatingMode.VELOCITY)
        self.set_profile(acceleration_rad_s2)
        if not self.torque_enabled():
            self.set_torque(True)
        self.set_goal_velocity(rate_rad_s)

    def goto(
        self,
        angle_rad: float,
        rate_rad_s: float | None = None,
        acceleration_rad_s2: float | None = None,
    ) -> None:
        """Index to an unwrapped angle: extended position mode, trapezoidal profile."""
        self._accel_raw(acceleration_rad_s2)
        self._profile_velocity_raw(rate_rad_s)
        self.set_mode(OperatingMode.EXTENDED_POSITION)
        raw = self._position_raw(angle_rad)
        self.set_profile(acceleration_rad_s2, rate_rad_s)
        if not self.torque_enabled():
            self.set_torque(True)  # the servo holds where it is
        self.write_item("Goal Position", raw)

    def monitor(self, seconds: float, period_s: float = 0.05) -> Iterator[TurntableState]:
        """Read the state every ``period_s`` for ``seconds`` (keeps the watchdog fed)."""
        end = self.clock.now_ns() + round(seconds * 1e9)
        while True:
            state = self.read_state()
            yield state
            remaining = (end - self.clock.now_ns()) * 1e-9
            if remaining <= 0:
                return
            self.clock.sleep(min(period_s, remaining))

    def _wait(
        self, done: Callable[[TurntableState], bool], timeout_s: float, poll_s: float, what: str
    ) -> TurntableState:
        deadline = self.clock.now_ns() + round(timeout_s * 1e9)
        while True:
            state = self.read_state()
            if done(state):
                return state
            if self.clock.now_ns() > deadline:
                raise TurntableError(
                    f"{what}: not done after {timeout_s:g} s (at {state.angle_deg:.1f} deg, "
                    f"{state.rpm:.2f} rpm)"
                )
            self.clock.sleep(poll_s)

    def wait_until_stopped(self, timeout_s: float = 5.0, poll_s: float = 0.02) -> TurntableState:
        """Poll until the servo says it is not moving and its velocity reads ~0."""
        return self._wait(
            _at_rest,
            timeout_s,
            poll_s,
            "wait until stopped",
        )

    def wait_until_arrived(self, timeout_s: float = 30.0, poll_s: float = 0.02) -> TurntableState:
        """Position modes: poll until the profile is done and the goal reached."""
        return self._wait(
            lambda s: s.in_position and not s.moving, timeout_s, poll_s, "wait until arrived"
        )

    # -- stop ----------------------------------------------------------------------------
    def stop(self, timeout_s: float = 5.0) -> StopReport:
        """Bring the plate to rest and leave torque off, from any state. Never raises.

        Velocity mode: Goal Velocity 0; position modes: the goal becomes the point
        where the current profile can stop; then wait (bounded by ``timeout_s`` on the
        clock) until the servo reports no motion, and turn torque off. Whatever fails
        is logged and listed in the report; torque off is always attempted. With the
        port gone, nothing can be sent: the Bus Watchdog (if armed) stops the servo.
        """
        return stop_servos([self], timeout_s)[0]

    def _command_rest(self, report: StopReport) -> None:
        """With torque on: a goal that stops the plate the way its profile allows."""
        mode = self._read_mode()
        if mode == OperatingMode.VELOCITY:
            try:
                self.write_item("Goal Velocity", 0, alarm_ok=True)
                report.actions.append("goal velocity 0")
            except ServoStatusError as exc:  # e.g. the watchdog tripped: already stopping
                report.actions.append(f"goal velocity 0 refused ({exc.error_name})")
        elif mode in POSITION_MODES:
            state = self.read_state()
            v = state.velocity_rad_s
            accel = self.read_item("Profile Acceleration") * ACCELERATION_RAD_S2
            stop_at = state.angle_rad + (v * abs(v) / (2 * accel) if accel > 0 else 0.0)
            try:
                self.write_item("Goal Position", self._position_raw(stop_at), alarm_ok=True)
                report.actions.append(f"hold at {math.degrees(stop_at):.2f} deg")
            except (ServoStatusError, TurntableLimitError) as exc:
                report.actions.append(f"hold refused ({exc})")
        else:  # current / PWM: no goal that means "stop"; let the gearbox brake it
            self.write_item("Torque Enable", 0, alarm_ok=True)
            report.actions.append(f"{mode.name.lower()} mode: torque off first")

    def _torque_off(self, report: StopReport) -> None:
        try:
            self.write_item("Torque Enable", 0, alarm_ok=True)
            report.actions.append("torque off")
            report.torque_off_confirmed = not self.torque_enabled()
            if not report.torque_off_confirmed:
                report.failures.append("Torque Enable still reads 1 after writing 0")
        except (TurntableError, *_PORT_FAILURES) as exc:
            report.failures.append(f"torque off: {exc}")
            return
        with suppress(TurntableError, *_PORT_FAILURES):
            if report.final_state is None:
                report.final_state = self.read_state()


def _at_rest(state: TurntableState) -> bool:
    return not state.moving and abs(state.velocity_rad_s) <= 1.5 * VELOCITY_RAD_S


def velocity_limit_raw(rate_rad_s: float) -> int:
    """The smallest Velocity Limit (raw, 0.229 rpm units, at most 1023) that allows
    ``rate_rad_s``: the rate rounded up to the unit."""
    return min(math.ceil(rate_rad_s / VELOCITY_RAD_S - 1e-9), 1023)


def needs_problems(
    config: dict[str, int],
    max_rate_rad_s: float | None,
    read_budget_s: float | None,
    servos_read: int,
    baud: int,
) -> list[tuple[str, int, int, str]]:
    """The servo's Velocity Limit and Return Delay Time (``config``: their raw values)
    against what a session needs (see :meth:`Turntable.connect`): (item, found, wanted,
    why) for each that does not do. A read budget the wire alone cannot meet is the
    baud's doing, not the delay's: it is not one of these."""
    out = []
    limit = config["Velocity Limit"]
    if max_rate_rad_s is not None and limit * VELOCITY_RAD_S < max_rate_rad_s * (1 - 1e-9):
        out.append(
            (
                "Velocity Limit",
                limit,
                velocity_limit_raw(max_rate_rad_s),
                f"{_rpm(limit * VELOCITY_RAD_S):.2f} rpm is below the "
                f"{_rpm(max_rate_rad_s):.2f} rpm the session's profile asks for: the servo "
                "would refuse that goal in mid-session",
            )
        )
    delay = config["Return Delay Time"]
    if read_budget_s is not None and delay:
        wire = state_read_wire_s(baud, servos_read)
        window = wire + servos_read * delay * RETURN_DELAY_S
        if window > read_budget_s and wire < read_budget_s:
            out.append(
                (
                    "Return Delay Time",
                    delay,
                    int((read_budget_s - wire) / (servos_read * RETURN_DELAY_S)),
                    f"{delay * RETURN_DELAY_S * 1e6:.0f} us per reply makes a state read take "
                    f"{window * 1e3:.2f} ms at {baud} baud, more than the "
                    f"{read_budget_s * 1e3:.2f} ms the session's reads allow",
                )
            )
    return out


def state_read_wire_s(baud: int, servos: int = 1) -> float:
    """Wire time of a state read (addresses 120..146) at ``baud``: a READ (14 bytes) or a
    SYNC READ of ``servos`` (14 + ``servos`` bytes), and a 38-byte status packet from
    each; 10 bits a byte (start, 8 data, stop). Return Delay Times come on top."""
    instruction = 14 if servos == 1 else 14 + servos
    return (instruction + 38 * servos) * 10 / baud


def stop_servos(
    servos: Sequence[Turntable],
    timeout_s: float = 5.0,
    poll_s: float = 0.02,
    *,
    wait_for_rest: bool = True,
) -> list[StopReport]:
    """Stop several servos together (one port or several); one report each. Never raises.

    Every servo is first told to come to rest (velocity mode: Goal Velocity 0; position
    modes: the goal becomes the point where the current profile can stop), then all are
    polled in turn until each reports no motion (bounded by ``timeout_s`` on the clock;
    the polls keep every servo's Bus Watchdog fed), then torque goes off on each. A
    servo that fails (no answer, an error) is reported and keeps no other from being
    stopped. With the port gone nothing can be sent: the Bus Watchdog stops the servo.

    ``wait_for_rest=False``: plates the servos never drove (a free plate turned by hand,
    a torsion spring's; torque was off all along): nothing here can bring them to rest,
    so torque off is written and confirmed at once, without waiting for stillness.
    """
    reports = [StopReport() for _ in servos]
    reachable: list[tuple[Turntable, StopReport]] = []
    for tt, report in zip(servos, reports, strict=True):
        if not tt.port.is_open or tt.port.ser is None:
            report.failures.append(
                f"{tt.port_name} is not open: nothing sent to id {tt.servo_id} "
                "(an armed Bus Watchdog stops the servo)"
            )
            continue
        try:
            if tt.torque_enabled():
                tt._command_rest(report)
        except (TurntableError, *_PORT_FAILURES) as exc:
            report.failures.append(f"bringing the plate to rest: {exc}")
            if isinstance(exc, PortLostError):
                report.failures.append("torque off not sent: the port is gone")
                continue
        reachable.append((tt, report))
    pending = [(tt, r) for tt, r in reachable if not r.failures] if wait_for_rest else []
    lost: set[int] = set()
    if pending:
        clock = pending[0][0].clock
        deadline = clock.now_ns() + round(timeout_s * 1e9)
        while pending:
            for tt, report in list(pending):
                try:
                    state = tt.read_state()
                except (TurntableError, *_PORT_FAILURES) as exc:
                    report.failures.append(f"bringing the plate to rest: {exc}")
                    pending.remove((tt, report))
                    if isinstance(exc, PortLostError):
                        report.failures.append("torque off not sent: the port is gone")
                        lost.add(id(tt))
                    continue
                if _at_rest(state):
                    report.final_state = state
                    report.actions.append("plate at rest")
                    pending.remove((tt, report))
            if pending and clock.now_ns() > deadline:
                for _, report in pending:
                    report.failures.append(
                        f"plate still moving after {timeout_s:g} s; torque off anyway"
                    )
                break
            if pending:
                clock.sleep(poll_s)
    for tt, report in reachable:
        if id(tt) not in lost:
            tt._torque_off(report)
    for tt, report in zip(servos, reports, strict=True):
        for failure in report.failures:
            log.warning("stop id %d: %s", tt.servo_id, failure)
    return reports
