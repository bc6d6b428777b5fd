"""Allan deviation of still sensor data, and the IEEE 952/1293 terms fitted to it.

The curve: overlapping Allan deviation (``allantools.oadev``) of each axis at octave
spacing of the averaging time, from one or several still stretches of samples; the
stretches are pooled (each tau's Allan variance is the mean over every stretch's
terms, weighted by their counts; its equivalent degrees of freedom the sum of the
stretches', as for independent records). Each point's confidence interval comes
from its EDF (``allantools.edf_greenhall``, for the noise type that dominates at
that tau in the fitted model) through the chi-square distribution
(``allantools.confidence_interval``).

The fit: the Allan variance is linear in the squares of the IEEE terms
(``common.noise_model``), so the five coefficients come from a non-negative weighted
least-squares fit of the variance, each point weighted by its own standard error
``model * sqrt(2 / EDF)`` (iterated: the weights and the EDFs' noise types come from
the fit). White noise, bias instability and rate random walk are always fitted;
quantisation and rate ramp only when they lower the fit's chi-square by more than
``OPTIONAL_CHI2`` (else they are 0, with an upper bound). Taus shorter than
``MIN_TAU_SAMPLES`` sample periods or ``MIN_TAU_S`` are left out: a real chip's
digital low-pass filter correlates neighbouring samples (and the simulator's flicker
is flat only from 0.05 s).

A term's confidence interval: the term is read where it is best seen, at the tau
whose Allan variance pins it down best (the smallest relative standard error of the
variance divided by the term's share of the model there); its interval is that
point's chi-square interval on its measured Allan variance, less the other terms'
part of the model there, each of them at the end of its own (first-pass) interval
that widens this one (so a term the fit traded against another is not claimed); the
fitted value, which draws on every tau, widens it if it falls outside. A term whose
interval reaches zero is *not resolved* by the record: only its upper bound means
something, and a warning says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.noise_model import TERMS, term_basis

#: the shortest tau used in the fit: this many sample periods, and at least MIN_TAU_S
MIN_TAU_SAMPLES = 10
MIN_TAU_S = 0.1
#: the default confidence level of the intervals (two-sided)
CI_LEVEL = 0.95
#: a tau point needs at least this many EDF to enter the fit
MIN_EDF = 1.0
#: the terms always fitted; the optional ones enter only when the curve demands them
#: (MEMS rate outputs rarely show angle quantisation; a ramp needs a long record): a
#: free quantisation term trades against white noise at the shortest taus
CORE_TERMS = ("white_noise_density", "bias_instability", "rate_random_walk")
OPTIONAL_TERMS = ("quantisation", "rate_ramp")
#: how much an optional term must lower the fit's chi-square (the points at
#: neighbouring taus are correlated, so this is well above chi-square(1)'s 99.9 %)
OPTIONAL_CHI2 = 25.0
#: noise type (allantools' alpha, frequency-data convention) that each term is
ALPHA = {
    "quantisation": 2,  # white phase (angle) noise
    "white_noise_density": 0,  # white frequency (rate) noise
    "bias_instability": -1,  # flicker frequency noise
    "rate_random_walk": -2,  # random-walk frequency noise
    "rate_ramp": -2,  # (no Greenhall type of its own: the nearest, random walk)
}


def _allantools():
    try:
        import allantools
    except ImportError:  # pragma: no cover - installed with the [noise] extra
        raise RuntimeError("bench noise needs allantools: pip install 'modbench[noise]'") from None
    return allantools


@dataclass
class AllanCurve:
    """One axis's overlapping Allan deviation at octave taus."""

    tau_s: np.ndarray  # (k,)
    avar: np.ndarray  # (k,) Allan variance, units^2
    count: np.ndarray  # (k,) number of second differences behind each point
    n_phase: np.ndarray  # (k,) phase points of the stretches that reach each tau
    stretches: list[int] = field(default_factory=list)  # samples per stretch
    edf: np.ndarray | None = None  # (k,) after the fit: equivalent degrees of freedom

    @property
    def adev(self) -> np.ndarray:
        return np.sqrt(self.avar)


def octave_taus(n_max: int, fs: float) -> np.ndarray:
    """Octave-spaced averaging factors m = 1, 2, 4, ... up to a tenth of ``n_max``."""
    top = max(1, n_max // 10)
    return np.array([2**i for i in range(int(math.log2(top)) + 1)], dtype=float) / fs


def allan_curve(stretches: list[np.ndarray], fs: float) -> AllanCurve:
    """The pooled overlapping Allan variance of one axis's still stretches (rate data,
    one 1-D array per stretch, sampled at fs)."""
    at = _allantools()
    stretches = [np.asarray(s, dtype=float) for s in stretches if len(s) > 2]
    if not stretches:
        raise ValueError("no still samples to compute an Allan deviation from")
    n_max = max(len(s) for s in stretches)
    taus = octave_taus(n_max, fs)
    sums = np.zeros(taus.size)
    cnt = np.zeros(taus.size)
    nph = np.zeros(taus.size)
    for s in stretches:
        ok = taus * fs <= (len(s) - 1) / 2
        if not ok.any():
            continue
        t_out, adev, _err, n = at.oadev(s, rate=fs, data_type="freq", taus=taus[ok])
        idx = np.searchsorted(taus, t_out * (1 - 1e-9))
        sums[idx] += adev**2 * n
        cnt[idx] += n
        nph[idx] += len(s) + 1
    keep = cnt > 0
    return AllanCurve(
        tau_s=taus[keep],
        avar=sums[keep] / cnt[keep],
        count=cnt[keep],
        n_phase=nph[keep],
        stretches=[len(s) for s in stretches],
    )


@dataclass
class TermFit:
    """The IEEE terms of one axis (SI coefficients), with confidence intervals."""

    coeffs: dict[str, float]
    ci: dict[str, tuple[float, float]]
    resolved: dict[str, bool]
    read_at_s: dict[str, float]  # the tau each term's interval was read at


def _edf(curve: AllanCurve, alpha: np.ndarray, fs: float) -> np.ndarray:
    at = _allantools()
    out = np.empty(curve.tau_s.size)
    for k, (tau, a) in enumerate(zip(curve.tau_s, alpha, strict=True)):
        m = int(round(tau * fs))
        # one stretch's N: the stretches are pooled, so their EDFs add; approximated by
        # the EDF of one record with all the phase points (the same within a few %
        # while each stretch is much longer than tau)
        n = int(curve.n_phase[k])
        out[k] = float(at.edf_greenhall(alpha=int(a), d=2, m=m, N=n, overlapping=True))
    return out


def _nnls(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.optimize import nnls  # allantools brings scipy

    return nnls(A, b)[0]


def _fit_with_optional(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """NNLS of the core terms, plus each optional term that the curve demands (its
    chi-square drop above ``OPTIONAL_CHI2``): (coefficients squared, columns used)."""
    cols = [TERMS.index(t) for t in CORE_TERMS]

    def fit(cs: list[int]) -> tuple[np.ndarray, float]:
        c = np.zeros(A.shape[1])
        c[cs] = _nnls(A[:, cs], b)
        return c, float(np.sum((A @ c - b) ** 2))

    c2, chi2 = fit(cols)
    for t in OPTIONAL_TERMS:
        trial = [*cols, TERMS.index(t)]
        c_t, chi2_t = fit(trial)
        if chi2 - chi2_t > OPTIONAL_CHI2:
            cols, c2, chi2 = trial, c_t, chi2_t
    return c2, cols


def fit_terms(curve: AllanCurve, fs: float, ci_level: float = CI_LEVEL) -> TermFit:
    """Fit the five IEEE terms to one axis's curve (see the module docstring);
    intervals at ``ci_level`` (two-sided)."""
    at = _allantools()
    use = curve.tau_s >= max(MIN_TAU_SAMPLES / fs, MIN_TAU_S) - 1e-12
    if use.sum() < 3:
        use = np.ones(curve.tau_s.size, bool)
    tau = curve.tau_s[use]
    avar = curve.avar[use]
    basis = term_basis(tau)
    # start: white noise everywhere, weights from the measured variance
    alpha = np.zeros(tau.size)
    model = avar.copy()
    sub = AllanCurve(tau, avar, curve.count[use], curve.n_phase[use])
    cols = [TERMS.index(t) for t in CORE_TERMS]
    for _ in range(3):
        edf = np.maximum(_edf(sub, alpha, fs), 1e-3)
        sd = model * np.sqrt(2.0 / edf)
        ok = edf >= MIN_EDF
        c2, cols = _fit_with_optional(basis[ok] / sd[ok, None], avar[ok] / sd[ok])
        model = np.maximum(basis @ c2, 1e-300)
        share = basis * c2 / model[:, None]
        alpha = np.array([ALPHA[TERMS[j]] for j in share.argmax(axis=1)])
    edf = np.maximum(_edf(sub, alpha, fs), 1e-3)
    curve.edf = np.full(curve.tau_s.size, np.nan)
    curve.edf[use] = edf
    ratios = [at.confidence_interval(1.0, e, ci=ci_level) for e in edf]
    lo_r = np.array([r[0] for r in ratios]) ** 2  # deviation -> variance ratios
    hi_r = np.array([r[1] for r in ratios]) ** 2
    rel_sd = np.sqrt(2.0 / edf)
    at_k = []
    for j in range(len(TERMS)):
        share = basis[:, j] * c2[j] / model
        score = np.where(share > 0, rel_sd / np.maximum(share, 1e-300), np.inf)
        if np.isfinite(score).any():
            at_k.append(int(np.argmin(score)))
        else:  # the fit put nothing in this term: where the least of it could hide
            at_k.append(int(np.argmin((hi_r - 1) * model / basis[:, j])))
    # first pass: the other terms at their fitted values; second: at the ends of their
    # first-pass intervals that widen this one (a term the fit traded against another,
    # as flicker against random walk in a short record, is not resolved by the trade)
    others_lo = others_hi = [model[k] - basis[k, j] * c2[j] for j, k in enumerate(at_k)]
    for _pass in range(2):
        bounds = []
        for j, k in enumerate(at_k):
            v_lo = max(avar[k] * lo_r[k] - others_hi[j], 0.0)
            v_hi = max(avar[k] * hi_r[k] - others_lo[j], 0.0)
            bounds.append((v_lo / basis[k, j], v_hi / basis[k, j]))  # coefficient^2
        if _pass == 0:
            # (an optional term left out of the fit stays out: 0 at both ends)
            fitted = np.isin(np.arange(len(TERMS)), cols)
            c_lo = np.array([min(b[0], c2[j]) for j, b in enumerate(bounds)]) * fitted
            c_hi = np.array([max(b[1], c2[j]) for j, b in enumerate(bounds)]) * fitted
            others_lo = [float(basis[k] @ c_lo - basis[k, j] * c_lo[j]) for j, k in enumerate(at_k)]
            others_hi = [float(basis[k] @ c_hi - basis[k, j] * c_hi[j]) for j, k in enumerate(at_k)]
    coeffs, ci, resolved, read_at = {}, {}, {}, {}
    for j, name in enumerate(TERMS):
        coeffs[name] = math.sqrt(c2[j])
        lo, hi = math.sqrt(bounds[j][0]), math.sqrt(bounds[j][1])
        # the fit draws on every tau, so it may fall just outside the one point's interval
        ci[name] = (min(lo, coeffs[name]), max(hi, coeffs[name]))
        resolved[name] = bool(bounds[j][0] > 0)
        read_at[name] = float(tau[at_k[j]])
    return TermFit(coeffs, ci, resolved, read_at)
