"""Finding servos on a port: broadcast PING at each baud (virtual time)."""

from __future__ import annotations

from common.clock import VirtualClock
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoBus, ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler
from drivers.turntable.errors import SCAN_BAUDS
from drivers.turntable.scan import FoundServo, scan


def test_scan_finds_each_servo_at_its_baud_only() -> None:
    clock = VirtualClock()
    bus = ServoBus(
        [
            ServoEmulator(PlatePlant(), clock, "XM430-W350", 1, 57600),
            ServoEmulator(PlatePlant(), clock, "XL430-W250", 7, 57600, firmware=45),
        ]
    )
    port = EmulatedPortHandler(bus)
    found = scan(port, SCAN_BAUDS)
    assert found == [
        FoundServo(57600, 1, 1020, 46),
        FoundServo(57600, 7, 1060, 45),
    ]
    assert [s.model for s in found] == ["XM430-W350", "XL430-W250"]
    assert not port.is_open
    assert clock.now_s() > 4.0  # five broadcast timeouts, in virtual time


def test_scan_of_an_empty_line() -> None:
    clock = VirtualClock()
    port = EmulatedPortHandler(ServoEmulator(PlatePlant(), clock, baud=4_000_000))
    assert scan(port, [57600, 115200]) == []
