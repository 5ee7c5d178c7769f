"""The paper's accelerometer-based gyro drift compensation (Li et al. 2019, §3, eq. 19-20, Figure 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mavgimbal.estimation.axis import AxisBase
from mavgimbal.estimation.common import DEG, G, accel_pitch_roll, clean_dt, finite3
from mavgimbal.schema import Key, Section, validate

CONFIG: Section = {
    "filter_tau_s": Key(0.02, "accelerometer low-pass time constant, the paper's 'data filtering' "
                        "(first-order IIR)", min=0.0, max=10.0),
    "t1_g": Key(0.10, "T1: single-sample test, | |a|/g - 1 | must stay below this (g)", min=0.0, max=2.0),
    "t2_g": Key(0.05, "T2: test over the last N samples, their mean | |a|/g - 1 | must stay below this (g)",
                min=0.0, max=2.0),
    "n_samples": Key(82, "N: number of consecutive samples of the T2 test (82 = 0.1 s at 819.2 Hz)",
                     min=1, max=100000),
    "clamp_deg": Key(5.0, "'restricting': the compensation angle is clamped to ± this before scaling (deg)",
                     min=0.0, max=90.0),
    "gain": Key(0.002, "'scaling': fraction of the compensation angle applied per sample "
                "(0.002 at 819.2 Hz is a 0.6 s time constant)", min=0.0, max=1.0),
    "bias_gain": Key(0.0002, "drift-model (eq. 19) bias feedback per sample, rad/s per rad of "
                     "compensation angle (0 = angle correction only)", min=0.0, max=1.0),
}


class PaperEstimator(AxisBase):
    """The paper's accelerometer-based gyro drift compensation (Li et al. 2019, §3), per tilt axis.

    The paper's Figure 4 (its flowchart) names the steps but not their values; this is a reconstruction
    from the paper's words
    ("data filtering", "limit of threshold setting of total acceleration", "A_total1 ... T1",
    "consecutive multiple total acceleration ... T2", "restricting and scaling"). Every sample:

    1. filter: ``a_f = LPF(a_raw)`` (first-order IIR, ``filter_tau_s``);
    2. accelerometer angle, eq. 20 in our FRD axes: ``θ_acc = asin(a_f.x / |a_f|)`` (pitch) and
       ``φ_acc = atan2(-a_f.y, -a_f.z)`` (roll);
    3. gyro integration with the drift model of eq. 19 (``ω_gyro = ω + b``): ``θ_gyro += (ω - b̂)·dt``;
    4. ``A1 = | |a_raw|/g - 1 |`` (single sample) and ``A2`` = mean of ``A1`` over the last N samples;
    5. if ``A1 < T1`` and ``A2 < T2`` and N samples have been seen: the compensation angle
       ``d = θ_acc - θ_gyro`` is restricted (clamped to ±``clamp_deg``) and scaled (``gain``), then
       ``θ_gyro += gain·d`` and ``b̂ -= bias_gain·d``; otherwise the gyro angle runs uncorrected.

    Applied to pitch and roll alike. Gains and the clamp are per sample, as in the paper. It assumes
    FRD-like IMU axes (x forward, z down at rest). ``gyro_pitch_rad``/``acc_pitch_rad`` expose the
    uncompensated gyro integral and the filtered accelerometer angle (the paper's Figure 8a curves).
    """

    KIND = "paper"
    _COEFFICIENTS = frozenset({"_tau", "_t1", "_t2", "_n", "_clamp", "_gain", "_bias_gain"})

    def __init__(self, params: dict[str, Any] | None = None) -> None:
        super().__init__()
        p = validate(CONFIG, params, "estimator.paper")
        self.params = p
        self._tau = p["filter_tau_s"]
        self._t1 = p["t1_g"]
        self._t2 = p["t2_g"]
        self._n = int(p["n_samples"])
        self._clamp = p["clamp_deg"] * DEG
        self._gain = p["gain"]
        self._bias_gain = p["bias_gain"]
        self._af = (0.0, 0.0, -G)
        self._ring = [0.0] * self._n
        self._ring_i = 0
        self._ring_sum = 0.0
        self._ring_count = 0
        self.bias_pitch_rad_s = 0.0
        self.bias_roll_rad_s = 0.0
        self.gyro_pitch_rad = 0.0
        self.gyro_roll_rad = 0.0
        self.acc_pitch_rad = 0.0
        self.acc_roll_rad = 0.0
        self.a1_g = 0.0
        self.a2_g = 0.0

    @property
    def bias_rad_s(self) -> tuple[float, float, float]:
        # the pitch-angle bias acts on the y (pitch) gyro, the roll-angle bias on x, near level
        return (self.bias_roll_rad_s, self.bias_pitch_rad_s, 0.0)

    def update(self, gyr_rad_s: Sequence[float], acc_m_s2: Sequence[float], dt_s: float) -> None:
        self.samples += 1
        dt = clean_dt(dt_s)
        gyr = finite3(gyr_rad_s)
        acc = finite3(acc_m_s2)
        if not self._initialized:
            if self._first(acc):
                self._af = acc  # type: ignore[assignment]
                self.gyro_pitch_rad, self.gyro_roll_rad = self.pitch_rad, self.roll_rad
                self.acc_pitch_rad, self.acc_roll_rad = self.pitch_rad, self.roll_rad
            self.reason = "init"
            return
        if gyr is None or dt == 0.0:
            self.invalid_samples += 1
        else:
            p, q, r = gyr
            dt = min(dt, 0.1)
            self.rate_rad_s = (p - self.bias_roll_rad_s, q - self.bias_pitch_rad_s, r)
            droll, dpitch, dyaw = self._euler_rates(p, q, r, self.roll_rad, self.pitch_rad)
            self.roll_rad += (droll - self.bias_roll_rad_s) * dt
            self.pitch_rad += (dpitch - self.bias_pitch_rad_s) * dt
            self.yaw_rad += dyaw * dt
            gr, gp, _ = self._euler_rates(p, q, r, self.gyro_roll_rad, self.gyro_pitch_rad)
            self.gyro_roll_rad += gr * dt
            self.gyro_pitch_rad += gp * dt
            if not (-4.0 < self.pitch_rad < 4.0 and -4.0 < self.roll_rad < 4.0 and -4.0 < self.yaw_rad < 4.0):
                self._wrap()
        if acc is None:
            self.accepted = False
            self.reason = "invalid_acc"
            return
        ax, ay, az = acc
        # 1. data filtering
        if self._tau > 0.0 and dt > 0.0:
            k = dt / (self._tau + dt)
            fx, fy, fz = self._af
            self._af = (fx + k * (ax - fx), fy + k * (ay - fy), fz + k * (az - fz))
        elif dt > 0.0 or self._tau == 0.0:
            self._af = acc
        pr = accel_pitch_roll(*self._af)
        # 4. total-acceleration tests
        a1 = abs(math.sqrt(ax * ax + ay * ay + az * az) / G - 1.0)
        i = self._ring_i
        self._ring_sum += a1 - self._ring[i]
        self._ring[i] = a1
        self._ring_i = (i + 1) % self._n
        if self._ring_count < self._n:
            self._ring_count += 1
        a2 = self._ring_sum / self._ring_count
        self.a1_g, self.a2_g = a1, a2
        if pr is None:
            self.accepted = False
            self.reason = "free_fall"
            return
        self.acc_pitch_rad, self.acc_roll_rad = pr
        if a1 >= self._t1:
            self.accepted, self.reason = False, "t1"
            return
        if self._ring_count < self._n or a2 >= self._t2:
            self.accepted, self.reason = False, "t2"
            return
        # 5. restricting and scaling of the compensation angle
        c = self._clamp
        d = pr[0] - self.pitch_rad
        d = c if d > c else (-c if d < -c else d)
        self.pitch_rad += self._gain * d
        self.bias_pitch_rad_s -= self._bias_gain * d
        d = pr[1] - self.roll_rad
        if d > math.pi:  # roll wraps at ±180°
            d -= 2.0 * math.pi
        elif d < -math.pi:
            d += 2.0 * math.pi
        d = c if d > c else (-c if d < -c else d)
        self.roll_rad += self._gain * d
        self.bias_roll_rad_s -= self._bias_gain * d
        self.accepted, self.reason = True, "accepted"

    def diagnostics(self) -> dict[str, Any]:
        return {
            "estimator": "paper",
            "accepted": self.accepted,
            "reason": self.reason,
            "a1_g": self.a1_g,
            "a2_g": self.a2_g,
            "bias_rad_s": self.bias_rad_s,
            "acc_pitch_rad": self.acc_pitch_rad,
            "gyro_pitch_rad": self.gyro_pitch_rad,
            "samples": self.samples,
            "invalid_samples": self.invalid_samples,
        }
