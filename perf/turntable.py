"""Turntable driver speed (printed by `make bench`, never asserted).

* wall-clock rate of ``Turntable.read_state()`` through the real dynamixel-sdk against
  the in-process emulator (the Python stack's own ceiling), and how much of each read
  the emulator itself costs;
* a two-axis bench's tick: both servos' states in one SYNC READ
  (``TurntableGroup.read_states``) against two emulated servos on one bus;
* the same through the stock PortHandler on a pseudo-terminal (adds the kernel tty,
  a server thread and the SDK's busy-poll);
* the bytes one read puts on the wire, and the rate the bus physically allows at
  1 and 4 Mbps with the factory Return Delay Time and with it set to 0.
"""

from __future__ import annotations

import time

from dynamixel_sdk import PortHandler

from common.clock import VirtualClock, WallClock
from common.plate import PlatePlant
from drivers.mock import servo_protocol as sp
from drivers.mock.servo_emulator import ServoBus, ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler, simulated_turntable_port
from drivers.mock.servo_pty import PtyServoServer
from drivers.turntable.driver import STATE_END, STATE_START, Turntable
from drivers.turntable.group import TurntableGroup

STATE_BYTES = STATE_END - STATE_START
INSTRUCTION_BYTES = 14  # header 4, id, length 2, instruction, address 2, length 2, CRC 2
STATUS_BYTES = 11 + STATE_BYTES  # header 4, id, length 2, 0x55, error, data, CRC 2


def _in_process(baud: int, n: int) -> tuple[float, float]:
    clock = VirtualClock()
    port = simulated_turntable_port(PlatePlant(), clock, baud=baud)
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    tt.connect(baud)
    tt.spin(1.0, 5.0)
    v0 = clock.now_ns()
    t0 = time.perf_counter()
    for _ in range(n):
        tt.read_state()
    wall = time.perf_counter() - t0
    virtual = (clock.now_ns() - v0) * 1e-9
    tt.close()
    return n / wall, n / virtual


def _group_in_process(n: int) -> float:
    """Seconds per SYNC READ of two servos' state blocks (1 Mbps, virtual clock)."""
    clock = VirtualClock()
    servos = [
        ServoEmulator(PlatePlant(angle0=a), clock, "XM430-W350", i, 1_000_000)
        for i, a in ((1, 0.0), (2, 0.3))
    ]
    port = EmulatedPortHandler(ServoBus(servos), "sim", clock)
    spin, tilt = (Turntable(port, i, "XM430-W350", clock=clock) for i in (1, 2))
    spin.connect(1_000_000)
    tilt.connect(1_000_000)
    spin.spin(1.0, 5.0)
    tilt.goto(2.0, 0.3, 1.0)
    group = TurntableGroup([spin, tilt])
    t0 = time.perf_counter()
    for _ in range(n):
        clock.sleep(0.01)  # (a tick apart, as a session reads)
        group.read_states()
    wall = time.perf_counter() - t0
    group.stop()
    return wall / n


def _emulator_alone(n: int) -> float:
    clock = VirtualClock()
    servo = ServoEmulator(PlatePlant(), clock, baud=1_000_000)
    packet = sp.instruction_packet(1, sp.READ, [STATE_START, 0, STATE_BYTES, 0])
    t0 = time.perf_counter()
    for _ in range(n):
        servo.receive(packet)
    return (time.perf_counter() - t0) / n


def _pty(seconds: float) -> tuple[float, int]:
    clock = WallClock()
    servo = ServoEmulator(PlatePlant(t0_s=clock.now_s()), clock, baud=1_000_000)
    with PtyServoServer(servo, clock) as server:
        tt = Turntable(PortHandler(server.path), 1, "XM430-W350", clock=clock)
        tt.connect(1_000_000)
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            tt.read_state()
            n += 1
        rate = n / (time.perf_counter() - t0)
        retries = tt.comm_retries
        tt.close()
    return rate, retries


def main() -> None:
    n = 3000
    rate_1m, wire_1m = _in_process(1_000_000, n)
    rate_4m, wire_4m = _in_process(4_000_000, n)
    emu_us = _emulator_alone(n) * 1e6
    print(f"  read_state() in-process (SDK + emulator, {n} reads):")
    print(f"    {rate_1m:8,.0f} reads/s wall at 1 Mbps  ({1e6 / rate_1m:.0f} us each)")
    print(f"    {rate_4m:8,.0f} reads/s wall at 4 Mbps")
    print(f"    of which the emulator: {emu_us:.0f} us a read")
    group_us = _group_in_process(n) * 1e6
    print(
        f"  two servos in one SYNC READ (a two-axis tick, 1 Mbps): {group_us:.0f} us each "
        f"({group_us * rate_1m / 1e6:.2f} single reads)"
    )
    pty_rate, pty_retries = _pty(1.0)
    print(
        f"  read_state() on a pty (stock PortHandler, server thread): {pty_rate:,.0f} reads/s "
        f"({pty_retries} retries)"
    )
    wire = INSTRUCTION_BYTES + STATUS_BYTES
    print(
        f"  on the wire per read: {INSTRUCTION_BYTES} B instruction + {STATUS_BYTES} B status "
        f"= {wire} B = {wire * 10} bits (8N1)"
    )
    print("  what the bus allows (wire + Return Delay Time; no USB latency):")
    for baud in (1_000_000, 4_000_000):
        t_wire = wire * 10 / baud
        cells = []
        for label, rdt in (("default 250 x 2 us", 500e-6), ("250 us", 250e-6), ("0", 0.0)):
            cells.append(f"{1 / (t_wire + rdt):7,.0f}/s (RDT {label})")
        print(f"    {baud / 1e6:.0f} Mbps: wire {t_wire * 1e6:4.0f} us; " + ", ".join(cells))
    print(
        f"  (emulated virtual time agrees: {wire_1m:,.0f}/s at 1 Mbps, {wire_4m:,.0f}/s at "
        "4 Mbps with the default delay)"
    )
    print(
        "  a real U2D2 adds the FTDI latency timer per reply: 16 ms by default (~60 reads/s),"
        " 1 ms after `echo 1 | sudo tee /sys/bus/usb-serial/devices/ttyUSB0/latency_timer`"
    )


if __name__ == "__main__":
    main()
