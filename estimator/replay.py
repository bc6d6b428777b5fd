"""The estimator on a recording: the same filter, fed the same blocks from the file."""

from __future__ import annotations

from pathlib import Path

from bench.config import BenchConfig, load_config, parse_config
from estimator.filter import BiasEstimator
from estimator.report import EstimateResult, result_from
from recordings.reader import Recording, iter_blocks, last_truth


def config_of(rec_meta: dict[str, dict[str, str]], path: Path) -> BenchConfig:
    """The bench config the session ran with (stored in its metadata)."""
    import json

    raw = rec_meta.get("session", {}).get("config")
    if raw is None:
        return load_config()
    return parse_config(json.loads(raw), f"{path} (recorded config)")


def replay(path: str | Path, model: str = "two-sensor", base: str = "still") -> EstimateResult:
    p = Path(path)
    state = Recording(p)
    # metadata precedes the data in a modbench file: peek at it first
    blocks = iter_blocks(p, state, truth=False)
    first = []
    for b in blocks:
        first.append(b)
        if "session" in state.metadata:
            break
    cfg = config_of(state.metadata, p)
    est = BiasEstimator(cfg, model=model, base=base)
    for b in first:
        est(b)
    for b in blocks:
        est(b)
    est.finish()
    final_truth = last_truth(state)
    truth = {}
    for imu in cfg.imus:
        t = final_truth.get(imu.name)
        if t is not None and t.n:
            truth[imu.role] = {"accel_bias": t.accel_bias[-1], "gyro_bias": t.gyro_bias[-1]}
    res = result_from(est, truth, session=str(p))
    return res
