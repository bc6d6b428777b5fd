"""Shared pytest set-up.

Tests that need real hardware live in ``*_with_device.py`` files, carry the
``hardware`` marker and are skipped unless a device is named on the command line:

    pytest --i2c-bus 1            # IMUs on /dev/i2c-1
    pytest --dxl-port /dev/ttyUSB0 [--dxl-baud 57600] [--dxl-id 1]
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("modbench hardware")
    group.addoption("--i2c-bus", type=int, default=None, help="real I2C bus number to test on")
    group.addoption("--dxl-port", default=None, help="real Dynamixel port (e.g. /dev/ttyUSB0)")
    group.addoption("--dxl-baud", type=int, default=57600, help="baud rate of the real servo")
    group.addoption("--dxl-id", type=int, default=1, help="id of the real servo")


@pytest.fixture
def i2c_bus_number(request: pytest.FixtureRequest) -> int:
    n = request.config.getoption("--i2c-bus")
    if n is None:
        pytest.skip("no real I2C bus named (use --i2c-bus N)")
    return n


@pytest.fixture
def dxl_port(request: pytest.FixtureRequest) -> tuple[str, int, int]:
    port = request.config.getoption("--dxl-port")
    if port is None:
        pytest.skip("no real Dynamixel port named (use --dxl-port PATH)")
    return port, request.config.getoption("--dxl-baud"), request.config.getoption("--dxl-id")


# `bench run` and `bench calibrate` write an HTML report by default; the tests that are
# not about the report skip it (each costs seconds of matplotlib); test_report.py asks
os.environ.setdefault("MODBENCH_NO_REPORT", "1")
# every calibration goes into the history store: the tests' into a temporary one
os.environ.setdefault(
    "MODBENCH_HISTORY", os.path.join(tempfile.mkdtemp(prefix="modbench-history-"), "h.sqlite")
)


@dataclass
class SimSession:
    """One simulated session run in-process (``sim_session``): its plan, the file, the
    session's result and the live estimate (None when it did not finish)."""

    plan: Any
    out: Path
    result: Any
    estimate: Any


@pytest.fixture
def sim_session(tmp_path: Path) -> Callable[..., SimSession]:
    """Run a simulated carousel session of the default bench into ``tmp_path``, the way
    `bench run --sim` does (``bench.run.plan_session`` then ``run_session``), for the
    tests that misbehave around it: ``wrap_file`` makes the recorder write through a
    faulty file, ``realtime`` runs it on the wall clock (with real-time priority where
    permitted: what such a test checks is that the loop does not wait on *this*
    session's threads, while the machine may be busy with other work); the rest goes to
    ``run_session`` (``wrap_estimator``, ``extra_subscribers``) or, for ``estimate``, to
    both."""
    from bench.run import plan_session, run_session
    from common.config import load_config
    from recordings.writer import SessionRecorder

    def run(
        seconds: float,
        *,
        realtime: bool = False,
        name: str = "s.mcap",
        wrap_file: Callable[[Any], Any] | None = None,
        estimate: bool = True,
        **run_kw: Any,
    ) -> SimSession:
        plan = plan_session(
            load_config(),
            profile="carousel",
            duration_s=seconds,
            out=tmp_path / name,
            seed=None,
            sim=True,
            realtime=realtime,
            force=False,
            estimate=estimate,
            rt=realtime,
        )
        rec = SessionRecorder(plan.out, wrap_file=wrap_file) if wrap_file else None
        result, est = run_session(plan, recorder=rec, estimate=estimate, **run_kw)
        return SimSession(plan, plan.out, result, est)

    return run


def _module_scoped(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(
        defs and defs[-1].scope in ("module", "package", "session")
        for defs in info.name2fixturedefs.values()
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under xdist (`make test`: ``--dist loadgroup``): a module whose tests share a
    module-scoped fixture (a seeded simulation several tests assert on) is one group,
    so one worker computes it once; and the modules with a ``slow`` test go first, so
    the longest work starts early and the other worker fills in beside it."""
    by_module: dict[str, list[pytest.Item]] = {}
    for item in items:
        by_module.setdefault(item.module.__name__ if item.module else "", []).append(item)
    slow = {m for m, its in by_module.items() if any(i.get_closest_marker("slow") for i in its)}
    shared = {m for m, its in by_module.items() if any(_module_scoped(i) for i in its)}
    for m in shared:
        for item in by_module[m]:
            item.add_marker(pytest.mark.xdist_group(m))
    items.sort(key=lambda i: (i.module.__name__ if i.module else "") not in slow)
