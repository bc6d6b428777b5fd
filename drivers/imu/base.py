"""What every FIFO-based IMU driver shares: identity check, lifecycle, properties.

A chip module subclasses :class:`FifoImu`, declares its constants and register map,
and implements ``_configure`` (reset, settings, start the FIFO), ``_drain`` (one
FIFO read into an :class:`~drivers.imu.block.ImuBlock`) and ``_sleep_chip``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import fields
from typing import Any, ClassVar

from common.clock import WallClock
from drivers.imu.block import DEG, STANDARD_GRAVITY, ImuBlock
from drivers.imu.errors import ImuBusError, ImuIdentityError, ImuNotFoundError, ImuStateError
from drivers.imu.identity import WHO_AM_I_REGISTER, describe_who_am_i
from drivers.imu.transport import (
    ABSENT_ERRNOS,
    BACKOFF_S,
    RegisterBus,
    SMBusLike,
    i2cdetect_hint,
)


class FifoImu(ABC):
    """An IMU chip drained through its FIFO. No I/O until :meth:`connect`.

    ``bus`` is an open ``smbus2.SMBus`` (or anything with its methods: the fake bus
    in ``drivers.mock.fake_i2c``); it is not closed by :meth:`close`, since two
    chips may share it. ``clock`` provides ``sleep(s)`` for the datasheet's reset
    and start-up waits (and ``now_ns()`` to stamp blocks); WallClock by default, a
    VirtualClock in simulation. ``bus_name`` names the bus in messages (default
    ``bus.name`` if it has one).
    """

    CHIP: ClassVar[str]
    WHO_AM_I: ClassVar[int]
    ADDRESSES: ClassVar[tuple[int, ...]] = (0x68, 0x69)
    FIFO_BYTES: ClassVar[int]
    BYTES_PER_SAMPLE: ClassVar[int]
    SETTINGS: ClassVar[type]
    #: the chip's register module: its ACCEL_RANGES / GYRO_RANGES option tables
    REGS: ClassVar[Any]
    HAS_CHIP_TIMESTAMP: ClassVar[bool] = False

    def __init__(
        self,
        bus: SMBusLike,
        address: int = 0x68,
        settings: Any = None,
        *,
        clock: Any = None,
        bus_name: str | None = None,
        retries: int = len(BACKOFF_S),
        max_burst_bytes: int | None = None,
    ) -> None:
        if settings is None:
            settings = self.SETTINGS()
        if not isinstance(settings, self.SETTINGS):
            raise TypeError(
                f"{self.CHIP} settings must be a {self.SETTINGS.__name__}, "
                f"not {type(settings).__name__}"
            )
        if address not in self.ADDRESSES:
            allowed = ", ".join(f"0x{a:02X}" for a in self.ADDRESSES)
            raise ValueError(
                f"address=0x{address:02X} is not an address of the {self.CHIP}; "
                f"allowed: {allowed} (AD0 pin low / high)"
            )
        self.settings = settings
        self.clock = clock if clock is not None else WallClock()
        self._io = RegisterBus(
            bus, address, self.CHIP, bus_name=bus_name, retries=retries, sleep=self.clock.sleep
        )
        burst = self.FIFO_BYTES if max_burst_bytes is None else int(max_burst_bytes)
        if burst < self.BYTES_PER_SAMPLE:
            raise ValueError(
                f"max_burst_bytes={max_burst_bytes} is smaller than one "
                f"{self.BYTES_PER_SAMPLE}-byte sample"
            )
        #: largest single FIFO read, a whole number of samples
        self.max_burst_bytes = burst - burst % self.BYTES_PER_SAMPLE
        self._connected = False
        #: FIFO overflows seen since connect()
        self.overflows = 0

    # -- facts ------------------------------------------------------------------------
    @property
    def address(self) -> int:
        return self._io.address

    @property
    def bus_retries(self) -> int:
        """Transient bus errors that were retried (and then succeeded or not)."""
        return self._io.bus_retries

    @property
    def bytes_per_sample(self) -> int:
        """FIFO bytes per sample (one ICM-42688-P packet, one MPU-6050 record)."""
        return self.BYTES_PER_SAMPLE

    @property
    def fifo_capacity_samples(self) -> int:
        """Whole samples the FIFO holds before it overflows."""
        return self.FIFO_BYTES // self.BYTES_PER_SAMPLE

    @property
    def nominal_odr_hz(self) -> float:
        """The configured output data rate (the chip's oscillator is off by some %)."""
        return float(self.settings.odr_hz)

    @property
    def accel_lsb(self) -> float:
        """m/s^2 per count at the configured range (the chip's option table)."""
        sensitivity = self.REGS.ACCEL_RANGES.by_value(self.settings.accel_range_g).sensitivity
        return STANDARD_GRAVITY / sensitivity

    @property
    def gyro_lsb(self) -> float:
        """rad/s per count at the configured range (the chip's option table)."""
        return DEG / self.REGS.GYRO_RANGES.by_value(self.settings.gyro_range_dps).sensitivity

    @property
    def connected(self) -> bool:
        return self._connected

    # -- lifecycle ---------------------------------------------------------------------
    def connect(self) -> FifoImu:
        """Check the chip's identity, reset and configure it, start its FIFO."""
        self._check_identity()
        self._configure()
        self._connected = True
        self.overflows = 0
        return self

    def read_block(self) -> ImuBlock:
        """Every whole sample waiting in the FIFO now (possibly none)."""
        if not self._connected:
            raise ImuStateError(f"{self.CHIP}: call connect() before read_block()")
        return self._drain()

    def close(self) -> None:
        """Put the chip to sleep (the bus stays open). Safe to call twice."""
        if self._connected:
            self._connected = False
            self._sleep_chip()

    stop = close

    def __enter__(self) -> FifoImu:
        if not self._connected:
            self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(0x{self.address:02X} on {self._io.label}, {self.settings})"

    # -- helpers for subclasses -----------------------------------------------------------
    def _check_identity(self) -> None:
        try:
            who = self._read_who_am_i()
        except ImuBusError as exc:
            if exc.errno in ABSENT_ERRNOS:
                raise self._not_found(exc.errno) from exc
            raise
        if who != self.WHO_AM_I:
            raise ImuIdentityError(
                f"expected {self.CHIP} (WHO_AM_I 0x{self.WHO_AM_I:02X}) at "
                f"0x{self.address:02X} on {self._io.label}, found 0x{who:02X} "
                f"({describe_who_am_i(who)})"
            )

    def _read_who_am_i(self) -> int:
        return self._io.read(WHO_AM_I_REGISTER)[0]

    def _not_found(self, err: int | None) -> ImuNotFoundError:
        label = self._io.label
        other = [f"0x{a:02X}" for a in self.ADDRESSES if a != self.address]
        alt = f" (the other address is {other[0]})" if other else ""
        return ImuNotFoundError(
            f"no device answered at 0x{self.address:02X} on {label} (expected {self.CHIP}, "
            f"errno {err}): check the wiring (SDA, SCL, 3V3, GND), that the board is "
            f"powered, the address set by the AD0 pin{alt}, and run `{i2cdetect_hint(label)}`"
        )

    def _now_ns(self) -> int | None:
        now = getattr(self.clock, "now_ns", None)
        return int(now()) if callable(now) else None

    def _sleep(self, seconds: float) -> None:
        self.clock.sleep(seconds)

    @abstractmethod
    def _configure(self) -> None: ...

    @abstractmethod
    def _drain(self) -> ImuBlock: ...

    @abstractmethod
    def _sleep_chip(self) -> None: ...


def settings_from(cls: type, settings: Any) -> Any:
    """``settings`` as an instance of the settings dataclass ``cls``.

    Accepts an instance, None (defaults) or a mapping of field names (a config
    file's table); unknown keys are refused with the list of known ones.
    """
    if settings is None:
        return cls()
    if isinstance(settings, cls):
        return settings
    if isinstance(settings, dict):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(settings) - known)
        if unknown:
            raise ValueError(
                f"unknown setting(s) {', '.join(unknown)} for {cls.__name__}; "
                f"known: {', '.join(sorted(known))}"
            )
        return cls(**settings)
    raise TypeError(f"settings must be a {cls.__name__} or a dict, not {type(settings).__name__}")
