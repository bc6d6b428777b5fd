"""Free-inertial dead reckoning: what modulation buys a navigator (the seed's headline).

A strapdown navigator in the level frame (ENU; known gravity and Earth rate, no
transport rate: the cart's few hundred metres), started at the true position,
velocity and attitude, integrates increments of specific force and rate in the base
frame ``B``. Fed from one recording's (or one simulation's) samples:

* ``raw stator``: the stator's samples through its nominal mount;
* ``raw rotor (encoder-turned)``: the rotor's, turned back into ``B`` by the encoder's
  angle, the encoder's turn taken out of the rate (classic carouseling: the turning
  averages the rotor's own bias across the axis);
* ``modulation-corrected``: the stator's samples less the moving-base estimate's
  biases and scale/misalignment (its final estimate), i.e. the IMU-rate form of the
  base motion it outputs per window (``/base/specific_force``, ``/base/rate``).

Against the truth of the base's trajectory: horizontal and vertical position error and
the heading error of ``x_B`` against time (``perf/navigation.py`` prints them for
``make bench``, ``bench report`` draws them for a cart recording with truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.config import BenchConfig
from common.site import base_attitude, earth_rate_enu
from common.trajectory import CartTrajectory
from recordings.blocks import ImuSamples

#: the navigator starts this long after the session's start (the still start behind it)
START_S = 2.0
#: the navigation step (s)
STEP_S = 0.01
#: the times after the start the figures are quoted at (s)
REPORT_AT_S = (10.0, 30.0, 60.0, 120.0, 240.0)

RAW_STATOR = "raw stator"
RAW_ROTOR = "raw rotor (encoder-turned)"
CORRECTED = "modulation-corrected"


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _rotvec(phi: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(phi))
    if a < 1e-12:
        return np.eye(3) + _skew(phi)
    k = _skew(phi / a)
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)


def navigate(
    t: np.ndarray,
    dtheta: np.ndarray,
    dv: np.ndarray,
    c0: np.ndarray,
    g: float,
    w_ie: np.ndarray,
    v0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Strapdown in the level frame (ENU) from increments in B over steps ending at t,
    from attitude ``c0`` (C_NB) and velocity ``v0`` (ENU, default at rest): (positions
    (n, 3), headings of x_B's horizontal projection (n,), the last attitude)."""
    c = c0.copy()
    v = np.zeros(3) if v0 is None else np.asarray(v0, dtype=float).copy()
    p = np.zeros(3)
    gvec = np.array([0.0, 0.0, -g])
    pos, head = [p.copy()], [math.atan2(c[0, 0], c[1, 0])]
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        c_mid = c @ _rotvec(0.5 * dtheta[k])
        c = _rotvec(-w_ie * dt) @ c @ _rotvec(dtheta[k])
        dv_n = c_mid @ dv[k] + gvec * dt
        p = p + (v + 0.5 * dv_n) * dt
        v = v + dv_n
        pos.append(p.copy())
        head.append(math.atan2(c[0, 0], c[1, 0]))
    return np.array(pos), np.unwrap(np.array(head)), c


def increments(t_ns: np.ndarray, f: np.ndarray, w: np.ndarray, period: float, grid_ns: np.ndarray):
    """Sums of f dt and w dt (in B) between consecutive grid times."""
    cf = np.concatenate([[np.zeros(3)], np.cumsum(f * period, axis=0)])
    cw = np.concatenate([[np.zeros(3)], np.cumsum(w * period, axis=0)])
    edges = np.concatenate([[t_ns[0] - 0.5 * period * 1e9], t_ns + 0.5 * period * 1e9])
    F = np.stack([np.interp(grid_ns, edges, cf[:, i]) for i in range(3)], axis=1)
    W = np.stack([np.interp(grid_ns, edges, cw[:, i]) for i in range(3)], axis=1)
    return np.diff(F, axis=0, prepend=F[:1]), np.diff(W, axis=0, prepend=W[:1])


def turned_to_base(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Vectors in the plate's frame T turned into B by the plate's angle (rows)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


def corrected(samples: ImuSamples, accel_bias, accel_E, gyro_bias, gyro_E, mount) -> tuple:
    """A sensor's samples less an estimate's biases and scale/misalignment ``E`` (in
    ``z = (I + E) M^T v + bias``), in the frame its mount ``M`` is in."""
    f = np.linalg.solve(np.eye(3) + accel_E, (samples.accel - accel_bias).T).T @ mount.T
    w = np.linalg.solve(np.eye(3) + gyro_E, (samples.gyro - gyro_bias).T).T @ mount.T
    return f, w


#: the filter's state-name prefixes of a sensor's bias (constant + wander): accel d, gyro b
BIAS_PREFIX = {"accel": "d", "gyro": "b"}


def state_blocks(names: list[str], x: np.ndarray) -> dict[str, np.ndarray]:
    """A filter's state vector by block, from its entries' names as the filter gives
    them (``BiasEstimator.state_names``: ``d_s[0]``, ``d_s[1]``, ..., or ``zero`` for a
    block of one); ValueError when the names and the values do not go together (a
    recorded track that is damaged or from another version)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    if len(names) != x.size:
        raise ValueError(f"{len(names)} state names for {x.size} values")
    out: dict[str, list[float]] = {}
    for name, v in zip(names, x, strict=True):
        block, _, index = name.partition("[")
        got = out.setdefault(block, [])
        if (index and index != f"{len(got)}]") or (not index and got):
            raise ValueError(f"state {name!r}: not the next entry of block {block!r}")
        got.append(float(v))
    return {k: np.array(v) for k, v in out.items()}


def stator_fix_of(
    blocks: dict[str, dict[str, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The stator's bias (constant plus every wander component, as the filter's
    ``bias_value`` sums them) and scale/misalignment ``E`` of each filter, from the
    filters' state blocks by kind (``state_blocks``): (accel bias, accel E, gyro bias,
    gyro E), ``base_inputs``'s ``stator_fix``; None when a filter or its stator blocks
    are missing; ValueError when a block has the wrong size."""
    out: list[np.ndarray] = []
    for kind in ("accel", "gyro"):
        b = blocks.get(kind)
        p = BIAS_PREFIX[kind]
        if b is None or f"{p}_s" not in b or "E_s" not in b:
            return None
        bias, E, wander = b[f"{p}_s"], b["E_s"], b.get(f"{p}w_s", np.zeros(0))
        for what, v, ok in (
            (f"{p}_s", bias, bias.size == 3),
            ("E_s", E, E.size == 9),
            (f"{p}w_s", wander, wander.size % 3 == 0),
        ):
            if not ok:
                raise ValueError(f"the {kind} filter's {what} has {v.size} entries")
        out += [bias + wander.reshape(-1, 3).sum(axis=0), E.reshape(3, 3)]
    return out[0], out[1], out[2], out[3]


def nav_grid(t0_ns: int, t1_ns: int) -> np.ndarray:
    """The navigator's step times (ns) from START_S after ``t0_ns`` to near ``t1_ns``."""
    return np.arange(t0_ns + START_S * 1e9, t1_ns - 0.2e9, STEP_S * 1e9)


def base_inputs(
    cfg: BenchConfig,
    stator: ImuSamples,
    rotor: ImuSamples | None,
    enc_t_ns: np.ndarray | None,
    enc_angle: np.ndarray | None,
    stator_fix: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None,
    grid_ns: np.ndarray,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The navigator's inputs (dv, dtheta per step, in B) over ``grid_ns``: the raw stator,
    the raw rotor turned by the encoder (if given), the corrected stator (``stator_fix``:
    accel bias, accel E, gyro bias, gyro E, if given)."""
    Ms = cfg.stator.mount_matrix
    ps = float(np.median(np.diff(stator.t_ns))) * 1e-9
    out = {
        RAW_STATOR: increments(stator.t_ns, stator.accel @ Ms.T, stator.gyro @ Ms.T, ps, grid_ns)
    }
    if rotor is not None and enc_t_ns is not None and enc_angle is not None:
        Mr = cfg.rotor.mount_matrix
        pr = float(np.median(np.diff(rotor.t_ns))) * 1e-9
        # the plate's angle from x_B: the encoder's plus its zero's (as the bench file says)
        zero = math.radians(cfg.base.encoder_zero_deg)
        th = np.interp(rotor.t_ns, enc_t_ns, enc_angle) + zero
        dvr, dwr = increments(
            rotor.t_ns,
            turned_to_base(rotor.accel @ Mr.T, th),
            turned_to_base(rotor.gyro @ Mr.T, th),
            pr,
            grid_ns,
        )
        enc = np.interp(grid_ns, enc_t_ns, enc_angle)
        dwr[:, 2] -= np.diff(enc, prepend=enc[:1])
        out[RAW_ROTOR] = (dvr, dwr)
    if stator_fix is not None:
        fa, fg = corrected(stator, *stator_fix, Ms)
        out[CORRECTED] = increments(stator.t_ns, fa, fg, ps, grid_ns)
    return out


@dataclass
class DeadReckoning:
    """Errors against the truth per input, at the navigator's steps (``t_s``: since its
    start)."""

    t_s: np.ndarray
    horizontal_m: dict[str, np.ndarray] = field(default_factory=dict)
    vertical_m: dict[str, np.ndarray] = field(default_factory=dict)
    heading_deg: dict[str, np.ndarray] = field(default_factory=dict)
    #: the truth over the same steps: horizontal distance from the start (m), heading (deg)
    true_distance_m: np.ndarray | None = None
    true_heading_deg: np.ndarray | None = None

    def at(self, name: str, after_s: float) -> tuple[float, float, float]:
        """(horizontal m, vertical m, heading deg) errors ``after_s`` after the start."""
        i = int(np.argmin(np.abs(self.t_s - after_s)))
        return (
            float(self.horizontal_m[name][i]),
            float(self.vertical_m[name][i]),
            float(self.heading_deg[name][i]),
        )


def trajectory_of(cfg: BenchConfig) -> CartTrajectory:
    """The cart's trajectory a bench file names (its file, or the built-in one)."""
    if cfg.base.trajectory is not None:
        return cfg.base.trajectory
    return CartTrajectory.builtin(cfg.base.heading_deg)


def dead_reckon(
    cfg: BenchConfig,
    inputs: dict[str, tuple[np.ndarray, np.ndarray]],
    grid_ns: np.ndarray,
    gravity: float,
    base_t0_s: float = 0.0,
) -> DeadReckoning:
    """Navigate each input from the true start and compare with the cart's trajectory
    (``base_t0_s``: the session clock's time of the trajectory's zero)."""
    if cfg.base.motion != "cart":
        raise ValueError("dead reckoning is measured against a cart's trajectory (motion = cart)")
    t_clock = grid_ns * 1e-9
    ts = t_clock - base_t0_s
    traj = trajectory_of(cfg)
    truth_h = traj.position(ts) - traj.position(ts[:1])
    v0 = np.concatenate([traj.velocity(ts[:1])[0], [0.0]])
    psi = traj.kinematics(ts)[1]
    b = cfg.base
    c0 = traj_start_attitude(b.axis, b.heading_deg, b.tilt_deg, float(psi[0]))
    h0 = math.atan2(c0[0, 0], c0[1, 0])
    true_head = h0 - (psi - psi[0])  # x_B's heading (east of north) turns with the yaw
    w_ie = earth_rate_enu(cfg.site.latitude_deg)
    out = DeadReckoning(t_s=t_clock - t_clock[0])
    out.true_distance_m = np.hypot(truth_h[:, 0], truth_h[:, 1])
    out.true_heading_deg = np.degrees(true_head)
    for name, (dv, dth) in inputs.items():
        pos, head, _ = navigate(t_clock, dth, dv, c0, gravity, w_ie, v0)
        out.horizontal_m[name] = np.hypot(*(pos[:, :2] - truth_h).T)
        out.vertical_m[name] = np.abs(pos[:, 2])  # the cart stays at its height
        out.heading_deg[name] = np.degrees(np.abs((head - true_head + np.pi) % (2 * np.pi) - np.pi))
    return out


def traj_start_attitude(axis: str, heading_deg: float, tilt_deg, psi0: float) -> np.ndarray:
    """C_NB at the navigator's start: the base's attitude turned by the cart's yaw."""
    c0 = base_attitude(axis, heading_deg, tilt_deg)
    cz, sz = math.cos(psi0), math.sin(psi0)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return rz @ c0
