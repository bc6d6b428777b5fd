"""The site: normal gravity (WGS-84, Somigliana) and Earth rate, in local level (ENU)."""

from __future__ import annotations

import math

import numpy as np

# WGS-84 defining and derived constants (NIMA TR8350.2)
WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1 / 298.257223563  # flattening
WGS84_GE = 9.7803253359  # normal gravity at the equator, m/s^2
WGS84_K = 0.00193185265241  # Somigliana's constant
WGS84_E2 = 0.00669437999013  # first eccentricity squared
WGS84_M = 0.00344978650684  # omega^2 a^2 b / GM
EARTH_RATE = 7.292115e-5  # rad/s


def normal_gravity(latitude_deg: float, height_m: float = 0.0) -> float:
    """Normal gravity on (Somigliana) and above (2nd-order free-air) the ellipsoid, m/s^2."""
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    g0 = WGS84_GE * (1 + WGS84_K * s2) / math.sqrt(1 - WGS84_E2 * s2)
    h = height_m
    return g0 * (
        1 - 2 / WGS84_A * (1 + WGS84_F + WGS84_M - 2 * WGS84_F * s2) * h + 3 * h * h / WGS84_A**2
    )


def earth_rate_enu(latitude_deg: float) -> np.ndarray:
    """Earth's rotation rate in the local level frame (east, north, up), rad/s."""
    lat = math.radians(latitude_deg)
    return EARTH_RATE * np.array([0.0, math.cos(lat), math.sin(lat)])


def base_attitude(axis: str, heading_deg: float, tilt_deg: tuple[float, float]) -> np.ndarray:
    """C_NB: columns are the base axes x_B, y_B, z_B in local level (ENU).

    ``axis`` is where the turntable axis z_B points. For a vertical axis, x_B (the
    encoder zero) is at ``heading_deg`` east of north. For a horizontal axis x_B
    points up. ``tilt_deg`` then turns the base about its own x_B and y_B.
    """
    up, north, east = np.array([0.0, 0, 1]), np.array([0.0, 1, 0]), np.array([1.0, 0, 0])
    z = {"up": up, "down": -up, "north": north, "south": -north, "east": east, "west": -east}[axis]
    if axis in ("up", "down"):
        h = math.radians(heading_deg)
        x = math.sin(h) * east + math.cos(h) * north
    else:
        x = up
    y = np.cross(z, x)
    c = np.column_stack([x, y, z])
    tx, ty = (math.radians(a) for a in tilt_deg)
    return c @ rot_x(tx) @ rot_y(ty)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def small_rotation(v: np.ndarray) -> np.ndarray:
    """Exact rotation matrix of a rotation vector (Rodrigues)."""
    v = np.asarray(v, dtype=float)
    a = float(np.linalg.norm(v))
    if a < 1e-15:
        return np.eye(3)
    k = v / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
