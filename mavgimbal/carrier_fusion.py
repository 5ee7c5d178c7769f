"""Carrier fusion: the autopilot's attitude and rates at the IMU sample's time, and what they correct.

The stabilizer's second step (`mavgimbal.stabilizer`, module doc), as named parts:

* `CarrierExtrapolator` — the autopilot's messages (`CarrierState`, each with its own timestamp on our
  clock) carried forward to each IMU sample: heading by the heading rate, body rates by their rate of
  change and its change (second order), over at most `EXTRAPOLATE_S`.
* `lever_arm_acceleration` — what the carrier's rotation adds to the accelerometer of an IMU mounted
  away from the rotation centre: α×r + ω×(ω×r) (rigid-body kinematics).
* `autopilot_vertical` — the autopilot's down axis in carrier axes, turned forward over the message's
  age by the mean rate since it.
* `VerticalBlend` — the accelerometer with a share of its reading replaced by the autopilot's vertical
  while the two agree; while they disagree, no accelerometer reading at all (the carrier's own linear
  acceleration, which neither source's vertical shows the same way), for at most `DISAGREE_MAX_S`.

Plain floats and `math`: these run once per IMU sample (819.2 Hz), where numpy's per-call overhead on
3-vectors would cost more than the arithmetic.
"""

from __future__ import annotations

import math

from mavgimbal.rotations import Mat3, Vec3, quat_to_matrix, wrap_pi
from mavgimbal.types import GRAVITY_M_S2, CarrierState

SAMPLE_PERIOD_S = 1.0 / 819.2
EXTRAPOLATE_S = 0.05  # the carrier's rates and heading are extrapolated over at most this age
# The autopilot's vertical is blended in only while the accelerometer, low-passed over 40 ms (its noise
# then 4.6 mg rms: ADIS16350 1.85 mg/sqrt(Hz)), is within 0.05 g of it, the deviation the default
# estimator's gate rejects (3°)
BLEND_TAU_S = 0.04
BLEND_AGREE_M_S2 = 0.05 * GRAVITY_M_S2
_BLEND_K = SAMPLE_PERIOD_S / BLEND_TAU_S  # the low-pass gain per sample
_BLEND_AGREE2_M2_S4 = BLEND_AGREE_M_S2 * BLEND_AGREE_M_S2  # (compared with a squared norm)
# A disagreement that lasts longer than this is no longer taken for the carrier's acceleration: a
# multirotor holds an acceleration for seconds (a 3 m/s² dash to 15 m/s lasts 5 s), a steady turn for
# tens of seconds, while an autopilot attitude or joint zero that is off by more than 3° stays off; the
# accelerometer then goes to the estimator whole again (its gate and time constants decide)
DISAGREE_MAX_S = 60.0
_DOWN_M_S2 = -GRAVITY_M_S2  # specific force of a level sensor at rest, along its z axis
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class CarrierExtrapolator:
    """The autopilot's messages carried forward to each IMU sample.

    Per message (`message`): its attitude matrix and heading rate, and, when its body rates are new, their
    rate of change from the previous rates (valid half an interval back) and that rate of change's own
    change (the jerk). Per sample (`advance`): ω(now) = ω + ω̇·age + ½·jerk·age² with ω̇ at the message
    time, ω̇(now) = ω̇ + jerk·age, and the heading turned by the heading rate, each over the message's age
    bounded to 0 .. `EXTRAPOLATE_S` (a message stamped ahead of the sample is not run backwards; beyond a
    few message periods a rate's trend is no longer known).

    After `advance`, the carrier at that sample is read from the attributes (as an estimator's attitude
    after its `update`): `heading_rad`, `rate_rad_s`, `rate_dot_rad_s2`, `recent`, `age_s`, with the
    message's `m_earth_body`, `heading_msg_rad`, `heading_rate_rad_s` and `rates`.
    """

    def __init__(self) -> None:
        # the last message
        self.t_s: float | None = None
        self.m_earth_body: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # body FRD -> NED
        self.heading_msg_rad = 0.0  # the heading of that matrix (the message's, not extrapolated)
        self.heading_rate_rad_s = 0.0  # earth-frame yaw rate (0 when the message gives none)
        self.rates: Vec3 | None = None  # body rates p, q, r as the message gave them; None: it gives none
        self._rates_t: float | None = None  # when the rates last changed
        self._mid_rate_dot: Vec3 = _ZERO  # rate of change between the last two rate samples
        self._jerk: Vec3 = _ZERO
        self._rate_dot_ok = False
        self._half_interval_s = 0.0
        self._rate_dot0: Vec3 = _ZERO  # the rates' derivative at the message time
        self._recent_horizon_s = EXTRAPOLATE_S  # rates older than this are not recent
        # the carrier at the last sample (`advance`)
        self.heading_rad = 0.0  # vehicle heading (NED yaw), extrapolated, wrapped to [-π, π)
        self.rate_rad_s: Vec3 | None = None  # body rates, extrapolated (None with `rates`)
        self.rate_dot_rad_s2: Vec3 = _ZERO  # their rate of change
        self.recent = False  # rates recent enough that their extrapolation holds the carrier's motion now
        self.age_s = 0.0  # the sample's time minus the message's (not bounded)

    def message(self, carrier: CarrierState) -> None:
        """A new autopilot message (once per message; `advance` calls it when the message time changes)."""
        self.t_s = carrier.t_s
        self.m_earth_body = m = quat_to_matrix(carrier.q_earth_body)
        self.heading_msg_rad = math.atan2(m[1][0], m[0][0])
        hr = carrier.heading_rate_rad_s
        self.heading_rate_rad_s = hr if math.isfinite(hr) else 0.0
        n = carrier.rate_body_rad_s
        if not (math.isfinite(n[0]) and math.isfinite(n[1]) and math.isfinite(n[2])):
            # body rates unknown (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE alone carries none): attitude and
            # heading are still used, feedforward and the lever-arm correction are not
            self.rates = None
            self._rates_t = None
            self._rate_dot_ok = False
        elif n != self.rates:
            # new rates (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE repeats ATTITUDE's, those are not new): rate
            # of change from the previous rates (valid half an interval back) and its own change (jerk)
            interval = carrier.t_s - self._rates_t if self._rates_t is not None else -1.0
            if 0.002 < interval < 0.2:
                inv = 1.0 / interval
                o = self.rates
                assert o is not None
                rd = ((n[0] - o[0]) * inv, (n[1] - o[1]) * inv, (n[2] - o[2]) * inv)
                if self._rate_dot_ok:
                    od = self._mid_rate_dot
                    self._jerk = ((rd[0] - od[0]) * inv, (rd[1] - od[1]) * inv, (rd[2] - od[2]) * inv)
                self._mid_rate_dot = rd
                self._rate_dot_ok = True
                self._half_interval_s = 0.5 * interval
            else:
                self._mid_rate_dot = self._jerk = _ZERO
                self._rate_dot_ok = False
                self._half_interval_s = 0.0
            self.rates = n
            self._rates_t = carrier.t_s
            # ω̇ at the message time is the mid-interval difference moved forward by half an interval.
            # The lever-arm correction needs the angular acceleration *now*: from a message older than the
            # extrapolation horizon (or one and a half message intervals, for a slow stream) it would hold
            # a past value, a constant error that the estimator's low-pass keeps, while the sway's own
            # acceleration, left in, averages out
            d, j, h = self._mid_rate_dot, self._jerk, self._half_interval_s
            self._rate_dot0 = (d[0] + j[0] * h, d[1] + j[1] * h, d[2] + j[2] * h)
            self._recent_horizon_s = max(EXTRAPOLATE_S, 3.0 * h)

    def advance(self, now_s: float, carrier: CarrierState) -> CarrierExtrapolator:
        """The carrier at `now_s` from `carrier`, the vehicle module's latest (fresh) state; returns self."""
        t_msg = carrier.t_s
        if t_msg != self.t_s:
            self.message(carrier)
        self.age_s = since = now_s - t_msg
        age = 0.0 if since < 0.0 else EXTRAPOLATE_S if since > EXTRAPOLATE_S else since
        self.heading_rad = wrap_pi(carrier.heading_rad + self.heading_rate_rad_s * age)
        rates = self.rates
        if rates is None:
            self.rate_rad_s = None
            self.rate_dot_rad_s2 = _ZERO
            self.recent = False
            return self
        self.recent = since <= self._recent_horizon_s
        since = now_s - (self._rates_t if self._rates_t is not None else t_msg)
        age = 0.0 if since < 0.0 else EXTRAPOLATE_S if since > EXTRAPOLATE_S else since
        r0, r1, r2 = rates
        d0, d1, d2 = self._rate_dot0
        j0, j1, j2 = self._jerk
        h2 = 0.5 * age * age
        self.rate_rad_s = (r0 + d0 * age + j0 * h2, r1 + d1 * age + j1 * h2, r2 + d2 * age + j2 * h2)
        self.rate_dot_rad_s2 = (d0 + j0 * age, d1 + j1 * age, d2 + j2 * age)
        return self


def lever_arm_acceleration(rate_rad_s: Vec3, rate_dot_rad_s2: Vec3, lever_m: Vec3) -> Vec3:
    """The acceleration of a point at `lever_m` from the rotation centre of a rigid body turning at ω
    with angular acceleration α (all in the body's axes): α×r + ω×(ω×r), tangential plus centripetal."""
    w0, w1, w2 = rate_rad_s
    a0, a1, a2 = rate_dot_rad_s2
    rx, ry, rz = lever_m
    c0, c1, c2 = w1 * rz - w2 * ry, w2 * rx - w0 * rz, w0 * ry - w1 * rx  # ω×r
    return (a1 * rz - a2 * ry + w1 * c2 - w2 * c1,
            a2 * rx - a0 * rz + w2 * c0 - w0 * c2,
            a0 * ry - a1 * rx + w0 * c1 - w1 * c0)


def autopilot_vertical(carrier: CarrierExtrapolator) -> Vec3:
    """The earth's down axis in carrier axes by the autopilot: the third row of its attitude matrix,
    turned forward over the message's age by the mean body rate since the message (the message's and
    the extrapolated rate): d(down)/dt = −ω × down in body axes."""
    gx, gy, gz = carrier.m_earth_body[2]
    age = carrier.age_s
    if age > 0.0 and carrier.rate_rad_s is not None and carrier.rates is not None:
        w0, w1, w2 = carrier.rate_rad_s
        r0, r1, r2 = carrier.rates
        m0, m1, m2 = 0.5 * (w0 + r0), 0.5 * (w1 + r1), 0.5 * (w2 + r2)
        return (gx - (m1 * gz - m2 * gy) * age, gy - (m2 * gx - m0 * gz) * age, gz - (m0 * gy - m1 * gx) * age)
    return (gx, gy, gz)


class VerticalBlend:
    """The accelerometer with `weight` of its reading replaced by the autopilot's vertical (as the
    specific force an accelerometer at rest reads, −g along the down axis), while the accelerometer
    low-passed over `BLEND_TAU_S` is within `BLEND_AGREE_M_S2` of it; while it is not, no reading.

    The two verticals have independent errors (the IMU's noise and turn-on bias — ADIS16350: 1.85
    mg/sqrt(Hz), 0.7 mg in-run, and 1 mg tilts the vertical by 0.057° — against the autopilot's attitude
    error), so their blend is closer to the truth than either; the gyro still carries everything fast.

    Where they disagree by more, the accelerometer reads the carrier's linear acceleration on top of
    gravity (f = a − g): a multirotor tilts to accelerate, and 0.05 g of horizontal acceleration tilts the
    apparent vertical by 2.9° while its magnitude changes by 0.1 % only, so no magnitude gate can reject
    it, and an estimator that fused it would hold the camera square to the apparent vertical (measured in
    the manoeuvres of a recorded ArduPilot flight: 10° of line-of-sight error). The autopilot's attitude
    comes from a filter that knows the vehicle's acceleration (its GNSS velocity), so it is the one to
    believe: the reading is withheld (`None`) and the gyro carries the attitude until the two agree again.
    A disagreement that lasts beyond `DISAGREE_MAX_S` is taken for an error of the autopilot's attitude or
    of the joint zero, and the accelerometer is passed on whole.
    """

    def __init__(self) -> None:
        self.low_passed_m_s2: Vec3 = (0.0, 0.0, _DOWN_M_S2)
        self.disagree_s = 0.0  # how long the two have disagreed (0 while they agree)
        self.withheld_samples = 0

    def blend(self, accel_m_s2: Vec3, down: Vec3, weight: float, dt_s: float = SAMPLE_PERIOD_S) -> Vec3 | None:
        """One sample, `dt_s` after the last, with `down` the autopilot's down axis in the accelerometer's
        axes: the low-pass updated; the blended reading where the two agree, None while they disagree (up
        to `DISAGREE_MAX_S`, counted in the samples' own time), `accel_m_s2` after that."""
        k = _BLEND_K
        ax, ay, az = accel_m_s2
        g = _DOWN_M_S2
        fx, fy, fz = g * down[0], g * down[1], g * down[2]  # the specific force at rest
        lx, ly, lz = self.low_passed_m_s2
        lx += k * (ax - lx)
        ly += k * (ay - ly)
        lz += k * (az - lz)
        self.low_passed_m_s2 = (lx, ly, lz)
        dx, dy, dz = lx - fx, ly - fy, lz - fz
        if dx * dx + dy * dy + dz * dz < _BLEND_AGREE2_M2_S4:
            self.disagree_s = 0.0
            return (ax + weight * (fx - ax), ay + weight * (fy - ay), az + weight * (fz - az))
        self.disagree_s += dt_s
        if self.disagree_s > DISAGREE_MAX_S:
            return accel_m_s2
        self.withheld_samples += 1
        return None

    def bypass(self, accel_m_s2: Vec3) -> None:
        """A sample with no vertical to blend: the low-pass restarts from it (no stale history when the
        blend resumes), and so does the disagreement's duration."""
        self.low_passed_m_s2 = accel_m_s2
        self.disagree_s = 0.0
