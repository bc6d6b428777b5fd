"""A small Kalman filter core, a numerical Jacobian, and the seed paper's closed form.

The filter is generic: the caller (``estimator.filter``) gives it the predicted
measurement and its Jacobian at a linearisation point (``numerical_jacobian``,
with steps scaled to each state's uncertainty; exact for the linear parts).
Updates use the Joseph form so the covariance stays symmetric and positive
through thousands of windows.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class ExtendedKalmanFilter:
    def __init__(self, x0: np.ndarray, P0: np.ndarray) -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.updates = 0

    def predict(self, Q: np.ndarray, F: np.ndarray | None = None) -> None:
        """x <- F x, P <- F P F' + Q (a vector F or Q means a diagonal)."""
        if F is not None and F.ndim == 1:
            self.x = F * self.x
            self.P = F[:, None] * self.P * F[None, :]
        elif F is not None:
            self.x = F @ self.x
            self.P = F @ self.P @ F.T
        if Q.ndim == 1:
            self.P[np.diag_indices_from(self.P)] += Q
        else:
            self.P += Q

    def update(self, z: np.ndarray, zhat: np.ndarray, H: np.ndarray, R: np.ndarray) -> float:
        """Measurement update; returns the innovation's normalised squared size (NIS)."""
        y = z - zhat
        PHt = self.P @ H.T
        S = H @ PHt + R
        S = 0.5 * (S + S.T)
        K = np.linalg.solve(S, PHt.T).T
        self.x = self.x + K @ y
        IKH = np.eye(self.x.size) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1
        return float(y @ np.linalg.solve(S, y))


def numerical_jacobian(
    h: Callable[[np.ndarray], np.ndarray], x: np.ndarray, steps: np.ndarray
) -> np.ndarray:
    """Central-difference dh/dx at x with per-state steps."""
    z0 = h(x)
    J = np.zeros((z0.size, x.size))
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += steps[i]
        xm[i] -= steps[i]
        J[:, i] = (h(xp) - h(xm)) / (2 * steps[i])
    return J


def seed_closed_form(za0: float, zb0: float, za1: float, zb1: float) -> tuple[float, ...]:
    """Hammond (2021) eq. (5)-(8): one 180-degree flip of sensor b between two epochs.

    Returns (x0, x1, delta_a, delta_b): the true accelerations at both epochs and
    the two biases.
    """
    x0 = 0.5 * (+za0 + zb0 - za1 - zb1)
    x1 = 0.5 * (-za0 + zb0 + za1 - zb1)
    da = 0.5 * (+za0 - zb0 + za1 + zb1)
    db = 0.5 * (-za0 + zb0 + za1 + zb1)
    return x0, x1, da, db
