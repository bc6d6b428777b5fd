"""Frames and rotations of the bench, shared by the world, the profiles and the estimator.

* ``B``, the base: fixed to the bench. On a one-axis bench ``z_B`` is the spin
  (turntable) axis and ``x_B`` the spin encoder's zero. On a two-axis bench ``y_B`` is
  the tilt axis, and ``B`` is where the tilt frame is when the spin axis is
  ``[base] axis`` (tilt angle ``phi = 0``).
* ``F(phi)``, the tilt frame: ``B`` turned about ``y_B`` by the tilt angle ``phi``
  (``F = B`` on a one-axis bench). The turntable's own base, with the stator sensor
  of a two-axis bench, rides it.
* ``T(phi, theta)``, the plate: ``F`` turned by the non-perpendicularity ``beta``
  of the two axes (about ``x_F``), then about its own ``z`` by the spin angle
  ``theta``::

      C_BT = Ry(phi) Rx(beta) Rz(theta)     (maps plate vectors into B)

Angles are radians; every function takes scalars or arrays of angles (``(...,)``)
and returns ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np


def rot_x(a: np.ndarray | float) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1], out[..., 1, 2] = c, -s
    out[..., 2, 1], out[..., 2, 2] = s, c
    return out


def rot_y(a: np.ndarray | float) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 1, 1] = 1.0
    out[..., 0, 0], out[..., 0, 2] = c, s
    out[..., 2, 0], out[..., 2, 2] = -s, c
    return out


def rot_z(a: np.ndarray | float) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 2, 2] = 1.0
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    return out


def plate_attitude(phi, theta, beta: float = 0.0) -> np.ndarray:
    """``C_BT = Ry(phi) Rx(beta) Rz(theta)``: plate vectors into the base frame."""
    return rot_y(phi) @ rot_x(beta) @ rot_z(theta)


def plate_rate(phi_dot, theta, theta_dot, beta: float = 0.0) -> np.ndarray:
    """The plate's angular rate relative to ``B``, in plate axes (``(..., 3)``).

    ``omega_T = phi' Rz(theta)^T Rx(beta)^T y + theta' z``.
    """
    phi_dot = np.asarray(phi_dot, dtype=float)
    theta = np.asarray(theta, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    cb, sb = np.cos(beta), np.sin(beta)
    c, s = np.cos(theta), np.sin(theta)
    # Rx(beta)^T y = (0, cos b, -sin b); Rz(theta)^T (x, y, z) = (c x + s y, -s x + c y, z)
    out = np.empty(np.broadcast(phi_dot, theta, theta_dot).shape + (3,))
    out[..., 0] = phi_dot * s * cb
    out[..., 1] = phi_dot * c * cb
    out[..., 2] = -phi_dot * sb + theta_dot
    return out


def plate_accel(phi_dot, phi_ddot, theta, theta_dot, theta_ddot, beta: float = 0.0) -> np.ndarray:
    """The time derivative of :func:`plate_rate` (the plate's angular acceleration
    relative to ``B``, in plate axes, ``(..., 3)``).

    ``alpha_T = phi'' u + phi' theta' (d u / d theta) + theta'' z`` with
    ``u = Rz(theta)^T Rx(beta)^T y = (sin th cos b, cos th cos b, -sin b)``.
    """
    phi_dot = np.asarray(phi_dot, dtype=float)
    phi_ddot = np.asarray(phi_ddot, dtype=float)
    theta = np.asarray(theta, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    theta_ddot = np.asarray(theta_ddot, dtype=float)
    cb, sb = np.cos(beta), np.sin(beta)
    c, s = np.cos(theta), np.sin(theta)
    cross = phi_dot * theta_dot
    shape = np.broadcast(phi_dot, phi_ddot, theta, theta_dot, theta_ddot).shape
    out = np.empty(shape + (3,))
    out[..., 0] = cb * (phi_ddot * s + cross * c)
    out[..., 1] = cb * (phi_ddot * c - cross * s)
    out[..., 2] = -phi_ddot * sb + theta_ddot
    return out
