"""Two-axis line-of-sight stabilizer: estimator -> setpoint shaping -> cascaded angle/rate loops -> joints.

One `update` per IMU sample (819.2 Hz):

1. **Estimator** (`mavgimbal.estimation`, named by `stabilizer.estimator`, its section
   `estimator.<name>`): the pitch frame's roll and pitch over the horizon, drift-compensated by the
   accelerometer, and the bias-corrected gyro rate. The default is `estimation.DEFAULT`; `gyro` is
   plain gyro integration, kept for comparison (bench/bench_closed_loop.py compares them all).
2. **Carrier fusion**: the autopilot's attitude and body rates (`CarrierState`, from
   AUTOPILOT_STATE_FOR_GIMBAL_DEVICE or ATTITUDE, whichever the autopilot sends) are time-aligned: the
   vehicle module puts each message's own timestamp on our clock (`t_s`), and the stabilizer
   extrapolates rates and heading from `t_s` to the IMU sample's time with the rate of change seen
   between the last two messages. The vehicle module publishes no attitude once its data is stale
   (`link.carrier_timeout_s`, 0.5 s, protocol §14 H 55); then feedforward is off,
   earth-frame yaw unavailable (the camera's earth yaw is then dead-reckoned from the gyro so a locked
   yaw keeps its line of sight), and stabilization goes on from the IMU alone. The lever arm's
   acceleration (the IMU off the carrier's rotation centre, `imu_lever_arm_m`) is removed from the
   accelerometer only while the last message is within the extrapolation horizon; otherwise the
   estimator is told that its accelerometer carries it (`motion_uncompensated`). Under the same
   condition, and while the joint angles are measured (encoders), the autopilot's vertical carried
   through the joints replaces `vehicle_tilt_weight` of the accelerometer's reading: the two verticals
   have independent errors (the IMU's accelerometer noise and turn-on bias, the autopilot's
   attitude error), so their blend is closer to the truth than either.
3. **Joint angles** θh, θp from the motor backend where it knows them (encoders, servo positions),
   otherwise estimated: θp from the camera's pitch and the carrier's attitude, θh by integrating the
   commanded heading-joint rate.
4. **Setpoint shaping** (`setpoints.SetpointShaper`): smooth, limited references (pitch over the
   horizon; yaw in the vehicle or the earth frame).
5. **Control**, per axis, every `control_divisor`-th sample:

       angle loop:  Euler-rate reference = shaped rate + angle_gain · (shaped angle − measured angle)
       rate loop:   pitch-frame rate reference ω_ref from the Euler rates (camera roll/pitch), then
                    joint rates = feedforward (eq. 15–16, carrier rates, fresh data only)
                                + G(ω_ref + rate_p_gain · e + ∫ rate_i_gain · e),   e = ω_ref − ω_gyro
       with G the map from pitch-frame rates to joint rates of eq. 17–18 (θ̇ = v_y, ψ̇ = v_z / cos θp,
       singular band handled by `kinematics.inv_cos_limited`).

   Each axis has its own gains (`pitch_angle_gain_per_s`, `pitch_rate_p_gain`, `pitch_rate_i_gain_per_s`
   for the pitch angle and the pitch-frame y rate loop, `yaw_*` for yaw and z): the frames' inertias
   differ, and `mavgimbal tune` identifies and tunes each axis on its own.

   The rate integrator is the loop's stiffness against the carrier's motion (an integral of a rate
   error is an inertial angle error); the angle loop on the drift-compensated angle removes what the
   gyro's bias would otherwise let drift. Anti-windup: the integrator stops while its axis is at a joint
   limit in the direction it pushes, or while the joint-rate command saturates, and it is bounded.

The measured angle for pitch is the estimator's (horizon); for yaw it is the camera's yaw relative to
the vehicle (follow) or to North (lock), from the carrier attitude and the joint angles while the
autopilot data is fresh, otherwise the joint angle (follow) or the dead-reckoned earth yaw (lock).
RETRACT drives the joints (joint-space loop) to the retract angles, then switches the motors off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from math import atan2, cos, sin  # (per sample: a name, not an attribute)
from typing import Any

from mavgimbal import estimation, kinematics, setpoints
from mavgimbal.estimation import AttitudeEstimator
from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.rotations import mul_vec, quat_to_matrix, rot_x, rot_y, wrap_pi
from mavgimbal.schema import ConfigError, Key, Section
from mavgimbal.setpoints import SetpointShaper, ShaperParams
from mavgimbal.types import (
    GRAVITY_M_S2,
    CarrierState,
    GimbalDeviceError,
    GimbalSetpoint,
    GimbalState,
    ImuSample,
    YawFrame,
)

SAMPLE_PERIOD_S = 1.0 / 819.2
_RETRACT_DONE_RAD = math.radians(1.0)
_EXTRAPOLATE_S = 0.05  # the carrier's rates and heading are extrapolated over at most this age
# The autopilot's vertical is blended in only while the accelerometer, low-passed over 40 ms (its noise
# then 4.6 mg rms: ADIS16350 1.85 mg/sqrt(Hz)), is within 0.05 g of it, the deviation the default
# estimator's gate rejects (3°)
_BLEND_TAU_S = 0.04
_BLEND_K = SAMPLE_PERIOD_S / _BLEND_TAU_S  # its gain per sample
_BLEND_AGREE_M_S2 = 0.05 * GRAVITY_M_S2
_BLEND_AGREE2_M2_S4 = _BLEND_AGREE_M_S2 * _BLEND_AGREE_M_S2  # (compared with a squared norm)
_DOWN_M_S2 = -GRAVITY_M_S2  # specific force of a level sensor at rest, along its z axis
_GAP_S = 10.0 * SAMPLE_PERIOD_S  # a longer interval between samples is a gap in the data, not a period
# enum members read every cycle, as module constants (through the class, a descriptor call in CPython 3.11)
_EARTH, _DRIVE = YawFrame.EARTH, MotorState.DRIVE
_PI, _TWO_PI = math.pi, 2.0 * math.pi  # wrap_pi's, written out in `update`
_COS_MIN = kinematics.DEFAULT_COS_MIN  # inv_cos_limited's band, written out in `update`
_COS_MIN2 = _COS_MIN * _COS_MIN
# a MotorCommand built as its NamedTuple __new__ builds it (tuple.__new__ of the class on the values),
# without that Python-level call: once per control cycle
_new_command = tuple.__new__

# The control gains, one set per axis (the axes carry different inertia; `mavgimbal tune` sets each on
# its own identified plant): (key after the axis prefix, default, doc, max). The defaults are the ODrive's
# (a velocity-controlled drive, hand-tuned on the simulated plant); the servo backends bring their own
# (`motors.DEFAULT_GAINS`).
_GAIN_KEYS: tuple[tuple[str, float, str, float], ...] = (
    ("angle_gain_per_s", 10.0, "angle loop gain: rate reference per radian of angle error", 100.0),
    ("rate_p_gain", 0.8, "rate loop proportional gain (joint rate per LOS rate error)", 20.0),
    ("rate_i_gain_per_s", 200.0, "rate loop integral gain", 2000.0),
)
GAIN_KEYS: tuple[str, ...] = tuple(k for k, *_ in _GAIN_KEYS)
AXES: tuple[str, str] = ("pitch", "yaw")


def split_shared_gains(data: Any, where: str = "stabilizer") -> Any:
    """Raw config data with the shared gain keys of earlier versions (``stabilizer.rate_p_gain`` for both
    axes) put in the per-axis keys (``pitch_rate_p_gain`` and ``yaw_rate_p_gain``); a document that gives
    both the shared and a per-axis key of one gain is refused (ConfigError naming both), since which one
    is meant cannot be known."""
    if not isinstance(data, dict) or not isinstance(data.get("stabilizer"), dict):
        return data
    stab = dict(data["stabilizer"])
    problems = []
    for key in GAIN_KEYS:
        if key not in stab:
            continue
        both = [f"{axis}_{key}" for axis in AXES if f"{axis}_{key}" in stab]
        if both:
            problems.append(f"{where}.{key}: the shared key of both axes and {where}.{both[0]} are both set "
                            f"(allowed: {where}.pitch_{key} and {where}.yaw_{key}, or {where}.{key} alone)")
            continue
        value = stab.pop(key)
        for axis in AXES:
            stab[f"{axis}_{key}"] = value
    if problems:
        raise ConfigError(problems)
    return {**data, "stabilizer": stab}


CONFIG: Section = {
    **{f"{axis}_{key}": Key(default, f"{axis} {doc}", float, min=0.0, max=hi)
       for axis in ("pitch", "yaw") for key, default, doc, hi in _GAIN_KEYS},
    "integrator_limit_dps": Key(400.0, "bound of the rate loop integrator", float, min=0.0, max=2000.0),
    "max_rate_dps": Key(120.0, "largest line-of-sight rate the angle loop may ask for (slews + corrections)",
                        float, min=1.0, max=1000.0),
    "max_joint_rate_dps": Key(400.0, "largest joint rate commanded to the motors", float, min=1.0, max=3000.0),
    "control_divisor": Key(1, "run the control loops on every n-th IMU sample (estimator: every sample)", int,
                           min=1, max=64),
    "feedforward": Key(True, "use the autopilot's carrier rates as feedforward (eq. 15-16)"),
    "estimator": Key(estimation.DEFAULT, "attitude estimator (mavgimbal.estimation; its parameters are the "
                     "section estimator.<name>): " + ", ".join(estimation.ESTIMATORS) + "; gyro = gyro "
                     "integration only (no drift compensation; for comparison)",
                     str, choices=tuple(estimation.ESTIMATORS)),
    "imu_lever_arm_m": Key([0.04, 0.0, 0.07], "IMU position from the carrier's rotation centre, carrier FRD "
                           "axes (m): its acceleration is removed from the accelerometer while the autopilot's "
                           "rates are fresh", list, item_kind=float, length=3),
    "vehicle_tilt_weight": Key(0.5, "share of the vertical the estimator takes from the autopilot's attitude "
                               "carried through the joint encoders instead of from the IMU's accelerometer, "
                               "while the autopilot's rates are recent, the joint angles measured and the "
                               "accelerometer within 0.05 g of it (0: the accelerometer alone; servo "
                               "backends: 0)", float, min=0.0, max=0.95),
    **setpoints.CONFIG,
}


def validate(section_cfg: dict[str, Any], full_cfg: dict[str, Any]) -> list[str]:
    """Cross-field rules of the ``stabilizer`` section (config.load runs them): the limits' min < max,
    and the neutral position inside the limits."""
    try:
        setpoints.ShaperParams.from_config({k: section_cfg[k] for k in setpoints.CONFIG}, "stabilizer")
    except ConfigError as exc:
        return list(exc.problems)
    problems = []
    lo, hi = section_cfg["pitch_min_deg"], section_cfg["pitch_max_deg"]
    if not lo <= section_cfg["neutral_pitch_deg"] <= hi:
        problems.append(f"stabilizer.neutral_pitch_deg: {section_cfg['neutral_pitch_deg']:g} is outside the pitch "
                        f"limits (allowed: {lo:g} .. {hi:g})")
    if not section_cfg["yaw_continuous"]:
        lo, hi = section_cfg["yaw_min_deg"], section_cfg["yaw_max_deg"]
        if not lo <= section_cfg["neutral_yaw_deg"] <= hi:
            problems.append(f"stabilizer.neutral_yaw_deg: {section_cfg['neutral_yaw_deg']:g} is outside the yaw "
                            f"limits (allowed: {lo:g} .. {hi:g})")
    return problems


@dataclass(frozen=True)
class StabilizerParams:
    """All of CONFIG (validated section as keyword arguments: ``StabilizerParams(**cfg['stabilizer'])``)."""

    pitch_angle_gain_per_s: float = 10.0
    pitch_rate_p_gain: float = 0.8
    pitch_rate_i_gain_per_s: float = 200.0
    yaw_angle_gain_per_s: float = 10.0
    yaw_rate_p_gain: float = 0.8
    yaw_rate_i_gain_per_s: float = 200.0
    integrator_limit_dps: float = 400.0
    max_rate_dps: float = 120.0
    max_joint_rate_dps: float = 400.0
    control_divisor: int = 1
    feedforward: bool = True
    estimator: str = estimation.DEFAULT
    imu_lever_arm_m: tuple[float, float, float] | list[float] = (0.04, 0.0, 0.07)
    vehicle_tilt_weight: float = 0.5
    # the setpoint shaper's keys, defaults from its schema
    pitch_min_deg: float = setpoints.CONFIG["pitch_min_deg"].default
    pitch_max_deg: float = setpoints.CONFIG["pitch_max_deg"].default
    yaw_min_deg: float = setpoints.CONFIG["yaw_min_deg"].default
    yaw_max_deg: float = setpoints.CONFIG["yaw_max_deg"].default
    yaw_continuous: bool = setpoints.CONFIG["yaw_continuous"].default
    pitch_max_rate_dps: float = setpoints.CONFIG["pitch_max_rate_dps"].default
    yaw_max_rate_dps: float = setpoints.CONFIG["yaw_max_rate_dps"].default
    pitch_max_accel_dps2: float = setpoints.CONFIG["pitch_max_accel_dps2"].default
    yaw_max_accel_dps2: float = setpoints.CONFIG["yaw_max_accel_dps2"].default
    rate_timeout_s: float = setpoints.CONFIG["rate_timeout_s"].default
    neutral_pitch_deg: float = setpoints.CONFIG["neutral_pitch_deg"].default
    neutral_yaw_deg: float = setpoints.CONFIG["neutral_yaw_deg"].default
    retract_pitch_deg: float = setpoints.CONFIG["retract_pitch_deg"].default
    retract_yaw_deg: float = setpoints.CONFIG["retract_yaw_deg"].default

    def __post_init__(self) -> None:
        object.__setattr__(self, "imu_lever_arm_m", tuple(self.imu_lever_arm_m))  # YAML gives a list

    def shaper_params(self) -> ShaperParams:
        return ShaperParams.from_config({k: getattr(self, k) for k in setpoints.CONFIG}, "stabilizer")


assert {f.name for f in fields(StabilizerParams)} == set(CONFIG), "StabilizerParams and CONFIG out of step"


# ================================================================ stabilizer


class Stabilizer:
    def __init__(self, params: StabilizerParams | None = None, estimator_config: dict[str, Any] | None = None) -> None:
        self.p = p = params or StabilizerParams()
        self.attitude: AttitudeEstimator = estimation.make_estimator(
            p.estimator, (estimator_config or {}).get(p.estimator))
        self.shaper = SetpointShaper(p.shaper_params())
        self._take_params(p)
        self._i_y = 0.0  # rate integrators, pitch-frame y and z (rad/s)
        self._i_z = 0.0
        self._last_t: float | None = None
        self._cycle = 0
        self._cmd = MotorCommand(MotorState.HOLD)
        self.at_pitch_limit = False
        self.at_yaw_limit = False
        self.fresh = False
        # carrier fusion
        self._carrier_t: float | None = None
        self._carrier_rates: tuple[float, float, float] | None = None
        self._rates_t: float | None = None  # when the rates last changed
        self._carrier_mid_rate_dot = (0.0, 0.0, 0.0)
        self._carrier_jerk = (0.0, 0.0, 0.0)
        self._carrier_rate_dot_ok = False
        self._half_interval_s = 0.0
        self._carrier_d0 = (0.0, 0.0, 0.0)  # the rates' derivative at the message time (below)
        self._recent_horizon_s = _EXTRAPOLATE_S  # rates older than this are not recent
        self._acc_short: tuple[float, float, float] = (0.0, 0.0, -GRAVITY_M_S2)  # accelerometer, 40 ms low-pass
        self._carrier_m: kinematics.Mat3 | None = None
        self._carrier_heading_msg = 0.0
        self._heading_rate = 0.0
        self.heading_rad: float | None = None
        # joints and yaw
        self._joint_yaw_est = 0.0
        self.joints_rad = (0.0, 0.0)
        self.camera_yaw_earth_rad = 0.0  # dead-reckoned while the autopilot is stale
        self.camera_yaw_vehicle_rad = 0.0
        self._yaw_earth_known = False
        self.retracted = False

    def _take_params(self, p: StabilizerParams) -> None:
        lever = tuple(float(x) for x in p.imu_lever_arm_m)
        if len(lever) != 3 or not all(math.isfinite(x) for x in lever):
            raise ConfigError([f"stabilizer.imu_lever_arm_m: expected 3 finite numbers, got {list(p.imu_lever_arm_m)} "
                               "(allowed: a list of 3 numbers)"])
        r = math.radians
        self._ka_p, self._ka_y = p.pitch_angle_gain_per_s, p.yaw_angle_gain_per_s
        self._kp_p, self._kp_y = p.pitch_rate_p_gain, p.yaw_rate_p_gain
        self._ki_p, self._ki_y = p.pitch_rate_i_gain_per_s, p.yaw_rate_i_gain_per_s
        self._i_limit = r(p.integrator_limit_dps)
        self._max_rate = r(p.max_rate_dps)
        self._max_joint_rate = r(p.max_joint_rate_dps)
        self._pitch_lo, self._pitch_hi = r(p.pitch_min_deg), r(p.pitch_max_deg)
        self._yaw_lo, self._yaw_hi = (-math.inf, math.inf) if p.yaw_continuous else (r(p.yaw_min_deg), r(p.yaw_max_deg))
        self._lever = lever if any(lever) else None
        self._feedforward = p.feedforward
        self._divisor = p.control_divisor
        self._vehicle_tilt_weight = p.vehicle_tilt_weight

    def apply_config(self, section_cfg: dict[str, Any]) -> None:
        """New values of the `stabilizer` section (a MAVLink PARAM_SET), used from the next control cycle.

        Checked whole before anything changes (ConfigError as from the config file). The loop state —
        rate integrators (bounded by a new limit), carrier fusion, the estimator's attitude and bias,
        the shaped references — is kept, so a gain change does not kick the camera. The estimator's
        kind is not changed here (that needs a restart); its parameters are (`apply_estimator_config`).
        """
        p = StabilizerParams(**section_cfg)
        shaper_params = p.shaper_params()
        self._take_params(p)
        self.p = p
        self.shaper.apply_params(shaper_params)
        il = self._i_limit
        self._i_y = max(-il, min(il, self._i_y))
        self._i_z = max(-il, min(il, self._i_z))

    def apply_estimator_config(self, kind: str, section_cfg: dict[str, Any]) -> None:
        """New parameters of estimator `kind` (its ``estimator.<kind>`` section). If it is the one running,
        it is rebuilt from them and resumes from its saved state (attitude, bias, start-up time): only
        the coefficients change. Another kind's parameters are used when it is selected (a restart)."""
        new = estimation.make_estimator(kind, section_cfg)  # ConfigError before anything changes
        if kind == self.p.estimator:
            new.state = self.attitude.state
            self.attitude = new

    # ------------------------------------------------------------ carrier

    def _carrier_message(self, carrier: CarrierState) -> None:
        """A new autopilot message: its attitude matrix and heading rate, and its rates' derivatives (the
        rate of change from the previous rates, valid half an interval back, and its own change, the
        jerk), once per message; `update` extrapolates them to each sample."""
        self._carrier_t = carrier.t_s
        self._carrier_m = quat_to_matrix(carrier.q_earth_body)
        self._carrier_heading_msg = math.atan2(self._carrier_m[1][0], self._carrier_m[0][0])
        hr = carrier.heading_rate_rad_s
        self._heading_rate = hr if math.isfinite(hr) else 0.0
        n = carrier.rate_body_rad_s
        if not (math.isfinite(n[0]) and math.isfinite(n[1]) and math.isfinite(n[2])):
            # body rates unknown (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE alone carries none): attitude and
            # heading are still used, feedforward and the lever-arm correction are not
            self._carrier_rates = None
            self._rates_t = None
            self._carrier_rate_dot_ok = False
        elif n != self._carrier_rates:
            # new rates (AUTOPILOT_STATE_FOR_GIMBAL_DEVICE repeats ATTITUDE's, those are not new): rate
            # of change from the previous rates (valid half an interval back) and its own change (jerk)
            interval = carrier.t_s - self._rates_t if self._rates_t is not None else -1.0
            if 0.002 < interval < 0.2:
                inv = 1.0 / interval
                o = self._carrier_rates
                rd = ((n[0] - o[0]) * inv, (n[1] - o[1]) * inv, (n[2] - o[2]) * inv)
                if self._carrier_rate_dot_ok:
                    od = self._carrier_mid_rate_dot
                    self._carrier_jerk = ((rd[0] - od[0]) * inv, (rd[1] - od[1]) * inv,
                                          (rd[2] - od[2]) * inv)
                self._carrier_mid_rate_dot = rd
                self._carrier_rate_dot_ok = True
                self._half_interval_s = 0.5 * interval
            else:
                self._carrier_mid_rate_dot = self._carrier_jerk = (0.0, 0.0, 0.0)
                self._carrier_rate_dot_ok = False
                self._half_interval_s = 0.0
            self._carrier_rates = n
            self._rates_t = carrier.t_s
            # per message: ω̇ at the message time is the mid-interval difference moved forward by half
            # an interval; the lever-arm correction's horizon (below)
            d, j, h = self._carrier_mid_rate_dot, self._carrier_jerk, self._half_interval_s
            self._carrier_d0 = (d[0] + j[0] * h, d[1] + j[1] * h, d[2] + j[2] * h)
            self._recent_horizon_s = max(_EXTRAPOLATE_S, 3.0 * h)

    # ------------------------------------------------------------ the cycle

    def update(self, sample: ImuSample, setpoint: GimbalSetpoint, carrier: CarrierState | None,
               joints_rad: tuple[float, float] | None) -> MotorCommand:
        """One IMU sample through the steps of the module doc; the motor command.

        Runs every sample: the helpers of the per-sample steps are written out here (the carrier's
        extrapolation, `rotations.wrap_pi` as ``(a + π) % 2π − π``, `kinematics.inv_cos_limited`), and
        the values passed between the steps are locals, not tuples.
        """
        now = sample.t_s
        last = self._last_t
        if last is None:
            dt = SAMPLE_PERIOD_S
        else:  # the interval, within 0.1 ms .. 50 ms (comparisons: cheaper than min/max calls)
            dt = now - last
            dt = 1e-4 if dt < 1e-4 else 0.05 if dt > 0.05 else dt
        self._last_t = now

        # ---- carrier fusion: the carrier's body rates (w0, w1, w2) and angular acceleration (al0, al1,
        # al2) at this sample, extrapolated from the message's time; `fresh` and `heading_rad` (None
        # when stale)
        has_rates = recent = False
        if carrier is None:
            self.fresh = False
            self.heading_rad = heading = None
        else:
            t_msg = carrier.t_s
            if t_msg != self._carrier_t:
                self._carrier_message(carrier)
            self.fresh = True
            age = now - t_msg
            if age < 0.0:
                age = 0.0
            elif age > _EXTRAPOLATE_S:
                age = _EXTRAPOLATE_S  # extrapolate over at most a few message periods
            self.heading_rad = heading = (carrier.heading_rad + self._heading_rate * age + _PI) % _TWO_PI - _PI
            rates = self._carrier_rates
            if rates is not None:
                has_rates = True
                # the lever-arm correction needs the angular acceleration *now*: from a message older than
                # the extrapolation horizon (or one and a half message intervals, for a slow stream) it
                # would hold a past value, a constant error that the estimator's low-pass keeps, while the
                # sway's own acceleration, left in, averages out
                recent = now - t_msg <= self._recent_horizon_s
                age = now - (self._rates_t if self._rates_t is not None else t_msg)
                if age < 0.0:
                    age = 0.0
                elif age > _EXTRAPOLATE_S:
                    age = _EXTRAPOLATE_S
                # second-order extrapolation to now: ω(now) = ω + ω̇·age + ½·jerk·age², with ω̇ at the
                # message time (`_carrier_d0`)
                r0, r1, r2 = rates
                d0, d1, d2 = self._carrier_d0
                j0, j1, j2 = self._carrier_jerk
                al0, al1, al2 = d0 + j0 * age, d1 + j1 * age, d2 + j2 * age
                h2 = 0.5 * age * age
                w0, w1, w2 = r0 + d0 * age + j0 * h2, r1 + d1 * age + j1 * h2, r2 + d2 * age + j2 * h2

        acc = sample.accel_m_s2
        jp0, jy0 = joints_rad if joints_rad is not None else self.joints_rad
        lever_done = False  # the lever arm's acceleration was removed (then cp_.. are the joints' trig)
        lever = self._lever
        if has_rates and lever is not None and recent:
            # the IMU sits away from the carrier's rotation centre: remove α×r + ω×(ω×r) (carrier axes,
            # rotated into the pitch frame) so the accelerometer sees gravity, not the carrier's rotation
            rx, ry, rz = lever
            c0, c1, c2 = w1 * rz - w2 * ry, w2 * rx - w0 * rz, w0 * ry - w1 * rx
            vx = al1 * rz - al2 * ry + w1 * c2 - w2 * c1
            vy = al2 * rx - al0 * rz + w2 * c0 - w0 * c2
            vz = al0 * ry - al1 * rx + w0 * c1 - w1 * c0
            cy_, sy_ = cos(jy0), sin(jy0)
            cp_, sp_ = cos(jp0), sin(jp0)
            lever_done = True
            hx, hy = cy_ * vx + sy_ * vy, -sy_ * vx + cy_ * vy
            f0, f1, f2 = acc
            acc = (f0 - (cp_ * hx - sp_ * vz), f1 - hy, f2 - (sp_ * hx + cp_ * vz))
        w_ref = self._vehicle_tilt_weight
        if w_ref > 0.0 and joints_rad is not None and has_rates and recent:
            # a second vertical: the autopilot's (its attitude, turned forward by its rates over the
            # message's age), carried through the encoders' joint angles into the pitch frame, as the
            # specific force a sensor at rest there would read. Blended into the accelerometer, it
            # replaces that share of the accelerometer's noise and turn-on bias (ADIS16350: 1.85
            # mg/sqrt(Hz), 0.7 mg in-run; 1 mg tilts the vertical by 0.057°) by the autopilot's own
            # attitude error, which is independent of it; the gyro still carries everything fast
            gx, gy, gz = self._carrier_m[2]
            age = now - t_msg
            if age > 0.0:
                # turned by the mean rate since the message: the message's rates and the extrapolated
                m0, m1, m2 = 0.5 * (w0 + r0), 0.5 * (w1 + r1), 0.5 * (w2 + r2)
                gx, gy, gz = (gx - (m1 * gz - m2 * gy) * age, gy - (m2 * gx - m0 * gz) * age,
                              gz - (m0 * gy - m1 * gx) * age)
            if not lever_done:
                cy_, sy_ = cos(jy0), sin(jy0)
                cp_, sp_ = cos(jp0), sin(jp0)
            hx, hy = cy_ * gx + sy_ * gy, -sy_ * gx + cy_ * gy
            g = _DOWN_M_S2
            fx, fy, fz = g * (cp_ * hx - sp_ * gz), g * hy, g * (sp_ * hx + cp_ * gz)
            # only where the accelerometer agrees with it: a reading off by more than the carrier's
            # accelerations worth rejecting goes to the estimator whole, so that its gate sees the
            # whole deviation, not a blend that hides part of it
            k = _BLEND_K
            ax_, ay_, az_ = acc
            lx, ly, lz = self._acc_short
            lx += k * (ax_ - lx)
            ly += k * (ay_ - ly)
            lz += k * (az_ - lz)
            self._acc_short = (lx, ly, lz)
            dx, dy, dz = lx - fx, ly - fy, lz - fz
            if dx * dx + dy * dy + dz * dz < _BLEND_AGREE2_M2_S4:
                acc = (ax_ + w_ref * (fx - ax_), ay_ + w_ref * (fy - ay_), az_ + w_ref * (fz - az_))
        else:
            self._acc_short = acc
        est = self.attitude
        if not lever_done and lever is not None:
            est.motion_uncompensated()  # no recent carrier rates: the lever arm's acceleration stays in `acc`
        est.update(sample.gyro_rad_s, acc, dt)
        roll, pitch = est.roll_rad, est.pitch_rad
        wx, wy, wz = est.rate_rad_s
        cr, sr = cos(roll), sin(roll)
        cp = cos(pitch)
        # camera earth-yaw rate from the pitch-frame gyro (Z-Y-X Euler kinematics)
        yaw_rate_cam = (wy * sr + wz * cr) / (cp if abs(cp) > 1e-3 else 1e-3)

        # joint angles: from the backend, else estimated (module doc)
        if joints_rad is not None:
            jp, jy = joints_rad
        else:
            jy = self._joint_yaw_est
            jp = pitch
            if self._carrier_m is not None and heading is not None:
                if not self._yaw_earth_known:
                    # no earth yaw yet: start from the heading joint's own estimate (0 at start)
                    self.camera_yaw_earth_rad = wrap_pi(heading + jy)
                jy, jp = kinematics.joints_for_line_of_sight(self._carrier_m, pitch, self.camera_yaw_earth_rad)
        self.joints_rad = (jp, jy)
        if lever_done and jp0 == jp and jy0 == jy:
            cjp, sjp = cp_, sp_  # (pairs: CPython builds and unpacks a tuple for a 4-target assignment)
            cjy, sjy = cy_, sy_
        else:
            cjp, sjp = cos(jp), sin(jp)
            cjy, sjy = cos(jy), sin(jy)

        # camera yaw, earth and vehicle frame
        m = self._carrier_m
        if heading is not None and m is not None:
            # line of sight in carrier axes (kinematics.line_of_sight_angles, inlined: every sample)
            bx, by, bz = cjy * cjp, sjy * cjp, -sjp
            (m00, m01, m02), (m10, m11, m12), _ = m
            yaw_los = atan2(m10 * bx + m11 * by + m12 * bz, m00 * bx + m01 * by + m02 * bz)
            # the matrix is the message's; the vehicle has turned by heading-rate · age since
            yaw_earth = (yaw_los + heading - self._carrier_heading_msg + _PI) % _TWO_PI - _PI
            self.camera_yaw_earth_rad = yaw_earth
            self.camera_yaw_vehicle_rad = yaw_vehicle = (yaw_earth - heading + _PI) % _TWO_PI - _PI
            self._yaw_earth_known = True
        else:
            self.camera_yaw_earth_rad = wrap_pi(self.camera_yaw_earth_rad + yaw_rate_cam * dt)
            self.camera_yaw_vehicle_rad = yaw_vehicle = jy

        self._cycle += 1
        div = self._divisor
        if div != 1 and (self._cycle - 1) % div:
            return self._cmd  # between control cycles the last command stands
        dtc = dt * div
        if dt > _GAP_S:
            # the IMU was silent (the app held the motors): do not integrate the loops across the gap —
            # one integrator step of a stiff rate loop over 50 ms would spin the camera — start them afresh
            dtc = SAMPLE_PERIOD_S * div
            self._i_y = self._i_z = 0.0

        sh = self.shaper
        heading_rate = self._heading_rate if heading is not None else None
        sh.update(setpoint, now, dtc, pitch, yaw_vehicle, jp, jy, heading, heading_rate)
        if not sh.stabilize:
            self._cmd = self._retract(jp, jy)
            return self._cmd
        self.retracted = False

        # ---- angle loops -> Euler-rate references (earth-referenced pitch and yaw rates); the shaped
        # references read from the shaper's reference values (attributes: no property call per cycle)
        ref_p, ref_yaw = sh.pitch_ref, sh.yaw_ref
        pitch_rate_ref = ref_p.rate_rad_s + self._ka_p * (ref_p.angle_rad - pitch)
        if sh.yaw_frame is _EARTH:
            yaw_rate_ref = ref_yaw.rate_rad_s + self._ka_y * (
                (ref_yaw.angle_rad - self.camera_yaw_earth_rad + _PI) % _TWO_PI - _PI)
        else:
            # follow: the vehicle's own yaw rate (when known) plus the shaped motion relative to it
            yaw_rate_ref = ref_yaw.rate_rad_s + (heading_rate if heading is not None else 0.0) \
                + self._ka_y * ((ref_yaw.angle_rad - yaw_vehicle + _PI) % _TWO_PI - _PI)
        m = self._max_rate
        pitch_rate_ref = m if pitch_rate_ref > m else -m if pitch_rate_ref < -m else pitch_rate_ref
        yaw_rate_ref = m if yaw_rate_ref > m else -m if yaw_rate_ref < -m else yaw_rate_ref

        # ---- pitch-frame rate references (ω_y, ω_z) and the rate loop
        cyaw = cp * yaw_rate_ref
        ref_y = cr * pitch_rate_ref + sr * cyaw
        ref_z = -sr * pitch_rate_ref + cr * cyaw
        e_y = ref_y - wy
        e_z = ref_z - wz
        inv_c = 1.0 / cjp if cjp >= _COS_MIN or cjp <= -_COS_MIN else cjp / _COS_MIN2  # (inv_cos_limited)
        ff_p = ff_y = 0.0
        if has_rates and self._feedforward:
            # eq. 15-16 (kinematics.feedforward_joint_rates, inlined on the joint trig above)
            ff_p = w0 * sjy - w1 * cjy
            ff_y = -w2 - sjp * inv_c * (w0 * cjy + w1 * sjy)
        cmd_p = ff_p + ref_y + self._kp_p * e_y + self._i_y
        cmd_y = ff_y + (ref_z + self._kp_y * e_z + self._i_z) * inv_c

        # ---- limits and anti-windup
        push_p = (jp >= self._pitch_hi and cmd_p > 0.0) or (jp <= self._pitch_lo and cmd_p < 0.0)
        push_y = (jy >= self._yaw_hi and cmd_y > 0.0) or (jy <= self._yaw_lo and cmd_y < 0.0)
        jm = self._max_joint_rate
        sat_p = push_p or abs(cmd_p) > jm
        sat_y = push_y or abs(cmd_y) > jm
        if push_p:
            cmd_p = 0.0
        elif sat_p:
            cmd_p = math.copysign(jm, cmd_p)
        if push_y:
            cmd_y = 0.0
        elif sat_y:
            cmd_y = math.copysign(jm, cmd_y)
        il = self._i_limit
        # conditional integration: no growth in the direction that is already saturated
        if not (sat_p and e_y * cmd_p > 0.0):
            i = self._i_y + self._ki_p * dtc * e_y
            self._i_y = il if i > il else -il if i < -il else i
        if not (sat_y and e_z * cmd_y > 0.0):
            i = self._i_z + self._ki_y * dtc * e_z
            self._i_z = il if i > il else -il if i < -il else i
        self.at_pitch_limit = sh.at_pitch_limit or push_p
        self.at_yaw_limit = sh.at_yaw_limit or push_y
        if joints_rad is None:
            self._joint_yaw_est += cmd_y * dtc
        self._cmd = cmd = _new_command(MotorCommand, (_DRIVE, cmd_p, cmd_y))
        return cmd

    def _retract(self, jp: float, jy: float) -> MotorCommand:
        """Joint-space move to the retract angles (no stabilization), then motors off."""
        self._i_y = self._i_z = 0.0
        sh = self.shaper
        self.at_pitch_limit = sh.at_pitch_limit
        self.at_yaw_limit = sh.at_yaw_limit
        if self.retracted or (abs(sh.pitch_rad - jp) < _RETRACT_DONE_RAD and abs(sh.yaw_rad - jy) < _RETRACT_DONE_RAD
                              and sh.pitch_rate_rad_s == 0.0 and sh.yaw_rate_rad_s == 0.0):
            self.retracted = True
            return MotorCommand(MotorState.OFF)
        return MotorCommand(MotorState.DRIVE, sh.pitch_rate_rad_s + self._ka_p * (sh.pitch_rad - jp),
                            sh.yaw_rate_rad_s + self._ka_y * wrap_pi(sh.yaw_rad - jy))

    # ------------------------------------------------------------ status

    def hold_loops(self) -> None:
        """The motors do not follow the commands yet (a driver still starting up): the rate integrators
        stay at zero, so they do not wind up against joints that cannot move."""
        self._i_y = self._i_z = 0.0

    def state(self, now_s: float, setpoint: GimbalSetpoint, carrier: CarrierState | None,
              joints_rad: tuple[float, float] | None, failure: GimbalDeviceError) -> GimbalState:
        est = self.attitude
        roll, pitch = est.roll_rad, est.pitch_rad
        jp, jy = joints_rad if joints_rad is not None else self.joints_rad
        fresh = carrier is not None
        heading = self.heading_rad if fresh else None
        heading_rate = self._heading_rate if fresh and carrier is not None and \
            math.isfinite(carrier.heading_rate_rad_s) else None
        yaw_earth = self.camera_yaw_earth_rad if fresh and self._yaw_earth_known else None
        # camera angular velocity in earth-aligned axes (yaw-free: rotate by roll and pitch only)
        rates = mul_vec(rot_y(pitch), mul_vec(rot_x(roll), est.rate_rad_s))
        flags = failure
        if self.at_pitch_limit:
            flags |= GimbalDeviceError.AT_PITCH_LIMIT
        if self.at_yaw_limit:
            flags |= GimbalDeviceError.AT_YAW_LIMIT
        details: dict[str, object] = dict(est.diagnostics())
        details.update(carrier_fresh=fresh, yaw_earth_unavailable=self.shaper.yaw_earth_unavailable,
                       rates_expired=self.shaper.rates_expired, retracted=self.retracted)
        return GimbalState(now_s, roll, pitch, self.camera_yaw_vehicle_rad, yaw_earth, rates, heading, heading_rate,
                           self.shaper.yaw_frame, setpoint.mode, flags, jp, jy, details)
