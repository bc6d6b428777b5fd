"""What the turntable driver reports: plain dataclasses in SI units."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ServoInfo:
    """Who answered at connect()."""

    port: str
    baud: int
    servo_id: int
    model: str
    model_number: int
    firmware: int


@dataclass(frozen=True)
class TurntableState:
    """One read of the servo, from one bus transaction.

    Times are host ``clock.now_ns()`` taken just before the instruction went out and
    just after the status packet was in; ``t_ns`` is their midpoint, the stamp to
    use. The servo samples its encoder between the two (on a real servo, after the
    instruction is received), so the stamp is uncertain by about half the window.
    """

    t_ns: int
    t_before_ns: int
    t_after_ns: int
    #: Present Position as the servo reports it (signed 32-bit counts, 4096 a turn)
    position_counts: int
    #: unwrapped plate angle (rad): continuous across reboots and 32-bit wrap
    angle_rad: float
    velocity_rad_s: float
    #: XM series: Present Current (A); None on models that report load
    current_a: float | None
    #: XL series: Present Load (% of max torque); None on models that report current
    load_percent: float | None
    pwm_percent: float
    input_voltage_v: float
    temperature_c: float
    moving: bool
    moving_status: int
    hardware_error_bits: int
    hardware_errors: tuple[str, ...]
    #: the profile generator's target at this instant (rad, rad/s)
    trajectory_angle_rad: float
    trajectory_velocity_rad_s: float
    #: the servo's own millisecond counter (wraps at 32768)
    realtime_tick_ms: int

    @property
    def t_s(self) -> float:
        return self.t_ns * 1e-9

    @property
    def window_ns(self) -> int:
        return self.t_after_ns - self.t_before_ns

    @property
    def angle_deg(self) -> float:
        return math.degrees(self.angle_rad)

    @property
    def rpm(self) -> float:
        return self.velocity_rad_s * 60.0 / (2.0 * math.pi)

    @property
    def in_position(self) -> bool:
        """Position modes: the goal is reached and the profile is done."""
        return bool(self.moving_status & 0x01)


@dataclass
class StopReport:
    """What stop() did and what failed (it never raises on the way)."""

    actions: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    torque_off_confirmed: bool = False
    final_state: TurntableState | None = None

    @property
    def ok(self) -> bool:
        return not self.failures and self.torque_off_confirmed

    def summary(self) -> str:
        if self.ok:
            return "plate stopped, torque off"
        return "; ".join(self.failures) or "torque off not confirmed"
