"""Shared by the per-axis estimators (paper, kalman): Z-Y-X Euler kinematics, heading by the gyro."""

from __future__ import annotations

import math

from mavgimbal.estimation.common import EstimatorBase, accel_pitch_roll, euler_to_quat


class AxisBase(EstimatorBase):
    """Shared by the per-axis estimators: Z-Y-X Euler kinematics, heading by gyro integration.

    For one axis at a time (the paper's platform: pitch only) ``dθ/dt = ω`` exactly as in the paper;
    the Euler-rate form keeps the pitch and roll integrals apart when the carrier moves on both.
    """

    def __init__(self) -> None:
        self.pitch_rad = 0.0
        self.roll_rad = 0.0
        self.yaw_rad = 0.0
        self.rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.accepted = False
        self.reason = "init"
        self.samples = 0
        self.invalid_samples = 0
        self._initialized = False

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return euler_to_quat(self.roll_rad, self.pitch_rad, self.yaw_rad)

    @staticmethod
    def _euler_rates(p: float, q: float, r: float, roll: float, pitch: float) -> tuple[float, float, float]:
        sr, cr = math.sin(roll), math.cos(roll)
        cp = math.cos(pitch)
        if abs(cp) < 1e-6:  # gimbal lock of the Euler angles: hold roll and yaw rates finite
            cp = 1e-6 if cp >= 0.0 else -1e-6
        tp = math.sin(pitch) / cp
        return p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp

    def _wrap(self) -> None:
        # keep the integrals on one turn: a wild gyro sample must not grow them without bound
        for name in ("pitch_rad", "roll_rad", "yaw_rad", "gyro_pitch_rad", "gyro_roll_rad"):
            v = getattr(self, name, 0.0)
            if not -math.pi <= v <= math.pi:
                setattr(self, name, math.remainder(v, 2.0 * math.pi) if math.isfinite(v) else 0.0)

    def _first(self, acc: tuple[float, float, float] | None) -> bool:
        """Initialise the angles from the first usable accelerometer sample."""
        if acc is None:
            return False
        pr = accel_pitch_roll(*acc)
        if pr is None:
            return False
        self.pitch_rad, self.roll_rad = pr
        self._initialized = True
        return True
