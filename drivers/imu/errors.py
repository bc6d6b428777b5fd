"""Errors of the IMU drivers, each worded so a technician knows what to try."""

from __future__ import annotations


class ImuError(Exception):
    """Base class of every IMU driver error."""


class ImuNotFoundError(ImuError):
    """Nothing answered at the address (the bus returned ENXIO / EREMOTEIO)."""


class ImuIdentityError(ImuError):
    """A device answered, but WHO_AM_I says it is not the chip that was asked for."""


class ImuBusError(ImuError):
    """A bus error that did not go away after the bounded number of retries."""

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        #: the errno of the last OSError the bus raised
        self.errno = errno


class ImuStateError(ImuError):
    """The driver was used out of order (e.g. read_block() before connect())."""
