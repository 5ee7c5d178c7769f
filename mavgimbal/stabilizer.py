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
   attitude error), so their blend is closer to the truth than either. Where they disagree by more
   than 0.05 g, the carrier is accelerating (a multirotor tilts to accelerate: the apparent vertical
   tilts with it, its magnitude hardly changes) and the estimator gets no accelerometer reading for
   that sample (`estimation.NO_ACCELEROMETER`): the gyro carries the attitude until they agree again
   (`carrier_fusion.VerticalBlend`).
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

Each step is a named function or object with its own tests: carrier fusion in `mavgimbal.carrier_fusion`
(`CarrierExtrapolator`, `lever_arm_acceleration`, `autopilot_vertical`, `VerticalBlend`), the frame
rotations in `mavgimbal.kinematics`, and here `sample_interval`, `euler_yaw_rate`, `angle_loop_rate`,
`pitch_frame_rate_reference` and `RateLoopAxis` (integrator, joint limits, anti-windup); `update` calls
them in the order above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from math import cos, sin
from typing import Any

from mavgimbal import estimation, kinematics, setpoints
from mavgimbal.carrier_fusion import (
    CarrierExtrapolator,
    VerticalBlend,
    autopilot_vertical,
    lever_arm_acceleration,
)
from mavgimbal.estimation import NO_ACCELEROMETER, AttitudeEstimator
from mavgimbal.kinematics import (
    JointTrig,
    carrier_to_pitch_frame,
    feedforward_joint_rates_trig,
    inv_cos_limited,
    joint_trig,
    line_of_sight_yaw,
)
from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.rotations import Vec3, mul_vec, rot_x, rot_y, wrap_pi
from mavgimbal.schema import ConfigError, Key, Section
from mavgimbal.setpoints import SetpointShaper, ShaperParams
from mavgimbal.types import (
    CarrierState,
    GimbalDeviceError,
    GimbalSetpoint,
    GimbalState,
    ImuSample,
    YawFrame,
)

SAMPLE_PERIOD_S = 1.0 / 819.2
_RETRACT_DONE_RAD = math.radians(1.0)
_GAP_S = 10.0 * SAMPLE_PERIOD_S  # a longer interval between samples is a gap in the data, not a period
# Read every control cycle: enum members as module constants (through the class, a descriptor call in
# CPython 3.11), and the MotorCommand built as its NamedTuple __new__ builds it (tuple.__new__ of the
# class on the values) without that Python-level call; together 0.4 µs, 2.5 % of `update` (measured)
_EARTH, _DRIVE = YawFrame.EARTH, MotorState.DRIVE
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
    the neutral position inside the limits, and an estimator that can be built here (an optional one's
    package installed), as the stabilizer builds it at start-up."""
    try:
        setpoints.ShaperParams.from_config({k: section_cfg[k] for k in setpoints.CONFIG}, "stabilizer")
    except ConfigError as exc:
        return list(exc.problems)
    problems = []
    kind = section_cfg["estimator"]
    try:
        estimation.make_estimator(kind, (full_cfg.get("estimator") or {}).get(kind))
    except ConfigError as exc:
        problems += [f"stabilizer.estimator: {problem}" for problem in exc.problems]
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


# ================================================================ the control steps (pure functions)


def sample_interval(now_s: float, last_s: float | None) -> float:
    """The time since the last IMU sample, within 0.1 ms .. 50 ms (one period for the first sample)."""
    if last_s is None:
        return SAMPLE_PERIOD_S
    dt = now_s - last_s
    return 1e-4 if dt < 1e-4 else 0.05 if dt > 0.05 else dt


def euler_yaw_rate(roll_rad: float, pitch_rad: float, rate_rad_s: Vec3) -> float:
    """The camera's earth-yaw rate from the pitch-frame gyro (Z-Y-X Euler kinematics):
    ψ̇ = (ω_y sin φ + ω_z cos φ) / cos θ, with cos θ kept ≥ 1e-3 in magnitude near ±90°."""
    _, wy, wz = rate_rad_s
    cp = cos(pitch_rad)
    return (wy * sin(roll_rad) + wz * cos(roll_rad)) / (cp if abs(cp) > 1e-3 else 1e-3)


def angle_loop_rate(reference_rate_rad_s: float, angle_error_rad: float, gain_per_s: float,
                    max_rate_rad_s: float) -> float:
    """Angle loop: Euler-rate reference = shaped rate + gain · angle error, within ±`max_rate_rad_s`."""
    r = reference_rate_rad_s + gain_per_s * angle_error_rad
    return max_rate_rad_s if r > max_rate_rad_s else -max_rate_rad_s if r < -max_rate_rad_s else r


def pitch_frame_rate_reference(roll_rad: float, pitch_rad: float, pitch_rate_rad_s: float,
                               yaw_rate_rad_s: float) -> tuple[float, float]:
    """Euler-rate references (θ̇, ψ̇; no roll rate: a two-axis gimbal does not control it) as the pitch
    frame's (ω_y, ω_z) at the camera's roll φ and pitch θ (Z-Y-X Euler kinematics):
    ω_y = cos φ θ̇ + sin φ cos θ ψ̇,  ω_z = −sin φ θ̇ + cos φ cos θ ψ̇."""
    cr, sr = cos(roll_rad), sin(roll_rad)
    cyaw = cos(pitch_rad) * yaw_rate_rad_s
    return cr * pitch_rate_rad_s + sr * cyaw, -sr * pitch_rate_rad_s + cr * cyaw


class RateLoopAxis:
    """One axis of the rate loop (pitch-frame y -> the pitch joint, z -> the heading joint): its
    integrator, its joint's limits and the joint-rate bound, with anti-windup."""

    __slots__ = ("p_gain", "i_gain_per_s", "i_limit_rad_s", "lo_rad", "hi_rad", "max_rate_rad_s", "integral_rad_s",
                 "pushing")

    def __init__(self) -> None:
        self.p_gain = self.i_gain_per_s = self.i_limit_rad_s = self.max_rate_rad_s = 0.0
        self.lo_rad, self.hi_rad = -math.inf, math.inf
        self.integral_rad_s = 0.0  # ∫ ki · e dt
        self.pushing = False  # the last command would have pushed the joint further into its limit

    def configure(self, p_gain: float, i_gain_per_s: float, i_limit_rad_s: float, lo_rad: float, hi_rad: float,
                  max_rate_rad_s: float) -> None:
        """New gains and limits; the integrator kept (bounded by the new limit)."""
        self.p_gain, self.i_gain_per_s, self.i_limit_rad_s = p_gain, i_gain_per_s, i_limit_rad_s
        self.lo_rad, self.hi_rad, self.max_rate_rad_s = lo_rad, hi_rad, max_rate_rad_s
        self.integral_rad_s = max(-i_limit_rad_s, min(i_limit_rad_s, self.integral_rad_s))

    def limit(self, command_rad_s: float, joint_rad: float, error_rad_s: float, dt_s: float) -> float:
        """The joint-rate command within the limits, and the integrator advanced by one step.

        A joint at a limit is not pushed further into it (command 0, `pushing`); the command is bounded by
        ±`max_rate_rad_s`. Anti-windup: no integration in the direction in which the command is saturated
        (conditional integration), and the integral within ±`i_limit_rad_s`."""
        pushing = (joint_rad >= self.hi_rad and command_rad_s > 0.0) or \
            (joint_rad <= self.lo_rad and command_rad_s < 0.0)
        self.pushing = pushing
        saturated = True
        if pushing:
            command_rad_s = 0.0
        elif abs(command_rad_s) > self.max_rate_rad_s:
            command_rad_s = math.copysign(self.max_rate_rad_s, command_rad_s)
        else:
            saturated = False
        if not (saturated and error_rad_s * command_rad_s > 0.0):
            il = self.i_limit_rad_s
            i = self.integral_rad_s + self.i_gain_per_s * dt_s * error_rad_s
            self.integral_rad_s = il if i > il else -il if i < -il else i
        return command_rad_s


# ================================================================ stabilizer


class Stabilizer:
    def __init__(self, params: StabilizerParams | None = None, estimator_config: dict[str, Any] | None = None) -> None:
        self.p = p = params or StabilizerParams()
        self.attitude: AttitudeEstimator = estimation.make_estimator(
            p.estimator, (estimator_config or {}).get(p.estimator))
        self.shaper = SetpointShaper(p.shaper_params())
        self._rate_y = RateLoopAxis()  # the rate loop: pitch-frame y (the pitch joint) and z (the heading joint)
        self._rate_z = RateLoopAxis()
        self._take_params(p)
        self._last_t: float | None = None
        self._cycle = 0
        self._cmd = MotorCommand(MotorState.HOLD)
        self.at_pitch_limit = False
        self.at_yaw_limit = False
        # carrier fusion
        self.fresh = False
        self.heading_rad: float | None = None
        self._carrier = CarrierExtrapolator()
        self._blend = VerticalBlend()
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
        self._max_rate = r(p.max_rate_dps)
        i_limit, jm = r(p.integrator_limit_dps), r(p.max_joint_rate_dps)
        self._rate_y.configure(p.pitch_rate_p_gain, p.pitch_rate_i_gain_per_s, i_limit, r(p.pitch_min_deg),
                               r(p.pitch_max_deg), jm)
        yaw_lo, yaw_hi = (-math.inf, math.inf) if p.yaw_continuous else (r(p.yaw_min_deg), r(p.yaw_max_deg))
        self._rate_z.configure(p.yaw_rate_p_gain, p.yaw_rate_i_gain_per_s, i_limit, yaw_lo, yaw_hi, jm)
        self._lever: Vec3 | None = lever if any(lever) else None  # type: ignore[assignment]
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

    def apply_estimator_config(self, kind: str, section_cfg: dict[str, Any]) -> None:
        """New parameters of estimator `kind` (its ``estimator.<kind>`` section). If it is the one running,
        it is rebuilt from them and resumes from its saved state (attitude, bias, start-up time): only
        the coefficients change. Another kind's parameters are used when it is selected (a restart)."""
        new = estimation.make_estimator(kind, section_cfg)  # ConfigError before anything changes
        if kind == self.p.estimator:
            new.state = self.attitude.state
            self.attitude = new

    # ------------------------------------------------------------ the cycle

    def update(self, sample: ImuSample, setpoint: GimbalSetpoint, carrier: CarrierState | None,
               joints_rad: tuple[float, float] | None) -> MotorCommand:
        """One IMU sample through the steps of the module doc; the motor command."""
        now = sample.t_s
        dt = sample_interval(now, self._last_t)
        self._last_t = now
        # carrier fusion: the autopilot's data at this sample (None while the vehicle module publishes
        # none: stale)
        cn = self._carrier.advance(now, carrier) if carrier is not None else None
        self.fresh = cn is not None
        self.heading_rad = cn.heading_rad if cn is not None else None

        # the joints the IMU sits at: measured, else last cycle's estimate
        jp0, jy0 = joints_rad if joints_rad is not None else self.joints_rad
        trig = joint_trig(jp0, jy0)

        # estimator, on the accelerometer corrected by what the carrier's data explains
        acc, lever_removed = self._corrected_accelerometer(sample.accel_m_s2, cn, trig, joints_rad is not None, dt)
        est = self.attitude
        if self._lever is not None and not lever_removed:
            est.motion_uncompensated()  # no recent carrier rates: the lever arm's acceleration stays in `acc`
        est.update(sample.gyro_rad_s, acc, dt)
        roll, pitch = est.roll_rad, est.pitch_rad

        if joints_rad is not None:  # measured (encoders)
            jp, jy = joints_rad
            self.joints_rad = joints_rad
        else:
            jp, jy = self._estimated_joint_angles(pitch, cn)
            trig = joint_trig(jp, jy)
        yaw_vehicle = self._camera_yaw(cn, trig, jy, roll, pitch, est.rate_rad_s, dt)

        self._cycle += 1
        div = self._divisor
        if div != 1 and (self._cycle - 1) % div:
            return self._cmd  # between control cycles the last command stands
        dtc = dt * div
        if dt > _GAP_S:
            # the IMU was silent (the app held the motors): do not integrate the loops across the gap —
            # one integrator step of a stiff rate loop over 50 ms would spin the camera — start them afresh
            dtc = SAMPLE_PERIOD_S * div
            self.hold_loops()

        sh = self.shaper
        sh.update(setpoint, now, dtc, pitch, yaw_vehicle, jp, jy, self.heading_rad,
                  cn.heading_rate_rad_s if cn is not None else None)
        if not sh.stabilize:
            self._cmd = self._retract(jp, jy)
            return self._cmd
        self.retracted = False
        self._cmd = self._control(cn, roll, pitch, est.rate_rad_s, jp, jy, trig, yaw_vehicle, dtc, joints_rad is None)
        return self._cmd

    def _corrected_accelerometer(self, accel_m_s2: Vec3, cn: CarrierExtrapolator | None, trig: JointTrig,
                                 joints_measured: bool, dt_s: float) -> tuple[Vec3, bool]:
        """Step 2: the accelerometer as the estimator gets it, and whether the lever arm's acceleration was
        removed from it. Both corrections need the carrier's rates *now* (`CarrierExtrapolator.recent`): the lever
        arm's α×r + ω×(ω×r), and the blend with the autopilot's vertical, which also needs measured joint
        angles to carry that vertical into the pitch frame."""
        if cn is None or not cn.recent:
            self._blend.bypass(accel_m_s2)
            return accel_m_s2, False
        lever_removed = False
        lever = self._lever
        if lever is not None:
            assert cn.rate_rad_s is not None
            ax, ay, az = carrier_to_pitch_frame(lever_arm_acceleration(cn.rate_rad_s, cn.rate_dot_rad_s2, lever),
                                                trig)
            f0, f1, f2 = accel_m_s2
            accel_m_s2 = (f0 - ax, f1 - ay, f2 - az)
            lever_removed = True
        w = self._vehicle_tilt_weight
        if w > 0.0 and joints_measured:
            blended = self._blend.blend(accel_m_s2, carrier_to_pitch_frame(autopilot_vertical(cn), trig), w, dt_s)
            # None: the carrier accelerates (the two verticals disagree), the gyro alone carries this sample
            accel_m_s2 = NO_ACCELEROMETER if blended is None else blended
        else:
            self._blend.bypass(accel_m_s2)
        return accel_m_s2, lever_removed

    def _estimated_joint_angles(self, pitch_rad: float, cn: CarrierExtrapolator | None) -> tuple[float, float]:
        """Step 3 without encoders: θp from the camera's pitch and the carrier's attitude, θh from the
        commanded heading-joint rate integrated (`joints_rad`, the last estimate)."""
        jy = self._joint_yaw_est
        jp = pitch_rad
        if cn is not None:
            if not self._yaw_earth_known:
                # no earth yaw yet: start from the heading joint's own estimate (0 at start)
                self.camera_yaw_earth_rad = wrap_pi(cn.heading_rad + jy)
            jy, jp = kinematics.joints_for_line_of_sight(cn.m_earth_body, pitch_rad, self.camera_yaw_earth_rad)
        self.joints_rad = (jp, jy)
        return jp, jy

    def _camera_yaw(self, cn: CarrierExtrapolator | None, trig: JointTrig, jy: float, roll_rad: float,
                    pitch_rad: float, rate_rad_s: Vec3, dt_s: float) -> float:
        """The camera's yaw, earth frame (`camera_yaw_earth_rad`) and vehicle frame (returned): from the
        carrier's attitude and the joints while the autopilot's data is fresh, else dead-reckoned from the
        gyro (earth) and the heading joint (vehicle)."""
        if cn is not None:
            yaw_los = line_of_sight_yaw(cn.m_earth_body, trig)
            # the matrix is the message's; the vehicle has turned by heading-rate · age since
            yaw_earth = wrap_pi(yaw_los + cn.heading_rad - cn.heading_msg_rad)
            self.camera_yaw_earth_rad = yaw_earth
            self.camera_yaw_vehicle_rad = yaw_vehicle = wrap_pi(yaw_earth - cn.heading_rad)
            self._yaw_earth_known = True
        else:
            self.camera_yaw_earth_rad = wrap_pi(self.camera_yaw_earth_rad
                                                + euler_yaw_rate(roll_rad, pitch_rad, rate_rad_s) * dt_s)
            self.camera_yaw_vehicle_rad = yaw_vehicle = jy
        return yaw_vehicle

    def _control(self, cn: CarrierExtrapolator | None, roll_rad: float, pitch_rad: float, rate_rad_s: Vec3, jp: float,
                 jy: float, trig: JointTrig, yaw_vehicle_rad: float, dt_s: float,
                 integrate_joint_yaw: bool) -> MotorCommand:
        """Step 5: angle loops -> Euler-rate references -> pitch-frame rate references -> rate loop with
        feedforward -> joint limits, saturation and anti-windup -> the motor command."""
        sh = self.shaper
        ref_p, ref_yaw = sh.pitch_ref, sh.yaw_ref  # the shaped references (angle_rad, rate_rad_s)
        m = self._max_rate
        pitch_rate_ref = angle_loop_rate(ref_p.rate_rad_s, ref_p.angle_rad - pitch_rad, self._ka_p, m)
        if sh.yaw_frame is _EARTH:
            yaw_rate_ref = angle_loop_rate(ref_yaw.rate_rad_s, wrap_pi(ref_yaw.angle_rad - self.camera_yaw_earth_rad),
                                           self._ka_y, m)
        else:
            # follow: the vehicle's own yaw rate (when known) plus the shaped motion relative to it
            yaw_rate_ref = angle_loop_rate(ref_yaw.rate_rad_s + (cn.heading_rate_rad_s if cn is not None else 0.0),
                                           wrap_pi(ref_yaw.angle_rad - yaw_vehicle_rad), self._ka_y, m)

        ref_y, ref_z = pitch_frame_rate_reference(roll_rad, pitch_rad, pitch_rate_ref, yaw_rate_ref)
        _, wy, wz = rate_rad_s
        e_y, e_z = ref_y - wy, ref_z - wz
        inv_c = inv_cos_limited(trig[0])  # 1/cos θp, bounded in the singular band
        ff_p = ff_y = 0.0
        if cn is not None and cn.rate_rad_s is not None and self._feedforward:
            ff_p, ff_y = feedforward_joint_rates_trig(cn.rate_rad_s, trig, inv_c)
        # joint rates = feedforward + G(ω_ref + kp·e + ∫ki·e), G of eq. 17-18: θ̇ = v_y, ψ̇ = v_z / cos θp
        ry, rz = self._rate_y, self._rate_z
        cmd_p = ff_p + ref_y + ry.p_gain * e_y + ry.integral_rad_s
        cmd_y = ff_y + (ref_z + rz.p_gain * e_z + rz.integral_rad_s) * inv_c
        # joint limits, joint-rate bound and anti-windup
        cmd_p = ry.limit(cmd_p, jp, e_y, dt_s)
        cmd_y = rz.limit(cmd_y, jy, e_z, dt_s)
        self.at_pitch_limit = sh.at_pitch_limit or ry.pushing
        self.at_yaw_limit = sh.at_yaw_limit or rz.pushing
        if integrate_joint_yaw:
            self._joint_yaw_est += cmd_y * dt_s
        return _new_command(MotorCommand, (_DRIVE, cmd_p, cmd_y))

    def _retract(self, jp: float, jy: float) -> MotorCommand:
        """Joint-space move to the retract angles (no stabilization), then motors off."""
        self.hold_loops()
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
        self._rate_y.integral_rad_s = self._rate_z.integral_rad_s = 0.0

    def state(self, now_s: float, setpoint: GimbalSetpoint, carrier: CarrierState | None,
              joints_rad: tuple[float, float] | None, failure: GimbalDeviceError) -> GimbalState:
        est = self.attitude
        roll, pitch = est.roll_rad, est.pitch_rad
        jp, jy = joints_rad if joints_rad is not None else self.joints_rad
        fresh = carrier is not None
        heading = self.heading_rad if fresh else None
        heading_rate = self._carrier.heading_rate_rad_s if fresh and carrier is not None and \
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
