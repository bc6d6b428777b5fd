"""A chip's noise profile for the filter: `bench noise --json` output, given as
``--noise FILE`` to `bench run`, `bench replay` and `bench calibrate`.

What the filter takes from it, per sensor (by role) and kind, per axis: the white
noise N (the measurement noise of every window), the flicker coefficient B (the
bias-instability process, as a bank of Gauss-Markov states: ``FILTER_BANK_*``) and
the rate random walk K (the random walk of the constant bias state), each as
fitted. A term the record did not resolve is still its best estimate (its interval
is in the file; `bench noise` warned): record an hour or more of still data so that
flicker and random walk resolve (an upper bound instead would make the sigmas many
times too wide: 20 minutes bound a 0.5 deg/h/sqrt(h) gyro random walk only to 16). Without a
profile the filter uses the datasheet figures of ``common.specs`` as before: one
Gauss-Markov wander of the bias-instability figure, correlation time
``bias_correlation_s`` (and, when the bench file's ``[simulation] bias_drift`` says
its chips' drift is flicker, the flicker bank at the chip's flicker figure instead,
or as well for ``both``).

A profile is refused, before anything runs, naming the file and the key, when it is
not a `bench noise` result, names a sensor the bench has not, was made of another
chip, or holds a value that is not three finite numbers >= 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.config import BenchConfig, ConfigError
from common.noise_model import flicker_bank

FORMAT = "modbench noise 1"
KINDS = ("accel", "gyro")
TERMS = ("white_noise_density", "bias_instability", "rate_random_walk")
#: the filter's flicker bank: one Gauss-Markov state per decade of correlation time
#: from a third of a window (faster flicker averages out inside a window, as white
#: noise does) to about eight hours (slower flicker is, over a session, a constant
#: and a random walk: the constant bias state and its random walk take it)
FILTER_BANK_SHORTEST_S = 0.3
FILTER_BANK_LONGEST_S = 3e4
FILTER_BANK_PER_DECADE = 1


@dataclass(frozen=True)
class KindNoise:
    """One sensor's accelerometer or gyro noise, per axis (SI)."""

    white: np.ndarray  # (3,) N, per sqrt(Hz) (IEEE: one sample's sigma is N sqrt(rate))
    flicker: np.ndarray  # (3,) B
    random_walk: np.ndarray  # (3,) K

    def bank(self) -> tuple[np.ndarray, np.ndarray]:
        """(correlation times (m,), sigmas (m, 3)) of the filter's flicker states."""
        taus, unit = flicker_bank(
            1.0, FILTER_BANK_SHORTEST_S, FILTER_BANK_LONGEST_S, FILTER_BANK_PER_DECADE
        )
        # (a flicker of 0 keeps a sliver of variance: a state with none makes the
        # covariance singular)
        return taus, unit[:, None] * np.maximum(self.flicker, 1e-15)[None, :]


def datasheet_noise(flicker: float) -> KindNoise:
    """A flicker figure alone as KindNoise (white and random walk unused: 0)."""
    return KindNoise(np.zeros(3), np.full(3, flicker), np.zeros(3))


@dataclass(frozen=True)
class NoiseProfile:
    source: str
    chips: dict[str, str]  # role -> chip
    sensors: dict[str, dict[str, KindNoise]]  # role -> kind -> figures

    def scaled(self, factor: float) -> NoiseProfile:
        """The same profile with its drift (flicker, random walk) times ``factor``."""
        return NoiseProfile(
            self.source,
            self.chips,
            {
                r: {
                    k: KindNoise(n.white, n.flicker * factor, n.random_walk * factor)
                    for k, n in d.items()
                }
                for r, d in self.sensors.items()
            },
        )


def parse_noise_profile(doc: object, source: str, cfg: BenchConfig) -> NoiseProfile:
    """Check a parsed `bench noise --json` object against the bench it is for."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ConfigError(f"{source}: format: not a `bench noise --json` result ({FORMAT!r})")
    sensors = doc.get("sensors")
    if not isinstance(sensors, dict) or not sensors:
        raise ConfigError(f"{source}: sensors: expected a table of sensors by role")
    roles = {imu.role: imu for imu in cfg.imus}
    out: dict[str, dict[str, KindNoise]] = {}
    chips: dict[str, str] = {}
    for role, d in sensors.items():
        where = f"{source}: sensors.{role}"
        if role not in roles:
            raise ConfigError(f"{where}: the bench has no {role}; allowed: {', '.join(roles)}")
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: expected a table")
        chip = d.get("chip")
        if chip != roles[role].chip:
            raise ConfigError(
                f"{where}.chip: {chip!r}, but the bench's {role} is a {roles[role].chip}: "
                "a profile of another chip"
            )
        chips[role] = chip
        kinds = {}
        for kind in KINDS:
            k = d.get(kind)
            if not isinstance(k, dict):
                raise ConfigError(f"{where}.{kind}: missing (expected the {kind}'s terms)")
            vals = []
            for term in TERMS:
                v = k.get(term)
                ok = (
                    isinstance(v, list)
                    and len(v) == 3
                    and all(
                        isinstance(x, int | float)
                        and not isinstance(x, bool)
                        and math.isfinite(x)
                        and x >= 0
                        for x in v
                    )
                )
                if not ok:
                    raise ConfigError(
                        f"{where}.{kind}.{term}: {v!r}; allowed: three finite numbers >= 0"
                    )
                vals.append(np.array(v, dtype=float))
            if not np.all(vals[0] > 0):
                raise ConfigError(
                    f"{where}.{kind}.white_noise_density: {k['white_noise_density']!r}; "
                    "allowed: three numbers > 0 (a sensor without noise is not a measurement)"
                )
            kinds[kind] = KindNoise(*vals)
        out[role] = kinds
    return NoiseProfile(source, chips, out)


def load_noise_profile(path: str | Path, cfg: BenchConfig) -> NoiseProfile:
    """Read and check ``--noise FILE``."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{p}: not JSON: {e.msg} at line {e.lineno}") from None
    return parse_noise_profile(doc, str(p), cfg)
