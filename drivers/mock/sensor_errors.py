"""The error model of one simulated IMU, drawn once per sensor from a seed.

What a MEMS sensor gets wrong, with the chip's datasheet figures as defaults
(``common.specs``), each overridable per IMU in the config's
``[simulation.imu.<name>]`` table:

* turn-on bias, uniform within the datasheet's offset bound (per axis: the
  MPU-6050's Z bound is its own, 80 mg against 50);
* bias instability: a first-order Gauss-Markov process whose Allan-deviation peak
  equals the configured instability (``sigma = B / GM_ADEV_PEAK``), correlation
  time ``bias_correlation_s``;
* flicker (1/f) bias noise of IEEE coefficient ``B`` (Allan floor ``0.664 B``), when
  ``[simulation] bias_drift`` is ``flicker`` (instead of the Gauss-Markov wander) or
  ``both``: a sum of Gauss-Markov processes, three per decade of correlation time from
  ``FLICKER_SHORTEST_S`` to ``FLICKER_LONGEST_S`` (``common.noise_model``), on knots
  ``FLICKER_KNOT_S`` apart, so its Allan deviation is flat to 5 % from 0.05 s to 3
  days (to 1 % from 0.5 s to 8 hours); the processes faster than ``FLICKER_BIAS_S``
  change within one estimator window: they are in the readings, but the truth
  block's bias leaves them out (the slowly varying part is what a bias is);
  its level is the chip's ``*_flicker_*`` figure;
* bias random walk (rate random walk), ``K`` per sqrt(s);
* ``[simulation] drift_scale`` multiplies the Gauss-Markov, flicker and random-walk
  figures (0.3 and 3 make a chip drift less or more than its datasheet says);
* temperature: a warm-up curve ``T = ambient + dT (1 - exp(-(t + t_on)/tau))`` and a
  bias temperature coefficient per axis, uniform within the datasheet bound (per
  axis, as the turn-on bias);
* white noise at the datasheet noise density, flat to Nyquist: the standard
  deviation of one sample is ``ND * sqrt(ODR / 2)``;
* scale-factor and cross-axis errors: a matrix ``I + S`` applied to the truth;
* mount misalignment: the true mount is the nominal one turned by a small rotation
  (``misalignment_deg`` 1-sigma per axis), drawn per sensor;
* oscillator error: the chip's true ODR is ``nominal * (1 + odr_error)``.

Quantisation and range clipping belong to the chip's ADC: the fake chips apply them.

Error-model levels (``[simulation] error_model``): ``realistic`` (all of the
above), ``noise-only`` (biases, drift and noise but perfect geometry, scale and
clock), ``ideal`` (no sensor errors at all; the chip's ADC still quantises, so
a quantity below one LSB, such as Earth rate on a +-500 dps gyro, reads as zero).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from common.noise_model import flicker_bank
from common.site import small_rotation
from common.specs import DEG, DPH, G0, GM_ADEV_PEAK, ChipSpec

#: spacing of the knots on which the slow bias processes are generated and then
#: linearly interpolated to sample times; their spectra have no power at this scale
BIAS_KNOT_S = 0.5
#: the simulated flicker's band of Gauss-Markov correlation times, and their density
FLICKER_SHORTEST_S = 0.005
FLICKER_KNOT_S = 0.005
#: knots generated at once (phi^-k stays far inside float range for k this small)
FLICKER_CHUNK = 64
#: knots generated per extension (a multiple of FLICKER_CHUNK)
FLICKER_BATCH = 16 * FLICKER_CHUNK
#: the bank's processes faster than this run on FLICKER_KNOT_S knots, the rest on
#: BIAS_KNOT_S knots (their correlation times are at least 10 knots long)
FLICKER_FAST_S = 10 * BIAS_KNOT_S
#: flicker processes faster than this are noise, not bias: the truth block's bias
#: leaves them out (they change within one estimator window; the sensor's readings
#: have them all)
FLICKER_BIAS_S = 0.3
FLICKER_LONGEST_S = 1e6
FLICKER_PER_DECADE = 3


@dataclass(frozen=True)
class ErrorParams:
    """One sensor's drawn error parameters, SI units."""

    accel_turn_on: np.ndarray  # (3,) m/s^2
    gyro_turn_on: np.ndarray  # (3,) rad/s
    accel_gm_sigma: float  # m/s^2
    gyro_gm_sigma: float  # rad/s
    accel_rw: float  # m/s^2 per sqrt(s)
    gyro_rw: float  # rad/s per sqrt(s)
    corr_s: float
    accel_tempco: np.ndarray  # (3,) m/s^2 per degC
    gyro_tempco: np.ndarray  # (3,) rad/s per degC
    accel_noise_sigma: float  # m/s^2 per sample
    gyro_noise_sigma: float  # rad/s per sample
    accel_scale: np.ndarray  # (3, 3): I + S
    gyro_scale: np.ndarray  # (3, 3)
    misalignment: np.ndarray  # (3, 3): true mount = nominal @ misalignment
    odr_error: float
    ambient_c: float
    warmup_delta_c: float
    warmup_tau_s: float
    powered_before_s: float
    reference_c: float = 25.0  # temperature at which the tempco term is zero
    accel_flicker: float = 0.0  # m/s^2, flicker coefficient B (0: no flicker)
    gyro_flicker: float = 0.0  # rad/s


def draw_errors(
    spec: ChipSpec,
    odr_hz: float,
    level: str,
    overrides: Mapping[str, float],
    rng: np.random.Generator,
    bias_drift: str = "gauss-markov",
    drift_scale: float = 1.0,
    noise_rates_hz: tuple[float, float] | None = None,
) -> ErrorParams:
    """Draw one sensor's errors from the chip spec, config overrides and an RNG.

    ``bias_drift`` and ``drift_scale``: the ``[simulation]`` keys of those names.
    ``noise_rates_hz``: (accel, gyro) rates the chip samples its sensing element at,
    when not ``odr_hz`` (a chip that filters and decimates: the fake MPU-6050): the
    white noise of one sample is drawn for those."""
    o = dict(overrides)

    def fig(name: str) -> float:
        return float(o.get(name, getattr(spec, name)))

    realistic = level == "realistic"
    ideal = level == "ideal"
    on = 0.0 if ideal else 1.0
    geo = 1.0 if realistic else 0.0

    def uni(bound: float, shape: int | tuple[int, ...] = 3) -> np.ndarray:
        return rng.uniform(-bound, bound, size=shape)

    # draw everything unconditionally so the stream (and so other draws) do not
    # depend on the level: switching a level off changes only that term
    def axes(name: str, z_name: str) -> np.ndarray:
        """Per-axis bounds: the datasheet's (Z its own where it has one); an override of
        the figure sets all three axes, one of its Z figure the Z axis."""
        b = np.array(spec.per_axis(name))
        if name in o:
            b[:] = float(o[name])
        if z_name in o:
            b[2] = float(o[z_name])
        return b

    a_on = uni(axes("accel_turn_on_mg", "accel_turn_on_z_mg") * 1e-3 * G0)
    g_on = uni(fig("gyro_turn_on_dps") * DEG)
    a_tc = uni(axes("accel_tempco_mg_per_c", "accel_tempco_z_mg_per_c") * 1e-3 * G0)
    g_tc = uni(fig("gyro_tempco_dps_per_c") * DEG)
    sf = fig("scale_error_pct") * 1e-2
    ca = fig("cross_axis_pct") * 1e-2
    a_s = np.diag(uni(sf)) + (uni(ca, (3, 3)) * (1 - np.eye(3)))
    g_s = np.diag(uni(sf)) + (uni(ca, (3, 3)) * (1 - np.eye(3)))
    mis = rng.normal(0.0, math.radians(o.get("misalignment_deg", 0.3)), size=3)
    odr_err = float(rng.uniform(-1, 1) * fig("odr_error_pct") * 1e-2)
    a_nyq, g_nyq = (math.sqrt(r / 2.0) for r in (noise_rates_hz or (odr_hz, odr_hz)))
    drift = on * drift_scale
    gm_on = drift if bias_drift in ("gauss-markov", "both") else 0.0
    fl_on = drift if bias_drift in ("flicker", "both") else 0.0
    return ErrorParams(
        accel_turn_on=on * a_on,
        gyro_turn_on=on * g_on,
        accel_gm_sigma=gm_on * fig("accel_bias_instability_ug") * 1e-6 * G0 / GM_ADEV_PEAK,
        gyro_gm_sigma=gm_on * fig("gyro_bias_instability_dph") * DPH / GM_ADEV_PEAK,
        accel_rw=drift * fig("accel_random_walk_ug_rts") * 1e-6 * G0,
        gyro_rw=drift * fig("gyro_random_walk_dph_rts") * DPH,
        corr_s=fig("bias_correlation_s"),
        accel_tempco=on * a_tc,
        gyro_tempco=on * g_tc,
        accel_noise_sigma=on * fig("accel_noise_density_ug") * 1e-6 * G0 * a_nyq,
        gyro_noise_sigma=on * fig("gyro_noise_density_mdps") * 1e-3 * DEG * g_nyq,
        accel_scale=np.eye(3) + geo * a_s,
        gyro_scale=np.eye(3) + geo * g_s,
        misalignment=small_rotation(geo * mis),
        odr_error=geo * odr_err,
        ambient_c=float(o.get("ambient_c", 25.0)),
        warmup_delta_c=float(o.get("warmup_delta_c", 3.0)) * on,
        warmup_tau_s=float(o.get("warmup_tau_s", 300.0)),
        powered_before_s=float(o.get("powered_before_s", 900.0)),
        accel_flicker=fl_on * fig("accel_flicker_ug") * 1e-6 * G0,
        gyro_flicker=fl_on * fig("gyro_flicker_dph") * DPH,
    )


class BiasProcess:
    """Gauss-Markov + random walk bias of 6 axes (accel xyz, gyro xyz), on knots.

    Generated forward in time on a grid of ``BIAS_KNOT_S`` and linearly interpolated
    to sample times; asking for earlier times than already forgotten is an error.
    """

    def __init__(self, p: ErrorParams, rng: np.random.Generator, t0_s: float = 0.0) -> None:
        self.dt = BIAS_KNOT_S
        self.phi = math.exp(-self.dt / p.corr_s)
        gm = np.array([p.accel_gm_sigma] * 3 + [p.gyro_gm_sigma] * 3)
        rw = np.array([p.accel_rw] * 3 + [p.gyro_rw] * 3)
        self.gm_step = gm * math.sqrt(1 - self.phi**2)
        self.rw_step = rw * math.sqrt(self.dt)
        self.rng = rng
        self.t0 = t0_s
        # start in the stationary distribution of the GM part, random walk at zero
        self._gm_last = gm * rng.standard_normal(6)
        self._rw_last = np.zeros(6)
        self._knots = np.zeros((256, 6))  # GM + RW at knots _first .. _first + _n - 1
        self._knots[0] = self._gm_last
        self._n = 1
        self._first = 0  # absolute knot number of row 0

    def _extend_to(self, k_last: int) -> None:
        have = self._first + self._n - 1
        if k_last <= have:
            return
        n = k_last - have
        if self._n + n > self._knots.shape[0]:
            grown = np.zeros((max(2 * self._knots.shape[0], self._n + n), 6))
            grown[: self._n] = self._knots[: self._n]
            self._knots = grown
        w = self.rng.standard_normal((n, 2, 6))
        gm, rw = self._gm_last, self._rw_last
        out = self._knots[self._n : self._n + n]
        for i in range(n):  # one step per knot: cheap (2 knots per simulated second)
            gm = self.phi * gm + self.gm_step * w[i, 0]
            rw = rw + self.rw_step * w[i, 1]
            out[i] = gm + rw
        self._gm_last, self._rw_last = gm, rw
        self._n += n

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """(n, 6) bias wander (GM + random walk) at times t_s."""
        t = np.asarray(t_s, dtype=float)
        if t.size == 0:
            return np.zeros((0, 6))
        u = (t - self.t0) / self.dt
        fl = np.floor(u)
        k_lo = int(fl[0]) if t.size == 1 else int(fl.min())
        if k_lo < self._first:
            raise ValueError("bias asked for a time already forgotten")
        self._extend_to(int(fl.max()) + 1)
        idx = fl.astype(np.intp) - self._first
        frac = (u - fl)[:, None]
        k = self._knots
        out = k[idx] * (1 - frac) + k[idx + 1] * frac
        # forget knots well behind (readers never go back more than a block)
        drop = k_lo - self._first - 4
        if drop > 1024:
            self._knots[: self._n - drop] = self._knots[drop : self._n]
            self._n -= drop
            self._first += drop
        return out


class FlickerProcess(BiasProcess):
    """Flicker (1/f) bias noise of 6 axes: the sum of a bank of Gauss-Markov processes
    (``common.noise_model.flicker_bank``, correlation times ``FLICKER_SHORTEST_S`` to
    ``FLICKER_LONGEST_S``), on knots ``FLICKER_KNOT_S`` apart, started in its stationary
    distribution. It has its own random stream, so a world without flicker draws
    exactly what it drew before flicker existed. :func:`flicker_process` makes the
    whole bank: its fast processes on fine knots, its slow ones on coarse ones."""

    def __init__(
        self,
        p: ErrorParams,
        rng: np.random.Generator,
        t0_s: float = 0.0,
        knot_s: float = FLICKER_KNOT_S,
        corr_range_s: tuple[float, float] = (0.0, math.inf),
    ) -> None:
        """``corr_range_s``: only the bank's processes with correlation times in
        [lo, hi) (the fast ones need fine knots, the slow ones do not)."""
        self.dt = knot_s
        self.rng = rng
        self.t0 = t0_s
        taus, unit = flicker_bank(1.0, FLICKER_SHORTEST_S, FLICKER_LONGEST_S, FLICKER_PER_DECADE)
        sel = (taus >= corr_range_s[0]) & (taus < corr_range_s[1])
        taus, unit = taus[sel], unit[sel]
        b = np.array([p.accel_flicker] * 3 + [p.gyro_flicker] * 3)
        sig = unit[:, None] * b[None, :]  # (m, 6)
        self.fl_phi = np.exp(-self.dt / taus)[:, None]
        self.fl_step = sig * np.sqrt(1 - self.fl_phi**2)
        self._fl_last = sig * rng.standard_normal(sig.shape)
        self._fl_pow = self.fl_phi[None, :, :] ** np.arange(1, FLICKER_CHUNK + 1)[:, None, None]
        self._knots = np.zeros((4096, 6))
        self._knots[0] = self._fl_last.sum(axis=0)
        self._n = 1
        self._first = 0

    def _extend_to(self, k_last: int) -> None:
        have = self._first + self._n - 1
        if k_last <= have:
            return
        # whole batches of knots ahead: cheap per knot, and the draws do not depend on
        # how the readers chunk their requests
        n = -(-(k_last - have) // FLICKER_BATCH) * FLICKER_BATCH
        if self._n + n > self._knots.shape[0]:
            grown = np.zeros((max(2 * self._knots.shape[0], self._n + n), 6))
            grown[: self._n] = self._knots[: self._n]
            self._knots = grown
        fl = self._fl_last
        out = self._knots[self._n : self._n + n]
        # each process is x_k = phi x_{k-1} + step w_k; over a chunk of L knots,
        # x_k = phi^k (x_0 + sum_{i<=k} phi^-i step w_i), all knots at once
        for i0 in range(0, n, FLICKER_CHUNK):
            m = min(FLICKER_CHUNK, n - i0)
            w = self.rng.standard_normal((m, *fl.shape)) * self.fl_step
            up = self._fl_pow[:m]  # phi^k, k = 1..m
            x = up * (fl + np.cumsum(w / up, axis=0))
            out[i0 : i0 + m] = x.sum(axis=1)
            fl = x[-1]
        self._fl_last = fl
        self._n += n


class FlickerSum:
    """Several flicker processes (parts of one bank) summed."""

    def __init__(self, parts: list[FlickerProcess]) -> None:
        self.parts = parts

    def at(self, t_s: np.ndarray) -> np.ndarray:
        out = self.parts[0].at(t_s)
        for p in self.parts[1:]:
            out = out + p.at(t_s)
        return out


def flicker_process(
    p: ErrorParams, rng: np.random.Generator, t0_s: float
) -> tuple[FlickerSum, FlickerProcess]:
    """The whole flicker bank of one sensor, as (the bias part, the noise part).

    The bias part: the processes of correlation time ``FLICKER_BIAS_S`` and longer,
    those under ``FLICKER_FAST_S`` on FLICKER_KNOT_S knots, the others on BIAS_KNOT_S
    knots. The noise part: the faster processes, which change within one estimator
    window (so no estimate can follow them: they are noise in what the sensor reads,
    not bias in the truth block). Each part on its own stream."""
    seeds = rng.integers(2**63, size=3)
    fast_rng, slow_rng, noise_rng = (np.random.default_rng(s) for s in seeds)
    bias = FlickerSum(
        [
            FlickerProcess(p, fast_rng, t0_s, FLICKER_KNOT_S, (FLICKER_BIAS_S, FLICKER_FAST_S)),
            FlickerProcess(p, slow_rng, t0_s, BIAS_KNOT_S, (FLICKER_FAST_S, math.inf)),
        ]
    )
    noise = FlickerProcess(p, noise_rng, t0_s, FLICKER_KNOT_S, (0.0, FLICKER_BIAS_S))
    return bias, noise
