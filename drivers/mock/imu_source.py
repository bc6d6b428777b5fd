"""What a simulated IMU chip measures: the interface between the world and a fake chip.

A fake chip (register-level emulation behind the fake I2C bus) owns the chip's
behaviour: its registers, its FIFO, quantisation to the configured full-scale range
and clipping. What the sensing element would output it asks of an
:class:`ImuSource`: the world model (``drivers.mock.world``) for real sessions, or a
:class:`StaticSource` in byte-level tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ImuReading:
    """Analog truth at the chip's sample instants, in the sensor's own axes.

    Everything the sensor gets wrong is already in here (bias, noise, scale,
    misalignment, temperature drift) except quantisation and range clipping, which
    belong to the chip's ADC and its configured full-scale range.
    """

    t_s: np.ndarray  # (n,) seconds on the simulation clock
    accel: np.ndarray  # (n, 3) specific force, m/s^2
    gyro: np.ndarray  # (n, 3) angular rate, rad/s
    temperature: np.ndarray  # (n,) degC


class ImuSource(Protocol):
    """The sensing element of one simulated chip."""

    #: fractional error of the chip's oscillator: its true ODR is nominal*(1+odr_error)
    odr_error: float

    def read(self, t_s: np.ndarray) -> ImuReading:
        """Readings at times ``t_s`` (seconds, non-decreasing across calls)."""
        ...


class StaticSource:
    """A sensor that always reads the same values: for byte-level driver tests."""

    def __init__(
        self,
        accel: tuple[float, float, float] = (0.0, 0.0, 9.80665),
        gyro: tuple[float, float, float] = (0.0, 0.0, 0.0),
        temperature: float = 25.0,
        odr_error: float = 0.0,
    ) -> None:
        self.accel = np.asarray(accel, dtype=float)
        self.gyro = np.asarray(gyro, dtype=float)
        self.temperature = float(temperature)
        self.odr_error = float(odr_error)

    def read(self, t_s: np.ndarray) -> ImuReading:
        t = np.asarray(t_s, dtype=float)
        n = t.size
        return ImuReading(
            t_s=t,
            accel=np.tile(self.accel, (n, 1)),
            gyro=np.tile(self.gyro, (n, 1)),
            temperature=np.full(n, self.temperature),
        )
