"""Datasheet figures of the supported IMU chips, and the assumptions that fill gaps.

These numbers seed the simulator's error models (``drivers.mock.sensor_errors``)
and the estimator's process and measurement noise (``estimator``). Each figure says
where it comes from. "DS" means the chip's datasheet; "assumed" means the datasheet
gives no figure and the value is an engineering estimate for a part of that class.
Units are the ones people use on datasheets; ``.si()`` converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G0 = 9.80665  # m/s^2 per g (the unit, not local gravity)
DEG = math.pi / 180.0
DPH = DEG / 3600.0  # one degree per hour in rad/s


def gm_allan_variance(tau, sigma: float, corr: float):
    """Allan variance of a first-order Gauss-Markov process (variance sigma^2, time corr)."""
    import numpy as np

    x = np.asarray(tau, dtype=float) / corr
    return sigma**2 * (2 / x) * (1 - (3 - 4 * np.exp(-x) + np.exp(-2 * x)) / (2 * x))


def _gm_peak() -> float:
    import numpy as np

    x = np.logspace(-1, 2, 20001)
    return float(np.sqrt(gm_allan_variance(x, 1.0, 1.0).max()))


#: peak Allan deviation of a unit-variance Gauss-Markov process (about 0.617): a
#: datasheet "bias instability" B is modelled as a Gauss-Markov process of sigma
#: B / GM_ADEV_PEAK, whose Allan-deviation curve peaks at B
GM_ADEV_PEAK = _gm_peak()


@dataclass(frozen=True)
class ChipSpec:
    """Error figures of one chip, datasheet units (see field comments)."""

    name: str
    accel_noise_density_ug: float  # ug/sqrt(Hz)
    gyro_noise_density_mdps: float  # mdps/sqrt(Hz)
    accel_turn_on_mg: float  # +/- mg, turn-on (zero-g) offset bound
    gyro_turn_on_dps: float  # +/- dps, zero-rate offset bound
    accel_bias_instability_ug: float  # ug, Allan-deviation floor
    gyro_bias_instability_dph: float  # deg/h, Allan-deviation floor
    accel_random_walk_ug_rts: float  # ug/sqrt(s), bias random walk
    gyro_random_walk_dph_rts: float  # (deg/h)/sqrt(s), bias random walk
    bias_correlation_s: float  # s, correlation time of the bias-instability process
    #: ug and deg/h: the flicker (1/f) bias instability B in the IEEE 952 convention
    #: (the Allan deviation's floor is 0.664 B), used when a simulated world's drift is
    #: flicker (``[simulation] bias_drift``) and by the filter's flicker bank
    accel_flicker_ug: float
    gyro_flicker_dph: float
    accel_tempco_mg_per_c: float  # +/- mg/degC, zero-g offset temperature coefficient
    gyro_tempco_dps_per_c: float  # +/- dps/degC, zero-rate offset temperature coefficient
    scale_error_pct: float  # +/- %, sensitivity tolerance (accel and gyro)
    cross_axis_pct: float  # +/- %, cross-axis sensitivity
    odr_error_pct: float  # +/- %, output data rate (oscillator) error bound
    sources: str  # where the numbers come from
    #: the Z axis's zero-g offset bound and its temperature coefficient, where the
    #: datasheet gives Z its own (None: as X and Y)
    accel_turn_on_z_mg: float | None = None
    accel_tempco_z_mg_per_c: float | None = None

    def per_axis(self, name: str) -> tuple[float, float, float]:
        """A bound per axis (x, y, z): ``accel_turn_on_mg`` and ``accel_tempco_mg_per_c``
        with their Z figures; any other figure is the same on the three axes."""
        xy = float(getattr(self, name))
        z = {
            "accel_turn_on_mg": self.accel_turn_on_z_mg,
            "accel_tempco_mg_per_c": self.accel_tempco_z_mg_per_c,
        }.get(name)
        return (xy, xy, xy if z is None else float(z))

    def si(self) -> dict[str, float]:
        """The figures in SI units (m/s^2, rad/s, per sqrt(Hz), per sqrt(s))."""
        return {
            "accel_noise_density": self.accel_noise_density_ug * 1e-6 * G0,
            "gyro_noise_density": self.gyro_noise_density_mdps * 1e-3 * DEG,
            "accel_turn_on": self.accel_turn_on_mg * 1e-3 * G0,
            "gyro_turn_on": self.gyro_turn_on_dps * DEG,
            "accel_bias_instability": self.accel_bias_instability_ug * 1e-6 * G0,
            "gyro_bias_instability": self.gyro_bias_instability_dph * DPH,
            "accel_random_walk": self.accel_random_walk_ug_rts * 1e-6 * G0,
            "gyro_random_walk": self.gyro_random_walk_dph_rts * DPH,
            "bias_correlation": self.bias_correlation_s,
            "accel_flicker": self.accel_flicker_ug * 1e-6 * G0,
            "gyro_flicker": self.gyro_flicker_dph * DPH,
            "accel_tempco": self.accel_tempco_mg_per_c * 1e-3 * G0,
            "gyro_tempco": self.gyro_tempco_dps_per_c * DEG,
            "scale_error": self.scale_error_pct * 1e-2,
            "cross_axis": self.cross_axis_pct * 1e-2,
            "odr_error": self.odr_error_pct * 1e-2,
        }


ICM_42688_P = ChipSpec(
    name="ICM-42688-P",
    accel_noise_density_ug=70.0,  # DS: 70 ug/rtHz, low-noise mode
    gyro_noise_density_mdps=2.8,  # DS: 0.0028 dps/rtHz
    accel_turn_on_mg=20.0,  # DS: zero-g offset +/-20 mg (board level)
    gyro_turn_on_dps=0.5,  # DS: zero-rate offset +/-0.5 dps (board level)
    accel_bias_instability_ug=30.0,  # assumed: DS gives none; typical of this class
    gyro_bias_instability_dph=3.0,  # assumed: DS gives none; typical of this class
    accel_random_walk_ug_rts=0.3,  # assumed
    gyro_random_walk_dph_rts=0.03,  # assumed
    bias_correlation_s=600.0,  # assumed: slow bias wander, minutes
    accel_flicker_ug=30.0,  # assumed: the bias-instability figure, read as flicker B
    gyro_flicker_dph=3.0,  # assumed: likewise
    accel_tempco_mg_per_c=0.15,  # DS: zero-g level change vs temperature +/-0.15 mg/C
    gyro_tempco_dps_per_c=0.005,  # DS: ZRO variation vs temperature +/-0.005 dps/C
    scale_error_pct=0.5,  # DS: sensitivity scale factor tolerance +/-0.5 %
    cross_axis_pct=1.0,  # DS: cross-axis sensitivity +/-1 %
    odr_error_pct=2.0,  # assumed bound: internal RC oscillator, DS gives none tighter
    sources="TDK ICM-42688-P datasheet DS-000347 rev 1.x; gaps assumed as marked",
)

MPU_6050 = ChipSpec(
    name="MPU-6050",
    accel_noise_density_ug=400.0,  # DS: power spectral density 400 ug/rtHz
    gyro_noise_density_mdps=5.0,  # DS: rate noise spectral density 0.005 dps/rtHz
    accel_turn_on_mg=50.0,  # DS: zero-g initial calibration tolerance +/-50 mg (X,Y)
    accel_turn_on_z_mg=80.0,  # DS: ... +/-80 mg (Z)
    gyro_turn_on_dps=20.0,  # DS: initial ZRO tolerance +/-20 dps
    accel_bias_instability_ug=100.0,  # assumed
    gyro_bias_instability_dph=20.0,  # assumed
    accel_random_walk_ug_rts=1.0,  # assumed
    gyro_random_walk_dph_rts=0.2,  # assumed
    bias_correlation_s=600.0,  # assumed
    accel_flicker_ug=100.0,  # assumed: the bias-instability figure, read as flicker B
    gyro_flicker_dph=20.0,  # assumed: likewise
    # DS: zero-g level change vs temperature, 0..70 C: +/-35 mg (X,Y), +/-60 mg (Z)
    accel_tempco_mg_per_c=0.5,  # 35 mg / 70 C
    accel_tempco_z_mg_per_c=0.857,  # 60 mg / 70 C
    gyro_tempco_dps_per_c=0.16,  # DS: +/-20 dps over -40..85 C
    scale_error_pct=3.0,  # DS: sensitivity initial tolerance +/-3 %
    cross_axis_pct=2.0,  # DS: cross-axis sensitivity +/-2 %
    odr_error_pct=1.0,  # DS: gyro clock frequency tolerance +/-1 % (internal oscillator)
    sources="InvenSense MPU-6000/6050 product specification PS-MPU-6000A rev 3.4",
)

CHIP_SPECS: dict[str, ChipSpec] = {s.name: s for s in (ICM_42688_P, MPU_6050)}
