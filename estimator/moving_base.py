"""A moving base's own motion, corrected for the sensors' biases: what a navigator wants.

On a moving base (``base = "moving"``) the filters carry the base's specific force
``f`` and angular rate ``w`` in ``B`` as states, one value per window (random walks
between windows; each window re-points the linearisation at its own motion,
``estimator.filter``). Their estimates are the seed's eq. (5)-(6) generalised: the
base's motion with both sensors' biases taken out, as well as the modulation
separates them, with the filter's own sigma. This module collects them, one per
window (the stated decimation: the window grid, 1 s by default; each value is the
window's mean over the stator's samples), live as the recording channels
``/base/specific_force`` and ``/base/rate`` (the live pass: each value given the
data up to its window) and at the end of a replay (the final pass) in
``bench replay --json`` (``base_motion``).

What it can resolve (docs/estimator-model.md, *A moving base*): across the turntable
axis the modulation separates the base's motion from the biases (of both sensors:
the stator's, constant in ``B``, by comparison with the rotor's turning view); along
the axis only the difference of the two sensors' biases is seen, so that component of
``f`` and ``w`` keeps the bias prior's uncertainty (and its sigma says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class BaseMotionTrack:
    """Per window: its span and the base's specific force and rate in ``B``, 1-sigma."""

    t0_ns: list[int] = field(default_factory=list)
    t1_ns: list[int] = field(default_factory=list)
    f: list[np.ndarray] = field(default_factory=list)
    f_sigma: list[np.ndarray] = field(default_factory=list)
    w: list[np.ndarray] = field(default_factory=list)
    w_sigma: list[np.ndarray] = field(default_factory=list)

    def add(self, t0_ns: int, t1_ns: int, accel, gyro) -> None:
        """``accel``/``gyro``: (x, P, slice of f or w) of the two filters after a window."""
        for (x, P, sl), vals, sigs in ((accel, self.f, self.f_sigma), (gyro, self.w, self.w_sigma)):
            vals.append(x[sl].copy())
            sigs.append(np.sqrt(np.diag(P)[sl]))
        self.t0_ns.append(int(t0_ns))
        self.t1_ns.append(int(t1_ns))

    def __len__(self) -> int:
        return len(self.t0_ns)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "t0_ns": np.asarray(self.t0_ns, dtype=np.int64),
            "t1_ns": np.asarray(self.t1_ns, dtype=np.int64),
            "specific_force": np.asarray(self.f).reshape(-1, 3),
            "specific_force_sigma": np.asarray(self.f_sigma).reshape(-1, 3),
            "rate": np.asarray(self.w).reshape(-1, 3),
            "rate_sigma": np.asarray(self.w_sigma).reshape(-1, 3),
        }

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {k: v.tolist() for k, v in self.arrays().items()}
        out["frame"] = "B (the base: z the turntable axis, x the encoder's zero)"
        out["units"] = {"specific_force": "m/s^2", "rate": "rad/s", "t": "ns, session clock"}
        out["decimation"] = "one value per estimator window: its mean"
        return out


def base_motion_notes(track: BaseMotionTrack, axis_b: np.ndarray) -> list[str]:
    """Name what the corrected base motion cannot resolve (``axis_b``: the turntable
    axis in B): its component along the axis, where only the bias difference is seen."""
    if not len(track):
        return []
    a = track.arrays()
    out = []
    for key, unit, scale in (("specific_force", "mg", 9.80665e-3), ("rate", "deg/h", 4.8481e-6)):
        sig = np.median(a[f"{key}_sigma"], axis=0)
        along = float(np.abs(axis_b) @ sig)
        across = float(np.max(sig[np.abs(axis_b) < 0.5])) if np.any(np.abs(axis_b) < 0.5) else 0.0
        out.append(
            f"moving base: the corrected base {key.replace('_', ' ')} along the turntable axis "
            f"keeps the sensors' bias prior ({along / scale:.3g} {unit} per window, median): "
            "along the axis only the two sensors' bias difference is seen; across it "
            f"{across / scale:.3g} {unit}"
        )
    return out
