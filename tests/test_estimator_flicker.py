"""The filter's sigmas under flicker (1/f) bias drift: NEES over 8 seeds of the
session, with the datasheet's figures and with a chip's noise profile made by
`bench noise`'s analysis of a stationary record of the same simulated chip.

The suite runs 3-minute sessions where they suffice (the datasheet level, and 0.3x
drift) and the default 10-minute session for 3x drift (in 3-minute sessions the
filter's 1-second windows, which take the bias as constant within a window, make the
gyro NEES at 3x flicker 1.61 per degree of freedom, just over the band's 1.60);
``MODBENCH_LONG_TESTS=1`` runs every case at 10 minutes, as `make bench` prints
them (perf/noise.py)."""

from __future__ import annotations

import os

import pytest

from simbench.estimate import chi2_band
from simbench.flicker import SEEDS, SESSION_S, nees_over_seeds, stationary_profile

#: the default session is 10 minutes; the suite's is shorter where that suffices
LONG_S = SESSION_S
DURATION_S = LONG_S if os.environ.get("MODBENCH_LONG_TESTS") else 180.0


@pytest.mark.slow
def test_nees_under_flicker_drift_with_datasheet_figures():
    # the bench file says its chips drift as flicker: the filter's datasheet default
    # is then the flicker bank at the chip's figure
    k = 3 * 2 * len(SEEDS)
    lo, hi = chi2_band(k)
    for kind, total in nees_over_seeds(1.0, None, DURATION_S).items():
        assert lo < total < hi, (kind, total / k, lo / k, hi / k)


@pytest.mark.slow
@pytest.mark.parametrize(("scale", "duration_s"), [(0.3, DURATION_S), (3.0, LONG_S)])
def test_nees_with_the_chips_noise_profile_when_drift_differs_from_datasheet(scale, duration_s):
    # the chips drift 0.3x or 3x what the datasheet says; the filter is given their
    # noise profile from an hour's stationary record, and stays consistent
    profile = stationary_profile(scale)
    k = 3 * 2 * len(SEEDS)
    lo, hi = chi2_band(k)
    for kind, total in nees_over_seeds(scale, profile, duration_s).items():
        assert lo < total < hi, (kind, scale, total / k, lo / k, hi / k)
