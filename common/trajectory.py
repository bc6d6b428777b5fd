"""A cart's (or vehicle's) trajectory on level ground: what a moving bench rides.

A trajectory is a list of rows ``(t_s, accel_mps2, yaw_rate_dps)``: from each row's
time to the next, the cart's forward acceleration and its turn rate (positive: to
the left, counter-clockwise seen from above) hold constant. Its speed starts at zero
and must never go negative (a cart that would roll backwards is refused), and the
last row holds for ever (give it zeros to stop). The cart starts at the origin,
facing the bench file's ``[base] heading_deg`` (east of north). Everything follows in
closed form, so the specific force and rate the sensors see and the position the
navigator integrates come from one path:

* speed ``v(t)``, heading ``psi(t)`` (rad, counter-clockwise from the start);
* the acceleration in the level frame ``a = v' d + v psi' (up x d)``, with ``d`` the
  forward direction, the position its double integral (``position``).

The file format (``[base] trajectory_file``, docs/recording-format.md): CSV, one row
per line, ``#`` comments and blank lines allowed, a header line
``t_s,accel_mps2,yaw_rate_dps``; times strictly increasing from 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.textfile import TextFileError, read_small_text

HEADER = ("t_s", "accel_mps2", "yaw_rate_dps")
#: limits a row must keep (a cart, not a race car): |accel| m/s^2, |yaw rate| deg/s
MAX_ACCEL = 5.0
MAX_YAW_RATE_DPS = 90.0
MAX_SPEED = 30.0

#: the built-in cart: five minutes of accelerating (0.1-2 m/s^2), cruising, turning
#: both ways (up to 25 deg/s, centripetal up to 2.2 m/s^2), braking and stops
BUILTIN_CART: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 0.0),  # standing
    (10.0, 1.0, 0.0),  # away
    (13.0, 0.0, 0.0),  # 3 m/s
    (20.0, 0.0, 25.0),  # a left turn
    (26.0, 0.0, 0.0),
    (35.0, 0.5, 0.0),  # faster
    (39.0, 0.0, 0.0),  # 5 m/s
    (45.0, 0.0, -20.0),  # right
    (54.0, 0.0, 0.0),
    (60.0, -1.25, 0.0),  # brake to a stop
    (64.0, 0.0, 0.0),
    (75.0, 2.0, 0.0),  # off again, hard
    (76.0, 0.1, 0.0),  # creeping faster
    (96.0, 0.0, 10.0),  # a long gentle left at 4 m/s
    (114.0, 0.0, -15.0),  # and right
    (126.0, 0.0, 0.0),
    (140.0, -0.8, 0.0),  # brake to a stop
    (145.0, 0.0, 0.0),
    (160.0, 0.6, 0.0),
    (165.0, 0.0, 20.0),  # turning while at 3 m/s
    (174.0, 0.3, -10.0),  # accelerating through a right
    (184.0, 0.0, 0.0),  # 6 m/s
    (200.0, 0.0, 20.0),
    (209.0, -0.5, 0.0),
    (215.0, 0.0, -25.0),  # 3 m/s, right
    (222.0, 0.0, 0.0),
    (240.0, -1.5, 0.0),  # stop
    (242.0, 0.0, 0.0),
    (255.0, 1.5, 0.0),
    (257.0, 0.0, 15.0),
    (269.0, 0.0, 0.0),
    (280.0, -1.0, 0.0),
    (283.0, 0.0, 0.0),  # parked
)


class TrajectoryError(ValueError):
    """A trajectory file or table that cannot be a cart's path (says where and why)."""


@dataclass(frozen=True)
class CartTrajectory:
    """Piecewise-constant forward acceleration and yaw rate; see the module doc."""

    t: np.ndarray  # (k,) row times, s, from 0
    accel: np.ndarray  # (k,) m/s^2
    yaw_rate: np.ndarray  # (k,) rad/s
    heading0_deg: float = 0.0  # the start's forward direction, east of north
    # derived at the row times: speed, heading, and position (complex: east + i north)
    v: np.ndarray | None = None
    psi: np.ndarray | None = None
    p: np.ndarray | None = None

    @staticmethod
    def from_rows(rows, source: str = "<trajectory>", heading0_deg: float = 0.0):
        arr = np.asarray(rows, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
            raise TrajectoryError(f"{source}: expected rows of {', '.join(HEADER)}")
        if not np.all(np.isfinite(arr)):
            raise TrajectoryError(f"{source}: a value is not a finite number")
        t, a, r = arr[:, 0], arr[:, 1], np.radians(arr[:, 2])
        if t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise TrajectoryError(f"{source}: t_s must start at 0 and increase row by row")
        for name, v, lim in (
            ("accel_mps2", a, MAX_ACCEL),
            ("yaw_rate_dps", arr[:, 2], MAX_YAW_RATE_DPS),
        ):
            k = int(np.argmax(np.abs(v) > lim))
            if abs(v[k]) > lim:
                raise TrajectoryError(
                    f"{source}: row {k + 1}: {name} = {v[k]:g} is out of range; allowed: "
                    f"-{lim:g} to {lim:g}"
                )
        dt = np.diff(t)
        v = np.concatenate([[0.0], np.cumsum(a[:-1] * dt)])
        for k in range(len(t)):
            end = v[k] + a[k] * (dt[k] if k < len(dt) else 0.0)
            if min(v[k], end) < -1e-9 or (k == len(t) - 1 and a[k] < 0):
                raise TrajectoryError(
                    f"{source}: row {k + 1}: the cart's speed would go negative (it rolls "
                    "backwards); brake to zero and hold accel_mps2 = 0"
                )
            if max(v[k], end) > MAX_SPEED or (k == len(t) - 1 and a[k] > 0):
                raise TrajectoryError(
                    f"{source}: row {k + 1}: the speed would pass {MAX_SPEED:g} m/s; the "
                    "last row must hold accel_mps2 = 0"
                )
        psi = np.concatenate([[0.0], np.cumsum(r[:-1] * dt)])
        traj = CartTrajectory(t, a, r, heading0_deg, np.maximum(v, 0.0), psi, None)
        p = np.zeros(len(t), dtype=complex)
        for k in range(len(t) - 1):
            p[k + 1] = p[k] + traj._disp(k, dt[k])
        return CartTrajectory(t, a, r, heading0_deg, traj.v, psi, p)

    @staticmethod
    def from_file(path: str | Path, heading0_deg: float = 0.0) -> CartTrajectory:
        p = Path(path)
        try:
            text = read_small_text(p, "trajectory file")
        except TextFileError as e:
            raise TrajectoryError(str(e)) from None
        rows, header = [], False
        for n, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            cells = [c.strip() for c in line.split(",")]
            if not header:
                if tuple(cells) != HEADER:
                    raise TrajectoryError(
                        f"{p}: line {n}: expected the header {','.join(HEADER)}, found {line!r}"
                    )
                header = True
                continue
            try:
                vals = [float(c) for c in cells]
            except ValueError:
                raise TrajectoryError(f"{p}: line {n}: not three numbers: {line!r}") from None
            if len(vals) != 3:
                raise TrajectoryError(f"{p}: line {n}: expected 3 values, found {len(vals)}")
            rows.append(vals)
        if not rows:
            raise TrajectoryError(f"{p}: no rows after the header")
        return CartTrajectory.from_rows(rows, str(p), heading0_deg)

    @staticmethod
    def builtin(heading0_deg: float = 0.0) -> CartTrajectory:
        return CartTrajectory.from_rows(BUILTIN_CART, "<built-in cart>", heading0_deg)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    # -- kinematics ---------------------------------------------------------------------
    def _seg(self, t: np.ndarray):
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1)
        return k, t - self.t[k]

    def _disp(self, k: int, tau):
        """Displacement (complex, in the start's frame: x forward, y left) over tau."""
        v0, a, r, psi0 = self.v[k], self.accel[k], self.yaw_rate[k], self.psi[k]
        tau = np.asarray(tau, dtype=float)
        e0 = np.exp(1j * psi0)
        small = abs(r) < 1e-9
        if small:
            return e0 * (v0 * tau + 0.5 * a * tau * tau)
        # int_0^tau (v0 + a s) e^{i r s} ds, by parts
        er = np.exp(1j * r * tau)
        return e0 * ((v0 + a * tau) * er - v0) / (1j * r) + e0 * a * (er - 1) / (r * r)

    def kinematics(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(speed, yaw angle psi, forward accel, yaw rate) at times t (arrays)."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, None)
        k, tau = self._seg(t)
        v = np.maximum(self.v[k] + self.accel[k] * tau, 0.0)
        return (
            v,
            self.psi[k] + self.yaw_rate[k] * tau,
            self.accel[k].copy(),
            self.yaw_rate[k].copy(),
        )

    def _to_enu(self, z: np.ndarray) -> np.ndarray:
        """Complex (forward + i left, the start's frame) to ENU horizontal (n, 2)."""
        h = math.radians(self.heading0_deg)
        fwd = complex(math.sin(h), math.cos(h))  # east + i north of the start's forward
        w = z * fwd
        return np.stack([w.real, w.imag], axis=-1)

    def horizontal_accel(self, t_s) -> np.ndarray:
        """(n, 2) acceleration in ENU (east, north), m/s^2."""
        v, psi, a, r = self.kinematics(t_s)
        return self._to_enu(np.exp(1j * psi) * (a + 1j * v * r))

    def velocity(self, t_s) -> np.ndarray:
        v, psi, _, _ = self.kinematics(t_s)
        return self._to_enu(np.exp(1j * psi) * v)

    def position(self, t_s) -> np.ndarray:
        """(n, 2) position in ENU from the start, m."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, None)
        k, tau = self._seg(t)
        z = np.array([self.p[kk] + self._disp(int(kk), tt) for kk, tt in zip(k, tau, strict=True)])
        return self._to_enu(z)
