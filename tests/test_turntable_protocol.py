"""The driver's bytes on the wire, exchange by exchange (expected_protocol style).

Every test lists what the driver (through the real dynamixel-sdk) must send and what
the servo answers; the script fails on a differing byte and on an unused exchange.
"""

from __future__ import annotations

import pytest

from drivers.mock import servo_protocol as sp
from drivers.mock.fake_serial import ScriptMismatchError, expected_protocol
from drivers.turntable import (
    CommCorruptError,
    CommTimeoutError,
    ModelMismatchError,
    NoServoError,
    ServoAlarm,
    ServoStatusError,
    Turntable,
    control_table,
)

H = sp.fromhex
PING = H("FF FF FD 00 01 03 00 01 19 4E")
PING_STATUS = H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")  # XM430-W210, model 1030
READ_POSITION = H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
POSITION_166 = H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")
WRITE_GOAL_512 = H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")
OK = H("FF FF FD 00 01 04 00 55 00 A1 0C")
# Realtime Tick .. Present Temperature of a servo at rest: tick 5 ms, 12.0 V, 28 degC
STATE = sp.status_packet(1, 0, bytes([5, 0]) + bytes(22) + bytes([120, 0, 28]))


def spoiled(packet: bytes) -> bytes:
    return packet[:-1] + bytes([packet[-1] ^ 0x01])


def opened(port, model: str = "XM430-W210") -> Turntable:
    port.setBaudRate(57600)
    return Turntable(port, 1, model, clock=port.clock)


def config_block(model: str, firmware: int, **raw: int) -> bytes:
    """Addresses 0..98 as a fresh servo holds them."""
    table = control_table(model)
    block = bytearray(99)
    values = {i.name: i.default for i in table.items if i.default is not None}
    values["Firmware Version"] = firmware
    values.update({k.replace("_", " "): v for k, v in raw.items()})
    for item in table.items_in(0, 99):
        if item.name in values:
            block[item.address : item.end] = item.encode(values[item.name])
    return bytes(block)


def read(address: int, length: int) -> bytes:
    return sp.instruction_packet(1, sp.READ, [address & 0xFF, address >> 8, length, 0])


def write1(address: int, value: int) -> bytes:
    return sp.instruction_packet(1, sp.WRITE, [address, 0, value & 0xFF])


# -- e-manual examples -------------------------------------------------------------------
def test_ping() -> None:
    with expected_protocol([(PING, PING_STATUS)]) as port:
        assert opened(port).ping() == 1030


def test_read_present_position() -> None:
    with expected_protocol([(READ_POSITION, POSITION_166)]) as port:
        assert opened(port).read_item("Present Position") == 166


def test_write_goal_position() -> None:
    with expected_protocol([(WRITE_GOAL_512, OK)]) as port:
        opened(port).write_item("Goal Position", 512)


def test_connect_pings_reads_the_configuration_and_arms_the_watchdog() -> None:
    script = [
        (PING, PING_STATUS),
        (read(0, 99), sp.status_packet(1, 0, config_block("XM430-W210", 38))),
        (read(98, 1), sp.status_packet(1, 0, b"\x00")),
        (write1(98, 25), OK),  # 25 x 20 ms = 0.5 s
        (read(120, 27), STATE),  # the first state anchors the stale-reply checks
    ]
    with expected_protocol(script, "/dev/ttyUSB0") as port:
        tt = Turntable(port, 1, "XM430-W210", clock=port.clock)
        info = tt.connect(57600)
    assert (info.model, info.model_number, info.firmware) == ("XM430-W210", 1030, 38)
    assert info.baud == 57600
    assert tt.watchdog_s == pytest.approx(0.5)
    assert tt.operating_mode == 3


def test_connect_clears_a_tripped_watchdog() -> None:
    block = config_block("XM430-W210", 38, Bus_Watchdog=-1)
    script = [
        (PING, PING_STATUS),
        (read(0, 99), sp.status_packet(1, 0, block)),
        (write1(98, 0), OK),
        (read(120, 27), STATE),
    ]
    with expected_protocol(script) as port:
        Turntable(port, 1, "XM430-W210", clock=port.clock).connect(57600, watchdog_s=0)


def test_wrong_model_at_the_id() -> None:
    xl430 = sp.status_packet(1, 0, bytes([1060 & 0xFF, 1060 >> 8, 46]))
    with (
        expected_protocol([(PING, xl430)], "/dev/ttyUSB0") as port,
        pytest.raises(ModelMismatchError) as err,
    ):
        Turntable(port, 1, "XM430-W350", clock=port.clock).connect(57600)
    assert str(err.value).startswith(
        "expected XM430-W350 (model 1020) at id 1 on /dev/ttyUSB0, found model 1060 (XL430-W250)"
    )


# -- communication failures ----------------------------------------------------------------
def test_crc_failure_reply_is_retried_then_raised() -> None:
    with expected_protocol([(PING, spoiled(PING_STATUS))] * 4) as port:
        tt = opened(port)
        with pytest.raises(CommCorruptError, match=r"Incorrect status packet.*after 4 attempts"):
            tt.ping()
    assert tt.comm_retries == 3


def test_one_crc_failure_costs_one_retry() -> None:
    with expected_protocol([(PING, spoiled(PING_STATUS)), (PING, PING_STATUS)]) as port:
        tt = opened(port)
        assert tt.ping() == 1030
    assert tt.comm_retries == 1


def test_no_reply_is_a_timeout() -> None:
    with expected_protocol([(READ_POSITION, None)] * 4) as port:
        tt = opened(port)
        with pytest.raises(CommTimeoutError, match=r"There is no status packet!.*12 V supply"):
            tt.read_item("Present Position")
    assert tt.comm_retries == 3
    assert port.clock.now_ns() > 4 * 34_000_000  # four SDK timeouts, on the virtual clock


def test_nothing_answers_at_connect() -> None:
    with expected_protocol([(PING, None)] * 4, "/dev/ttyUSB0") as port:
        tt = Turntable(port, 1, "XM430-W350", clock=port.clock)
        with pytest.raises(NoServoError) as err:
            tt.connect(57600)
    message = str(err.value)
    assert "no answer from id 1 on /dev/ttyUSB0 at 57600 baud" in message
    assert "bench devices --port /dev/ttyUSB0 --scan-bauds" in message
    assert "\n" not in message


def test_a_reply_of_the_wrong_length_is_not_taken() -> None:
    # a write's status (late, from an earlier request) where a 4-byte read is due
    with expected_protocol([(READ_POSITION, OK), (READ_POSITION, POSITION_166)]) as port:
        tt = opened(port)
        assert tt.read_item("Present Position") == 166
    assert tt.comm_retries == 1


def test_servo_side_crc_error_is_retried() -> None:
    crc_error = sp.status_packet(1, sp.ERR_CRC)
    with expected_protocol([(WRITE_GOAL_512, crc_error), (WRITE_GOAL_512, OK)]) as port:
        tt = opened(port)
        tt.write_item("Goal Position", 512)
    assert tt.comm_retries == 1


# -- errors the servo reports ------------------------------------------------------------
@pytest.mark.parametrize(
    ("code", "words"),
    [
        (1, "result fail 1 ([RxPacketError] Failed to process the instruction packet)"),
        (2, "instruction error 2"),
        (4, "data range error 4 ([RxPacketError] The data value is out of range)"),
        (5, "data length error 5"),
        (6, "data limit error 6 ([RxPacketError] The data value exceeds the limit value)"),
        (7, "access error 7 ([RxPacketError] Writing or Reading is not available"),
    ],
)
def test_status_errors_become_exceptions(code: int, words: str) -> None:
    with expected_protocol([(WRITE_GOAL_512, sp.status_packet(1, code))]) as port:
        tt = opened(port)
        with pytest.raises(ServoStatusError) as err:
            tt.write_item("Goal Position", 512)
    assert err.value.code == code
    assert words in str(err.value)
    assert "\n" not in str(err.value)


def test_alert_bit_reads_hardware_error_status_and_raises_an_alarm() -> None:
    script = [
        (write1(64, 1), sp.status_packet(1, sp.ERR_ALERT | sp.ERR_RESULT_FAIL)),
        (read(70, 1), sp.status_packet(1, sp.ERR_ALERT, b"\x24")),
    ]
    with expected_protocol(script) as port:
        tt = opened(port)
        with pytest.raises(ServoAlarm) as err:
            tt.write_item("Torque Enable", 1)
    assert err.value.errors == ("overheating", "overload")
    assert "reboot() clears it" in str(err.value)


# -- the harness itself --------------------------------------------------------------------
def test_an_unused_exchange_fails_the_test() -> None:
    with pytest.raises(ScriptMismatchError, match="never happened"):  # noqa: SIM117
        with expected_protocol([(PING, PING_STATUS), (READ_POSITION, POSITION_166)]) as port:
            opened(port).ping()


def test_a_differing_byte_fails_the_test() -> None:
    # even if a driver swallowed the exception, leaving the block raises it again
    with pytest.raises(ScriptMismatchError, match="write #1 differs"):  # noqa: SIM117
        with expected_protocol([(PING, PING_STATUS)]) as port:
            port.setBaudRate(57600)
            tt = Turntable(port, 2, "XM430-W210", clock=port.clock)
            with pytest.raises(ScriptMismatchError):
                tt.ping()
