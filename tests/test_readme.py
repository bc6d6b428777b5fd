"""The README's walk-through commands run as written (durations shortened)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("bench "):
                cmds.append(line)
    return cmds


def test_readme_sets_up_with_two_commands():
    text = (ROOT / "README.md").read_text()
    setup = text.split("## Set-up: two commands", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    lines = [ln.split("#")[0].strip() for ln in setup.strip().splitlines()]
    assert lines == ["make demo", "make test"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci and "make demo" in ci


def test_readme_walkthrough_runs(tmp_path):
    cmds = readme_commands()
    assert any(c.startswith("bench run --sim") for c in cmds)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for cmd in cmds:
        args = shlex.split(cmd)[1:]
        if args[0] == "run" and "--sim" not in args:
            # a real-bench example: run it on the built-in simulated bench instead
            args = ["run", "--sim", *(a for a in args[1:] if not a.endswith(".toml"))]
        # durations shortened; a stationary record keeps enough still time for bench noise
        short = "30s" if "stationary" in args else "5s"
        args = [re.sub(r"^\d+[mh]$", short, a) for a in args]
        redirect = None
        if ">" in args:  # `bench ... > FILE`: the shell's redirection, done here
            i = args.index(">")
            args, redirect = args[:i], args[i + 1]
        r = subprocess.run(
            [sys.executable, "-m", "bench", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, (cmd, r.stdout, r.stderr)
        if redirect is not None:
            (tmp_path / redirect).write_text(r.stdout)
