"""Find the servos on a port: a broadcast PING at each baud rate asked for.

A broadcast PING makes every servo on the line answer, in id order, with its model
number and firmware. The SDK waits out its full broadcast timeout (about 1.4 s at
57600 baud, 0.8 s at 1 Mbps), so a scan of five bauds takes a few seconds. If the
answers collide (two servos with one id) the reply is corrupt; then ids 0..``max_id``
are pinged one at a time.
"""

from __future__ import annotations

from contextlib import suppress
from dataclasses import dataclass

from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    PacketHandler,
    PortHandler,
)

from drivers.turntable.control_table import model_name
from drivers.turntable.driver import _PORT_FAILURES, describe_open_failure
from drivers.turntable.errors import PortError, PortLostError


@dataclass(frozen=True)
class FoundServo:
    baud: int
    servo_id: int
    model_number: int
    firmware: int

    @property
    def model(self) -> str:
        return model_name(self.model_number)


def scan(
    port: PortHandler, bauds: tuple[int, ...] | list[int], max_id: int = 20
) -> list[FoundServo]:
    """Every servo that answers at each of ``bauds``; leaves the port closed."""
    ph = PacketHandler(2.0)
    found: list[FoundServo] = []
    try:
        for baud in bauds:
            try:
                if not port.setBaudRate(baud):
                    raise PortError(f"{port.getPortName()}: dynamixel-sdk cannot set {baud} baud")
            except _PORT_FAILURES as exc:
                raise PortError(describe_open_failure(port.getPortName(), exc)) from exc
            try:
                answers, result = ph.broadcastPing(port)
                if result == COMM_RX_CORRUPT:
                    answers = {}
                    for servo_id in range(max_id + 1):
                        model, res, _ = ph.ping(port, servo_id)
                        if res == COMM_SUCCESS:
                            fw, _, _ = ph.read1ByteTxRx(port, servo_id, 6)
                            answers[servo_id] = [model, fw]
                elif result not in (COMM_SUCCESS, COMM_RX_TIMEOUT):
                    answers = {}
            except _PORT_FAILURES as exc:
                port.is_using = False
                raise PortLostError(f"{port.getPortName()} failed during the scan: {exc}") from exc
            for servo_id, (model, firmware) in sorted(answers.items()):
                found.append(FoundServo(baud, servo_id, model, firmware))
    finally:
        if port.is_open:
            with suppress(*_PORT_FAILURES):
                port.closePort()
    return found
