"""A tolerance file (`bench report --spec FILE`): pass or fail per sensor.

```
[default]                 # every sensor
accel_sigma_max_ug = 100  # the 1-sigma left after the calibration, per axis
gyro_sigma_max_dph = 5
accel_bias_max_mg = 60    # |bias| per axis: a sensor out of its datasheet's family
gyro_bias_max_dps = 1
require_resolved = true   # every axis resolved by the sessions, none prior-limited
[rotor]                   # a sensor's own (role, name or serial) override the default
accel_sigma_max_ug = 50
```
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError
from common.specs import DEG, DPH, G0

#: key -> (triad, what, SI per unit)
KEYS: dict[str, tuple[str, str, float]] = {
    "accel_sigma_max_ug": ("accel", "sigma", 1e-6 * G0),
    "gyro_sigma_max_dph": ("gyro", "sigma", DPH),
    "accel_bias_max_mg": ("accel", "bias", 1e-3 * G0),
    "gyro_bias_max_dps": ("gyro", "bias", DEG),
}


@dataclass(frozen=True)
class Check:
    sensor: str
    what: str
    ok: bool
    detail: str


@dataclass(frozen=True)
class Spec:
    source: str
    tables: dict[str, dict[str, Any]]

    def for_sensor(self, role: str, name: str, serial: str | None) -> dict[str, Any]:
        out = dict(self.tables.get("default", {}))
        for key in (role, name, serial):
            if key and key in self.tables:
                out.update(self.tables[key])
        return out


def load_spec(path: str | Path) -> Spec:
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such tolerance file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{p}: not a tolerance file ({e})") from None
    allowed = ", ".join([*KEYS, "require_resolved"])
    for table, t in doc.items():
        if not isinstance(t, dict):
            raise ConfigError(f"{p}: {table}: expected a table ([default] or [<sensor>])")
        for k, v in t.items():
            if k == "require_resolved":
                if not isinstance(v, bool):
                    raise ConfigError(f"{p}: {table}.{k}: expected true or false, found {v!r}")
            elif k in KEYS:
                ok = isinstance(v, int | float) and not isinstance(v, bool)
                if not ok or not math.isfinite(v) or v <= 0:
                    raise ConfigError(f"{p}: {table}.{k}: expected a number above 0, found {v!r}")
            else:
                raise ConfigError(f"{p}: {table}.{k}: unknown key; allowed: {allowed}")
    return Spec(str(p), doc)


def evaluate(spec: Spec, result) -> list[Check]:
    """Every check of every sensor of an EstimateResult."""
    out: list[Check] = []
    for role, s in result.sensors.items():
        tol = spec.for_sensor(role, s.name, s.serial)
        label = s.serial or s.name or role
        for key, (kind, what, si) in KEYS.items():
            if key not in tol:
                continue
            lim = float(tol[key]) * si
            r = s.resolution(kind)
            vals = r.sigma if what == "sigma" else np.abs(r.estimate)
            worst = float(np.max(vals))
            unit = key.rsplit("_", 1)[1]
            out.append(
                Check(
                    label,
                    f"{kind} {what}",
                    worst <= lim,
                    f"worst axis {worst / si:.3g} {unit} (limit {tol[key]:g} {unit})",
                )
            )
        if tol.get("require_resolved"):
            bad = [
                f"{kind} {ax}"
                for kind in ("accel", "gyro")
                for ax, st in zip("xyz", s.resolution(kind).status, strict=True)
                if st != "resolved"
            ]
            out.append(
                Check(
                    label,
                    "resolved",
                    not bad,
                    "every axis resolved" if not bad else "prior-limited: " + ", ".join(bad),
                )
            )
    return out
