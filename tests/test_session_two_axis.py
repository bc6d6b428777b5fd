"""Two-axis sessions end to end: the real drivers on a simulated bench whose bus carries
two emulated servos (the turntable on world.plate, the tilt servo on world.tilt)."""

from __future__ import annotations

import math
import os
import signal
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench.devices import BenchDevices, open_bench
from bench.run import RunPlan, plan_session, run_session
from common.config import load_config
from common.profiles import Command, Profile
from drivers.mock import servo_protocol as sp
from drivers.turntable.control_table import POSITION_RAD
from recordings.blocks import TurntableSamples
from recordings.info import human, summarize
from recordings.reader import iter_blocks, read_recording

#: H2's built-in scheme with 10 s dwells: tilt moves at 10.2 s and 20.2 s of the profile
TWO_AXIS = "two-axis:dwell_s=10"
SETTLE_S = 2.0  # the session holds the plate this long before the profile


def plan_for(tmp_path: Path, name: str, duration_s: float, profile: str = TWO_AXIS) -> RunPlan:
    return plan_session(
        load_config(None, two_axis=True),
        profile=profile,
        duration_s=duration_s,
        out=tmp_path / name,
        seed=None,
        sim=True,
        realtime=False,
        force=False,
        estimate=False,
    )


def at_rest_torque_off(dev: BenchDevices) -> None:
    """Both emulated servos: torque off, and their plants still a while later."""
    for servo in dev.turntable.port.bus.servos + dev.turntable.port.bus.disconnected:
        assert not servo.torque, servo.servo_id
    t = dev.clock.now_ns() * 1e-9 + 1.0
    assert dev.world.plate.state(t).rate[0] == 0.0
    assert dev.world.tilt.state(t).rate[0] == 0.0


@dataclass
class Ran:
    plan: RunPlan
    devices: BenchDevices
    result: Any
    instructions: list[sp.Packet]


def run_watched(plan: RunPlan, subscribers: list | None = None) -> Ran:
    """Run ``plan`` on simulated devices, noting every instruction packet on the bus."""
    devices = open_bench(plan.cfg, sim=True)
    bus = devices.turntable.port.bus
    seen: list[sp.Packet] = []
    real_receive = bus.receive

    def receive(data: bytes, baud: int | None = None):  # a probe on the wire
        seen.extend(sp.parse_packets(data))
        return real_receive(data, baud)

    bus.receive = receive  # type: ignore[method-assign]
    result, _ = run_session(plan, estimate=False, devices=devices, extra_subscribers=subscribers)
    return Ran(plan, devices, result, seen)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Ran:
    return run_watched(plan_for(tmp_path_factory.mktemp("two-axis"), "s.mcap", 30.0))


def test_both_servos_are_read_in_one_transaction_per_tick(session: Ran) -> None:
    r, dev = session.result, session.devices
    assert r.ok and r.stop_reason == "completed", r.stop_reason
    assert r.tilt_reads == r.turntable_reads >= 2950  # 100 Hz for 30 s
    assert r.comm_retries == 0 and dev.group.fallbacks == 0
    state_reads = [
        p for p in session.instructions if p.instruction == sp.SYNC_READ and p.params[0] == 120
    ]
    assert len(state_reads) == r.turntable_reads  # one SYNC READ a tick ...
    assert all(list(p.params[4:]) == [1, 2] for p in state_reads)  # ... for both ids
    unicast_state_reads = [
        p for p in session.instructions if p.instruction == sp.READ and p.params[0] == 120
    ]
    assert len(unicast_state_reads) < 200  # connect, mode changes and the stop only


def test_the_tilt_reads_are_recorded_on_their_own_channel(session: Ran) -> None:
    rec = read_recording(session.plan.out)
    assert rec.complete
    tilt, spin = rec.tilt, rec.turntable
    assert tilt is not None and spin is not None
    assert tilt.axis == "tilt" and spin.axis == "spin"
    assert tilt.n == session.result.tilt_reads and spin.n == session.result.turntable_reads
    assert np.all(np.diff(tilt.t_ns) > 0)
    assert rec.message_counts["/turntable/tilt/state"] == rec.message_counts["/turntable/state"]
    # the encoder saw what the world's tilt servo did (its own angle, within a count
    # and the tilt's motion over the stamp's uncertainty)
    true_tilt = session.devices.world.tilt.state(tilt.t_ns * 1e-9).angle
    assert np.abs(tilt.angle - true_tilt).max() < 2 * POSITION_RAD + 0.52 * 1.5e-3
    # and it went where it was told, and held there
    moves = [c for c in rec.commands if c.get("axis") == "tilt"]
    assert [round(math.degrees(c["angle_rad"])) for c in moves] == [90, 180]
    for move, until in zip(moves, [*(m["t_ns"] for m in moves[1:]), tilt.t_ns[-1]], strict=True):
        held = (tilt.t_ns > move["t_ns"] + 4.5e9) & (tilt.t_ns <= until)
        assert held.any()
        assert np.abs(tilt.angle[held] - move["angle_rad"]).max() <= POSITION_RAD


def test_the_reader_streams_tilt_blocks_in_time_order_with_the_rest(session: Ran) -> None:
    blocks = [b for b in iter_blocks(session.plan.out) if isinstance(b, TurntableSamples)]
    tilt = [b for b in blocks if b.axis == "tilt"]
    spin = [b for b in blocks if b.axis == "spin"]
    assert len(tilt) == len(spin) > 290
    for a, b in zip(tilt, tilt[1:], strict=False):
        assert b.t_ns[0] > a.t_ns[-1]
    # each tilt block follows the spin block of the same reads
    for s, t in zip(spin, tilt, strict=True):
        assert s.n == t.n and np.all(t.t_ns - s.t_ns >= 0) and np.all(t.t_ns - s.t_ns < 2e6)


def test_bench_info_shows_the_tilt_reads(session: Ran) -> None:
    s = summarize(read_recording(session.plan.out, truth=False))
    assert s["tilt"]["reads"] == session.result.tilt_reads
    assert 99.0 < s["tilt"]["rate_hz"] < 101.0
    assert s["tilt"]["angle_range_deg"][1] == pytest.approx(180.0, abs=0.1)
    assert "tilt:        " in human(s) and " reads at 99.9 Hz" in human(s)


def test_the_session_ends_with_both_stopped_and_the_watchdogs_armed(session: Ran) -> None:
    r, dev = session.result, session.devices
    assert r.plate_stopped and r.stop_report == "plate and tilt stopped, torque off"
    at_rest_torque_off(dev)
    for servo in dev.turntable.port.bus.servos:
        assert servo.register("Bus Watchdog") == 25  # armed on both (500 ms), not tripped


# -- every way out stops both ---------------------------------------------------------------
def interrupter(dev_box: dict, how: str, at_s: float):
    """A subscriber that ends the session ``how`` once ``at_s`` of session time passed."""
    fired = {"done": False}

    def sub(_block: object) -> None:
        dev: BenchDevices = dev_box["dev"]
        if fired["done"] or dev.clock.now_ns() < at_s * 1e9:
            return
        fired["done"] = True
        dev_box["tilt_rate"] = abs(dev.world.tilt.state(dev.clock.now_ns() * 1e-9).rate[0])
        if how == "exception":
            raise RuntimeError("a subscriber failed")
        if how == "lost tilt servo":
            dev.turntable.port.bus.disconnect(dev.cfg.tilt.servo_id)
            return
        if how == "mute tilt servo":  # it hears and obeys, its replies never arrive
            dev.turntable.port.bus.servo(dev.cfg.tilt.servo_id).inject_reply_fault("drop", 10**6)
            return
        os.kill(os.getpid(), {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}[how])

    return sub


def run_interrupted(tmp_path: Path, how: str) -> tuple[Any, BenchDevices, dict]:
    plan = plan_for(tmp_path, "i.mcap", 20.0)
    box: dict[str, Any] = {"dev": open_bench(plan.cfg, sim=True)}
    # 13.5 s of session time (the profile's 11.5 s): the tilt is on its way to 90 deg
    sub = interrupter(box, how, SETTLE_S + 11.5)
    result, _ = run_session(plan, estimate=False, devices=box["dev"], extra_subscribers=[sub])
    assert box["tilt_rate"] > 0.3  # the tilt was moving when it happened
    rec = read_recording(plan.out)
    assert rec.complete and rec.stop_event["message"] == result.stop_reason
    return result, box["dev"], box


@pytest.mark.parametrize(
    ("how", "reason"),
    [
        ("exception", "fault: a subscriber failed"),
        ("SIGINT", "interrupted (Ctrl-C)"),
        ("SIGTERM", "interrupted (SIGTERM)"),
    ],
)
def test_every_way_out_stops_both_servos(tmp_path, how, reason) -> None:
    result, dev, _ = run_interrupted(tmp_path, how)
    assert result.stop_reason == reason and not result.ok
    assert result.plate_stopped and result.stop_report == "plate and tilt stopped, torque off"
    at_rest_torque_off(dev)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers put back


def test_a_lost_tilt_servo_ends_the_session_and_both_are_stopped(tmp_path) -> None:
    result, dev, _ = run_interrupted(tmp_path, "lost tilt servo")
    assert result.stop_reason.startswith("fault: ") and "id 2" in result.stop_reason
    assert not result.plate_stopped  # the host cannot confirm the tilt servo stopped ...
    assert result.stop_report.startswith("spin: plate stopped, torque off; tilt: ")
    tilt = dev.turntable.port.bus.disconnected[0]
    dev.clock.sleep(1.0)
    assert not dev.turntable.port.bus.servo(1).torque
    assert dev.world.plate.state(dev.clock.now_ns() * 1e-9).rate[0] == 0.0
    # ... its own Bus Watchdog did, once the host had been silent for watchdog_ms
    assert dev.world.tilt.state(dev.clock.now_ns() * 1e-9).rate[0] == 0.0
    assert tilt.register("Bus Watchdog") == -1


def test_a_tilt_servo_whose_replies_are_lost_is_still_stopped(tmp_path) -> None:
    result, dev, _ = run_interrupted(tmp_path, "mute tilt servo")
    assert result.stop_reason.startswith("fault: ") and "id 2" in result.stop_reason
    assert result.stop_report.startswith("spin: plate stopped, torque off; tilt: ")
    at_rest_torque_off(dev)  # it obeyed the stop it could not acknowledge


# -- goals of both axes in one SYNC WRITE ---------------------------------------------------
@dataclass(frozen=True)
class WithTiltMoves:
    """A one-axis profile plus tilt moves at given times: a hand-made two-axis timeline."""

    base: Profile
    moves: tuple[tuple[float, float], ...]  # (t_s, tilt servo angle, deg)

    @property
    def name(self) -> str:
        return f"{self.base.name}+tilt"

    @property
    def segments(self):
        return self.base.segments

    def describe(self) -> str:
        return (
            self.base.describe()
            + "; tilt "
            + ", ".join(f"{a:g} deg at {t:g} s" for t, a in self.moves)
        )

    def commands(self, duration_s: float, max_accel: float, tilt=None) -> list[Command]:
        out = self.base.commands(duration_s, max_accel)
        for t, deg in self.moves:
            out.append(
                Command(
                    t, "position", tilt.max_rate, math.radians(deg), tilt.max_accel, axis="tilt"
                )
            )
        return out

    def timeline(self, duration_s: float, max_accel: float, tilt=None) -> list[Command]:
        return self.commands(duration_s, max_accel, tilt)  # (what a session asks for)


def test_spin_and_tilt_commands_due_together_go_out_in_one_sync_write(tmp_path) -> None:
    plan = plan_for(tmp_path, "w.mcap", 20.0, profile="carousel")
    legs = [c.t_s for c in plan.profile.commands(18.0, plan.cfg.turntable.max_accel)]
    assert legs[0] == 0.0 and len(legs) >= 2
    profile = WithTiltMoves(plan.profile, ((0.0, 30.0), (legs[1], -20.0)))
    ran = run_watched(replace(plan, profile=profile))
    assert ran.result.ok, ran.result.stop_reason
    writes = [p for p in ran.instructions if p.instruction == sp.SYNC_WRITE]
    assert len(writes) == 2
    for w in writes:
        start, length = w.params[0] | w.params[1] << 8, w.params[2] | w.params[3] << 8
        assert (start, length) == (104, 16)  # Goal Velocity .. Goal Position
        assert [w.params[4], w.params[4 + 17]] == [1, 2]  # both ids
    rec = read_recording(plan.out)
    tilt = rec.tilt
    assert tilt is not None
    end_of_first = tilt.t_ns < 2e9 + legs[1] * 1e9
    assert tilt.angle[end_of_first][-1] == pytest.approx(math.radians(30), abs=POSITION_RAD)
    assert tilt.angle[-1] == pytest.approx(math.radians(-20), abs=POSITION_RAD)
    assert [c.get("axis") for c in rec.commands].count("tilt") == 2
