"""The bench's devices, real or simulated, behind one object the scheduler owns.

``open_bench(cfg, sim=...)`` builds every driver (no I/O yet: settings are checked
here, before anything moves) on either the real transports (``smbus2.SMBus`` on
``/dev/i2c-N``, a dynamixel-sdk ``PortHandler`` on the configured port) or the
simulated ones: the fake I2C bus with register-level chip emulations and the
Protocol 2.0 servo emulator, both backed by one seeded :class:`World` on one clock.
The driver code is the same in both cases.

A two-axis bench (``[tilt]``) has a second servo on the turntable's bus: both
drivers share the one ``PortHandler``, both are read in one SYNC READ per tick
(:class:`drivers.turntable.group.TurntableGroup`), commands go to the servo their
``axis`` names (both at once in one SYNC WRITE when both are due together), and
the stop stops both. In simulation the emulated bus carries two servos, the spin
one on ``world.plate`` and the tilt one on ``world.tilt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.clock import Clock, VirtualClock, WallClock
from common.config import BenchConfig, ConfigError
from common.locks import Lock, acquire
from common.profiles import Command
from drivers.imu import CHIPS, FifoImu, settings_from
from drivers.turntable.control_table import OperatingMode
from drivers.turntable.driver import Turntable, stop_servos
from drivers.turntable.group import TurntableGroup
from drivers.turntable.state import TurntableState
from recordings.blocks import TurntableSamples

AXES = ("spin", "tilt")


#: the share of the session's read period a state read may take on the wire
READ_BUDGET = 0.5


@dataclass
class BenchDevices:
    cfg: BenchConfig
    clock: Clock
    imus: dict[str, FifoImu]
    turntable: Turntable
    world: Any = None  # drivers.mock.world.World in simulation
    buses: dict[int, Any] = field(default_factory=dict)
    #: the tilt servo of a two-axis bench (same port as the turntable), else None
    tilt: Turntable | None = None
    _mode: str | None = None
    connected: bool = False
    #: both servos read (and commanded together) in one transaction, once connected
    group: TurntableGroup | None = None
    #: the exclusive locks on the real port and buses (released by stop_and_close)
    locks: list[Lock] = field(default_factory=list)
    #: the technician's consent to set the servos' persistent settings at connect
    fix_servo_settings: bool = False
    #: the session's turntable read period: a state read (both servos' SYNC READ on a
    #: two-axis bench) must fit in READ_BUDGET of it on the wire, Return Delay Times
    #: included, or the servos' Return Delay Time is refused at connect
    read_period_s: float = 0.01
    #: the fastest rate the session's profile asks of the turntable and of the tilt
    #: servo (the dry run's ``max_command_rate``s; None: not checked): each servo's
    #: Velocity Limit must allow it, or it is refused at connect, before anything moves
    peak_rates: tuple[float | None, float | None] = (None, None)

    @property
    def simulated(self) -> bool:
        return self.world is not None

    @property
    def undriven(self) -> bool:
        """The plate is turned by a hand or a spring, not by its servo
        (``simulation.plate``): the session leaves torque off and only reads it."""
        return self.cfg.simulation.undriven

    @property
    def max_accel(self) -> float:
        return self.cfg.turntable.max_accel

    @property
    def servos(self) -> list[Turntable]:
        """The turntable, then the tilt servo if there is one."""
        return [self.turntable] if self.tilt is None else [self.turntable, self.tilt]

    def connect(self) -> None:
        """Connect every device; the plate ends up in velocity mode, at rest, torque on
        (an undriven plate: torque off, the servo only read); the tilt servo (if any)
        in extended position mode, holding where it is.
        ``fix_servo_settings``: set the servos' persistent settings that would change
        what the commands mean (else they are refused: PersistentSettingsError)."""
        tt = self.cfg.turntable
        watchdog_s = tt.watchdog_ms / 1000.0
        fix = self.fix_servo_settings
        n = 1 if self.tilt is None else 2
        budget = READ_BUDGET * self.read_period_s
        self.turntable.connect(
            tt.baud,
            watchdog_s=watchdog_s,
            fix_settings=fix,
            max_rate_rad_s=self.peak_rates[0],
            rate_cap_rad_s=tt.max_rate,
            read_budget_s=budget,
            servos_read=n,
        )
        self.connected = True
        if self.tilt is not None:
            self.tilt.connect(  # (one bus: the turntable's baud)
                tt.baud,
                watchdog_s=watchdog_s,
                fix_settings=fix,
                max_rate_rad_s=self.peak_rates[1],
                rate_cap_rad_s=self.cfg.tilt.max_rate,
                read_budget_s=budget,
                servos_read=n,
            )
            self.group = TurntableGroup([self.turntable, self.tilt])
        for imu in self.imus.values():
            imu.connect()
        if self.undriven:
            # the servo only reads (Present Position is reported with torque off, as the
            # e-manual says): torque off, whatever another program left
            if self.turntable.torque_enabled():
                self.turntable.stop()
            return
        self._enter("velocity")
        self.turntable.set_goal_velocity(0.0)
        if self.tilt is not None:
            tilt = self.tilt
            if tilt.torque_enabled():
                tilt.stop()
            tilt.set_mode(OperatingMode.EXTENDED_POSITION)
            tilt.set_torque(True)  # holds where it is

    def tilt_angle(self) -> float:
        """The tilt servo's present angle (rad), read now."""
        if self.tilt is None:
            raise RuntimeError("this bench has no tilt servo")
        return self.tilt.read_state().angle_rad

    def _enter(self, mode: str) -> None:
        """Change the operating mode (torque must be off for that: stop first)."""
        if self._mode == mode:
            return
        t = self.turntable
        if t.torque_enabled():
            t.stop()
        t.set_mode(
            OperatingMode.VELOCITY if mode == "velocity" else OperatingMode.EXTENDED_POSITION
        )
        t.set_torque(True)
        self._mode = mode

    def _servo_for(self, c: Command) -> Turntable:
        if c.axis == "spin":
            return self.turntable
        if c.axis == "tilt":
            if self.tilt is None:
                raise ConfigError(
                    f"{self.cfg.source}: a tilt command, but the bench has no [tilt] servo"
                )
            if c.kind != "position":
                raise ValueError(f"tilt commands are position moves, not {c.kind!r}")
            return self.tilt
        raise ValueError(f"command axis {c.axis!r} is not one of {', '.join(AXES)}")

    def _refuse_if_undriven(self) -> None:
        if self.undriven:
            raise RuntimeError(
                f"{self.cfg.source}: simulation.plate = {self.cfg.simulation.plate!r}: the "
                "plate is not driven (torque stays off); no motion may be commanded"
            )

    def command(self, c: Command) -> None:
        """Send one command to the servo its ``axis`` names."""
        self._refuse_if_undriven()
        t = self._servo_for(c)
        if c.axis == "tilt":
            t.set_profile(c.accel, c.rate)
            t.set_goal_position(c.angle)
        elif c.kind == "velocity":
            self._enter("velocity")
            t.set_profile(c.accel)
            t.set_goal_velocity(c.rate)
        else:
            self._enter("position")
            t.set_profile(c.accel, c.rate)
            t.set_goal_position(c.angle)

    def command_all(self, cs: list[Command]) -> None:
        """Commands that fall due together: one spin and one tilt command go out in one
        SYNC WRITE (both axes start together); anything else one by one, in order."""
        self._refuse_if_undriven()
        axes = sorted(c.axis for c in cs)
        if self.group is None or axes != ["spin", "tilt"]:
            for c in cs:
                self.command(c)
            return
        goals = []
        for c in cs:
            t = self._servo_for(c)
            if c.axis == "spin":
                self._enter("velocity" if c.kind == "velocity" else "position")
            if c.kind == "velocity":
                raw = t.goal_raw(velocity_rad_s=c.rate, acceleration_rad_s2=c.accel)
            else:
                raw = t.goal_raw(angle_rad=c.angle, rate_rad_s=c.rate, acceleration_rad_s2=c.accel)
            if raw is None:  # (no valid "hold here" for a servo 256 turns out)
                for c2 in cs:
                    self.command(c2)
                return
            goals.append((t, raw))
        self.group.set_goals(goals)

    def read_turntable(self) -> TurntableState:
        return self.turntable.read_state()

    def read_servos(self) -> tuple[TurntableState, TurntableState | None]:
        """The turntable's state and the tilt servo's (None on a one-axis bench), from
        one bus transaction."""
        if self.group is None:
            return self.turntable.read_state(), None
        spin, tilt = self.group.read_states()
        return spin, tilt

    @staticmethod
    def turntable_block(rows: list[TurntableState], axis: str = "spin") -> TurntableSamples:
        cur = [r.current_a if r.current_a is not None else math.nan for r in rows]
        return TurntableSamples(
            t_ns=np.array([r.t_ns for r in rows], dtype=np.int64),
            latency_ns=np.array([r.window_ns for r in rows], dtype=np.int32),
            position=np.array([r.position_counts for r in rows], dtype=np.int32),
            angle=np.array([r.angle_rad for r in rows], dtype=np.float64),
            velocity=np.array([r.velocity_rad_s for r in rows], dtype=np.float32),
            current=np.array(cur, dtype=np.float32),
            voltage=np.array([r.input_voltage_v for r in rows], dtype=np.float32),
            temperature=np.array([r.temperature_c for r in rows], dtype=np.float32),
            hardware_error=np.array([r.hardware_error_bits for r in rows], dtype=np.uint8),
            axis=axis,
        )

    def pop_truth(self, name: str):
        if self.world is None:
            return None
        return self.world.imus[name].pop_truth()

    def comm_retries(self) -> int:
        servos = sum(int(t.comm_retries) for t in self.servos)
        return servos + sum(imu.bus_retries for imu in self.imus.values())

    def stop_and_close(self) -> tuple[bool, str, list[str]]:
        """Plate (and tilt) to rest, torque off, chips asleep, ports closed. Never raises.

        Returns (every servo confirmed stopped with torque off, what the stop did,
        problems). Both servos are stopped together (``stop_servos``), each reported.
        """
        problems: list[str] = []
        stopped, said = False, "turntable never connected"
        try:
            reports = stop_servos(self.servos, wait_for_rest=not self.undriven)
            port = self.turntable.port
            if port.is_open:
                try:
                    port.closePort()
                except Exception as e:
                    reports[0].failures.append(f"closing {self.turntable.port_name}: {e}")
            problems += list(reports[0].failures)
            stopped, said = reports[0].ok, reports[0].summary()
            if len(reports) > 1:
                tilt = reports[1]
                problems += [f"tilt: {f}" for f in tilt.failures]
                stopped = stopped and tilt.ok
                said = (
                    "plate and tilt stopped, torque off"
                    if stopped
                    else f"spin: {said}; tilt: {tilt.summary()}"
                )
        except Exception as e:  # pragma: no cover - stop_servos promises not to raise
            problems.append(f"turntable: {e}")
        for name, imu in self.imus.items():
            try:
                imu.close()
            except Exception as e:
                problems.append(f"{name}: {e}")
        for n, bus in self.buses.items():
            try:
                bus.close()
            except Exception as e:
                problems.append(f"/dev/i2c-{n}: {e}")
        release_all(self.locks)
        return stopped, said, problems


def imu_settings(cfg: BenchConfig) -> dict[str, Any]:
    """Each IMU's driver settings, checked now (before anything moves)."""
    out = {}
    for i, imu in enumerate(cfg.imus):
        cls = CHIPS[imu.chip]
        raw = {
            "odr_hz": imu.odr_hz,
            "accel_range_g": imu.accel_range_g,
            "gyro_range_dps": imu.gyro_range_dps,
        }
        try:
            out[imu.name] = settings_from(cls.SETTINGS, raw)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{cfg.source}: imu[{i}] ({imu.chip}): {e}") from None
    return out


def open_bench(
    cfg: BenchConfig, *, sim: bool, realtime: bool = False, elapsed_s: float = 0.0
) -> BenchDevices:
    """Build the devices of ``cfg`` (simulated when ``sim`` or the port is "sim").

    ``elapsed_s`` (simulation only): sensor time since an earlier session of the same
    seed began, so the simulated sensors go on drifting through a pause (``World``).
    """
    settings = imu_settings(cfg)
    tt = cfg.turntable
    locks: list[Lock] = []  # (a simulated bench is this process's own: nothing to lock)
    if sim or tt.simulated:
        from drivers.mock.fake_i2c import FakeSMBus
        from drivers.mock.fake_icm42688 import FakeIcm42688p
        from drivers.mock.fake_mpu6050 import FakeMpu6050
        from drivers.mock.servo_emulator import ServoEmulator
        from drivers.mock.servo_port import simulated_turntable_port
        from drivers.mock.world import World

        clock: Clock = WallClock() if realtime else VirtualClock()
        world = World(cfg, clock, elapsed_s=elapsed_s)
        fakes = {"ICM-42688-P": FakeIcm42688p, "MPU-6050": FakeMpu6050}
        buses: dict[int, Any] = {}
        for imu in cfg.imus:
            bus = buses.setdefault(imu.bus, FakeSMBus(imu.bus, clock))
            bus.attach(imu.address, fakes[imu.chip](world.imus[imu.name], clock))
        port = simulated_turntable_port(
            world.plate, clock, model=tt.model, servo_id=tt.servo_id, baud=tt.baud
        )
        # the servo's watchdog acts on the plate even while the host is silent
        world.plate.watchers.append(port.emulator.update)
        if cfg.tilt is not None:  # the tilt servo on the same bus, its own id
            tilt_servo = ServoEmulator(
                world.tilt, clock, cfg.tilt.model, cfg.tilt.servo_id, tt.baud
            )
            port.bus.servos.append(tilt_servo)
            world.tilt.watchers.append(tilt_servo.update)
    else:
        from dynamixel_sdk import PortHandler
        from smbus2 import SMBus

        clock = WallClock()
        world = None
        buses = {}
        # one session per port and per bus: a second one is refused, naming this one
        locks = lock_devices(tt.port, sorted({imu.bus for imu in cfg.imus}), "a bench session")
        for imu in cfg.imus:
            if imu.bus not in buses:
                try:
                    buses[imu.bus] = SMBus(imu.bus)
                except OSError as e:
                    for b in buses.values():
                        b.close()
                    release_all(locks)
                    raise ConfigError(
                        f"{cfg.source}: imu {imu.name}: cannot open /dev/i2c-{imu.bus} "
                        f"({e.strerror}); is I2C enabled and are you in group i2c?"
                    ) from None
        port = PortHandler(tt.port)
    imus = {
        imu.name: CHIPS[imu.chip](
            buses[imu.bus],
            imu.address,
            settings[imu.name],
            clock=clock,
            bus_name=getattr(buses[imu.bus], "name", f"/dev/i2c-{imu.bus}"),
        )
        for imu in cfg.imus
    }
    turntable = Turntable(port, tt.servo_id, tt.model, clock=clock)
    tilt = None
    if cfg.tilt is not None:  # on the turntable's port: one bus, one PortHandler
        tilt = Turntable(port, cfg.tilt.servo_id, cfg.tilt.model, clock=clock)
    return BenchDevices(
        cfg=cfg,
        clock=clock,
        imus=imus,
        turntable=turntable,
        world=world,
        buses=buses,
        tilt=tilt,
        locks=locks,
    )


def lock_devices(port: str, i2c_buses: list[int], purpose: str) -> list[Lock]:
    """Exclusive locks on a serial port and I2C buses (LockedError names the holder)."""
    locks: list[Lock] = []
    try:
        locks.append(acquire(port, "serial port", f"{purpose} on {port}"))
        for n in i2c_buses:
            locks.append(acquire(f"/dev/i2c-{n}", "I2C bus", f"{purpose} on /dev/i2c-{n}"))
    except BaseException:
        release_all(locks)
        raise
    return locks


def release_all(locks: list[Lock]) -> None:
    for lk in locks:
        lk.release()
