"""Allan-variance terms of a MEMS sensor's noise, and flicker as a bank of Gauss-Markov
processes (IEEE Std 952-1997 annex C / IEEE 1293-2018; docs/estimator-model.md).

One axis of a rate sensor (gyro: rad/s; accelerometer: m/s^2) is described by:

* ``quantisation`` Q (gyro rad, accel m/s): ``AVAR = 3 Q^2 / tau^2``;
* ``white_noise_density`` N (rad/s/sqrt(Hz), m/s^2/sqrt(Hz)): ``AVAR = N^2 / tau``;
  the Allan deviation's value at tau = 1 s (the -1/2 slope line there). This is the
  IEEE coefficient of the *two-sided* rate PSD: one sample at rate fs has standard
  deviation ``N sqrt(fs)``. A datasheet's noise density is one-sided (its RMS noise
  is the density times sqrt(bandwidth), and the simulator draws
  ``ND sqrt(ODR / 2)`` per sample), so it is ``sqrt(2) N``
  (:data:`DATASHEET_PER_IEEE`);
* ``bias_instability`` B (rad/s, m/s^2): flicker (1/f) rate noise, one-sided PSD
  ``B^2 / (2 pi f)``, ``AVAR = (2 ln 2 / pi) B^2``: the Allan deviation's flat floor is
  ``0.664 B``, so B = floor / 0.664 (the IEEE convention; some tools quote the floor
  itself, 0.664 B, and call it bias instability);
* ``rate_random_walk`` K (rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz)): ``AVAR = K^2 tau / 3``;
* ``rate_ramp`` R (rad/s^2, m/s^3): ``AVAR = R^2 tau^2 / 2``.

Flicker has no finite-dimensional state model. Both the simulator and the filter
approximate it by a sum of first-order Gauss-Markov processes with correlation times
spaced evenly in log time: with ``m`` processes per decade each of variance
``B^2 ln(10^(1/m)) / pi``, the sum's Allan deviation is flat at ``0.664 B`` (with 3
per decade: to 5 % from 10 times the shortest correlation time up to a third of the
longest, to 1 % from 100 times the shortest up to a thirtieth of the longest)
(:func:`flicker_bank`).
"""

from __future__ import annotations

import math

import numpy as np

#: the flicker floor of the Allan deviation, in units of B: sqrt(2 ln 2 / pi)
FLICKER_FLOOR = math.sqrt(2 * math.log(2) / math.pi)

#: a datasheet's (one-sided) noise density per IEEE white-noise coefficient N
DATASHEET_PER_IEEE = math.sqrt(2.0)

#: the IEEE terms, in the order of :func:`term_basis`'s columns
TERMS = ("quantisation", "white_noise_density", "bias_instability", "rate_random_walk", "rate_ramp")


def term_basis(tau: np.ndarray) -> np.ndarray:
    """(len(tau), 5): the Allan variance of a unit coefficient of each of ``TERMS``."""
    t = np.asarray(tau, dtype=float)
    return np.column_stack(
        [3.0 / t**2, 1.0 / t, np.full_like(t, FLICKER_FLOOR**2), t / 3.0, t**2 / 2.0]
    )


def term_avar(tau: np.ndarray, coeffs: dict[str, float]) -> np.ndarray:
    """Allan variance of the IEEE terms ``coeffs`` (name -> coefficient, SI) at tau."""
    b = term_basis(tau)
    c = np.array([float(coeffs.get(k, 0.0)) ** 2 for k in TERMS])
    return b @ c


def gm_avar(tau: np.ndarray, sigma: float, corr: float) -> np.ndarray:
    """Allan variance of a first-order Gauss-Markov process (variance sigma^2, time corr)."""
    x = np.asarray(tau, dtype=float) / corr
    return sigma**2 * (2 / x) * (1 - (3 - 4 * np.exp(-x) + np.exp(-2 * x)) / (2 * x))


def flicker_bank(
    b: float, shortest_s: float, longest_s: float, per_decade: float
) -> tuple[np.ndarray, np.ndarray]:
    """(correlation times, sigmas) of Gauss-Markov processes whose sum is flicker of
    coefficient ``b`` between about 10 ``shortest_s`` and ``longest_s`` / 3.

    The times are spaced evenly in log from ``shortest_s`` to ``longest_s`` (at least
    two); each process has variance ``b^2 ln(r) / pi`` for the spacing ratio ``r``.
    """
    if not (0 < shortest_s < longest_s) or per_decade <= 0:
        raise ValueError("flicker_bank: need 0 < shortest_s < longest_s, per_decade > 0")
    n = max(2, int(round(math.log10(longest_s / shortest_s) * per_decade)) + 1)
    taus = np.geomspace(shortest_s, longest_s, n)
    ratio = taus[1] / taus[0]
    sigma = abs(b) * math.sqrt(math.log(ratio) / math.pi)
    return taus, np.full(n, sigma)
