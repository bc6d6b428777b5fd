"""A chip's noise profile for the filter: `bench noise --json` output, given as
``--noise FILE`` to `bench run`, `bench replay` and `bench calibrate`.

What the filter takes from it, per sensor (by role) and kind, per axis: the white
noise N (the measurement noise of every window), the flicker coefficient B (the
bias-instability process, as a bank of Gauss-Markov states: ``FILTER_BANK_*``) and
the rate random walk K (the random walk of the constant bias state), each as
fitted. A drift term (B or K) the record did not resolve (its ``<term>_resolved``
false, its interval's low end 0, or neither given) is not taken as "no drift": a
short record's fit of it is often 0 or tiny, and the filter would then model almost
no drift and state biases many times too confident. Below ``MIN_DRIFT_RECORD_S`` of
still data (the profile's ``still_s``; unknown counts as short) an unresolved B makes
that sensor and kind's drift wander the datasheet's (``KindNoise.drift_from_datasheet``:
as without a profile) and an unresolved K is the datasheet's on that axis; from an
hour on, an unresolved B keeps its fit where > 0 (else its interval's upper end) and
an unresolved K is at least the datasheet's. The intervals' upper ends everywhere
make the sigmas too wide (NEES below the band: docs/estimator-model.md, *Bias model*).
``NoiseProfile.warnings`` has a line per sensor, kind and term naming the axes (the
CLI prints them on stderr, `bench replay --json` lists them under
``noise_profile_warnings``). Without a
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
from common.specs import CHIP_SPECS

FORMAT = "modbench noise 1"
KINDS = ("accel", "gyro")
TERMS = ("white_noise_density", "bias_instability", "rate_random_walk")
AXES = "xyz"
#: a still record shorter than this cannot show the drift the filter's bank models
#: over a session: its unresolved drift terms are the datasheet's (module docstring)
MIN_DRIFT_RECORD_S = 3600.0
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
    #: the record did not resolve B on some axis: the filter takes this sensor's drift
    #: wander from the datasheet (as without a profile) instead of ``bank()``
    drift_from_datasheet: bool = False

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
    #: one line per sensor, kind and drift term the record did not resolve (what the
    #: filter took instead)
    warnings: tuple[str, ...] = ()

    def scaled(self, factor: float) -> NoiseProfile:
        """The same profile with its drift (flicker, random walk) times ``factor``."""
        return NoiseProfile(
            self.source,
            self.chips,
            {
                r: {
                    k: KindNoise(
                        n.white, n.flicker * factor, n.random_walk * factor, n.drift_from_datasheet
                    )
                    for k, n in d.items()
                }
                for r, d in self.sensors.items()
            },
            self.warnings,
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
    warnings: list[str] = []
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
            vals, sheet_drift, lines = _unresolved_drift(d, k, kind, vals, chip)
            warnings += [f"{where}.{kind}.{line}" for line in lines]
            kinds[kind] = KindNoise(*vals, drift_from_datasheet=sheet_drift)
        out[role] = kinds
    return NoiseProfile(source, chips, out, tuple(warnings))


def _still_s(d: dict) -> float | None:
    s = d.get("still_s")
    ok = isinstance(s, int | float) and not isinstance(s, bool) and math.isfinite(s)
    return float(s) if ok else None


def _unresolved_drift(
    d: dict, k: dict, kind: str, vals: list[np.ndarray], chip: str
) -> tuple[list[np.ndarray], bool, list[str]]:
    """The profile's (N, B, K) of one sensor and kind with its unresolved drift terms
    replaced (module docstring), whether the drift wander is the datasheet's, and a
    warning line per term replaced."""
    still = _still_s(d)
    seen = f"{still:.0f} s" if still is not None else "an unknown length"
    short = still is None or still < MIN_DRIFT_RECORD_S
    vals = list(vals)
    lines = []
    sheet_drift = False
    for j, term in ((1, "bias_instability"), (2, "rate_random_walk")):
        flags = _unresolved(k, term)
        if not any(flags):
            continue
        where = f"{term}: not resolved on axis {_axes(flags)} by {seen} of still data"
        sheet = CHIP_SPECS[chip].si()[f"{kind}_random_walk"]
        if j == 1 and short:
            sheet_drift = True
            what = f"this sensor's {kind} drift wander is the datasheet's, as without --noise"
        elif j == 1:  # (the upper end of every unresolved axis is too wide: module doc)
            hi = np.array([_ci_high(k, term, i) for i in range(3)])
            vals[j] = np.where(np.asarray(flags) & (vals[j] <= 0), hi, vals[j])
            what = "its fit, or where that is 0 its interval's upper end"
        else:  # (an interval's upper end of K is many times too wide: the datasheet's)
            vals[j] = np.where(flags, np.maximum(vals[j], sheet), vals[j])
            what = f"at least the datasheet's {sheet:.3g} (SI) there"
        lines.append(f"{where} (its interval reaches 0): not taken as no drift: {what}")
    return vals, sheet_drift, lines


def _ci_high(k: dict, term: str, i: int) -> float:
    try:
        hi = float(k[f"{term}_ci"][i][1])
    except (TypeError, IndexError, KeyError, ValueError):
        return 0.0
    return hi if math.isfinite(hi) and hi >= 0 else 0.0


def _axes(flags: list[bool]) -> str:
    return ", ".join(AXES[i] for i, f in enumerate(flags) if f)


def _unresolved(k: dict, term: str) -> list[bool]:
    """Per axis, whether ``bench noise`` left ``term`` unresolved: ``<term>_resolved``
    false, or its interval's low end 0, or neither given (a hand-made file)."""
    resolved = k.get(f"{term}_resolved")
    ci = k.get(f"{term}_ci")
    out = []
    for i in range(3):
        res = resolved[i] if isinstance(resolved, list) and len(resolved) == 3 else None
        try:
            lo = float(ci[i][0])
        except (TypeError, IndexError, KeyError, ValueError):
            lo = None
        ok = (res is True or (res is None and lo is not None)) and (
            lo is None or (math.isfinite(lo) and lo > 0)
        )
        out.append(not ok)
    return out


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
