"""Faults injected at the wire, mid-session, each with its outcome.

The fakes' own hooks (``FakeSMBus.fail_next``, ``RegisterChip.power_cycle``,
``ServoEmulator.inject_reply_fault`` / ``inject_hardware_error`` /
``inject_reboot``) make the fault 3 s into a simulated session; the real drivers
and session meet it. Each case either survives (the session completes; what it
cost is counted) or stops safely with the reason in the result and in the file.
Either way every servo ends at rest with torque off.
"""

from __future__ import annotations

import errno
from collections.abc import Callable

import pytest

from bench.devices import BenchDevices, open_bench
from bench.run import plan_session, run_session
from common.config import load_config
from recordings.reader import read_recording

ROTOR = 0x69


def _nacks(n: int, code: int = errno.EREMOTEIO) -> Callable[[BenchDevices], None]:
    return lambda d: d.buses[1].fail_next(n, code, ROTOR)


def _servo(kind: str, n: int = 1) -> Callable[[BenchDevices], None]:
    return lambda d: d.turntable.port.emulator.inject_reply_fault(kind, n)


CASES = {
    # (fault, survives?, words in the stop reason when it does not)
    "nack-burst": (_nacks(5), True, None),
    "sda-stuck-timeouts": (_nacks(4, errno.ETIMEDOUT), True, None),
    "nack-forever": (_nacks(200), False, "failed 6 time(s)"),
    "chip-reset": (
        lambda d: d.buses[1]._devices[ROTOR].power_cycle(),
        False,
        "rotor: no samples for",
    ),
    "servo-no-reply": (_servo("drop", 2), True, None),
    "servo-crc-errors": (_servo("corrupt", 2), True, None),
    "servo-late-reply": (_servo("late", 1), True, None),
    "servo-gone": (_servo("drop", 500), False, "no status packet"),
    "servo-hardware-error": (
        lambda d: d.turntable.port.emulator.inject_hardware_error("overheating"),
        False,
        "hardware error: overheating",
    ),
    "servo-reboot": (
        lambda d: d.turntable.port.emulator.inject_reboot(),
        False,
        "restarted by itself",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_an_injected_fault_is_survived_or_stops_safely(tmp_path, case):
    fault, survives, words = CASES[case]
    cfg = load_config()
    plan = plan_session(
        cfg,
        profile="constant:rate_rpm=10",
        duration_s=8.0,
        out=tmp_path / "s.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    dev = open_bench(cfg, sim=True)
    fired: list[int] = []

    def inject(_block: object) -> None:
        if not fired and dev.clock.now_ns() > 3e9:
            fired.append(dev.clock.now_ns())
            fault(dev)

    result, _ = run_session(plan, devices=dev, extra_subscribers=[inject], estimate=False)
    assert fired
    rec = read_recording(plan.out)
    assert rec.complete and rec.stop_event is not None
    if survives:
        assert result.ok and result.stop_reason == "completed", result.stop_reason
        assert result.comm_retries > 0  # what the fault cost, counted
        for name, st in result.imu.items():
            assert st.samples > 7.5 * 1000 * 0.99, (name, st.samples)
    else:
        assert not result.ok and result.stop_reason.startswith("fault: "), result.stop_reason
        assert words in result.stop_reason, result.stop_reason
        assert words in rec.stop_event["message"]
        assert any(e["kind"] == "fault" and words in e["message"] for e in rec.events)
    # every servo at rest, torque off: by the host's stop, or (the servo unreachable)
    # by its own Bus Watchdog once the host fell silent
    emu = dev.turntable.port.emulator
    dev.clock.sleep(2.0)
    assert not emu.torque
    assert abs(dev.world.plate.state(dev.clock.now_ns() * 1e-9).rate[0]) < 1e-6
    if case != "servo-gone":
        assert result.plate_stopped, result.stop_report
