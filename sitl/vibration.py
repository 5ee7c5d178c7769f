"""Motor and propeller vibration at the gimbal's mount, through a passive damper (docs/vibration.md).

**Excitation** (the frame at the mount, before the damper): a rotor turning at f_r = rpm/60 shakes the
frame at f_r (rotor and propeller imbalance) and at the blade-pass frequency B·f_r (B blades: each
blade's passage makes one pressure pulse) and its harmonics k·B·f_r, k = 1 … `blade_harmonics`. Each
line i (order n_i: 1, B, 2B, …) has a relative weight w_i; per axis the line's peak amplitude is
w_i·K with K set so that the RMS over all lines, √(Σ (w_i K)² / 2), is the configured level
(`accel_rms_g` per body axis x y z, `rate_rms_dps` about them). Phases are random per line and axis
(drawn from the run's seed): the motors are not in phase with each other, nor the axes.

The rotor rate is configured (`vibration.rpm`) or follows a `RotorRate` (a flight log's motor outputs
or throttle brought to rev/min; `RotorRateSchedule` for a table of them); the lines' phase is the
integral of the rate, so a changing rate sweeps the lines without steps, and their amplitudes scale
with (rpm / configured rpm)², as an imbalance force grows with the square of the speed.

**Damper** (the gimbal on its rubber balls): a mass–spring–damper isolator under base excitation, once
for translation (natural frequency f_n, damping ratio ζ) and once for rocking; the mount's motion is the
frame's times the complex transmissibility (Den Hartog, *Mechanical Vibrations*, the single-degree-
of-freedom chapter; any vibration text):

    H(r) = (1 + j·2ζr) / (1 − r² + j·2ζr),  r = f / f_n,  |H| = √((1 + (2ζr)²) / ((1 − r²)² + (2ζr)²))

which is 1 well below f_n, peaks near 1/(2ζ) at f_n, crosses 1 at r = √2 and falls as 2ζ/r above.
For a rotor rate that changes, H is taken at each line's present frequency (quasi-static: the rate
changes slowly next to the damper's decay time 1/(ζ·2π f_n), 0.1 s for the defaults).

**What the gimbal gets**: the mount's linear acceleration a(t) (body axes), and its small rotation
δ(t) with rate ω = dδ/dt and angular acceleration α = dω/dt, all analytic in the lines' sines and
cosines (`MountVibration.at`). `shake` adds them to the carrier's truth: ω and α to the body rates
and their derivative, a (rotated to NED) to the reference point's acceleration, δ to the Euler
angles (a small-angle sum: δ is a few 1e-5 rad, its error against the exact composition is of order
δ·tilt). The plant then moves the IMU with the mount; the ADIS16350 twin takes the result once per
simulation step, which is one of its internal samples at its 819.2 SPS (SMPL_PRD = 0x01; at a
slower SMPL_PRD it takes every n-th), so every line reaches its sampler and FIR as a sample of the
vibration at the part's own instants: a line above half the sample rate aliases where the part's
sampling folds it, and a level beyond ±10 g clips as on the part. What is not modelled: the part's
350 Hz analog bandwidth before sampling (lines above it reach the sampler unattenuated: a worst case),
structural resonances of the frame, broadband (non-harmonic) vibration.

**Cost**: the line matrix (each line's amplitude·|H| and phase + ∠H, `_exact_line_matrix`) takes far
longer than the rest of a step. A configured rate makes it once. A varying rate (a log's, interpolated
between its samples: a new value every step) reads it off a grid of rates spaced by `RPM_GRID_STEP`
(1 %: nodes spec.rpm · 1.01^k, about 70 per doubling of the rate, each interval made the first time
the rate comes into it), linear in the rate between the two nodes around it, so it stays continuous.
The rotor's angle, and so every line's frequency and phase, is not approximated. Measured against the
exact matrix with the defaults, as a fraction of each output's largest coefficient at that rate: at
most 1.2e-4 from 2000 to 9600 rev/min, at most 3.3e-3 from 300 to 2000 rev/min (the lines crossing the
damper's resonance, where the level is below (2000/4800)² = 17 % of the configured one).
"""

from __future__ import annotations

import bisect
import cmath
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from mavgimbal import mount_vibration
from mavgimbal.schema import defaults
from mavgimbal.types import GRAVITY_M_S2
from sitl.motion import CarrierTruth

_DEG = math.pi / 180.0
RPM_GRID_STEP = 0.01  # relative spacing of the rotor-rate grid of a varying rate (module doc, "Cost")
_new_carrier_truth = CarrierTruth._make


@dataclass(frozen=True)
class Isolator:
    """A passive mass–spring–damper isolator under base excitation (module doc)."""

    natural_hz: float
    damping_ratio: float

    def transmissibility(self, f_hz: float) -> complex:
        """H(f): the mount's motion over the frame's at frequency f (complex: gain and phase)."""
        r = f_hz / self.natural_hz
        c = 2.0 * self.damping_ratio * r
        return complex(1.0, c) / complex(1.0 - r * r, c)


class RotorRate(Protocol):
    """The rotors' rate over time (rev/min): configured, or from a flight log's motor outputs."""

    def rpm_at(self, t_s: float) -> float: ...


@dataclass(frozen=True)
class ConstantRotorRate:
    rpm: float

    def rpm_at(self, t_s: float) -> float:
        return self.rpm


class RotorRateSchedule:
    """A rotor rate from a table of (time s, rev/min), linear in between, held beyond the ends: what a
    flight log gives (ESC telemetry; or motor outputs / throttle through `rpm_from_throttle`)."""

    def __init__(self, t_s: Sequence[float], rpm: Sequence[float]) -> None:
        t = np.asarray(t_s, dtype=float)
        r = np.asarray(rpm, dtype=float)
        if t.ndim != 1 or t.shape != r.shape or len(t) == 0:
            raise ValueError("rotor-rate schedule: times and rates must be two 1-D sequences of one length")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))) or np.any(np.diff(t) < 0) or np.any(r < 0):
            raise ValueError("rotor-rate schedule: times must be finite and non-decreasing, rates finite and >= 0")
        self.t_s = t
        self.rpm = r
        # the same numbers as Python floats, and the segment the last query fell in: a simulation asks at
        # increasing times, so the next query is almost always in the same or the next segment
        self._t_list, self._rpm_list = t.tolist(), r.tolist()
        self._segment = 0

    def rpm_at(self, t_s: float) -> float:
        """The rate at t_s: the two samples around it, linear in between (as `np.interp`)."""
        t, rpm = self._t_list, self._rpm_list
        if t_s >= t[-1]:
            return rpm[-1]
        if t_s <= t[0]:
            return rpm[0]
        j = self._segment
        if not t[j] <= t_s < t[j + 1]:
            j = j + 1 if t[j + 1] <= t_s < t[j + 2] else bisect.bisect_right(t, t_s) - 1
            self._segment = j
        return rpm[j] + (rpm[j + 1] - rpm[j]) / (t[j + 1] - t[j]) * (t_s - t[j])


def rpm_from_throttle(throttle: np.ndarray | float, hover_throttle: float, hover_rpm: float) -> np.ndarray:
    """Rotor rate from a normalised motor output (0 … 1): a speed-controlled ESC at a given battery
    voltage turns the motor at a speed about proportional to its command, so rpm = hover_rpm ·
    throttle / hover_throttle (clipped at 0)."""
    if not (0.0 < hover_throttle <= 1.0 and hover_rpm > 0.0):
        raise ValueError("hover_throttle must be within 0 (exclusive) .. 1 and hover_rpm positive")
    return np.clip(np.asarray(throttle, dtype=float), 0.0, None) * (hover_rpm / hover_throttle)


@dataclass(frozen=True)
class VibrationSpec:
    """The `vibration:` config section as values (`mavgimbal.mount_vibration`; `default()`: its defaults)."""

    rpm: float
    blades: int
    blade_harmonics: int
    line_weights: tuple[float, ...]
    accel_rms_g: tuple[float, float, float]
    rate_rms_dps: tuple[float, float, float]
    linear: Isolator
    angular: Isolator

    @classmethod
    def default(cls, **changes: Any) -> VibrationSpec:
        """The config's defaults, with `changes` (fields of this class) over them."""
        return dataclasses.replace(cls.from_config(defaults(mount_vibration.CONFIG)), **changes)

    @classmethod
    def from_config(cls, section: dict[str, Any]) -> VibrationSpec:
        d = section["damper"]
        return cls(float(section["rpm"]), int(section["blades"]), int(section["blade_harmonics"]),
                   tuple(float(w) for w in section["line_weights"]),
                   tuple(float(v) for v in section["accel_rms_g"]),  # type: ignore[arg-type]
                   tuple(float(v) for v in section["rate_rms_dps"]),  # type: ignore[arg-type]
                   Isolator(float(d["linear_natural_hz"]), float(d["linear_damping_ratio"])),
                   Isolator(float(d["angular_natural_hz"]), float(d["angular_damping_ratio"])))

    def orders(self) -> tuple[int, ...]:
        """Each line's multiple of the rotor rate: 1 (imbalance), then k·blades (blade pass)."""
        return (1,) + tuple(k * self.blades for k in range(1, self.blade_harmonics + 1))

    def line_frequencies_hz(self, rpm: float | None = None) -> tuple[float, ...]:
        f_r = (self.rpm if rpm is None else rpm) / 60.0
        return tuple(n * f_r for n in self.orders())

    def frame_amplitudes(self) -> tuple[np.ndarray, np.ndarray]:
        """Peak amplitude of every line (rows) per axis (columns) at the configured rpm, before the damper:
        linear (m/s²) and angular rate (rad/s); per axis the lines' RMS is the configured level."""
        w = np.asarray(self.line_weights, dtype=float)
        k = math.sqrt(2.0 / float(np.dot(w, w)))  # √(Σ (w_i K)² / 2) = level
        accel = np.outer(w * k, np.asarray(self.accel_rms_g) * GRAVITY_M_S2)
        rate = np.outer(w * k, np.asarray(self.rate_rms_dps) * _DEG)
        return accel, rate

    def mount_rms(self, rpm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """RMS per axis of the mount's linear (g) and angular (°/s) vibration after the damper."""
        accel, rate = self.frame_amplitudes()
        scale = ((self.rpm if rpm is None else rpm) / self.rpm) ** 2
        f = self.line_frequencies_hz(rpm)
        g_lin = np.array([abs(self.linear.transmissibility(x)) for x in f])[:, None]
        g_ang = np.array([abs(self.angular.transmissibility(x)) for x in f])[:, None]
        a = np.sqrt(np.sum((accel * g_lin * scale) ** 2, axis=0) / 2.0) / GRAVITY_M_S2
        r = np.sqrt(np.sum((rate * g_ang * scale) ** 2, axis=0) / 2.0) / _DEG
        return a, r


class MountVibration:
    """The mount's vibration over time (module doc): `at(t)` -> linear acceleration, rotation, rate and
    angular acceleration; `shake(truth)` -> the carrier's truth with it added."""

    def __init__(self, spec: VibrationSpec, rotor: RotorRate | None = None, seed: int = 0) -> None:
        self.spec = spec
        self.rotor = rotor if rotor is not None else ConstantRotorRate(spec.rpm)
        self._constant = isinstance(self.rotor, ConstantRotorRate)
        self._orders = np.asarray(spec.orders(), dtype=float)
        rng = np.random.default_rng([seed, 0x5649_4232])  # a stream of its own: other draws stay as they were
        self._accel, self._rate = spec.frame_amplitudes()
        n = len(self._orders)
        self._accel_phase = rng.uniform(0.0, 2.0 * math.pi, (n, 3))
        self._rate_phase = rng.uniform(0.0, 2.0 * math.pi, (n, 3))
        self._matrix_rpm = math.nan
        self._matrix = np.zeros((12, 2 * n))
        self._x, self._sc = np.zeros(n), np.zeros(2 * n)  # each step's line angles and their (sin, cos)
        # a varying rate: the line matrix on a grid of rates (module doc, "Cost"), each interval made once
        self._grid_log_step = math.log1p(RPM_GRID_STEP)
        self._grid: dict[int, tuple[float, float, np.ndarray, np.ndarray]] = {}
        self._node: tuple[float, float, np.ndarray, np.ndarray] = (math.inf, -math.inf, self._matrix, self._matrix)
        # the rotor's angle (rad), integrated from the rate (trapezoid) when the rate follows a log
        self._theta_t_s = 0.0
        self._theta_rad = 0.0
        self._theta_rpm = self.rotor.rpm_at(0.0)

    def _rotor_angle(self, t_s: float) -> tuple[float, float]:
        """(rotor angle rad, present rpm) at t_s."""
        if self._constant:
            rpm = self.rotor.rpm_at(t_s)
            return 2.0 * math.pi * rpm / 60.0 * t_s, rpm
        rpm = self.rotor.rpm_at(t_s)
        dt = t_s - self._theta_t_s
        self._theta_rad += 2.0 * math.pi * (self._theta_rpm + rpm) / 120.0 * dt
        self._theta_t_s, self._theta_rpm = t_s, rpm
        return self._theta_rad, rpm

    def _line_matrix(self, rpm: float) -> np.ndarray:
        """The line matrix at this rotor rate: exact for a configured (constant) rate or a stopped rotor,
        else linear between the two nodes of the rate grid around it (module doc, "Cost")."""
        if self._constant or rpm <= 0.0:
            if rpm != self._matrix_rpm:
                self._matrix, self._matrix_rpm = self._exact_line_matrix(rpm), rpm
            return self._matrix
        low_rpm, high_rpm, low, slope = self._node
        if not low_rpm <= rpm < high_rpm:  # the rate left the grid interval: the one it is in now
            self._node = low_rpm, high_rpm, low, slope = self._grid_interval(rpm)
        return low + (rpm - low_rpm) * slope

    def _grid_node_rpm(self, k: int) -> float:
        """The rate of grid node k: spec.rpm · (1 + RPM_GRID_STEP)^k."""
        return self.spec.rpm * math.exp(k * self._grid_log_step)

    def _grid_interval(self, rpm: float) -> tuple[float, float, np.ndarray, np.ndarray]:
        """The grid interval holding `rpm`: its two rates, the line matrix at the lower and its change per
        rev/min up to the upper, made the first time the rate comes into that interval."""
        k = math.floor(math.log(rpm / self.spec.rpm) / self._grid_log_step)
        while rpm < self._grid_node_rpm(k):  # the rounding of log and exp at a node
            k -= 1
        while rpm >= self._grid_node_rpm(k + 1):
            k += 1
        found = self._grid.get(k)
        if found is None:
            low_rpm, high_rpm = self._grid_node_rpm(k), self._grid_node_rpm(k + 1)
            low, high = self._exact_line_matrix(low_rpm), self._exact_line_matrix(high_rpm)
            found = self._grid[k] = (low_rpm, high_rpm, low, (high - low) / (high_rpm - low_rpm))
        return found

    def _exact_line_matrix(self, rpm: float) -> np.ndarray:
        """The linear map from each line's (sin, cos) of n_i·θ to the 12 outputs (acceleration, rotation,
        rate, angular acceleration; x y z each) at this rotor rate: amplitude·|H| and phase + ∠H folded
        into A·sin(x + φ) = A cos φ · sin x + A sin φ · cos x."""
        spec = self.spec
        scale = (rpm / spec.rpm) ** 2
        m = np.zeros_like(self._matrix)
        for i, f in enumerate(spec.line_frequencies_hz(rpm)):
            w = 2.0 * math.pi * f
            h_lin, h_ang = spec.linear.transmissibility(f), spec.angular.transmissibility(f)
            a = self._accel[i] * abs(h_lin) * scale
            pa = self._accel_phase[i] + cmath.phase(h_lin)
            r = self._rate[i] * abs(h_ang) * scale
            pr = self._rate_phase[i] + cmath.phase(h_ang)
            s, c = 2 * i, 2 * i + 1
            m[0:3, s], m[0:3, c] = a * np.cos(pa), a * np.sin(pa)  # a·sin(x + φ)
            if w > 0.0:
                # rotation: the integral of the rate r·sin(x + φ), i.e. −(r/ω)·cos(x + φ)
                m[3:6, s], m[3:6, c] = (r / w) * np.sin(pr), -(r / w) * np.cos(pr)
            m[6:9, s], m[6:9, c] = r * np.cos(pr), r * np.sin(pr)  # rate: r·sin(x + φ)
            m[9:12, s], m[9:12, c] = -(r * w) * np.sin(pr), (r * w) * np.cos(pr)  # its derivative
        return m

    def at(self, t_s: float) -> list[float]:
        """[a_x, a_y, a_z (m/s²), δ_x, δ_y, δ_z (rad), ω_x, ω_y, ω_z (rad/s), α_x, α_y, α_z (rad/s²)]
        of the mount (body axes) at t_s."""
        theta, rpm = self._rotor_angle(t_s)
        x, sc = np.multiply(self._orders, theta, out=self._x), self._sc  # the lines' angles n_i·θ
        np.sin(x, out=sc[0::2])
        np.cos(x, out=sc[1::2])
        return (self._line_matrix(rpm) @ sc).tolist()  # type: ignore[no-any-return]

    def shake(self, truth: CarrierTruth) -> CarrierTruth:
        """The carrier's truth with the mount's vibration added (module doc)."""
        ax, ay, az, dx, dy, dz, wx, wy, wz, qx, qy, qz = self.at(truth.t_s)
        roll, pitch, yaw = truth.roll_rad, truth.pitch_rad, truth.yaw_rad
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        # the body-axis acceleration into NED: R_eb (Z-Y-X) times a
        n = (cy * cp * ax + (cy * sp * sr - sy * cr) * ay + (cy * sp * cr + sy * sr) * az,
             sy * cp * ax + (sy * sp * sr + cy * cr) * ay + (sy * sp * cr - cy * sr) * az,
             -sp * ax + cp * sr * ay + cp * cr * az)
        p, q, r = truth.rate_body_rad_s
        pd, qd, rd = truth.rate_dot_body_rad_s2
        e = truth.accel_earth_m_s2
        return _new_carrier_truth((truth.t_s, roll + dx, pitch + dy, yaw + dz, (p + wx, q + wy, r + wz),
                                   (pd + qx, qd + qy, rd + qz), (e[0] + n[0], e[1] + n[1], e[2] + n[2])))

    def describe(self, duration_s: float = 0.0) -> dict[str, Any]:
        """The configured excitation and what the damper passes of it, for the summary of a run of
        `duration_s`: at the rotor rate's median over the run (a flight's rotors idle on the ground at
        its start and end, so its start would say nothing of its flight)."""
        spec = self.spec
        n = max(1, int(duration_s / 0.1))
        rpm = float(np.median([self.rotor.rpm_at(duration_s * k / n) for k in range(n + 1)]))
        frame_a, frame_r = spec.frame_amplitudes()
        mount_a, mount_r = spec.mount_rms(rpm)
        return {"rotor_rate": "configured" if self._constant else "follows the carrier",
                "rotor_rpm": rpm,  # the median over the run
                "lines_hz": [round(f, 3) for f in spec.line_frequencies_hz(rpm)],
                "frame_accel_rms_g": list(spec.accel_rms_g), "frame_rate_rms_dps": list(spec.rate_rms_dps),
                "mount_accel_rms_g": [round(float(v), 6) for v in mount_a],
                "mount_rate_rms_dps": [round(float(v), 6) for v in mount_r],
                "damper": {"linear_natural_hz": spec.linear.natural_hz,
                           "linear_damping_ratio": spec.linear.damping_ratio,
                           "angular_natural_hz": spec.angular.natural_hz,
                           "angular_damping_ratio": spec.angular.damping_ratio}}
