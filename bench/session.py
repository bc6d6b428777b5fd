"""The scheduler: one engine that runs a session.

It owns every bus (one owner per bus), and in one loop on one clock it:

* sends the profile's commands to the servo each names (``Command.axis``: the
  turntable, or the tilt servo of a two-axis bench) when they fall due;
* reads the turntable state at ``turntable_hz`` (>= 100 Hz), each read stamped
  with its bus transaction; on a two-axis bench both servos in one transaction,
  the tilt reads in blocks of their own (``axis="tilt"``);
* drains each IMU's FIFO every ``drain_s`` and stamps every sample
  (``bench.timebase``: drain time, sample count and a fitted ODR);
* hands the blocks to its subscribers: the recorder, the live estimator, a display
  (in real time the recorder and the estimator are queues to threads of their own,
  ``recordings.background``: handing them a block never waits on the disk);
* notes how late each drain and read ran against its schedule and how full each
  FIFO was (``recordings.timing``), warns of a drain within 25 % of an overflow, and
  counts the samples lost from the chips' FIFO timestamps where they have them;
* with ``rt``, runs at real-time priority on a core of its own where the OS allows
  (``bench.priority``).

With simulated devices the clock is virtual: the loop runs as fast as the Python
stack allows and the same seed gives the same session. ``realtime`` paces it on
the wall clock instead.

Every way out (the end, Ctrl-C, SIGTERM, SIGHUP, an exception, a lost device) goes
through one ``finally``: every servo is stopped with torque off, then the recording
is closed with a stop record saying why.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import math
import resource
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bench.devices import BenchDevices
from bench.timebase import ChipTicks, SampleClock
from common.config import TiltConfig
from common.plate import PlatePlant
from common.profiles import TILT_SETTLE_S, Command, Profile, SineBlock
from drivers.turntable.errors import PersistentSettingsError
from recordings.blocks import ImuSamples, TruthSamples
from recordings.timing import GAP_FACTOR, TimingLog

Subscriber = Callable[[Any], None]


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


#: the signals that end a session; while the plate is being stopped they are held off
ENDING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class HeldSignals(dict):
    """The handlers to put back, and the ending signals that arrived meanwhile."""

    def __init__(self) -> None:
        super().__init__()
        self.arrived: list[int] = []


def hold_signals() -> HeldSignals:
    """Delay the ending signals (main thread only): note them, act on none.

    Returns what to restore; ``.arrived`` lists what came while held, so the
    caller can honour it once the critical part (stopping, closing) is done.
    """
    held = HeldSignals()

    def note(signum: int, _frame: Any) -> None:
        held.arrived.append(signum)

    for sig in ENDING_SIGNALS:
        with contextlib.suppress(ValueError):  # not the main thread: nothing to hold
            held[sig] = signal.signal(sig, note)
    return held


def restore_signals(held: dict[int, Any]) -> None:
    for sig, handler in held.items():
        signal.signal(sig, handler)


#: a tilt within this of its level angle (rad, a quarter count) is left where it is
LEVEL_TOLERANCE = 0.25 * 2 * math.pi / 4096


def level_move_rate(tilt: TiltConfig) -> float:
    """The rate (rad/s) the move to level asks of the tilt servo (its Profile Velocity):
    the tilt's ``max_rate``. Its Velocity Limit must allow it, whatever the profile asks."""
    return tilt.max_rate


def level_move(tilt: TiltConfig, angle: float) -> tuple[Command | None, float]:
    """The command that brings the tilt from ``angle`` to its level position at its
    limits, and how long that takes with its settling (None, 0 if it is there)."""
    if abs(angle - tilt.level) <= LEVEL_TOLERANCE:
        return None, 0.0
    if not tilt.allows(angle, tilt.level):
        raise SessionRefusedError(
            f"the tilt servo reads {math.degrees(angle):.1f} deg, outside [tilt] range_deg "
            f"{list(tilt.range_deg)}: move it back by hand (bench turntable --id "
            f"{tilt.servo_id} goto ...) before a session"
        )
    plant = PlatePlant(angle0=angle, ripple_fraction=0.0)
    rate = level_move_rate(tilt)
    plant.command_position(0.0, tilt.level, rate, tilt.max_accel)
    c = Command(0.0, "position", rate, tilt.level, tilt.max_accel, axis="tilt")
    return c, plant.at_rest_from() + TILT_SETTLE_S


#: an IMU that delivers no sample for this long (or 20 periods, if longer) stops the session
STALL_S = 0.25


class SessionRefusedError(ValueError):
    """The bench is not as a session needs it (found after connecting, before anything
    moved): the session is refused, the plate stopped, the file says why."""


class SessionInterruptedError(Exception):
    """The session was asked to stop (signal or Ctrl-C)."""


class DeviceFaultError(Exception):
    """A device failed during the session; the plate was stopped."""


def command_stream(
    first: list[Command], timeline: list[Command | SineBlock], settle_s: float
) -> Iterator[Command]:
    """The session's commands in time order, made as they are needed: ``first`` (the
    tilt's move to level), then the profile's timeline ``settle_s`` later. A sine
    segment's 50 Hz commands are made a chunk at a time (a 7-day sine is 30 million
    of them); the others are sorted (stable: one instant's commands keep their
    order)."""
    plain = sorted(
        (replace(c, t_s=c.t_s + settle_s) for c in timeline if isinstance(c, Command)),
        key=lambda c: c.t_s,
    )
    sines = [b.iter_commands(shift_s=settle_s) for b in timeline if isinstance(b, SineBlock)]
    return itertools.chain(first, heapq.merge(plain, *sines, key=lambda c: c.t_s))


@dataclass
class SessionSettings:
    duration_s: float
    profile: Profile
    # FIFO drain period: well inside the FIFO's capacity (ICM-42688-P: 128 samples),
    # and short enough that one drain (~9 ms of I2C at 400 kHz) leaves room for the
    # turntable reads between drains
    drain_s: float = 0.025
    turntable_hz: float = 100.0
    turntable_block_s: float = 0.1  # turntable reads are batched into blocks this long
    truth_every: int = 10  # simulated truth: every Nth sample (1 kHz -> 100 Hz)
    status_every_s: float = 1.0  # how often the status callback is called (session time)
    # the plate holds still this long before the profile starts: the IMUs' sample
    # clocks are fitted meanwhile, so their settling errors (milliseconds at first)
    # fall where the plate does not turn and cost nothing (capped at a tenth of a
    # short session)
    settle_s: float = 2.0
    #: ask for a real-time scheduling class and a core of its own (``bench.priority``)
    rt: bool = False


@dataclass
class ImuStats:
    samples: int = 0
    blocks: int = 0
    overflows: int = 0
    gaps: int = 0  # steps of more than 1.5 periods in the sample times (recordings.timing)
    #: samples lost, counted from the chip's FIFO timestamps (None: a chip without them)
    samples_lost: int | None = None
    first_t_ns: int | None = None
    last_t_ns: int | None = None
    odr_hz: float = 0.0

    @property
    def rate_hz(self) -> float:
        if self.first_t_ns is None or self.last_t_ns is None or self.samples < 2:
            return 0.0
        return (self.samples - 1) / ((self.last_t_ns - self.first_t_ns) * 1e-9)


@dataclass
class SessionResult:
    stop_reason: str
    ok: bool
    elapsed_s: float  # session time
    wall_s: float
    imu: dict[str, ImuStats] = field(default_factory=dict)
    cpu_s: float = 0.0  # the process's CPU time (user + system, all threads) meanwhile
    turntable_reads: int = 0
    tilt_reads: int = 0  # a two-axis bench: reads of the tilt servo
    commands: int = 0
    comm_retries: int = 0
    final_angle_deg: float = 0.0
    fault: str | None = None
    refused: str | None = None  # the session was refused after connecting (nothing moved)
    plate_stopped: bool = False  # the servo confirmed torque off at the end
    stop_report: str = ""
    estimate_error: str | None = None  # the session ran, its estimate failed
    held: HeldSignals | None = None  # signals still held (see Session.run)
    #: an ending signal that came while the plate was stopped or the file finished
    late_signal: str | None = None
    recording_error: str | None = None  # writing the file failed (disk full, I/O error)
    file_holds_s: float | None = None  # then: the session time the file still holds
    #: per device (each IMU, "turntable"): lateness p50/p99/max, FIFO fill (see
    #: recordings.timing.lateness_summary)
    timing: dict[str, dict] = field(default_factory=dict)
    writer_max_lag_s: float = 0.0  # how far the recorder's thread fell behind at worst
    rt_message: str | None = None  # with --rt: what the OS granted, in one line
    estimator_max_lag_s: float = 0.0  # and the live estimator's
    #: ``--force`` onto an old file, and the session recorded no sample: the old file
    #: was kept as it was (this session's record of why was not written)
    kept_old_file: bool = False


@dataclass
class Status:
    """What a live display shows, once a second of session time."""

    elapsed_s: float
    duration_s: float
    samples: dict[str, int]
    drops: int  # FIFO overflows, all IMUs
    angle_deg: float
    rate_rpm: float
    note: str = ""  # what a subscriber adds (the live estimator's convergence)
    tilt_deg: float | None = None  # the tilt servo's angle on a two-axis bench
    gaps: int = 0  # all IMUs, counted as the summary and `bench info` count them
    #: over the last status interval: the latest drain or read (ms), the fullest FIFO (%)
    late_max_ms: float = 0.0
    fill_max_pct: float = 0.0


class Session:
    """Runs one profile on one set of devices, feeding the subscribers."""

    def __init__(
        self,
        devices: BenchDevices,
        settings: SessionSettings,
        subscribers: list[Subscriber] | None = None,
        on_status: Callable[[Status], None] | None = None,
        on_event: Callable[[int, str, str, dict], None] | None = None,
        on_command: Callable[[int, Command], None] | None = None,
    ) -> None:
        self.dev = devices
        self.s = settings
        self.subscribers = list(subscribers or [])
        self.on_status = on_status
        self.on_event = on_event
        self.on_command = on_command
        self.clock = devices.clock
        self.stats = {name: ImuStats() for name in devices.imus}
        self._clocks = {name: SampleClock(imu.nominal_odr_hz) for name, imu in devices.imus.items()}
        self._ticks = {name: ChipTicks(imu.nominal_odr_hz) for name, imu in devices.imus.items()}
        self._truth_phase = {name: 0 for name in devices.imus}
        self._tt_rows: list[Any] = []
        self._tt_reads = 0
        self._tilt_rows: list[Any] = []
        self._tilt_reads = 0
        self._last_tilt: float | None = None
        self._commands = 0
        self._last_angle = 0.0
        self._last_rate = 0.0
        self.timing = {
            name: TimingLog(name, imu.fifo_capacity_samples) for name, imu in devices.imus.items()
        }
        self.timing["turntable"] = TimingLog("turntable")
        self._status_from = {name: 0 for name in self.timing}  # entries at the last status
        self._near_full_said: dict[str, int] = {}  # session ns of the last near-full warning
        self._fed_ns: dict[str, int] = {}  # host ns each IMU last delivered samples
        #: signals the caller held while setting up (see run_session), taken over by run
        self.held_before: HeldSignals | None = None
        self._signalled: int | None = None  # an ending signal that came (see run)
        self.rt_message: str | None = None  # what --rt got (bench.priority)

    # -- plumbing --------------------------------------------------------------------
    def _publish(self, block: Any) -> None:
        for sub in self.subscribers:
            sub(block)

    def _event(self, kind: str, message: str, data: dict | None = None) -> None:
        if self.on_event:
            self.on_event(self.clock.now_ns(), kind, message, data or {})

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self._signalled is None:
            self._signalled = signum

    def _check_signalled(self) -> None:
        if self._signalled is not None:
            raise SessionInterruptedError(signal.Signals(self._signalled).name)

    # -- the loop ----------------------------------------------------------------------
    def run(self, keep_holding: bool = False) -> SessionResult:
        """Run the session; on every way out the plate is stopped, torque off.

        With ``keep_holding`` the ending signals stay held (noted, not acted on)
        when this returns, in ``result.held``: the caller finishes its file and
        then restores them (``restore_signals``), leaving no gap for a signal to
        land between the stop and the file's close.
        """
        wall0 = time.perf_counter()
        cpu0 = _cpu_s()
        # SIGTERM (a service manager) and SIGHUP (the technician's terminal closed)
        # end the session like Ctrl-C does: through the stop below. The handler only
        # notes the signal; the loop acts on it between its steps, so it never lands
        # inside a bus transaction or a write to the file (an exception raised there
        # could leave the MCAP writer with a channel it never wrote out)
        old_handlers: dict[int, Any] = {}
        self._signalled = None
        for sig in ENDING_SIGNALS:
            with contextlib.suppress(ValueError):  # not the main thread: caller's job
                old_handlers[sig] = signal.signal(sig, self._on_signal)
        reason, fault, ok, refused = "completed", None, True, None
        t_start = self.clock.now_ns()
        prio = None
        if self.s.rt:
            from bench.priority import request_realtime

            prio = request_realtime()
            self.rt_message = prio.message
            self._event("realtime", prio.message, {"granted": prio.granted})
        try:
            pending = self._take_over_held(old_handlers)
            if pending:  # (came while the caller was setting up: nothing moved yet)
                raise SessionInterruptedError(signal.Signals(pending[0]).name)
            t_start = self._start()
            self._loop(t_start)
        except (KeyboardInterrupt, SessionInterruptedError) as e:
            name = str(e) or "SIGINT"
            reason, ok = f"interrupted ({name if name != 'SIGINT' else 'Ctrl-C'})", False
        except SessionRefusedError as e:
            reason, ok, refused = f"refused: {e}", False, str(e)
            self._event("refused", str(e), {})
        except Exception as e:  # a device or the code failed: stop safely, say why
            reason, ok, fault = f"fault: {e}", False, f"{type(e).__name__}: {e}"
            self._event("fault", str(e), {"type": type(e).__name__})
        finally:
            # a second Ctrl-C (or SIGTERM) must not cut the stop short: hold them off
            # while the plate is brought to rest and the devices are released
            held = hold_signals()
            try:
                stopped, stop_said, stop_problems = self._shutdown()
            finally:
                if prio is not None:
                    prio.restore()
                if not keep_holding:
                    restore_signals(held)
                # what to put back in the end: the handlers from before the session
                for sig, old in old_handlers.items():
                    held[sig] = old
                if not keep_holding:
                    restore_signals(old_handlers)
        if stop_problems:
            self._event("warning", "stop: " + "; ".join(stop_problems))
        elapsed = (self.clock.now_ns() - t_start) * 1e-9
        for name, st in self.stats.items():
            st.odr_hz = self._clocks[name].odr_hz
        return SessionResult(
            stop_reason=reason,
            ok=ok,
            elapsed_s=elapsed,
            wall_s=time.perf_counter() - wall0,
            cpu_s=_cpu_s() - cpu0,
            imu=self.stats,
            timing={name: log.summary() for name, log in self.timing.items()},
            turntable_reads=self._tt_reads,
            tilt_reads=self._tilt_reads,
            commands=self._commands,
            comm_retries=self.dev.comm_retries(),
            final_angle_deg=math.degrees(self._last_angle),
            fault=fault,
            refused=refused,
            plate_stopped=stopped,
            stop_report=stop_said,
            held=held if keep_holding else None,
            rt_message=self.rt_message,
        )

    def _take_over_held(self, old_handlers: dict[int, Any]) -> list[int]:
        """The caller's held signals (``held_before``): Ctrl-C back to its own handler,
        what to restore at the end the handlers from before the hold; returns what
        arrived while they were held."""
        held, self.held_before = self.held_before, None
        if held is None:
            return []
        for sig, handler in held.items():
            if sig in old_handlers:
                old_handlers[sig] = handler
            else:
                with contextlib.suppress(ValueError):
                    signal.signal(sig, handler)
        return list(held.arrived)

    def _start(self) -> int:
        try:
            self.dev.read_period_s = 1.0 / self.s.turntable_hz
            self.dev.connect()
        except PersistentSettingsError as e:  # found before anything moved
            raise SessionRefusedError(str(e)) from None
        # the FIFOs were started by connect(): drop what they gathered meanwhile (before
        # the session's clock starts: the schedule's first drains are not late for it)
        for imu in self.dev.imus.values():
            imu.read_block()
        t0 = self.clock.now_ns()
        self._event(
            "start",
            "session started",
            {"profile": self.s.profile.name, "duration_s": self.s.duration_s},
        )
        return t0

    def _loop(self, t_start: int) -> None:
        s = self.s
        end = t_start + int(s.duration_s * 1e9)
        settle = min(s.settle_s, 0.1 * s.duration_s)
        tilt = self.dev.cfg.tilt
        first: list[Command] = []
        if tilt is not None:
            # profiles start from the level position: bring the tilt there first (a real
            # bench's tilt is wherever the last session or a hand left it), during the
            # settling time, lengthened by the move
            to_level, t_move = level_move(tilt, self.dev.tilt_angle())
            if to_level is not None:
                first.append(to_level)
                settle = min(settle + t_move, 0.5 * s.duration_s)
        timeline = (
            s.profile.timeline(s.duration_s - settle, self.dev.max_accel)
            if tilt is None
            else s.profile.timeline(s.duration_s - settle, self.dev.max_accel, tilt)
        )
        cmds = command_stream(first, timeline, settle)
        if self.dev.undriven:  # a hand or a spring turns the plate: command nothing
            cmds = iter(())
            self._event(
                "undriven",
                f"the plate is not driven (simulation.plate = {self.dev.cfg.simulation.plate!r})"
                ": torque off, the servo only read",
                {"plate": self.dev.cfg.simulation.plate},
            )
        pending = next(cmds, None)
        tt_period = int(1e9 / s.turntable_hz)
        drain_period = int(s.drain_s * 1e9)
        next_tt = t_start
        next_block = t_start + int(s.turntable_block_s * 1e9)
        # stagger the IMU drains so two chips do not share every tick
        names = list(self.dev.imus)
        next_drain = {
            n: t_start + drain_period * (i + 1) // (len(names) + 1) for i, n in enumerate(names)
        }
        next_status = t_start + int(s.status_every_s * 1e9)
        segment = -1
        while True:
            self._check_signalled()
            now = self.clock.now_ns()
            due: list[Command] = []
            while pending is not None and t_start + int(pending.t_s * 1e9) <= now:
                c = pending
                if c.segment != segment:
                    segment = c.segment
                    seg = s.profile.segments[segment]
                    self._event("segment", seg.describe(), {"index": segment, "kind": seg.kind})
                due.append(c)
                pending = next(cmds, None)
            if due:  # (a spin and a tilt command due together start together)
                self.dev.command_all(due)
                if self.on_command:
                    for c in due:
                        self.on_command(self.clock.now_ns(), c)
                self._commands += len(due)
            if now >= next_tt:
                self._read_turntable(next_tt)
                next_tt += tt_period
                if next_tt <= now - tt_period:  # fell far behind (a stall): resync
                    next_tt = now + tt_period
            if now >= next_block:
                self._flush_turntable()
                next_block += int(s.turntable_block_s * 1e9)
            for n in names:
                if now >= next_drain[n]:
                    self._drain(n, next_drain[n])
                    next_drain[n] += drain_period
                    if next_drain[n] <= now:
                        next_drain[n] = now + drain_period
            if now >= next_status:
                self._status(now - t_start)
                self._flush_timing()
                next_status += int(s.status_every_s * 1e9)
            if now >= end:
                break
            upcoming = min(next_tt, next_block, *next_drain.values(), end)
            if pending is not None:
                upcoming = min(upcoming, t_start + int(pending.t_s * 1e9))
            wait = upcoming - self.clock.now_ns()
            if wait > 0:
                self.clock.sleep(wait * 1e-9)
        # the last samples of the session
        for n in names:
            self._drain(n)
        self._flush_turntable()
        self._flush_timing()

    def _read_turntable(self, due_ns: int) -> None:
        self.timing["turntable"].add(due_ns, self.clock.now_ns() - due_ns)
        st, tilt = self.dev.read_servos()  # (both servos: one transaction)
        self._tt_rows.append(st)
        self._tt_reads += 1
        self._last_angle, self._last_rate = st.angle_rad, st.velocity_rad_s
        if tilt is not None:
            self._tilt_rows.append(tilt)
            self._tilt_reads += 1
            self._last_tilt = tilt.angle_rad
        for servo in self.dev.servos:
            if servo.unexpected_reboots:
                what = "turntable" if servo is self.dev.turntable else "tilt servo"
                raise DeviceFaultError(
                    f"the {what} (id {servo.servo_id}) restarted by itself (its Realtime "
                    "Tick began again): its torque went off and its RAM settings back to "
                    "their defaults; check the 12 V supply and the cable"
                )
        if st.hardware_error_bits:
            raise DeviceFaultError(f"turntable hardware error: {', '.join(st.hardware_errors)}")
        if tilt is not None and tilt.hardware_error_bits:
            raise DeviceFaultError(f"tilt servo hardware error: {', '.join(tilt.hardware_errors)}")

    def _flush_turntable(self) -> None:
        rows, self._tt_rows = self._tt_rows, []
        if rows:
            self._publish(self.dev.turntable_block(rows))
        rows, self._tilt_rows = self._tilt_rows, []
        if rows:
            self._publish(self.dev.turntable_block(rows, axis="tilt"))
        # the simulated truth goes out in blocks of the same length (fewer messages)
        for name in self.dev.imus:
            self._publish_truth(name)

    def _flush_timing(self) -> None:
        for log in self.timing.values():
            b = log.block()
            if b is not None:
                self._publish(b)

    def _drain(self, name: str, due_ns: int | None = None) -> None:
        started = self.clock.now_ns()
        blk = self.dev.imus[name].read_block()
        drain_t = blk.t_ns if blk.t_ns is not None else self.clock.now_ns()
        st = self.stats[name]
        sc = self._clocks[name]
        if due_ns is not None:  # (the last drain of the session is not a scheduled one)
            log = self.timing[name]
            if log.add(due_ns, started - due_ns, blk.n) and not blk.overflow:
                self._near_full(name, log, blk.n, started - due_ns)
        if blk.overflow:
            st.overflows += 1
            self._event("warning", f"{name}: FIFO overflow, samples lost", {"imu": name})
        self._check_fed(name, blk.n, started)
        ticks = getattr(blk, "chip_timestamp", None)
        if ticks is not None and blk.n:
            # the chip says how many samples it took meanwhile: the count goes on past
            # the lost ones (after an overflow as after nothing), no new segment
            if st.samples_lost is None:
                st.samples_lost = 0
            first_t = drain_t - (blk.n - 1) * sc.period_ns
            lost = self._ticks[name].lost_before(ticks, first_t, sc.period_ns, blk.overflow)
            if lost:
                sc.skip(lost)
                st.samples_lost += lost
        # (an overflowed FIFO had stopped: its samples are older than the drain says)
        t_ns = sc.stamp(blk.n, drain_t, timed=not (blk.overflow and ticks is not None))
        if ticks is not None and blk.n:
            self._ticks[name].note(ticks, float(t_ns[-1]))
        if blk.n:
            # (the rule of recordings.timing.count_gaps; within a block the stamps are
            # a period apart by construction, so only the step into it can be a gap)
            if st.last_t_ns is not None and t_ns[0] - st.last_t_ns > GAP_FACTOR * sc.period_ns:
                st.gaps += 1
            st.samples += blk.n
            st.blocks += 1
            st.first_t_ns = st.first_t_ns if st.first_t_ns is not None else int(t_ns[0])
            st.last_t_ns = int(t_ns[-1])
            self._publish(
                ImuSamples(
                    name=name,
                    t_ns=t_ns,
                    raw_accel=np.asarray(blk.raw_accel, dtype=np.int16),
                    raw_gyro=np.asarray(blk.raw_gyro, dtype=np.int16),
                    accel_lsb=float(blk.accel_lsb),
                    gyro_lsb=float(blk.gyro_lsb),
                    temperature=np.asarray(blk.temperature, dtype=np.float32),
                    drain_t_ns=int(drain_t),
                    overflow=bool(blk.overflow),
                )
            )
        if (blk.overflow or getattr(blk, "fifo_reset", False)) and ticks is None:
            sc.restart()  # (without chip timestamps the count cannot go on)

    def _check_fed(self, name: str, n: int, now_ns: int) -> None:
        """An IMU that stops delivering samples (a chip reset or brown-out leaves it
        asleep with its FIFO off; a dead sensor) stops the session with the reason,
        instead of recording silence for the rest of it."""
        fed = self._fed_ns.setdefault(name, now_ns)
        if n:
            self._fed_ns[name] = now_ns
            return
        odr = self.dev.cfg.imu(name).odr_hz
        limit_ns = int(max(STALL_S, 20 / odr) * 1e9)
        if now_ns - fed > limit_ns:
            raise DeviceFaultError(
                f"{name}: no samples for {(now_ns - fed) * 1e-9:.2f} s (it runs at {odr:g} Hz): "
                "the chip stopped sampling (a reset or brown-out: check its supply and "
                "wiring)"
            )

    def _near_full(self, name: str, log: TimingLog, fill: int, late_ns: int) -> None:
        """Warn of a drain within 25 % of an overflow (at most once per 10 s a device)."""
        now = self.clock.now_ns()
        last = self._near_full_said.get(name)
        if last is not None and now - last < 10_000_000_000:
            return
        self._near_full_said[name] = now
        self._event(
            "warning",
            f"{name}: FIFO {100 * fill / log.capacity:.0f} % full at a drain ({fill} of "
            f"{log.capacity} samples; the drain was {late_ns * 1e-6:.1f} ms late; "
            f"{log.near_full} such drains so far)",
            {"imu": name, "fill": fill, "capacity": log.capacity, "late_ns": int(late_ns)},
        )

    def _publish_truth(self, name: str) -> None:
        """Simulation: the truth behind the samples generated so far, decimated."""
        truth = self.dev.pop_truth(name)
        if truth is not None and truth.t_s.size:
            k = self.s.truth_every
            ph = self._truth_phase[name]
            idx = np.arange((-ph) % k, truth.t_s.size, k)
            self._truth_phase[name] = (ph + truth.t_s.size) % k
            self._publish(
                TruthSamples(
                    name=name,
                    t_ns=np.round(truth.t_s[idx] * 1e9).astype(np.int64),
                    specific_force=truth.specific_force[idx],
                    rate=truth.rate[idx],
                    accel_bias=truth.accel_bias[idx],
                    gyro_bias=truth.gyro_bias[idx],
                    temperature=truth.temperature[idx].astype(np.float32),
                    plate_angle=truth.plate_angle[idx],
                )
            )

    def _status(self, elapsed_ns: int) -> None:
        if self.on_status is None:
            return
        late, fill_pct = 0.0, 0.0
        for name, log in self.timing.items():
            lm, fm = log.recent_max(self._status_from[name])
            self._status_from[name] = len(log)
            late = max(late, lm)
            if log.capacity:
                fill_pct = max(fill_pct, 100.0 * fm / log.capacity)
        self.on_status(
            Status(
                elapsed_s=elapsed_ns * 1e-9,
                duration_s=self.s.duration_s,
                samples={n: st.samples for n, st in self.stats.items()},
                drops=sum(st.overflows for st in self.stats.values()),
                angle_deg=math.degrees(self._last_angle),
                rate_rpm=self._last_rate * 60 / (2 * math.pi),
                tilt_deg=None if self._last_tilt is None else math.degrees(self._last_tilt),
                gaps=sum(st.gaps for st in self.stats.values()),
                late_max_ms=late,
                fill_max_pct=fill_pct,
            )
        )

    def _shutdown(self) -> tuple[bool, str, list[str]]:
        """Stop every servo (always first), then release the devices. Never raises."""
        out = self.dev.stop_and_close()
        self._flush_turntable_safely()
        return out

    def _flush_turntable_safely(self) -> None:
        try:
            self._flush_turntable()
            self._flush_timing()
        except Exception:  # a subscriber failing here must not hide the stop reason
            self._tt_rows, self._tilt_rows = [], []
