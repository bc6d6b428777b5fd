"""Motion of the base (the bench itself): still, vibrating, slowly tilting, or riding
a cart (``common.trajectory``).

The base's specific force and angular rate, in base axes B, as smooth functions of
time that can be evaluated at any vector of instants, so two sensors sampled at
different times see one consistent world.
"""

from __future__ import annotations

import math

import numpy as np

from common.site import base_attitude, earth_rate_enu, normal_gravity
from common.trajectory import CartTrajectory


class BaseMotion:
    """Specific force f_B(t) and angular rate w_B(t) of the base.

    * still: gravity's reaction and Earth rate, constant in B;
    * vibrating: plus a sum of 24 sinusoids between 5 and 80 Hz with random phases,
      scaled to ``vibration_rms`` (m/s^2, per axis);
    * tilting: the base turns about x_B and y_B by ``A sin(2 pi t / P + phi)``;
      small-angle model (tilts of a few degrees at most);
    * cart: the bench rides a cart on level ground: its attitude turns about the
      vertical by the cart's yaw ``psi(t)``, ``C_NB(t) = Rz(psi) C_NB(0)``, and
      ``f_B = C_NB^T (a + g up)``, ``w_B = C_NB^T (earth rate + psi' up)`` (transport
      rate, v / R ~ 1e-6 rad/s, left out); the time is the session's from its start.
    """

    def __init__(
        self,
        latitude_deg: float,
        height_m: float,
        gravity: float | None,
        axis: str,
        heading_deg: float,
        tilt_deg: tuple[float, float],
        motion: str = "still",
        vibration_rms: float = 0.0,
        tilt_amplitude_deg: float = 0.0,
        tilt_period_s: float = 300.0,
        rng: np.random.Generator | None = None,
        trajectory: CartTrajectory | None = None,
        t0_s: float = 0.0,
    ) -> None:
        rng = rng if rng is not None else np.random.default_rng(0)
        self.gravity = gravity if gravity is not None else normal_gravity(latitude_deg, height_m)
        self.C_NB = base_attitude(axis, heading_deg, tilt_deg)
        self.f0 = self.C_NB.T @ np.array([0.0, 0.0, self.gravity])  # specific force, B
        self.w0 = self.C_NB.T @ earth_rate_enu(latitude_deg)  # Earth rate, B
        self.motion = motion
        n = 24
        self._vib_f = rng.uniform(5.0, 80.0, size=(n, 3))
        self._vib_p = rng.uniform(0, 2 * math.pi, size=(n, 3))
        self._vib_a = vibration_rms * math.sqrt(2.0 / n) if motion == "vibrating" else 0.0
        self._tilt_a = math.radians(tilt_amplitude_deg) if motion == "tilting" else 0.0
        self._tilt_w = 2 * math.pi / tilt_period_s
        self._tilt_p = rng.uniform(0, 2 * math.pi, size=2)
        self.trajectory = trajectory if motion == "cart" else None
        if motion == "cart" and trajectory is None:
            self.trajectory = CartTrajectory.builtin(heading_deg)
        self.t0_s = float(t0_s)
        self._g = self.gravity
        self._w_enu = earth_rate_enu(latitude_deg)

    def state(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f_B, w_B) at times t_s: two (n, 3) arrays, m/s^2 and rad/s."""
        t = np.asarray(t_s, dtype=float)[:, None]
        f = np.repeat(self.f0[None], t.shape[0], axis=0)
        w = np.repeat(self.w0[None], t.shape[0], axis=0)
        if self._vib_a:
            ph = 2 * math.pi * self._vib_f[None] * t[:, :, None] + self._vib_p[None]
            f += self._vib_a * np.sin(ph).sum(axis=1)
        if self.trajectory is not None:
            return self._cart(t[:, 0])
        if self._tilt_a:
            arg = self._tilt_w * t + self._tilt_p[None]  # (n, 2)
            d = np.zeros((t.shape[0], 3))
            d[:, :2] = self._tilt_a * np.sin(arg)
            w[:, :2] += self._tilt_a * self._tilt_w * np.cos(arg)
            # f in a frame turned by small rotation d: f' = f - d x f
            f -= np.cross(d, f)
        return f, w

    def _cart(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tr = self.trajectory
        assert tr is not None
        ts = t - self.t0_s
        _v, psi, _a, r = tr.kinematics(ts)
        acc = tr.horizontal_accel(ts)  # (n, 2) east, north
        n = t.shape[0]
        f_n = np.column_stack([acc, np.full(n, self._g)])
        w_n = np.repeat(self._w_enu[None], n, axis=0)
        w_n[:, 2] += r
        # into B: C_NB(t)^T v = C_NB0^T Rz(psi)^T v, Rz(psi)^T turns the horizontal by -psi
        c, s = np.cos(psi), np.sin(psi)
        out = []
        for v in (f_n, w_n):
            u = np.empty_like(v)
            u[:, 0] = c * v[:, 0] + s * v[:, 1]
            u[:, 1] = -s * v[:, 0] + c * v[:, 1]
            u[:, 2] = v[:, 2]
            out.append(u @ self.C_NB)  # rows: C_NB^T u
        return out[0], out[1]
