"""The live line's time left (`bench run`, `bench calibrate`): at the session's pace
measured from its first second, shown from then on, with a simulated session's pace."""

from __future__ import annotations

import re

from bench.cli import _Live, live_eta
from bench.session import Status


def test_the_time_left_is_the_session_time_left_at_its_wall_pace():
    assert live_eta(1.0, 30.0, 0.0, 1.0) == ""  # the first status: no pace yet
    assert live_eta(3.0, 30.0, 0.2, 1.0) == "2.7 s (10x real time)"  # 2 s in 0.2 s
    assert live_eta(11.0, 600.0, 10.0, 1.0) == "9:49"  # real time: no pace said
    assert live_eta(101.0, 600.0, 50.0, 1.0) == "4:10 (2.0x real time)"
    assert live_eta(30.0, 30.0, 2.0, 1.0) == ""  # done


def test_the_live_line_says_the_time_left_from_the_second_status(capsys):
    wall = [100.0]
    live = _Live(quiet=False, clock=lambda: wall[0])
    live.tty = False  # a log: a line every 10 %
    for k in range(1, 31):
        wall[0] += 0.1  # 1 s of session time in 0.1 s: a simulated session
        live(Status(float(k), 30.0, {"rotor": 1000 * k}, 0, 0.0, 6.0))
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) >= 9
    first, *rest = lines
    assert "ETA" not in first
    for line in rest:
        if "30.0/30" in line:
            continue
        elapsed = float(re.search(r"(\d+\.\d)/30 s", line).group(1))
        m = re.search(r"ETA (\d+\.\d) s \((\d+)x real time\)", line)
        assert m, line
        assert abs(float(m.group(1)) - (30 - elapsed) / 10) < 0.051
        assert m.group(2) == "10"
