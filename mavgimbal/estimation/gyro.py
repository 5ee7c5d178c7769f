"""Gyro integration only: no drift compensation (the paper's "gyro output", kept for comparison)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mavgimbal.estimation.common import (
    EstimatorBase,
    accel_pitch_roll,
    clean_dt,
    euler_to_quat,
    finite3,
    quat_to_pitch_roll,
)
from mavgimbal.rotations import quat_integrate
from mavgimbal.schema import Key, Section, validate

CONFIG: Section = {
    "dt_max_s": Key(0.1, "longest sample period integrated; a longer gap is integrated as this",
                    min=1e-4, max=100.0),
}


class GyroEstimator(EstimatorBase):
    """Strapdown integration of the raw gyro, levelled once from the first accelerometer sample.

    The attitude drifts with the gyro's bias (the paper's eq. 19, ``ω_gyro = ω + b``, uncorrected):
    what every other estimator is measured against. The step is the exact rotation for a constant
    rate over dt.
    """

    KIND = "gyro"
    _COEFFICIENTS = frozenset({"_dt_max"})

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        p = validate(CONFIG, params, "estimator.gyro")
        self.params = p
        self._dt_max = p["dt_max_s"]
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.initialized = False
        self.samples = 0
        self.invalid_samples = 0

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return self.q

    @property
    def pitch_rad(self) -> float:
        return quat_to_pitch_roll(*self.q)[0]

    @property
    def roll_rad(self) -> float:
        return quat_to_pitch_roll(*self.q)[1]

    @property
    def bias_rad_s(self) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)

    @property
    def accepted(self) -> bool:
        return False

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        self.samples += 1
        if not self.initialized:
            acc = finite3(acc_m_s2)
            pr = accel_pitch_roll(*acc) if acc is not None else None
            if pr is None:
                self.invalid_samples += 1
                return
            self.q = euler_to_quat(pr[1], pr[0], 0.0)
            self.initialized = True
            return
        gyr = finite3(gyr_rad_s)
        dt = clean_dt(dt_s)
        if gyr is None or dt == 0.0:
            self.invalid_samples += 1
            return
        if dt > self._dt_max:
            dt = self._dt_max
        wx, wy, wz = gyr
        self.rate_rad_s = gyr
        self.q = quat_integrate(self.q, wx, wy, wz, dt)

    def diagnostics(self) -> dict[str, Any]:
        return {"estimator": "gyro", "accepted": False, "reason": "gyro_only", "bias_rad_s": self.bias_rad_s,
                "samples": self.samples, "invalid_samples": self.invalid_samples}
