"""Bench configuration: one TOML file describes a bench, validated strictly.

Every mistake is refused before anything moves, with the file, the key path and
what is allowed: unknown keys, wrong types, out-of-range values. Nothing is
clamped. ``DEFAULT_BENCH_TOML`` is the built-in simulated bench; ``bench config
default`` prints it as a template to copy.

Frames (see docs/estimator-model.md): ``B`` is the base, ``z_B`` the turntable
axis; ``T`` the plate. A sensor's ``mount`` gives its axes in ``B`` (stator) or
``T`` (rotor): ``v_frame = M @ v_sensor``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.specs import CHIP_SPECS
from common.textfile import TextFileError, read_small_text
from common.trajectory import CartTrajectory, TrajectoryError

DEFAULT_BENCH_TOML = """\
# modbench: the built-in simulated bench (print it with `bench config default`).
[site]
name = "default lab"
latitude_deg = 52.2          # site latitude, degrees north
height_m = 50.0              # height above the WGS-84 ellipsoid, m
# gravity_mps2 = 9.8128      # measured local gravity, overrides the normal-gravity model

[base]
axis = "up"                  # turntable axis in the local level: up, down, north, south, east, west
heading_deg = 0.0            # vertical axis: azimuth of the encoder zero (x_B) from north
# encoder_zero_deg = 0.0     # horizontal axis: the encoder zero's angle from up about the axis
# encoder_zero_sigma_deg = 180.0  # its 1-sigma; 180 (the default): unknown, gravity finds it
tilt_deg = [0.0, 0.0]        # static tilt of the base about x_B and y_B, degrees
motion = "still"             # still | vibrating | tilting | cart (simulation: a moving base)
vibration_rms_mps2 = 0.0     # with motion = "vibrating"
tilt_amplitude_deg = 0.0     # with motion = "tilting"
tilt_period_s = 300.0

[turntable]
port = "sim"                 # "sim" or a serial device such as /dev/ttyUSB0
baud = 1000000
servo_id = 1
model = "XM430-W350"
max_rate_rpm = 20.0          # profiles may not ask for more
max_accel_rpm_s = 30.0       # rpm per second
cable_wrap_turns = 3.0       # allowed net turns either way from the start; ignored with slip_ring
slip_ring = false
watchdog_ms = 500            # servo stops itself when the host is silent this long

[[imu]]
name = "stator"
role = "stator"
chip = "ICM-42688-P"
bus = 1
address = 0x68
odr_hz = 1000
accel_range_g = 4
gyro_range_dps = 500
mount = "identity"
lever_arm_m = [0.0, 0.0, 0.0]
# serial = "SN-0001"         # the sensor's serial or label: recorded, keys the calibration history

[[imu]]
name = "rotor"
role = "rotor"
chip = "ICM-42688-P"
bus = 1
address = 0x69
odr_hz = 1000
accel_range_g = 4
gyro_range_dps = 500
mount = "diagonal-111"       # the sensor's (1,1,1) diagonal along the turntable axis
lever_arm_m = [0.02, 0.0, 0.0]

[session]
profile = "carousel"
duration_s = 600.0
output_dir = "sessions"
# history = "calibrations.sqlite"  # the calibration history (default ~/.local/share/modbench/)
# stale_days = 180               # `bench history` flags an older last calibration as stale

[simulation]
bias_drift = "gauss-markov"  # gauss-markov | flicker | both: the bias drift's shape
seed = 1
error_model = "realistic"    # realistic | noise-only | ideal
plate = "driven"             # driven (the servo) | spring | pushed (torque off: passive)
"""

#: the [tilt] table of the built-in two-axis bench (`bench config default --two-axis`)
TILT_TOML = """\
[tilt]
servo_id = 2                 # the tilt servo, on the same bus (same U2D2) as the turntable
model = "XM430-W350"
max_rate_rpm = 5.0           # tilt moves may not ask for more
max_accel_rpm_s = 20.0
range_deg = [-185.0, 185.0]  # allowed tilt readings (servo angle, degrees); or continuous = true
continuous = false           # a slip ring on the tilt axis: no range, only cable_wrap_turns
cable_wrap_turns = 1.0       # with continuous = true: net turns either way from the start
level_deg = 0.0              # the tilt reading at which the spin axis is [base] axis
"""


def default_bench_toml(two_axis: bool = False) -> str:
    """The built-in simulated bench's file; ``two_axis`` adds the tilt servo."""
    if not two_axis:
        return DEFAULT_BENCH_TOML
    text = DEFAULT_BENCH_TOML.replace(
        "# modbench: the built-in simulated bench (print it with `bench config default`).",
        "# modbench: the built-in simulated two-axis bench (`bench config default --two-axis`).",
    ).replace('profile = "carousel"', 'profile = "two-axis"')
    head, sep, rest = text.partition("[[imu]]")
    return head + TILT_TOML + "\n" + sep + rest


ROLES = ("stator", "rotor")
AXES = ("up", "down", "north", "south", "east", "west")
HORIZONTAL_AXES = ("north", "south", "east", "west")
BASE_MOTIONS = ("still", "vibrating", "tilting", "cart")
ERROR_MODELS = ("realistic", "noise-only", "ideal")
#: what turns a simulated plate: the servo, or (torque off) a torsion spring or a hand
#: now and then (drivers.mock.passive_plate)
SIM_PLATES = ("driven", "spring", "pushed")
BIAS_DRIFTS = ("gauss-markov", "flicker", "both")
# what the turntable driver has control tables and baud codes for (the driver's own
# tables must agree: tests/test_config.py checks them against drivers.turntable)
TURNTABLE_MODELS = ("XM430-W350", "XM430-W210", "XL430-W250")
BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)
MOUNT_NAMES = ("identity", "diagonal-111", "upside-down")
ACCEL_RANGES_G = (2, 4, 8, 16)
GYRO_RANGES_DPS = (15.625, 31.25, 62.5, 125, 250, 500, 1000, 2000)
#: the servo's Bus Watchdog (address 98): 1 to 127 units of 20 ms; 0 would disarm it
WATCHDOG_MS = (20, 2540)
ODRS_HZ = (12.5, 25, 50, 100, 200, 500, 1000, 2000, 4000, 8000)

#: simulation error-model overrides accepted per IMU: units and allowed range
ERROR_OVERRIDES: dict[str, tuple[str, float, float]] = {
    "accel_noise_density_ug": ("ug/sqrt(Hz)", 0.0, 10_000.0),
    "gyro_noise_density_mdps": ("mdps/sqrt(Hz)", 0.0, 1_000.0),
    "accel_turn_on_mg": ("mg", 0.0, 1_000.0),
    "accel_turn_on_z_mg": ("mg (Z; default: accel_turn_on_mg's or the datasheet's Z)", 0.0, 1e3),
    "gyro_turn_on_dps": ("dps", 0.0, 100.0),
    "accel_bias_instability_ug": ("ug", 0.0, 100_000.0),
    "gyro_bias_instability_dph": ("deg/h", 0.0, 10_000.0),
    "accel_random_walk_ug_rts": ("ug/sqrt(s)", 0.0, 10_000.0),
    "gyro_random_walk_dph_rts": ("(deg/h)/sqrt(s)", 0.0, 1_000.0),
    "bias_correlation_s": ("s", 1.0, 1e6),
    "accel_flicker_ug": ("ug (IEEE B: Allan floor / 0.664)", 0.0, 100_000.0),
    "gyro_flicker_dph": ("deg/h (IEEE B: Allan floor / 0.664)", 0.0, 10_000.0),
    "accel_tempco_mg_per_c": ("mg/degC", 0.0, 10.0),
    "accel_tempco_z_mg_per_c": ("mg/degC (Z; default as accel_turn_on_z_mg)", 0.0, 10.0),
    "gyro_tempco_dps_per_c": ("dps/degC", 0.0, 10.0),
    "scale_error_pct": ("%", 0.0, 20.0),
    "cross_axis_pct": ("%", 0.0, 20.0),
    "odr_error_pct": ("%", 0.0, 5.0),
    "misalignment_deg": ("deg (1-sigma per axis)", 0.0, 10.0),
    "warmup_delta_c": ("degC", 0.0, 50.0),
    "warmup_tau_s": ("s", 1.0, 1e5),
    "powered_before_s": ("s", 0.0, 1e7),
    "ambient_c": ("degC", -40.0, 85.0),
}


class ConfigError(ValueError):
    """A configuration or profile mistake, with the file and key it concerns."""


@dataclass(frozen=True)
class SiteConfig:
    name: str
    latitude_deg: float
    height_m: float
    gravity_mps2: float | None


@dataclass(frozen=True)
class BaseConfig:
    axis: str
    heading_deg: float
    tilt_deg: tuple[float, float]
    motion: str
    vibration_rms_mps2: float
    tilt_amplitude_deg: float
    tilt_period_s: float
    #: a horizontal axis (one-axis bench): the encoder zero's angle from up (x_B), about
    #: z_B, and its 1-sigma (180: unknown); the estimator finds it from gravity
    encoder_zero_deg: float = 0.0
    encoder_zero_sigma_deg: float = 180.0
    #: with motion = "cart": the cart's path (``common.trajectory``): the built-in one,
    #: or the rows of ``trajectory_file`` / ``trajectory_rows``
    trajectory: CartTrajectory | None = None

    @property
    def encoder_zero_known(self) -> bool:
        """Whether the bench file trusts ``encoder_zero_deg`` at all: a sigma below 180 deg.
        At 180 (the default) the value is only the estimator's starting point and gravity
        finds the zero."""
        return self.encoder_zero_sigma_deg < 180.0


class _ServoLimits:
    """A servo axis's rate and acceleration limits in rad/s and rad/s^2."""

    max_rate_rpm: float
    max_accel_rpm_s: float

    @property
    def max_rate(self) -> float:
        """rad/s"""
        return self.max_rate_rpm * 2 * math.pi / 60

    @property
    def max_accel(self) -> float:
        """rad/s^2"""
        return self.max_accel_rpm_s * 2 * math.pi / 60


@dataclass(frozen=True)
class TurntableConfig(_ServoLimits):
    port: str
    baud: int
    servo_id: int
    model: str
    max_rate_rpm: float
    max_accel_rpm_s: float
    cable_wrap_turns: float
    slip_ring: bool
    watchdog_ms: int

    @property
    def simulated(self) -> bool:
        return self.port == "sim"

    def allows(self, reading_rad: float, start_rad: float = 0.0) -> bool:
        """Whether a plate angle is within ``cable_wrap_turns`` of ``start_rad`` (any
        angle with a slip ring)."""
        if self.slip_ring:
            return True
        return abs(reading_rad - start_rad) <= self.cable_wrap_turns * 2 * math.pi + 1e-9


@dataclass(frozen=True)
class TiltConfig(_ServoLimits):
    """The optional second axis: a servo on the turntable's bus that tilts the spin axis.

    The tilt turns the spin axis about ``y_B``; ``tilt_angle(reading)`` is the angle
    ``phi`` of the frames (0 where the spin axis is ``[base] axis``). Port, baud and
    watchdog are the turntable's (one bus).
    """

    servo_id: int
    model: str
    max_rate_rpm: float
    max_accel_rpm_s: float
    range_deg: tuple[float, float]
    continuous: bool
    cable_wrap_turns: float
    level_deg: float

    @property
    def level(self) -> float:
        """The servo angle (rad) at which the spin axis is ``[base] axis``."""
        return math.radians(self.level_deg)

    def allows(self, reading_rad: float, start_rad: float = 0.0) -> bool:
        """Whether a tilt servo angle is inside the range (or the cable wrap)."""
        if self.continuous:
            return abs(reading_rad - start_rad) <= self.cable_wrap_turns * 2 * math.pi + 1e-9
        lo, hi = (math.radians(x) for x in self.range_deg)
        return lo - 1e-9 <= reading_rad <= hi + 1e-9


@dataclass(frozen=True)
class ImuConfig:
    name: str
    role: str
    chip: str
    bus: int
    address: int
    odr_hz: float
    accel_range_g: float
    gyro_range_dps: float
    mount: tuple[tuple[float, float, float], ...]  # 3x3 rows, sensor axes in B or T
    lever_arm_m: tuple[float, float, float]
    #: the sensor's identity (a serial number or a label): recorded, keys the history
    serial: str | None = None

    @property
    def mount_matrix(self) -> np.ndarray:
        return np.array(self.mount, dtype=float)


@dataclass(frozen=True)
class SessionConfig:
    profile: str
    duration_s: float
    output_dir: str
    #: the calibration history (SQLite); "" = the default (see bench/history.py)
    history: str = ""
    #: a sensor's last calibration older than this is stale (`bench history`)
    stale_days: float = 180.0


@dataclass(frozen=True)
class SimulationConfig:
    seed: int
    error_model: str
    overrides: Mapping[str, Mapping[str, float]] = field(default_factory=dict)  # by IMU name
    plate: str = "driven"  # one of SIM_PLATES
    #: the bias drift's shape (``BIAS_DRIFTS``): "gauss-markov" (the bias-instability
    #: figure as one Gauss-Markov wander), "flicker" (as 1/f flicker noise of
    #: coefficient B, the chip's flicker figure), "both"
    bias_drift: str = "gauss-markov"
    #: multiplies every drift figure (Gauss-Markov, flicker, random walk)
    drift_scale: float = 1.0
    #: a horizontal axis: the simulated bench's true encoder zero (deg from up); None:
    #: as ``[base] encoder_zero_deg`` says
    encoder_zero_deg: float | None = None

    @property
    def undriven(self) -> bool:
        """The plate is turned by a hand or a spring, not by its servo (``plate`` is not
        "driven"): the session leaves torque off, sends no command and only reads it."""
        return self.plate != "driven"


@dataclass(frozen=True)
class BenchConfig:
    source: str  # the file it came from, or "<built-in default bench>"
    site: SiteConfig
    base: BaseConfig
    turntable: TurntableConfig
    imus: tuple[ImuConfig, ...]
    session: SessionConfig
    simulation: SimulationConfig
    tilt: TiltConfig | None = None  # a two-axis bench
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False)  # the parsed TOML

    def imu(self, role_or_name: str) -> ImuConfig:
        for imu in self.imus:
            if role_or_name in (imu.role, imu.name):
                return imu
        raise KeyError(role_or_name)

    @property
    def rotor(self) -> ImuConfig | None:
        return next((i for i in self.imus if i.role == "rotor"), None)

    @property
    def stator(self) -> ImuConfig | None:
        return next((i for i in self.imus if i.role == "stator"), None)


# -- mounts ---------------------------------------------------------------------------
def named_mount(name: str) -> np.ndarray:
    """Mount matrices by name. Columns: sensor x, y, z axes in the frame."""
    if name == "identity":
        return np.eye(3)
    if name == "upside-down":  # turned over about x
        return np.diag([1.0, -1.0, -1.0])
    if name == "diagonal-111":
        # Rows of M are the frame axes in sensor coordinates; the third row (the
        # turntable axis) is the sensor's (1,1,1) diagonal: M.T @ z = (1,1,1)/sqrt(3).
        return np.array(
            [
                [1 / math.sqrt(2), -1 / math.sqrt(2), 0.0],
                [1 / math.sqrt(6), 1 / math.sqrt(6), -2 / math.sqrt(6)],
                [1 / math.sqrt(3), 1 / math.sqrt(3), 1 / math.sqrt(3)],
            ]
        )
    raise KeyError(name)


# -- the validator --------------------------------------------------------------------
class _Checker:
    """Reads one TOML table strictly; every error names file and key path."""

    def __init__(self, source: str, table: Mapping[str, Any], path: str) -> None:
        self.source = source
        self.table = table
        self.path = path
        self.used: set[str] = set()

    def fail(self, key: str, message: str) -> ConfigError:
        where = f"{self.path}.{key}" if self.path else key
        if not where.isprintable():  # (a quoted key with a newline: the error stays one line)
            where = where.encode("unicode_escape").decode("ascii")
        return ConfigError(f"{self.source}: {where}: {message}")

    def _get(self, key: str, default: Any) -> Any:
        self.used.add(key)
        if key in self.table:
            return self.table[key]
        if default is _REQUIRED:
            raise self.fail(key, "missing (required)")
        return default

    def number(
        self,
        key: str,
        default: Any = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        allowed: tuple[float, ...] | None = None,
        integer: bool = False,
        optional: bool = False,
    ) -> Any:
        v = self._get(key, default)
        if v is None and optional:
            return None
        kind = "an integer" if integer else "a number"
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or (integer and not isinstance(v, int))
        ):
            raise self.fail(key, f"expected {kind}, found {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.fail(key, f"expected a finite number, found {v!r}")
        if allowed is not None and v not in allowed:
            raise self.fail(key, f"{v!r} is not allowed; allowed: {', '.join(map(str, allowed))}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.fail(key, f"{v!r} is out of range; allowed: {lo} to {hi}")
        return v

    def string(
        self, key: str, default: Any = None, *, allowed: tuple[str, ...] | None = None
    ) -> str:
        v = self._get(key, default)
        if not isinstance(v, str):
            raise self.fail(key, f"expected a string, found {v!r}")
        if allowed is not None and v not in allowed:
            raise self.fail(key, f"{v!r} is not allowed; allowed: {', '.join(allowed)}")
        return v

    def boolean(self, key: str, default: Any = None) -> bool:
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"expected true or false, found {v!r}")
        return v

    def vector(self, key: str, default: Any, n: int, *, limit: float) -> tuple[float, ...]:
        v = self._get(key, default)
        if (
            not isinstance(v, list)
            or len(v) != n
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)
        ):
            raise self.fail(key, f"expected a list of {n} numbers, found {v!r}")
        if not all(_finite(x) for x in v):
            raise self.fail(key, f"{v!r}: expected finite numbers")
        if any(abs(x) > limit for x in v):
            raise self.fail(key, f"{v!r} is out of range; each value within +/-{limit}")
        return tuple(float(x) for x in v)

    def done(self) -> None:
        extra = sorted(set(self.table) - self.used)
        if extra:
            allowed = ", ".join(sorted(self.used))
            raise self.fail(extra[0], f"unknown key; allowed here: {allowed}")


_REQUIRED = object()


def _finite(x: float) -> bool:
    """A finite number that fits a float (an integer of 400 digits does not)."""
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def _table(source: str, doc: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    v = doc.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{source}: {key}: expected a table [{key}], found {v!r}")
    return v


def _mount(c: _Checker, default: str) -> tuple[tuple[float, float, float], ...]:
    v = c._get("mount", default)
    if isinstance(v, str):
        try:
            m = named_mount(v)
        except KeyError:
            raise c.fail(
                "mount",
                f"{v!r} is not a known mount; allowed: {', '.join(MOUNT_NAMES)} "
                "or a 3x3 rotation matrix (rows)",
            ) from None
    else:
        ok = (
            isinstance(v, list)
            and len(v) == 3
            and all(
                isinstance(r, list)
                and len(r) == 3
                and all(isinstance(x, int | float) and not isinstance(x, bool) for x in r)
                for r in v
            )
        )
        if not ok:
            raise c.fail("mount", f"expected a mount name or a 3x3 list of numbers, found {v!r}")
        if not all(_finite(x) for r in v for x in r):
            raise c.fail("mount", f"{v!r}: expected finite numbers (a 3x3 rotation matrix)")
        m = np.array(v, dtype=float)
        if np.abs(m @ m.T - np.eye(3)).max() > 1e-6 or np.linalg.det(m) < 0:
            raise c.fail("mount", "must be a proper rotation matrix (orthonormal, det +1)")
    return tuple(tuple(float(x) for x in row) for row in m)


#: what a serial or label may hold: it names files and keys the calibration history
SERIAL_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._:/+-]{0,63}")


def _serial(c: _Checker) -> str | None:
    if "serial" not in c.table:
        c.used.add("serial")
        return None
    v = c.string("serial")
    if not SERIAL_RE.fullmatch(v):
        raise c.fail(
            "serial",
            f"{v!r} is not allowed; allowed: 1 to 64 letters, digits and . _ : / + - "
            "(starting with a letter or digit)",
        )
    return v


def _cart(c: _Checker, base: BaseConfig, source: str, raw_doc: dict[str, Any]) -> BaseConfig:
    """A cart's trajectory: built in, from ``trajectory_file`` (CSV, relative to the
    bench file) or ``trajectory_rows``; the file's rows go into the recorded config
    (``raw_doc``), so a recording carries the path it rode."""
    file = c.string("trajectory_file", "")
    rows = c.table.get("trajectory_rows")
    c.used.add("trajectory_rows")
    if base.motion != "cart":
        if file or rows is not None:
            key = "trajectory_file" if file else "trajectory_rows"
            raise c.fail(key, 'is for motion = "cart" only')
        return base
    if file and rows is not None:
        raise c.fail("trajectory_rows", "give trajectory_file or trajectory_rows, not both")
    try:
        if file:
            path = Path(file)
            if not path.is_absolute() and not source.startswith("<"):
                path = Path(source).parent / path
            traj = CartTrajectory.from_file(path, base.heading_deg)
        elif rows is not None:
            traj = CartTrajectory.from_rows(
                rows, f"{source}: base.trajectory_rows", base.heading_deg
            )
        else:
            traj = CartTrajectory.builtin(base.heading_deg)
    except TrajectoryError as e:
        raise ConfigError(f"{source}: base.trajectory: {e}") from None
    except (TypeError, ValueError):
        raise c.fail(
            "trajectory_rows", "expected a list of [t_s, accel_mps2, yaw_rate_dps]"
        ) from None
    if file:
        b = dict(raw_doc.get("base", {}))
        b.pop("trajectory_file", None)
        b["trajectory_rows"] = np.column_stack(
            [traj.t, traj.accel, np.degrees(traj.yaw_rate)]
        ).tolist()
        raw_doc["base"] = b
    return replace(base, trajectory=traj)


def _encoder_zero_allowed(c: _Checker, key: str, base: BaseConfig, two_axis: bool) -> None:
    """The encoder zero's direction is a key of one-axis benches with a horizontal axis."""
    if two_axis:
        raise c.fail(
            key,
            "is for one-axis benches (not built yet on a two-axis bench: there the spin "
            "encoder's zero is the rotor's mount misalignment about the spin axis, and the "
            "tilt encoder's zero is [tilt] level_deg, both estimated as they are)",
        )
    if base.axis not in HORIZONTAL_AXES:
        raise c.fail(
            key,
            f"is for a horizontal axis ([base] axis = {', '.join(HORIZONTAL_AXES)}); on a "
            f"vertical axis ({base.axis!r}) the encoder zero's direction is heading_deg, "
            "which gravity does not show",
        )


def _encoder_zero(c: _Checker, base: BaseConfig, two_axis: bool) -> BaseConfig:
    """``[base] encoder_zero_deg`` and ``encoder_zero_sigma_deg`` (horizontal axis)."""
    given = [k for k in ("encoder_zero_deg", "encoder_zero_sigma_deg") if k in c.table]
    zero = c.number("encoder_zero_deg", 0.0, lo=-360, hi=360)
    sigma = c.number("encoder_zero_sigma_deg", 180.0, lo=0.01, hi=180)
    if given:
        _encoder_zero_allowed(c, given[0], base, two_axis)
    return replace(base, encoder_zero_deg=float(zero), encoder_zero_sigma_deg=float(sigma))


def parse_config(doc: Mapping[str, Any], source: str) -> BenchConfig:
    """Validate a parsed TOML document; raise ConfigError naming source and key."""
    top = _Checker(source, doc, "")
    for k in ("site", "base", "turntable", "tilt", "imu", "session", "simulation"):
        top.used.add(k)
    top.done()

    c = _Checker(source, _table(source, doc, "site"), "site")
    site = SiteConfig(
        name=c.string("name", "unnamed site"),
        latitude_deg=c.number("latitude_deg", _REQUIRED, lo=-90, hi=90),
        height_m=c.number("height_m", 0.0, lo=-500, hi=9000),
        gravity_mps2=c.number("gravity_mps2", None, lo=9.76, hi=9.84, optional=True),
    )
    c.done()

    c = _Checker(source, _table(source, doc, "base"), "base")
    base = BaseConfig(
        axis=c.string("axis", "up", allowed=AXES),
        heading_deg=c.number("heading_deg", 0.0, lo=-360, hi=360),
        tilt_deg=c.vector("tilt_deg", [0.0, 0.0], 2, limit=10.0),  # type: ignore[arg-type]
        motion=c.string("motion", "still", allowed=BASE_MOTIONS),
        vibration_rms_mps2=c.number("vibration_rms_mps2", 0.0, lo=0, hi=5),
        tilt_amplitude_deg=c.number("tilt_amplitude_deg", 0.0, lo=0, hi=5),
        tilt_period_s=c.number("tilt_period_s", 300.0, lo=1, hi=1e5),
    )
    raw_doc = dict(doc)
    base = _cart(c, base, source, raw_doc)
    base = _encoder_zero(c, base, "tilt" in doc)
    c.done()

    c = _Checker(source, _table(source, doc, "turntable"), "turntable")
    turntable = TurntableConfig(
        port=c.string("port", "sim"),
        baud=c.number("baud", 57600, allowed=BAUDS, integer=True),
        servo_id=c.number("servo_id", 1, lo=0, hi=252, integer=True),
        model=c.string("model", "XM430-W350", allowed=TURNTABLE_MODELS),
        max_rate_rpm=c.number("max_rate_rpm", 20.0, lo=0.1, hi=60),
        max_accel_rpm_s=c.number("max_accel_rpm_s", 30.0, lo=0.1, hi=600),
        cable_wrap_turns=c.number("cable_wrap_turns", 3.0, lo=0.25, hi=1000),
        slip_ring=c.boolean("slip_ring", False),
        watchdog_ms=c.number("watchdog_ms", 500, integer=True),
    )
    if not WATCHDOG_MS[0] <= turntable.watchdog_ms <= WATCHDOG_MS[1]:
        why = (
            "0 would switch the servo's watchdog off (the plate would go on turning if the "
            "host went silent)"
            if turntable.watchdog_ms == 0
            else f"{turntable.watchdog_ms} is out of range"
        )
        raise c.fail(
            "watchdog_ms",
            f"{why}; allowed: {WATCHDOG_MS[0]} to {WATCHDOG_MS[1]} (the servo's Bus Watchdog "
            "counts in 20 ms steps)",
        )
    c.done()

    tilt = None
    if "tilt" in doc:
        c = _Checker(source, _table(source, doc, "tilt"), "tilt")
        tilt = TiltConfig(
            servo_id=c.number("servo_id", 2, lo=0, hi=252, integer=True),
            model=c.string("model", "XM430-W350", allowed=TURNTABLE_MODELS),
            max_rate_rpm=c.number("max_rate_rpm", 5.0, lo=0.1, hi=60),
            max_accel_rpm_s=c.number("max_accel_rpm_s", 20.0, lo=0.1, hi=600),
            range_deg=c.vector("range_deg", [-185.0, 185.0], 2, limit=3600.0),  # type: ignore[arg-type]
            continuous=c.boolean("continuous", False),
            cable_wrap_turns=c.number("cable_wrap_turns", 1.0, lo=0.25, hi=1000),
            level_deg=c.number("level_deg", 0.0, lo=-360, hi=360),
        )
        if tilt.range_deg[0] >= tilt.range_deg[1]:
            raise c.fail("range_deg", f"{list(tilt.range_deg)}: expected [low, high], low < high")
        if not tilt.continuous and not tilt.range_deg[0] <= tilt.level_deg <= tilt.range_deg[1]:
            raise c.fail(
                "level_deg",
                f"{tilt.level_deg:g} is outside range_deg {list(tilt.range_deg)}: the level "
                "position must be reachable",
            )
        if tilt.servo_id == turntable.servo_id:
            raise c.fail(
                "servo_id",
                f"{tilt.servo_id} is the turntable's servo_id too; the two servos share one "
                "bus and need different ids (set them with Dynamixel Wizard)",
            )
        c.done()

    imus_raw = doc.get("imu", None)
    if not isinstance(imus_raw, list) or not imus_raw:
        raise ConfigError(f"{source}: imu: expected one or more [[imu]] tables, found none")
    imus: list[ImuConfig] = []
    for i, t in enumerate(imus_raw):
        if not isinstance(t, dict):
            raise ConfigError(f"{source}: imu[{i}]: expected a table, found {t!r}")
        c = _Checker(source, t, f"imu[{i}]")
        role = c.string("role", _REQUIRED, allowed=ROLES)
        imus.append(
            ImuConfig(
                name=c.string("name", role),
                role=role,
                chip=c.string("chip", _REQUIRED, allowed=tuple(CHIP_SPECS)),
                bus=c.number("bus", _REQUIRED, lo=0, hi=255, integer=True),
                address=c.number("address", _REQUIRED, allowed=(0x68, 0x69), integer=True),
                odr_hz=c.number("odr_hz", 1000, allowed=ODRS_HZ),
                accel_range_g=c.number("accel_range_g", 4, allowed=ACCEL_RANGES_G),
                gyro_range_dps=c.number("gyro_range_dps", 500, allowed=GYRO_RANGES_DPS),
                mount=_mount(c, "identity"),
                lever_arm_m=c.vector("lever_arm_m", [0.0, 0.0, 0.0], 3, limit=0.5),  # type: ignore[arg-type]
                serial=_serial(c),
            )
        )
        c.done()
    names = [i.name for i in imus]
    for i, imu in enumerate(imus):
        if names.count(imu.name) > 1:
            raise ConfigError(
                f"{source}: imu[{i}].name: {imu.name!r} is used twice; names must differ"
            )
        if [x.role for x in imus].count(imu.role) > 1:
            raise ConfigError(
                f"{source}: imu[{i}].role: more than one {imu.role!r}; "
                "allowed: one stator, one rotor"
            )
        clash = [x for x in imus[:i] if (x.bus, x.address) == (imu.bus, imu.address)]
        if clash:
            raise ConfigError(
                f"{source}: imu[{i}].address: 0x{imu.address:02x} on bus {imu.bus} is already "
                f"{clash[0].name!r}; give one chip AD0 high (0x69)"
            )

    c = _Checker(source, _table(source, doc, "session"), "session")
    session = SessionConfig(
        profile=c.string("profile", "carousel"),
        duration_s=c.number("duration_s", 600.0, lo=0.1, hi=7 * 86400),
        output_dir=c.string("output_dir", "sessions"),
        history=c.string("history", ""),
        stale_days=c.number("stale_days", 180.0, lo=1, hi=36500),
    )
    c.done()

    sim_t = _table(source, doc, "simulation")
    c = _Checker(source, sim_t, "simulation")
    seed = c.number("seed", 1, lo=0, hi=2**63 - 1, integer=True)
    error_model = c.string("error_model", "realistic", allowed=ERROR_MODELS)
    plate = c.string("plate", "driven", allowed=SIM_PLATES)
    if plate != "driven" and tilt is not None:
        raise c.fail(
            "plate",
            f"{plate!r} is a one-axis bench's plate; this bench has [tilt]: allowed here: driven",
        )
    bias_drift = c.string("bias_drift", "gauss-markov", allowed=BIAS_DRIFTS)
    drift_scale = c.number("drift_scale", 1.0, lo=0.0, hi=1000.0)
    true_zero = c.number("encoder_zero_deg", None, lo=-360, hi=360, optional=True)
    if true_zero is not None:
        _encoder_zero_allowed(c, "encoder_zero_deg", base, tilt is not None)
    c.used.add("imu")
    c.done()
    overrides_t = sim_t.get("imu", {})
    if not isinstance(overrides_t, dict):
        raise ConfigError(f"{source}: simulation.imu: expected tables [simulation.imu.<name>]")
    overrides: dict[str, dict[str, float]] = {}
    for name, t in overrides_t.items():
        if name not in names:
            raise ConfigError(
                f"{source}: simulation.imu.{name}: no IMU of that name; allowed: {', '.join(names)}"
            )
        if not isinstance(t, dict):
            raise ConfigError(f"{source}: simulation.imu.{name}: expected a table")
        oc = _Checker(source, t, f"simulation.imu.{name}")
        extra = sorted(set(t) - set(ERROR_OVERRIDES))
        if extra:
            raise oc.fail(extra[0], f"unknown key; allowed here: {', '.join(ERROR_OVERRIDES)}")
        overrides[name] = {
            k: oc.number(k, None, lo=ERROR_OVERRIDES[k][1], hi=ERROR_OVERRIDES[k][2]) for k in t
        }
    simulation = SimulationConfig(
        seed=seed,
        error_model=error_model,
        overrides=overrides,
        bias_drift=bias_drift,
        drift_scale=drift_scale,
        plate=plate,
        encoder_zero_deg=None if true_zero is None else float(true_zero),
    )

    return BenchConfig(
        source=source,
        site=site,
        base=base,
        turntable=turntable,
        imus=tuple(imus),
        session=session,
        simulation=simulation,
        tilt=tilt,
        raw=raw_doc,
    )


def load_config(path: str | Path | None = None, *, two_axis: bool = False) -> BenchConfig:
    """Read and validate a bench file; ``None`` gives the built-in simulated bench
    (``two_axis``: the built-in two-axis one)."""
    if path is None:
        name = "<built-in two-axis bench>" if two_axis else "<built-in default bench>"
        return parse_config(tomllib.loads(default_bench_toml(two_axis)), name)
    p = Path(path)
    try:
        text = read_small_text(p, "config file")
    except TextFileError as e:
        raise ConfigError(str(e)) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    except (RecursionError, MemoryError, OverflowError, ValueError) as e:
        raise ConfigError(f"{p}: not a bench file tomllib can read ({_why(e)})") from None
    try:
        return parse_config(doc, str(p))
    except ConfigError:
        raise
    except (RecursionError, MemoryError, OverflowError, ValueError) as e:
        raise ConfigError(f"{p}: a value cannot be used ({_why(e)})") from None


def _why(e: BaseException) -> str:
    if isinstance(e, RecursionError):
        return "nested too deeply"
    if isinstance(e, MemoryError):
        return "too large"
    if isinstance(e, OverflowError):
        return f"a number out of range: {e}"
    return str(e)
