"""The paper's Kalman baseline (eq. 21-27): a two-state [angle, gyro bias] filter per tilt axis."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mavgimbal.estimation.axis import AxisBase
from mavgimbal.estimation.common import DEG, accel_pitch_roll, clean_dt, finite3
from mavgimbal.schema import Key, Section, validate

# The noises of the ADIS16350 (data sheet, typical; the simulated part's error model), sampled at
# f_s = 819.2 Hz (docs/experiments.md derives them):
#   gyro rate noise density 0.05 deg/s/sqrt(Hz): angle random walk, variance rate 0.05^2 / 2 deg^2/s;
#   gyro bias stability 0.015 deg/s over 100 s, as a random walk: 0.015^2 / 100 (deg/s)^2/s;
#   accelerometer noise density 1.85 mg/sqrt(Hz): per sample 1.85e-3 * sqrt(f_s / 2) = 37.4 mg, an
#   accelerometer-angle variance of (asin(0.0374) in deg)^2 = 4.6 deg^2.
Q_ANGLE_DEG2_S = 0.05 ** 2 / 2.0
Q_BIAS_DPS2_S = 0.015 ** 2 / 100.0
R_ACC_ANGLE_DEG2 = math.degrees(math.asin(1.85e-3 * math.sqrt(819.2 / 2.0))) ** 2
#: the widely used TKJ defaults (Q_angle 0.001, Q_bias 0.003, R 0.03): R is ~150x below the
#: ADIS16350's accelerometer-angle variance, so such a filter follows the accelerometer
TKJ_PARAMS = {"q_angle": 0.001, "q_bias": 0.003, "r_measure": 0.03, "bias_sigma0_dps": 0.0}

CONFIG: Section = {
    "q_angle": Key(Q_ANGLE_DEG2_S, "process noise of the angle (deg^2/s); default: the "
                   "ADIS16350's angle random walk, 0.05 deg/s/sqrt(Hz) squared over 2", min=0.0, max=1e6),
    "q_bias": Key(Q_BIAS_DPS2_S, "process noise of the gyro bias ((deg/s)^2/s); default: the "
                  "ADIS16350's bias stability as a random walk, (0.015 deg/s)^2 per 100 s", min=0.0, max=1e6),
    "r_measure": Key(R_ACC_ANGLE_DEG2, "measurement noise of the accelerometer angle (deg^2); "
                     "default: the ADIS16350's per-sample noise at 819.2 Hz (37.4 mg -> 4.6 deg^2)",
                     min=1e-12, max=1e6),
    "bias_sigma0_dps": Key(0.5, "initial uncertainty (1 sigma) of the gyro bias, deg/s: the turn-on bias "
                           "the filter starts without knowing (ADIS16350 after factory calibration: "
                           "0.1 deg/s/degC over +-5 degC); the initial angle variance is r_measure, from "
                           "the first accelerometer angle (the TKJ code starts from P = 0)",
                           min=0.0, max=100.0),
}


class _Kalman2:
    """One axis of the two-state [angle, bias] Kalman filter, eq. 21-27 (TKJ form, degree units).

    State x = [θ, b], input u = measured rate, A = [[1, -dt], [0, 1]], B = [dt, 0], H = [1, 0],
    Q = diag(Q_angle, Q_bias)·dt. The matrix products of eq. 24-27 are written out element by element.
    """

    __slots__ = ("angle", "bias", "p00", "p01", "p10", "p11", "q_angle", "q_bias", "r")

    def __init__(self, q_angle: float, q_bias: float, r: float) -> None:
        self.angle = 0.0
        self.bias = 0.0
        self.p00 = self.p01 = self.p10 = self.p11 = 0.0
        self.q_angle, self.q_bias, self.r = q_angle, q_bias, r

    def predict(self, rate: float, dt: float) -> None:
        # eq. 23: x = A x + B u
        self.angle += dt * (rate - self.bias)
        # eq. 24: P = A P A^T + Q
        p11 = self.p11
        self.p00 += dt * (dt * p11 - self.p01 - self.p10 + self.q_angle)
        self.p01 -= dt * p11
        self.p10 -= dt * p11
        self.p11 += self.q_bias * dt

    def correct(self, measured: float) -> None:
        # eq. 25: K = P H^T (H P H^T + R)^-1
        s = self.p00 + self.r
        k0 = self.p00 / s
        k1 = self.p10 / s
        # eq. 26: x = x + K (y - H x)
        y = measured - self.angle
        self.angle += k0 * y
        self.bias += k1 * y
        # eq. 27: P = (I - K H) P
        p00, p01 = self.p00, self.p01
        self.p00 -= k0 * p00
        self.p01 -= k0 * p01
        self.p10 -= k1 * p00
        self.p11 -= k1 * p01


class KalmanEstimator(AxisBase):
    """The paper's Kalman baseline (eq. 21-27): an [angle, gyro bias] filter per tilt axis.

    The measurement is the accelerometer angle of every sample (eq. 20 for pitch, atan2 for roll), the
    input the Euler rate of each axis from the gyro. Q and R default to the ADIS16350's noise (see
    ``CONFIG``), so the baseline is tuned as well as the sensor allows; the TKJ values often seen in
    examples are ``TKJ_PARAMS``. There is no acceleration gating: this is the
    baseline the paper compares against. It assumes FRD-like IMU axes.
    """

    KIND = "kalman"

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        super().__init__()
        p = validate(CONFIG, params, "estimator.kalman")
        self.params = p
        self._pitch = _Kalman2(p["q_angle"], p["q_bias"], p["r_measure"])
        self._roll = _Kalman2(p["q_angle"], p["q_bias"], p["r_measure"])
        for axis in (self._pitch, self._roll):
            axis.p00 = p["r_measure"] if p["bias_sigma0_dps"] > 0.0 else 0.0
            axis.p11 = p["bias_sigma0_dps"] ** 2

    @property
    def bias_rad_s(self) -> tuple[float, float, float]:
        return (self._roll.bias * DEG, self._pitch.bias * DEG, 0.0)

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        self.samples += 1
        dt = clean_dt(dt_s)
        gyr = finite3(gyr_rad_s)
        acc = finite3(acc_m_s2)
        if not self._initialized:
            if self._first(acc):
                self._pitch.angle = self.pitch_rad / DEG
                self._roll.angle = self.roll_rad / DEG
            return
        if gyr is None or dt == 0.0:
            self.invalid_samples += 1
        else:
            p, q, r = gyr
            dt = min(dt, 0.1)
            droll, dpitch, dyaw = self._euler_rates(p, q, r, self.roll_rad, self.pitch_rad)
            self._pitch.predict(dpitch / DEG, dt)
            self._roll.predict(droll / DEG, dt)
            self.yaw_rad += dyaw * dt
            for axis in (self._pitch, self._roll):
                if not -180.0 <= axis.angle <= 180.0:
                    axis.angle = math.remainder(axis.angle, 360.0) if math.isfinite(axis.angle) else 0.0
            self.rate_rad_s = (p - self._roll.bias * DEG, q - self._pitch.bias * DEG, r)
        pr = accel_pitch_roll(*acc) if acc is not None else None
        if pr is None:
            self.accepted, self.reason = False, "invalid_acc"
        else:
            self._pitch.correct(pr[0] / DEG)
            roll_deg = pr[1] / DEG
            if roll_deg - self._roll.angle > 180.0:  # keep the innovation on the short way round
                roll_deg -= 360.0
            elif roll_deg - self._roll.angle < -180.0:
                roll_deg += 360.0
            self._roll.correct(roll_deg)
            self.accepted, self.reason = True, "accepted"
        self.pitch_rad = self._pitch.angle * DEG
        self.roll_rad = self._roll.angle * DEG

    def diagnostics(self) -> dict[str, Any]:
        return {
            "estimator": "kalman",
            "accepted": self.accepted,
            "reason": self.reason,
            "bias_rad_s": self.bias_rad_s,
            "p_angle_deg2": (self._roll.p00, self._pitch.p00),
            "samples": self.samples,
            "invalid_samples": self.invalid_samples,
        }
