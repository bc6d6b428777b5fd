"""The estimator on recordings: the same filter, fed the same blocks from the files.

One file gives the same numbers as the live estimator of that session. Several
files of the same sensors, each a session with the bench set up differently (say
the axis up, then down), are estimated together: the sensors' biases and geometry
carry from one session to the next (see ``BiasEstimator.next_session``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path

from common.config import BenchConfig, ConfigError, parse_config
from estimator.filter import DEFAULT_GAP_S, BiasEstimator, base_model_for
from estimator.noise_profile import load_noise_profile
from estimator.passive import PassiveNotApplicableError
from estimator.report import EstimateResult, result_from
from estimator.truth import truth_of
from recordings.reader import NotARecordingError, Recording, iter_blocks, last_truth
from recordings.schemas import TOPIC_TILT


def config_of(rec_meta: dict[str, dict[str, str]], path: Path) -> BenchConfig:
    """The bench config the session ran with (stored in its metadata)."""
    raw = rec_meta.get("session", {}).get("config")
    if raw is None:
        raise NotARecordingError(f"{path}: no bench config recorded in the file's metadata")
    try:
        doc = json.loads(raw)
    except (ValueError, RecursionError):
        raise NotARecordingError(
            f"{path}: the recorded bench config (metadata session.config) is not JSON"
        ) from None
    if not isinstance(doc, dict):
        raise NotARecordingError(
            f"{path}: the recorded bench config (metadata session.config) is not a table"
        )
    try:
        return parse_config(doc, f"{path} (recorded config)")
    except (RecursionError, OverflowError) as e:
        raise NotARecordingError(
            f"{path}: the recorded bench config cannot be used ({e})"
        ) from None


def problems_of(p: Path, state: Recording) -> str | None:
    """What is wrong with a recording that was read: damage, or cut short (None: fine)."""
    if state.damage:
        return f"{p}: {state.damage}; estimated on the clean part before it"
    if not state.complete:
        why = f" ({state.error})" if state.error else ""
        return (
            f"{p}: unfinished (no footer: the session did not end cleanly){why}; "
            "estimated on what was written"
        )
    return None


def _open(p: Path) -> tuple[Recording, BenchConfig, Iterator[object], list[object]]:
    state = Recording(p)
    # metadata precedes the data in a modbench file: read up to it first
    blocks = iter_blocks(p, state, truth=False)
    first: list[object] = []
    for b in blocks:
        first.append(b)
        if "session" in state.metadata:
            break
    return state, config_of(state.metadata, p), blocks, first


def _gap_s(prev: Recording, nxt: Recording) -> tuple[float, str]:
    """Time between two sessions: recorded (a simulated pause), from their wall-clock
    starts, or the default."""
    try:  # `bench calibrate` turning a simulated bench over records its pause
        pause = float(json.loads(nxt.metadata["session"]["pause_before_s"]))
        if 0 <= pause < 1e9:
            return pause, "recorded"
    except (KeyError, ValueError, TypeError):
        pass
    try:
        a = int(prev.metadata["session"]["wall_time_ns"])
        b = int(nxt.metadata["session"]["wall_time_ns"])
        # how long it really ran (an interrupted session ran less than planned)
        dur = float(
            json.loads(prev.metadata.get("session_end", {}).get("elapsed_s", "null"))
            or json.loads(prev.metadata["session"]["duration_s"])
        )
        simulated = json.loads(prev.metadata["session"].get("simulated", "false"))
    except (KeyError, ValueError):
        return DEFAULT_GAP_S, "not recorded"
    gap = (b - a) * 1e-9 - dur
    if simulated or gap < 0:  # virtual time has no wall-clock gap to speak of
        return DEFAULT_GAP_S, "assumed"
    return gap, "from the wall-clock starts"


def _check_same_world(opened: list) -> None:
    """Simulated sessions of different seeds are different simulated sensors."""
    seeds = {}
    for p, state, _cfg, _blocks, _first in opened:
        # (metadata records carry no CRC: a damaged value is named, not a traceback)
        if state.meta_json("session", "simulated", False):
            seeds[p] = state.meta_json("session", "seed")
    if len(set(seeds.values())) > 1:
        listed = ", ".join(f"{p} (seed {s})" for p, s in seeds.items())
        raise ConfigError(
            f"{listed}: different simulated sensors; they cannot be estimated together"
        )


def _progress_of(progress, path: Path, state: Recording, index: int, count: int):
    """A per-block callback telling ``progress`` the fraction done, by session time."""
    if progress is None:
        return None
    try:
        total_ns = float(json.loads(state.metadata["session"]["duration_s"])) * 1e9
    except (KeyError, ValueError, TypeError):
        return None
    t0: list[int] = []

    def tick(b: object) -> None:
        t = getattr(b, "t_ns", None)
        if t is None or not len(t):
            return
        if not t0:
            t0.append(int(t[0]))
        frac = min(max((int(t[-1]) - t0[0]) / total_ns, 0.0), 1.0) if total_ns > 0 else 0.0
        progress(f"{path.name}", (index + frac) / count)

    return tick


def replay(
    paths: str | Path | list[str | Path],
    model: str = "two-sensor",
    base: str | None = None,
    passive: bool = False,
    problems: list[str] | None = None,
    progress: Callable[[str, float], None] | None = None,
    on_estimate: Callable[..., None] | None = None,
    noise: str | Path | None = None,
    notes: list[str] | None = None,
) -> EstimateResult:
    """Estimate from one recording, or several of the same sensors in order.

    ``passive``: without the encoder's reads (the rotor's turn from the two gyros:
    ``estimator.passive``), so active and passive compare on the same data.
    ``progress(what, fraction)`` is told how far it is (by session time);
    ``on_estimate(file_index, kind, t_ns, names, x, sigma)`` gets the filter's state
    after each window of its first pass (what the live filter records).
    ``noise``: a noise profile file (`bench noise --json`) for the filter; what it
    could not resolve (``NoiseProfile.warnings``) goes to ``notes``.

    A damaged file is estimated on its clean prefix (reading stops at the damage)
    and an unfinished one on what was written; each such file adds a line to
    ``problems`` (the caller must say so: the estimate is of less than the file)."""
    files = [Path(p) for p in (paths if isinstance(paths, list) else [paths])]
    if not files:
        raise ValueError("no recording given")
    seen: dict[Path, Path] = {}
    for p in files:
        r = p.resolve()
        if r in seen:
            raise ConfigError(f"{p}: given twice (as {seen[r]}): a session counts once")
        seen[r] = p
    opened = [(p, *_open(p)) for p in files]
    # one base model for all: moving if any session's bench says its base moves
    if base is None:
        base = "moving" if any(base_model_for(o[2]) == "moving" for o in opened) else "still"
    _check_same_world(opened)
    profile = load_noise_profile(noise, opened[0][2]) if noise is not None else None
    if profile is not None and notes is not None:
        notes.extend(profile.warnings)
    est: BiasEstimator | None = None
    prev: Recording | None = None
    state = None
    cfg = None
    current = [0]  # the file the filter is on (for on_estimate)
    for idx, (p, state, cfg, blocks, first) in enumerate(opened):
        current[0] = idx
        try:
            if est is None:
                est = BiasEstimator(
                    cfg,
                    model=model,
                    base=base,
                    passive=passive,
                    on_estimate=None
                    if on_estimate is None
                    else (lambda *a: on_estimate(current[0], *a)),
                    noise=profile,
                )
            else:
                est.next_session(cfg, _gap_s(prev, state)[0])
        except ValueError as e:
            raise ConfigError(f"{p}: {e}") from None
        for b in first:
            est(b)
        tick = _progress_of(progress, p, state, idx, len(opened))
        for k, b in enumerate(blocks):
            est(b)
            if tick is not None and k % 500 == 0:
                tick(b)
        if not any(t.startswith("/imu/") and t not in state.foreign for t in state.message_counts):
            why = f" ({state.error})" if state.error else ""
            skipped = [f"{t}: {w}" for t, w in state.foreign.items() if t.startswith("/imu/")]
            if skipped:
                why += "; skipped channels: " + "; ".join(skipped)
            raise NotARecordingError(f"{p}: no IMU samples to estimate from{why}")
        if cfg.tilt is not None and not state.message_counts.get(TOPIC_TILT):
            raise NotARecordingError(
                f"{p}: a two-axis recording (its bench has [tilt]) without tilt reads "
                f"({TOPIC_TILT}): nothing tells where the plate was"
            )
        prev = state
        problem = problems_of(p, state)
        if problem is not None and problems is not None:
            problems.append(problem)
    try:
        est.finish()
    except PassiveNotApplicableError as e:
        raise ConfigError(f"{', '.join(str(p) for p in files)}: {e}") from None
    final_truth = last_truth(state)
    truth = {}
    for imu in cfg.imus:
        t = final_truth.get(imu.name)
        if t is not None and t.n:
            truth[imu.role] = {"accel_bias": t.accel_bias[-1], "gyro_bias": t.gyro_bias[-1]}
    consts = state.metadata.get("truth")
    if truth and consts:  # simulation: the geometry's truth too (the last session's world)
        try:
            parsed = {k: json.loads(v) for k, v in consts.items()}
        except (TypeError, ValueError):
            parsed = None  # a damaged truth entry: report without it
        if parsed is not None:
            truth = truth_of(est, parsed, truth)
    return result_from(est, truth, session=", ".join(str(p) for p in files))
