"""The `bench` CLI run as a child process, as a technician's shell runs it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = [sys.executable, "-m", "bench"]


def bench(
    *args: str,
    cwd: Path,
    env_extra: dict[str, str] | None = None,
    timeout: float = 180,
    **kw,
) -> subprocess.CompletedProcess:
    """``python -m bench ARGS`` in ``cwd`` with this checkout importable; text output."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env_extra or {}))
    return subprocess.run(
        [*BENCH, *args], cwd=cwd, capture_output=True, text=True, env=env, timeout=timeout, **kw
    )
