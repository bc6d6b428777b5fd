"""Turntable errors: what went wrong, in the SDK's words, and what to try.

Every message is one line (the CLI prints it as is)::

    TurntableError
    +-- PortError                the serial port cannot be opened / is not open
    |   +-- PortLostError        an open port failed (USB cable pulled, adapter reset)
    +-- CommError                a transaction failed on the wire (retried first)
    |   +-- CommTimeoutError     no status packet
    |   |   +-- NoServoError     nothing answers at connect()
    |   +-- CommCorruptError     CRC / framing / wrong length / stale reply
    +-- ServoStatusError         the servo answered with an error number (1..7)
    +-- ServoAlarm               the servo's Hardware Error Status is set (alert bit)
    +-- ModelMismatchError       a different model answers at the id
    +-- TorqueOnError            refused: needs torque off (EEPROM, operating mode)
    +-- TurntableLimitError      refused before sending: out of range or limit (ValueError)
"""

from __future__ import annotations

from dynamixel_sdk import (
    COMM_NOT_AVAILABLE,
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_RX_FAIL,
    COMM_RX_TIMEOUT,
    COMM_TX_ERROR,
    COMM_TX_FAIL,
)

#: scan these when nothing answers
SCAN_BAUDS = (57600, 115200, 1_000_000, 2_000_000, 4_000_000)

#: the SDK's own words for its communication results (Protocol2PacketHandler.getTxRxResult)
COMM_RESULT_TEXT: dict[int, str] = {
    COMM_PORT_BUSY: "Port is in use!",
    COMM_TX_FAIL: "Failed transmit instruction packet!",
    COMM_RX_FAIL: "Failed get status packet from device!",
    COMM_TX_ERROR: "Incorrect instruction packet!",
    COMM_RX_TIMEOUT: "There is no status packet!",
    COMM_RX_CORRUPT: "Incorrect status packet!",
    COMM_NOT_AVAILABLE: "Protocol does not support this function!",
}

#: status packet error numbers: (name, the SDK's words, what to try)
STATUS_ERRORS: dict[int, tuple[str, str, str]] = {
    1: (
        "result fail",
        "Failed to process the instruction packet",
        "a latched shutdown error refuses torque until reboot(); CLEAR needs the plate stopped",
    ),
    2: (
        "instruction error",
        "Undefined instruction or incorrect instruction",
        "the firmware does not know this instruction, or ACTION came without REG_WRITE",
    ),
    3: (
        "CRC error",
        "CRC doesn't match",
        "the servo received a damaged packet: check the cable and ground, lower the baud",
    ),
    4: (
        "data range error",
        "The data value is out of range",
        "the value is outside the item's range; after a Bus Watchdog trip goal writes "
        "are refused until the watchdog is cleared (write 0)",
    ),
    5: (
        "data length error",
        "The data length does not match as expected",
        "a write must cover whole control items",
    ),
    6: (
        "data limit error",
        "The data value exceeds the limit value",
        "the value exceeds a limit register (Velocity Limit, Position Limits, PWM/Current "
        "Limit); ask for less or raise the limit (EEPROM, torque off)",
    ),
    7: (
        "access error",
        "Writing or Reading is not available to target address",
        "read-only or undefined address, or an EEPROM item written with torque on: "
        "turn torque off first",
    ),
}

HARDWARE_ERROR_HINTS: dict[str, str] = {
    "input voltage": "check the 12 V supply at the U2D2 power hub and the Min/Max Voltage Limit",
    "overheating": "let the servo cool, lighten the load or lower the duty",
    "motor encoder": "the motor encoder failed: power-cycle; replace the servo if it persists",
    "electrical shock": "check the supply and wiring for shorts; power-cycle",
    "overload": "the plate is blocked or too heavy: free it, lower acceleration",
}


class TurntableError(Exception):
    """Base class of every turntable driver error."""


class PortError(TurntableError):
    """The serial port cannot be opened, or is not open."""


class PortLostError(PortError):
    """An open port failed: the adapter was unplugged or reset."""


class CommError(TurntableError):
    """A transaction failed on the wire; transient ones were retried first."""

    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        self.result = result


class CommTimeoutError(CommError):
    """No status packet came back."""


class NoServoError(CommTimeoutError):
    """Nothing answers at the configured id and baud."""


class CommCorruptError(CommError):
    """A status packet came back damaged, too short, or not ours."""


class ServoStatusError(TurntableError):
    """The servo answered with an error number in its status packet."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code
        self.error_name = STATUS_ERRORS.get(code, ("unknown error",))[0]


class ServoAlarm(TurntableError):  # noqa: N818 - an alarm, as the e-manual calls it
    """Hardware Error Status is set: the servo shut down (or warns); reboot clears it."""

    def __init__(self, message: str, errors: tuple[str, ...]) -> None:
        super().__init__(message)
        self.errors = errors


class ModelMismatchError(TurntableError):
    """A different model than configured answers at the id."""


class TorqueOnError(TurntableError):
    """Refused because torque is on (EEPROM items, operating mode)."""


class TurntableLimitError(TurntableError, ValueError):
    """A request refused before anything was sent: outside a range or a limit."""


def comm_error(result: int, what: str, where: str) -> CommError:
    """The exception for an SDK communication result, with what to try."""
    words = COMM_RESULT_TEXT.get(result, f"result {result}")
    if result == COMM_RX_TIMEOUT:
        return CommTimeoutError(
            f"{what}: no status packet from {where} ([TxRxResult] {words}); check the 12 V "
            "supply and the TTL cable, and that id and baud match the servo",
            result,
        )
    if result == COMM_RX_CORRUPT:
        return CommCorruptError(
            f"{what}: damaged status packet from {where} ([TxRxResult] {words}); check the "
            "cable and ground, another program on the port, or lower the baud",
            result,
        )
    if result == COMM_PORT_BUSY:
        return CommError(
            f"{what}: {where} is in use by another transaction ([TxRxResult] {words})", result
        )
    return CommError(f"{what}: {where}: [TxRxResult] {words}", result)


def status_error(code: int, what: str, where: str) -> ServoStatusError:
    name, words, hint = STATUS_ERRORS.get(
        code, ("unknown error", "Unknown error code", "check the firmware version")
    )
    return ServoStatusError(
        f"{what}: {where} answered {name} {code} ([RxPacketError] {words}); {hint}", code
    )


def alarm(errors: tuple[str, ...], what: str, where: str) -> ServoAlarm:
    names = ", ".join(errors) if errors else "unknown (Hardware Error Status read failed)"
    hints = "; ".join(HARDWARE_ERROR_HINTS.get(e, "") for e in errors if e in HARDWARE_ERROR_HINTS)
    return ServoAlarm(
        f"{what}: {where} reports hardware error: {names} (alert bit set); "
        f"{hints + '; ' if hints else ''}reboot() clears it once the cause is gone",
        errors,
    )


class PersistentSettingsError(TurntableError):
    """An EEPROM setting another program left would change what the driver's commands
    mean (a reversed Drive Mode, a Secondary ID); refused unless set with consent."""
