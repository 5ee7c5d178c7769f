"""A Mahony filter on the gravity vector with a gated accelerometer."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mavgimbal.estimation.common import EstimatorBase, G, euler_to_quat
from mavgimbal.schema import Key, Section, validate

CONFIG: Section = {
    "kp_per_s": Key(1.2, "accelerometer correction gain (1/s)", min=0.0, max=100.0),
    "ki_per_s2": Key(0.36, "gyro bias estimation gain (1/s^2)", min=0.0, max=100.0),
    "startup_s": Key(5.0, "start-up time over which the gains ramp down from 10x (kp) and 100x (ki) (s)",
                     min=0.0, max=60.0),
    "gate_m_s2": Key(2.0, "accelerometer used only while | |a| - g | of its short low-pass is below this "
                     "(the paper's total-acceleration threshold, m/s^2)", min=0.01, max=20.0),
    "gate_tau_s": Key(0.05, "time constant of the short accelerometer low-pass the gate tests (s)",
                      min=1e-4, max=10.0),
    "gate_angle_deg": Key(3.0, "and while its direction is within this of the gyro-propagated estimate (deg)",
                          min=0.0, max=180.0),
    "gate_duty_tau_s": Key(5.0, "time constant of the fraction of samples failing the gate (s)",
                           min=0.01, max=1000.0),
    "gate_duty_max": Key(0.3, "the gate stands aside while more than this fraction of recent samples fail "
                         "(continuous motion, which the low kp averages out)", min=0.0, max=1.0),
    "dt_max_s": Key(0.1, "longest sample period integrated; a longer gap is integrated as this",
                    min=1e-4, max=100.0),
}


class MahonyEstimator(EstimatorBase):
    """Pitch-frame tilt (roll, pitch over the horizon) from the gyro, drift-compensated by the accelerometer.

    The state is the "up" direction in sensor axes, u (what a resting accelerometer reads, normalised):
    it is carried along by the bias-corrected gyro (u̇ = u × ω) and pulled towards the measured
    direction m = a/|a| by kp·(m × u) added to the rate, while ki integrates the same error into the gyro
    bias (a Mahony filter on the gravity vector only: yaw is not observable from gravity, and the
    stabilizer does not ask it of the estimator; ``quaternion`` has zero yaw). As the paper's
    accelerometer compensation (§3), the accelerometer is trusted only while a short low-pass of it
    (``gate_tau_s``: the paper's "consecutive multiple total acceleration" test, single noisy samples
    must not trip it) has a magnitude within ``gate_m_s2`` of g (the paper's threshold) and a direction
    within ``gate_angle_deg`` of the gyro-propagated estimate (a horizontal push barely changes |a| but
    turns it), i.e. while the carrier is not accelerating. While more than ``gate_duty_max`` of recent
    samples fail, the motion is continuous (a sway on the lever arm) and averages out in the low kp:
    the gate then stands aside rather than let the tilt drift on the gyro alone, or accept only a
    biased subset of samples. During the first ``startup_s`` seconds the gains ramp down from 10× (kp)
    and 100× (ki, so the damping stays the same) to their set values, so the tilt and the turn-on bias
    converge quickly (the bias only after the first quarter of it, once the initial tilt error is gone).
    """

    KIND = "mahony"
    _COEFFICIENTS = frozenset({"kp", "ki", "gate", "startup_s", "gate_tau_s", "_cos_gate", "_k_duty",
                               "_duty_max", "_dt_max"})

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        p = validate(CONFIG, params, "estimator.mahony")
        self.params = p
        self.kp = p["kp_per_s"]
        self.ki = p["ki_per_s2"]
        self.gate = p["gate_m_s2"]
        self.startup_s = p["startup_s"]
        self.gate_tau_s = p["gate_tau_s"]
        self._cos_gate = math.cos(math.radians(p["gate_angle_deg"]))
        self._k_duty = 1.0 / p["gate_duty_tau_s"]
        self._duty_max = p["gate_duty_max"]
        self._dt_max = p["dt_max_s"]
        self._af = (0.0, 0.0, -G)  # short low-pass of the accelerometer, sensor axes
        self._duty = 0.0  # low-passed fraction of samples failing the gate
        self.u: tuple[float, float, float] | None = None
        self.bx = self.by = self.bz = 0.0
        self.rate_rad_s = (0.0, 0.0, 0.0)
        self.roll_rad = 0.0
        self.pitch_rad = 0.0
        self._t_s = 0.0
        self.accepted = False
        self.rejected = 0
        self.invalid_samples = 0

    @property
    def bias_rad_s(self) -> tuple[float, float, float]:
        return (self.bx, self.by, self.bz)

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return euler_to_quat(self.roll_rad, self.pitch_rad, 0.0)

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        try:
            ax, ay, az = float(acc_m_s2[0]), float(acc_m_s2[1]), float(acc_m_s2[2])
            gx, gy, gz = float(gyr_rad_s[0]), float(gyr_rad_s[1]), float(gyr_rad_s[2])
            dt = float(dt_s)
        except (TypeError, ValueError, IndexError):
            self.invalid_samples += 1
            return
        if not dt > 0.0 or dt == math.inf or gx - gx != 0.0 or gy - gy != 0.0 or gz - gz != 0.0:
            self.invalid_samples += 1  # NaN/inf rate or period: nothing to integrate
            return
        if dt > self._dt_max:
            dt = self._dt_max
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if norm - norm != 0.0:
            norm = 0.0  # NaN/inf accelerometer: integrate the gyro, no correction
            ax = ay = az = 0.0
        self._t_s += dt
        if self.u is None:
            if norm < 1e-3:
                return
            self.u = (ax / norm, ay / norm, az / norm)
            self._af = (ax, ay, az)
            self.rate_rad_s = (gx - self.bx, gy - self.by, gz - self.bz)
            self._angles()
            return
        kp, ki = self._gains()
        ex = ey = ez = 0.0
        self.accepted = False
        if (kp > 0.0 or ki > 0.0) and norm > 1e-3 and self._gate_passes(ax, ay, az, dt):
            self.accepted = True
            inv = 1.0 / norm
            mx, my, mz = ax * inv, ay * inv, az * inv
            ux, uy, uz = self.u
            ex, ey, ez = my * uz - mz * uy, mz * ux - mx * uz, mx * uy - my * ux
            self.bx -= ki * ex * dt
            self.by -= ki * ey * dt
            self.bz -= ki * ez * dt
        self._propagate(gx, gy, gz, kp * ex, kp * ey, kp * ez, dt)

    def _gains(self) -> tuple[float, float]:
        kp, ki = self.kp, self.ki
        t = self._t_s
        if t < self.startup_s:
            # start-up: gains ramp down from 10× (kp) and 100× (ki, same damping) to their set values,
            # so the tilt and the turn-on bias converge fast and no step in the gains kicks the bias
            m = 1.0 + 9.0 * (1.0 - t / self.startup_s)
            # ... but the bias is left alone for the first quarter: the initial tilt, taken from one
            # noisy accelerometer sample, is off by up to a few degrees, and integrating that error would
            # kick the bias estimate by degrees per second
            kp, ki = m * kp, (m * m * ki if t > 0.25 * self.startup_s else 0.0)
        return kp, ki

    def _gate_passes(self, ax: float, ay: float, az: float, dt: float) -> bool:
        # the gate tests a short low-pass of the accelerometer (single noisy samples must not trip it):
        # its magnitude against g, and its direction against the gyro-propagated estimate u (a
        # horizontal push barely changes |a| but turns its direction)
        k = dt / self.gate_tau_s
        k = 1.0 if k > 1.0 else k
        fx, fy, fz = self._af
        fx += (ax - fx) * k
        fy += (ay - fy) * k
        fz += (az - fz) * k
        self._af = (fx, fy, fz)
        ux, uy, uz = self.u  # type: ignore[misc]
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        bad = abs(fn - G) > self.gate or fx * ux + fy * uy + fz * uz < self._cos_gate * fn
        # ... unless it fails most of the time: continuous motion (a sway on the lever arm) then
        # averages out in the low kp, and ignoring the accelerometer for good would let the tilt drift
        kd = self._k_duty * dt
        self._duty += ((1.0 if bad else 0.0) - self._duty) * (1.0 if kd > 1.0 else kd)
        if bad and self._duty < self._duty_max:
            self.rejected += 1
            return False
        return True

    def _propagate(self, gx: float, gy: float, gz: float, cx: float, cy: float, cz: float, dt: float) -> None:
        ux, uy, uz = self.u  # type: ignore[misc]
        wx, wy, wz = gx - self.bx, gy - self.by, gz - self.bz
        self.rate_rad_s = (wx, wy, wz)
        wx += cx
        wy += cy
        wz += cz
        # u̇ = u × ω, then renormalise (first order is enough at 1.2 ms steps)
        nx = ux + dt * (uy * wz - uz * wy)
        ny = uy + dt * (uz * wx - ux * wz)
        nz = uz + dt * (ux * wy - uy * wx)
        n2 = nx * nx + ny * ny + nz * nz
        if not 1e-30 < n2 < math.inf:
            return  # an absurd rate (beyond any gyro's range): keep the last direction
        inv = 1.0 / math.sqrt(n2)
        self.u = (nx * inv, ny * inv, nz * inv)
        self._angles()

    def _angles(self) -> None:
        ux, uy, uz = self.u  # type: ignore[misc]
        # a resting accelerometer reads g·(sin θ, −sin φ cos θ, −cos φ cos θ)
        self.pitch_rad = math.atan2(ux, math.sqrt(uy * uy + uz * uz))
        self.roll_rad = math.atan2(-uy, -uz)

    def diagnostics(self) -> dict[str, Any]:
        return {"estimator": "mahony", "accepted": self.accepted, "reason": "accepted" if self.accepted
                else "rejected", "bias_rad_s": self.bias_rad_s, "gyro_bias_rad_s": self.bias_rad_s,
                "accel_rejected": self.rejected, "invalid_samples": self.invalid_samples}
