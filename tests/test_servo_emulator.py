"""The emulated servo against the e-manual: instruction bytes in, status bytes out."""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import GroupSyncRead, PacketHandler

from common.clock import VirtualClock
from common.plate import PlatePlant
from drivers.mock import servo_protocol as sp
from drivers.mock.servo_emulator import BOOT_TIME_S, ServoBus, ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler
from drivers.turntable.control_table import POSITION_RAD, VELOCITY_RAD_S

H = sp.fromhex
OK1 = H("FF FF FD 00 01 04 00 55 00 A1 0C")  # id 1: no error, no data


def make_servo(
    counts: int = 0,
    servo_id: int = 1,
    model: str = "XM430-W210",
    clock: VirtualClock | None = None,
    **options: object,
) -> ServoEmulator:
    """A servo like the e-manual's examples: XM430-W210, firmware 38, plate still."""
    clock = clock if clock is not None else VirtualClock()
    plant = PlatePlant(angle0=counts * POSITION_RAD, ripple_fraction=0.0)
    options.setdefault("firmware", 38)
    return ServoEmulator(plant, clock, model, servo_id, 57600, **options)  # type: ignore[arg-type]


def write(servo_id: int, address: int, value: int, size: int) -> bytes:
    params = bytes([address & 0xFF, address >> 8]) + value.to_bytes(size, "little", signed=True)
    return sp.instruction_packet(servo_id, sp.WRITE, params)


def read(servo_id: int, address: int, length: int) -> bytes:
    return sp.instruction_packet(servo_id, sp.READ, [address & 0xFF, address >> 8, length, 0])


def error_of(reply: bytes) -> int:
    (status,) = sp.parse_packets(reply)
    assert status.crc_ok and status.instruction == sp.STATUS
    return status.error


# -- the e-manual's examples, byte for byte --------------------------------------------
def test_ping() -> None:
    servo = make_servo()
    assert servo.exchange(H("FF FF FD 00 01 03 00 01 19 4E")) == H(
        "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"
    )


def test_ping_of_an_xm430_w350() -> None:
    servo = make_servo(model="XM430-W350", firmware=46)
    # model 1020 = 0x03FC, firmware 46 = 0x2E; CRC checked against the SDK's
    expected = H("FF FF FD 00 01 07 00 55 00 FC 03 2E 1D 43")
    assert servo.exchange(H("FF FF FD 00 01 03 00 01 19 4E")) == expected
    assert PacketHandler(2.0).updateCRC(0, list(expected[:-2]), 12) == 0x431D


def test_broadcast_ping_answers_in_id_order() -> None:
    clock = VirtualClock()
    bus = ServoBus([make_servo(servo_id=2, clock=clock), make_servo(servo_id=1, clock=clock)])
    replies = bus.receive(H("FF FF FD 00 FE 03 00 01 31 42"))
    assert [r.data for r in replies] == [
        H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
        H("FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D"),
    ]


def test_read_present_position() -> None:
    servo = make_servo(counts=166)
    assert servo.exchange(H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")) == H(
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"
    )


def test_write_goal_position() -> None:
    servo = make_servo()
    assert servo.exchange(H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")) == OK1
    assert servo.register("Goal Position") == 512


def test_reg_write_then_action() -> None:
    servo = make_servo()
    assert servo.exchange(H("FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E")) == OK1
    assert servo.register("Registered Instruction") == 1
    assert servo.register("Goal Velocity") == 0  # not yet
    assert servo.exchange(H("FF FF FD 00 01 03 00 05 02 CE")) == OK1
    assert servo.register("Goal Velocity") == 200
    assert servo.register("Registered Instruction") == 0
    # a second ACTION has nothing registered: Instruction Error
    assert error_of(servo.exchange(H("FF FF FD 00 01 03 00 05 02 CE"))) == sp.ERR_INSTRUCTION


def test_sync_read_two_servos() -> None:
    clock = VirtualClock()
    bus = ServoBus([make_servo(166, 1, clock=clock), make_servo(2079, 2, clock=clock)])
    replies = bus.receive(H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"))
    assert [r.data for r in replies] == [
        H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
        H("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"),
    ]


def test_sync_read_through_the_sdk() -> None:
    clock = VirtualClock()
    bus = ServoBus([make_servo(166, 1, clock=clock), make_servo(2079, 2, clock=clock)])
    port = EmulatedPortHandler(bus)
    port.setBaudRate(57600)
    group = GroupSyncRead(port, PacketHandler(2.0), 132, 4)
    group.addParam(1)
    group.addParam(2)
    assert group.txRxPacket() == 0
    assert group.getData(1, 132, 4) == 166
    assert group.getData(2, 132, 4) == 2079


def test_sync_write_has_no_status() -> None:
    clock = VirtualClock()
    one, two = make_servo(0, 1, clock=clock), make_servo(0, 2, clock=clock)
    bus = ServoBus([one, two])
    packet = H("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")
    assert bus.receive(packet) == []
    assert one.register("Goal Position") == 150
    assert two.register("Goal Position") == 170


def test_bulk_read() -> None:
    clock = VirtualClock()
    bus = ServoBus(
        [
            make_servo(0, 1, clock=clock, supply_voltage=11.9),
            make_servo(0, 2, clock=clock, ambient_c=36.0),
        ]
    )
    replies = bus.receive(H("FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"))
    assert [r.data for r in replies] == [
        H("FF FF FD 00 01 06 00 55 00 77 00 C3 69"),
        H("FF FF FD 00 02 05 00 55 00 24 8B A9"),
    ]


def test_bulk_write() -> None:
    clock = VirtualClock()
    one, two = make_servo(0, 1, clock=clock), make_servo(0, 2, clock=clock)
    one.set_register("Max Voltage Limit", 150)
    two.set_register("Temperature Limit", 70)
    bus = ServoBus([one, two])
    packet = H("FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68")
    assert bus.receive(packet) == []
    assert one.register("Max Voltage Limit") == 160
    assert two.register("Temperature Limit") == 80


def test_reboot_then_deaf_while_booting() -> None:
    servo = make_servo()
    servo.exchange(write(1, 65, 1, 1))  # LED on (RAM)
    assert servo.exchange(H("FF FF FD 00 01 03 00 08 2F 4E")) == OK1
    ping = H("FF FF FD 00 01 03 00 01 19 4E")
    assert servo.exchange(ping) == b""
    servo.clock.advance_ns(round(BOOT_TIME_S * 1e9) + 1)
    assert servo.exchange(ping) == H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")
    assert servo.register("LED") == 0  # RAM back to its default
    assert servo.register("Realtime Tick") == 0  # counting from the new boot


def test_factory_reset_keeps_the_id() -> None:
    servo = make_servo(servo_id=1)
    servo.exchange(write(1, 44, 100, 4))  # Velocity Limit (EEPROM, torque off)
    assert servo.register("Velocity Limit") == 100
    assert servo.exchange(H("FF FF FD 00 01 04 00 06 01 A1 E6")) == OK1
    assert servo.register("Velocity Limit") == 200
    assert servo.servo_id == 1


def test_clear_multi_turn() -> None:
    servo = make_servo()
    servo.plant.command_velocity(0.0, 2 * math.pi, 100.0)  # someone turns it 2.5 turns
    servo.clock.advance_ns(2_500_000_000)
    servo.plant.command_velocity(servo.clock.now_s(), 0.0, 100.0)
    servo.clock.advance_ns(200_000_000)
    before = servo.register("Present Position")
    assert before > 4096 * 2
    assert servo.exchange(H("FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC")) == OK1
    assert servo.register("Present Position") == before % 4096


def test_clear_refused_while_moving() -> None:
    servo = make_servo()
    servo.plant.command_velocity(0.0, 1.0, 100.0)
    servo.clock.advance_ns(500_000_000)
    reply = servo.exchange(H("FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"))
    assert error_of(reply) == sp.ERR_RESULT_FAIL


# -- errors in status packets ----------------------------------------------------------
def test_write_to_read_only_is_access_error() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(write(1, 132, 5, 4))) == sp.ERR_ACCESS


def test_eeprom_write_with_torque_on_is_access_error() -> None:
    servo = make_servo()
    servo.exchange(write(1, 64, 1, 1))
    assert error_of(servo.exchange(write(1, 11, 1, 1))) == sp.ERR_ACCESS
    assert error_of(servo.exchange(write(1, 44, 100, 4))) == sp.ERR_ACCESS
    assert servo.register("Operating Mode") == 3  # untouched
    servo.exchange(write(1, 64, 0, 1))
    assert servo.exchange(write(1, 11, 1, 1)) == OK1
    assert servo.register("Operating Mode") == 1


def test_out_of_range_is_data_range_error() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(write(1, 64, 2, 1))) == sp.ERR_DATA_RANGE  # Torque Enable
    assert error_of(servo.exchange(write(1, 11, 2, 1))) == sp.ERR_DATA_RANGE  # no mode 2
    assert error_of(servo.exchange(write(1, 108, 40000, 4))) == sp.ERR_DATA_RANGE


def test_beyond_a_limit_register_is_data_limit_error() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(write(1, 104, 201, 4))) == sp.ERR_DATA_LIMIT  # > 200
    assert error_of(servo.exchange(write(1, 104, -201, 4))) == sp.ERR_DATA_LIMIT
    assert servo.exchange(write(1, 104, -200, 4)) == OK1
    # Position Control Mode: Goal Position within Min..Max Position Limit
    assert error_of(servo.exchange(write(1, 116, 4096, 4))) == sp.ERR_DATA_LIMIT


def test_part_of_an_item_is_data_length_error() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(write(1, 116, 512, 2))) == sp.ERR_DATA_LENGTH


def test_undefined_instruction_and_bad_crc() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(sp.instruction_packet(1, 0x07))) == sp.ERR_INSTRUCTION
    bad = bytearray(H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"))
    bad[-1] ^= 0xFF
    assert error_of(servo.exchange(bytes(bad))) == sp.ERR_CRC


def test_reading_past_the_table_is_access_error() -> None:
    servo = make_servo()
    assert error_of(servo.exchange(read(1, 660, 4))) == sp.ERR_ACCESS


# -- silence -------------------------------------------------------------------------
def test_no_answer_for_another_id_a_wrong_baud_or_broadcast_read() -> None:
    servo = make_servo(servo_id=3)
    ping = sp.instruction_packet(3, sp.PING)
    assert servo.exchange(sp.instruction_packet(1, sp.PING)) == b""
    assert servo.receive(ping, baud=115200) == []
    assert servo.receive(ping, baud=57600) != []
    assert servo.exchange(read(0xFE, 132, 4)) == b""
    assert servo.exchange(sp.instruction_packet(0xFE, sp.WRITE, [65, 0, 1])) == b""
    assert servo.register("LED") == 1  # broadcast writes are carried out


def test_status_return_level() -> None:
    servo = make_servo()
    assert servo.exchange(write(1, 68, 1, 1)) == OK1  # the change's own status still goes
    assert servo.exchange(write(1, 65, 1, 1)) == b""  # writes now unanswered
    assert servo.exchange(read(1, 65, 1)) != b""
    servo.exchange(write(1, 68, 0, 1))
    assert servo.exchange(read(1, 65, 1)) == b""
    assert servo.exchange(sp.instruction_packet(1, sp.PING)) != b""  # PING always


def test_id_and_baud_change_after_the_status() -> None:
    servo = make_servo()
    assert servo.exchange(write(1, 7, 5, 1)) == OK1  # answered as id 1
    assert servo.servo_id == 5
    assert servo.exchange(write(5, 8, 3, 1)) == sp.status_packet(5, 0)  # at 57600
    assert servo.baud == 1_000_000
    assert servo.receive(sp.instruction_packet(5, sp.PING), baud=1_000_000) != []


def test_status_packets_are_stuffed() -> None:
    servo = make_servo()
    servo.set_register("Homing Offset", -131073)  # Present Position bytes FF FF FD FF
    reply = servo.exchange(read(1, 132, 4))
    assert sp.hexbytes(reply[:7]) == "FF FF FD 00 01 09 00"
    (status,) = sp.parse_packets(reply)
    assert int.from_bytes(status.data, "little", signed=True) == -131073
    port = EmulatedPortHandler(servo)
    port.setBaudRate(57600)
    value, result, error = PacketHandler(2.0).read4ByteTxRx(port, 1, 132)
    assert (result, error) == (0, 0)
    assert value - (1 << 32) == -131073


def test_indirect_addresses_map_reads() -> None:
    servo = make_servo(counts=2079)
    for k in range(4):  # Indirect Address 1..4 -> Present Position 132..135
        assert servo.exchange(write(1, 168 + 2 * k, 132 + k, 2)) == OK1
    (status,) = sp.parse_packets(servo.exchange(read(1, 224, 4)))
    assert int.from_bytes(status.data, "little") == 2079


# -- hardware errors and the watchdog --------------------------------------------------
def test_overheating_shuts_down_and_sets_the_alert_bit() -> None:
    servo = make_servo(model="XM430-W350")
    servo.exchange(write(1, 11, 1, 1))  # velocity mode
    servo.exchange(write(1, 64, 1, 1))
    servo.exchange(write(1, 104, 100, 4))
    servo.clock.advance_ns(1_000_000_000)
    servo.inject_hardware_error("overheating")
    reply = servo.exchange(read(1, 70, 1))
    (status,) = sp.parse_packets(reply)
    assert status.error == sp.ERR_ALERT and status.data == b"\x04"
    assert not servo.torque
    assert error_of(servo.exchange(write(1, 64, 1, 1))) == sp.ERR_ALERT | sp.ERR_RESULT_FAIL
    servo.clock.advance_ns(1_000_000_000)
    assert servo.register("Present Velocity") == 0  # braked
    assert servo.register("Present Temperature") > servo.register("Temperature Limit")
    servo.exchange(sp.instruction_packet(1, sp.REBOOT))
    servo.clock.advance_ns(round(BOOT_TIME_S * 1e9) + 1)
    assert error_of(servo.exchange(read(1, 70, 1))) == 0


def test_input_voltage_error_warns_but_keeps_torque() -> None:
    servo = make_servo(model="XM430-W350")
    servo.exchange(write(1, 64, 1, 1))
    servo.inject_hardware_error("input voltage")  # not in Shutdown's default 0x34
    assert servo.torque
    assert error_of(servo.exchange(read(1, 64, 1))) == sp.ERR_ALERT
    assert servo.register("Present Input Voltage") < servo.register("Min Voltage Limit")


def test_bus_watchdog_stops_the_plate_and_locks_the_goals() -> None:
    servo = make_servo(model="XM430-W350")
    clock = servo.clock
    servo.exchange(write(1, 11, 1, 1))
    servo.exchange(write(1, 98, 10, 1))  # 200 ms
    servo.exchange(write(1, 64, 1, 1))
    servo.exchange(write(1, 104, 100, 4))  # 22.9 rpm
    t_last = clock.now_s()
    clock.advance_ns(150_000_000)
    assert servo.plant.state(clock.now_s()).rate[0] == pytest.approx(100 * VELOCITY_RAD_S)
    clock.advance_ns(850_000_000)  # silent for 1 s in all
    servo.update()
    assert servo.register("Bus Watchdog") == -1
    truth = servo.plant.state([t_last + 0.19, t_last + 0.3])
    assert truth.rate[0] == pytest.approx(100 * VELOCITY_RAD_S)  # still going at 190 ms
    assert truth.rate[1] == 0.0  # stopped at once after 200 ms
    assert servo.torque  # the watchdog stops, it does not drop torque
    assert error_of(servo.exchange(write(1, 104, 50, 4))) == sp.ERR_DATA_RANGE
    assert servo.exchange(write(1, 98, 0, 1)) == OK1  # clears the trip
    assert servo.exchange(write(1, 104, 50, 4)) == OK1


def test_watchdog_is_quiet_while_packets_keep_coming() -> None:
    servo = make_servo(model="XM430-W350")
    servo.exchange(write(1, 11, 1, 1))
    servo.exchange(write(1, 98, 5, 1))  # 100 ms
    servo.exchange(write(1, 64, 1, 1))
    servo.exchange(write(1, 104, 50, 4))
    for _ in range(20):
        servo.clock.advance_ns(90_000_000)
        servo.exchange(read(1, 128, 4))
    assert servo.register("Bus Watchdog") == 5
    assert servo.register("Present Velocity") == 50
