"""Stabilizer: estimator, carrier fusion and staleness, feedforward, control limits, retract, closed loop."""

from __future__ import annotations

import math
import os
import random

import pytest

from mavgimbal import config, kinematics
from mavgimbal.motors import MotorCommand, MotorState, with_backend_gains
from mavgimbal.rotations import euler_to_quat, wrap_pi
from mavgimbal.stabilizer import (
    CONFIG,
    SAMPLE_PERIOD_S,
    RateLoopAxis,
    Stabilizer,
    StabilizerParams,
    angle_loop_rate,
    euler_yaw_rate,
    pitch_frame_rate_reference,
    sample_interval,
)
from mavgimbal.types import (
    GRAVITY_M_S2,
    CarrierState,
    GimbalDeviceError,
    GimbalSetpoint,
    ImuSample,
    SetpointMode,
    YawFrame,
)
from sitl.motion import euler_rates_to_body
from sitl.simulation import SimOptions, Simulation

DT = 1.0 / 819.2
D = math.radians
LEVEL = (0.0, 0.0, -GRAVITY_M_S2)
HOLD = GimbalSetpoint(SetpointMode.HOLD)


def tilted_accel(roll: float, pitch: float) -> tuple[float, float, float]:
    g = GRAVITY_M_S2
    return (g * math.sin(pitch), -g * math.sin(roll) * math.cos(pitch), -g * math.cos(roll) * math.cos(pitch))


def test_params_cover_the_config_section():
    cfg = config.default_config()["stabilizer"]
    assert set(cfg) == set(CONFIG)
    assert StabilizerParams(**cfg) == StabilizerParams()


# ---------------------------------------------------------------- carrier fusion, feedforward, staleness


def open_loop(**over) -> Stabilizer:
    """A stabilizer with every feedback gain at zero: its command is the feedforward alone."""
    p = {f"{axis}_{key}": 0.0 for axis in ("pitch", "yaw")
         for key in ("angle_gain_per_s", "rate_p_gain", "rate_i_gain_per_s")}
    p.update(over)
    return Stabilizer(StabilizerParams(**p))


def carrier(t_s: float, rates, heading: float = 0.0, roll: float = 0.0, pitch: float = 0.0) -> CarrierState:
    return CarrierState(t_s, t_s, euler_to_quat(roll, pitch, heading), rates, heading, 0.0, "ATTITUDE")


def sample(t_s: float, gyro=(0.0, 0.0, 0.0), acc=LEVEL) -> ImuSample:
    return ImuSample(t_s, gyro, acc)


def test_feedforward_is_eq_15_16_of_the_time_aligned_carrier_rates():
    st = open_loop()
    joints = (D(20.0), D(-35.0))
    # rates rising linearly: 0.1 rad/s per 20 ms on q
    st.update(sample(0.98), HOLD, carrier(0.98, (0.0, 0.1, 0.2)), joints)
    st.update(sample(1.0), HOLD, carrier(1.0, (0.0, 0.2, 0.2)), joints)
    cmd = st.update(sample(1.015), HOLD, carrier(1.0, (0.0, 0.2, 0.2)), joints)
    # extrapolated to 15 ms after the message: q = 0.2 + 5 rad/s² · 0.015 s
    expected = kinematics.feedforward_joint_rates((0.0, 0.275, 0.2), joints[1], joints[0])
    assert (cmd.pitch_joint_rate_rad_s, cmd.yaw_joint_rate_rad_s) == pytest.approx(expected, rel=1e-6)
    assert cmd.state is MotorState.DRIVE
    # AUTOPILOT_STATE_FOR_GIMBAL_DEVICE repeating ATTITUDE's rates 0.5 ms later is no new rate sample:
    # the extrapolation still runs from the rates' own time
    repeat = CarrierState(1.0005, 1.0005, euler_to_quat(0.0, 0.0, 0.0), (0.0, 0.2, 0.2), 0.0, 0.0,
                          "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE")
    cmd = st.update(sample(1.015 + DT), HOLD, repeat, joints)
    expected = kinematics.feedforward_joint_rates((0.0, 0.2 + 5.0 * (0.015 + DT), 0.2), joints[1], joints[0])
    assert (cmd.pitch_joint_rate_rad_s, cmd.yaw_joint_rate_rad_s) == pytest.approx(expected, rel=1e-6)


def test_the_cycle_equals_the_helpers():
    """`update`'s heading and camera yaws are `wrap_pi`'s, the heading joint's feedforward eq. 16 with
    `inv_cos_limited`, and its command a MotorCommand (built without the NamedTuple's Python-level
    __new__), bit for bit."""
    st = open_loop(feedforward=True)
    rng = random.Random(7)
    rates = (0.15, -0.1, 0.2)
    for i in range(400):
        t = 1.0 + i * DT
        heading = rng.uniform(-4.0, 4.0)  # (beyond ±π: wrapped)
        joints = (rng.uniform(-1.56, 0.5), rng.uniform(-2.7, 2.7))  # within the limits; down to 89.4°: the band
        cmd = st.update(sample(t), HOLD, carrier(t - 0.004, rates, heading=heading), joints)
        assert type(cmd) is MotorCommand and cmd.state is MotorState.DRIVE
        assert cmd == MotorCommand(MotorState.DRIVE, cmd.pitch_joint_rate_rad_s, cmd.yaw_joint_rate_rad_s)
        assert st.heading_rad == wrap_pi(heading + 0.0 * 0.004)
        assert st.camera_yaw_vehicle_rad == wrap_pi(st.camera_yaw_earth_rad - st.heading_rad)
        assert -math.pi <= st.camera_yaw_vehicle_rad < math.pi
        if i:  # the rates steady since the first message: the feedforward is eq. 15-16 of them
            jp, jy = joints
            ff_y = -rates[2] - math.sin(jp) * kinematics.inv_cos_limited(math.cos(jp)) * (
                rates[0] * math.cos(jy) + rates[1] * math.sin(jy))
            assert cmd.yaw_joint_rate_rad_s == pytest.approx(ff_y, rel=1e-12, abs=1e-12)


# ---------------------------------------------------------------- the control steps


def test_sample_interval_is_bounded():
    assert sample_interval(1.0, None) == SAMPLE_PERIOD_S
    assert sample_interval(1.0, 1.0 - SAMPLE_PERIOD_S) == pytest.approx(SAMPLE_PERIOD_S)
    assert sample_interval(1.0, 1.0) == 1e-4  # a repeated timestamp: not a zero step
    assert sample_interval(1.0, 0.5) == 0.05  # a long silence: at most 50 ms


def test_euler_yaw_rate_from_the_pitch_frame_gyro():
    assert euler_yaw_rate(0.0, 0.0, (0.3, 0.1, 0.2)) == pytest.approx(0.2)
    assert euler_yaw_rate(D(90.0), 0.0, (0.3, 0.1, 0.2)) == pytest.approx(0.1)
    assert euler_yaw_rate(0.0, D(60.0), (0.0, 0.0, 0.2)) == pytest.approx(0.4)
    assert math.isfinite(euler_yaw_rate(0.0, D(90.0), (0.0, 0.0, 0.2)))  # bounded at the singularity


def test_angle_loop_rate_is_shaped_rate_plus_gain_times_error_within_the_bound():
    assert angle_loop_rate(0.1, 0.02, 10.0, 2.0) == pytest.approx(0.3)
    assert angle_loop_rate(0.1, 1.0, 10.0, 2.0) == 2.0
    assert angle_loop_rate(-0.1, -1.0, 10.0, 2.0) == -2.0


def test_pitch_frame_rate_reference_is_the_euler_kinematics_without_roll_rate():
    rng = random.Random(11)
    for _ in range(50):
        roll, pitch = rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 0.7)
        dpitch, dyaw = rng.uniform(-2, 2), rng.uniform(-2, 2)
        _, q, r = euler_rates_to_body(roll, pitch, 0.0, dpitch, dyaw)
        assert pitch_frame_rate_reference(roll, pitch, dpitch, dyaw) == pytest.approx((q, r), abs=1e-12)


def axis(**over) -> RateLoopAxis:
    a = RateLoopAxis()
    kw = dict(p_gain=0.8, i_gain_per_s=200.0, i_limit_rad_s=1.0, lo_rad=D(-90.0), hi_rad=D(30.0), max_rate_rad_s=5.0)
    kw.update(over)
    a.configure(**kw)
    return a


def test_rate_loop_axis_integrates_and_bounds_its_integral():
    a = axis()
    assert a.limit(0.5, 0.0, 0.01, 0.001) == 0.5 and not a.pushing
    assert a.integral_rad_s == pytest.approx(200.0 * 0.001 * 0.01)
    for _ in range(1000):
        a.limit(0.5, 0.0, 1.0, 0.001)
    assert a.integral_rad_s == 1.0  # the bound
    a.configure(0.8, 200.0, 0.5, D(-90.0), D(30.0), 5.0)  # a smaller bound: the integral within it
    assert a.integral_rad_s == 0.5


def test_rate_loop_axis_does_not_push_a_joint_at_its_limit():
    a = axis()
    assert a.limit(0.7, D(30.0), 0.2, 0.001) == 0.0 and a.pushing
    assert a.limit(-0.7, D(30.0), -0.2, 0.001) == -0.7 and not a.pushing  # away from it: free
    assert a.limit(-0.7, D(-90.0), -0.2, 0.001) == 0.0 and a.pushing


def test_rate_loop_axis_saturates_and_stops_integrating_into_the_saturation():
    a = axis()
    assert a.limit(9.0, 0.0, 0.3, 0.001) == 5.0
    assert a.integral_rad_s == 0.0  # error and command the same way: no wind-up
    assert a.limit(-9.0, 0.0, 0.3, 0.001) == -5.0
    assert a.integral_rad_s == pytest.approx(200.0 * 0.001 * 0.3)  # the error unwinds it: allowed


def test_the_lever_arm_is_corrected_only_from_recent_carrier_rates():
    st = Stabilizer()  # the default estimator, whose start-up ramp needs a compensated accelerometer
    assert st.p.estimator == "gimbal"
    t = 0.0
    while t < 2.0:  # messages at 50 Hz, each as it arrives
        st.update(sample(t), HOLD, carrier(round(t / 0.02) * 0.02, (0.0, 0.1, 0.0)), None)
        t += DT
    tau_full = st.attitude.params["tau_acc_s"]
    assert st.attitude.diagnostics()["tau_acc_s"] < 0.5 * tau_full
    # the last message ages: still fresh for the vehicle module (0.5 s), too old for the lever arm's
    # angular acceleration, so the accelerometer goes to the estimator uncorrected, and it says so
    last = carrier(t, (0.0, 0.1, 0.0))
    while t < 2.1:
        st.update(sample(t), HOLD, last, None)
        t += DT
    assert st.fresh and st.attitude.diagnostics()["tau_acc_s"] == tau_full


def test_stale_autopilot_data_turns_feedforward_and_earth_yaw_off():
    st = open_loop()
    old = carrier(0.0, (0.3, -0.2, 0.4), heading=1.0)
    cmd = st.update(sample(0.1), HOLD, old, (0.0, 0.0))
    assert cmd.pitch_joint_rate_rad_s != 0.0  # fresh: feedforward acts
    state = st.state(0.1, HOLD, old, (0.0, 0.0), GimbalDeviceError.NONE)
    assert state.vehicle_heading_rad == pytest.approx(1.0) and state.yaw_earth_rad is not None
    # the vehicle module publishes no attitude once it is stale (its one staleness rule)
    cmd = st.update(sample(0.6), HOLD, None, (0.0, 0.0))
    assert (cmd.pitch_joint_rate_rad_s, cmd.yaw_joint_rate_rad_s) == (0.0, 0.0)
    state = st.state(0.6, HOLD, None, (0.0, 0.0), GimbalDeviceError.NONE)
    assert state.vehicle_heading_rad is None and state.yaw_earth_rad is None
    assert state.details["carrier_fresh"] is False
    # and with the feedforward switched off in the config, fresh data does not drive the joints either
    st2 = open_loop(feedforward=False)
    cmd = st2.update(sample(0.1), HOLD, carrier(0.1, (0.3, -0.2, 0.4)), (0.0, 0.0))
    assert (cmd.pitch_joint_rate_rad_s, cmd.yaw_joint_rate_rad_s) == (0.0, 0.0)


def test_stale_heading_freezes_the_locked_yaw_and_dead_reckons_it():
    st = Stabilizer()
    lock = GimbalSetpoint(SetpointMode.ANGLE, 0.0, D(30.0), yaw_frame=YawFrame.EARTH)
    c = carrier(0.0, (0.0, 0.0, 0.0), heading=D(10.0))
    st.update(sample(0.001), lock, c, (0.0, 0.0))
    assert st.shaper.yaw_frame is YawFrame.EARTH and st.camera_yaw_earth_rad == pytest.approx(D(10.0), abs=1e-6)
    # autopilot silent (no attitude published); the camera turns 0.2 rad/s in yaw: earth yaw is carried
    # on by the gyro
    t = 0.6
    for _ in range(100):
        st.update(sample(t, gyro=(0.0, 0.0, 0.2)), lock, None, (0.0, 0.0))
        t += DT
    assert st.shaper.yaw_earth_unavailable
    # (the first stale step spans the 0.6 s gap, limited to 50 ms)
    assert st.camera_yaw_earth_rad == pytest.approx(D(10.0) + 0.2 * (0.05 + 99 * DT), abs=2e-3)
    assert st.state(t, lock, None, (0.0, 0.0), GimbalDeviceError.NONE).yaw_earth_rad is None


# ---------------------------------------------------------------- limits, anti-windup, divisor, retract


def test_joint_at_its_limit_is_not_pushed_and_the_integrator_does_not_wind_up():
    st = Stabilizer()
    up = GimbalSetpoint(SetpointMode.ANGLE, D(25.0), 0.0)
    # the carrier pitched 20° down: pitch joint at its +30° limit, camera at +10° over the horizon
    at_limit = (D(30.0), 0.0)
    cam = tilted_accel(0.0, D(10.0))
    for k in range(2000):
        cmd = st.update(sample(k * DT, acc=cam), up, None, at_limit)
    assert cmd.pitch_joint_rate_rad_s == 0.0
    assert st.at_pitch_limit
    state = st.state(2000 * DT, up, None, at_limit, GimbalDeviceError.NONE)
    assert state.failure_flags & GimbalDeviceError.AT_PITCH_LIMIT
    assert abs(st._rate_y.integral_rad_s) <= D(StabilizerParams().integrator_limit_dps)
    # leaving the limit: the command at once points away from it, no wound-up integrator to unwind
    down = GimbalSetpoint(SetpointMode.ANGLE, D(-20.0), 0.0)
    for k in range(2000, 2400):
        cmd = st.update(sample(k * DT, acc=cam), down, None, at_limit)
    assert cmd.pitch_joint_rate_rad_s < 0.0


def test_joint_rate_command_saturates():
    # holding against a fast turn, the joints turn the other way at the limit, and only at the limit
    for sign in (1.0, -1.0):
        st = Stabilizer(StabilizerParams(max_joint_rate_dps=50.0))
        cmd = st.update(sample(0.0, gyro=(0.0, 5.0 * sign, -5.0 * sign)), HOLD, None, (0.0, 0.0))
        assert cmd.pitch_joint_rate_rad_s == pytest.approx(-sign * D(50.0))
        assert cmd.yaw_joint_rate_rad_s == pytest.approx(sign * D(50.0))


def test_control_divisor_holds_the_command_between_control_cycles():
    st = Stabilizer(StabilizerParams(control_divisor=4))
    cmds = [st.update(sample(k * DT, gyro=(0.0, 0.01 * k, 0.0)), HOLD, None, (0.0, 0.0)) for k in range(12)]
    assert cmds[1] is cmds[0] and cmds[3] is cmds[0] and cmds[4] is not cmds[0]
    assert cmds[5] is cmds[4] and cmds[8] is not cmds[4]


def test_retract_drives_the_joints_home_then_switches_off():
    st = Stabilizer()
    retract = GimbalSetpoint(SetpointMode.RETRACT)
    cmd = st.update(sample(0.0), retract, None, (D(10.0), D(20.0)))
    assert cmd.state is MotorState.DRIVE and cmd.pitch_joint_rate_rad_s < 0.0  # towards -90°
    # joints follow the shaped reference
    p = StabilizerParams()
    for k in range(1, int(3.0 / DT)):
        sh = st.shaper
        cmd = st.update(sample(k * DT), retract, None, (sh.pitch_rad, sh.yaw_rad))
    assert cmd.state is MotorState.OFF
    assert st.shaper.pitch_rad == pytest.approx(D(p.retract_pitch_deg))


# ---------------------------------------------------------------- closed loop (simulated world)


def test_stabilization_goes_on_when_the_autopilot_falls_silent():
    sim = Simulation(SimOptions(sways=[("pitch", 5.0, 1.0)], duration_s=12.0, seed=2, settle_s=7.0))
    step = sim.step
    silenced = []

    def hooked(now_s: float, dt_s: float) -> None:
        if now_s >= 6.0 and not silenced:
            sim.autopilot.step = lambda *args: None  # the autopilot falls silent (and ignores requests)
            silenced.append(now_s)
        step(now_s, dt_s)

    sim.step = hooked  # type: ignore[method-assign]
    summary = sim.run()
    state = sim.app.state()
    assert state.yaw_earth_rad is None and state.vehicle_heading_rad is None
    # from the IMU alone (no feedforward, no lever-arm correction): still below a sixth of the carrier's
    # motion (-15.6 dB); with the autopilot it is about -30 dB (bench/bench_stabilizer.py)
    assert summary["los_error_deg"]["pitch"]["rms"] < summary["carrier_motion_rms_deg"]["pitch"] / 6.0


def test_yaw_lock_holds_north_while_the_carrier_yaws():
    sim = Simulation(SimOptions(sways=[("yaw", 10.0, 0.5)], duration_s=10.0, seed=5, settle_s=6.0, yaw_earth=True))
    summary = sim.run()
    assert summary["carrier_motion_rms_deg"]["yaw"] > 6.0
    assert summary["los_error_deg"]["heading"]["rms"] < 0.1
    assert summary["los_error_deg"]["pitch"]["rms"] < 0.3


# LOS pitch RMS / max bounds: 2x the worst over seeds 1-10 with the default estimator ("gimbal"):
# experiment 2 0.103° / 0.229°, experiment 4 0.293° / 0.666°; heading max 0.295°
@pytest.mark.parametrize("name, rms_deg, max_deg", [("experiment2", 0.21, 0.46), ("experiment4", 0.59, 1.35)])
def test_paper_experiments_fly_as_sim_scenarios(name, rms_deg, max_deg):
    from sitl.scenarios import SCENARIOS

    assert {"experiment1", "experiment2", "experiment3", "experiment4"} <= set(SCENARIOS)
    seed = int(os.environ.get("MAVGIMBAL_TEST_SEED", "1"))
    summary = Simulation(SimOptions(scenario=name, duration_s=20.0, seed=seed, settle_s=8.0)).run()
    assert summary["scenario"] == name
    los = summary["los_error_deg"]
    assert set(los) == {"pitch", "heading"} and all(
        set(v) == {"rms", "max", "offset", "jitter_rms", "jitter_pp", "drift_deg_per_min"} for v in los.values())
    # the carrier sways by tens of degrees (experiment 4 adds accelerations of up to 0.45 g, which tilt the
    # accelerometer until the gate catches them): the line of sight stays within a few degrees
    assert summary["carrier_motion_rms_deg"]["pitch"] > 3.0
    assert los["pitch"]["rms"] < rms_deg and los["pitch"]["max"] < max_deg and los["heading"]["max"] < 0.6, los


def test_joint_angles_from_attitudes_when_the_backend_has_no_encoders():
    st = Stabilizer()
    nose_down = carrier(0.0, (0.0, 0.0, 0.0), heading=D(40.0), pitch=D(-10.0))
    for k in range(5):
        st.update(sample(k * DT), HOLD, nose_down, None)  # camera level (accelerometer), joints unknown
    pitch_joint, yaw_joint = st.joints_rad
    assert pitch_joint == pytest.approx(D(10.0), abs=D(0.2))
    assert yaw_joint == pytest.approx(0.0, abs=D(0.5))


def test_unknown_body_rates_keep_the_attitude_but_drop_the_feedforward():
    st = open_loop()
    no_rates = CarrierState(0.1, 0.1, euler_to_quat(0.0, 0.0, 0.7), (math.nan,) * 3, 0.7, 0.01,
                            "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE")
    cmd = st.update(sample(0.1), HOLD, no_rates, (0.0, 0.0))
    # no eq. 15-16 term; what remains is following the vehicle's yaw rate (286's angular_velocity_z)
    assert cmd.pitch_joint_rate_rad_s == 0.0 and cmd.yaw_joint_rate_rad_s == pytest.approx(0.01)
    assert st.fresh and st.heading_rad == pytest.approx(0.7)
    assert st.state(0.1, HOLD, no_rates, (0.0, 0.0), GimbalDeviceError.NONE).yaw_earth_rad == pytest.approx(0.7)


# ---------------------------------------------------------------- the autopilot's vertical


def _tilt_error_after(weight: float, *, joints, rates_recent: bool = True, seconds: float = 20.0) -> float:
    """Pitch estimate error (rad) of a level, still IMU whose accelerometer reads 3 mg too much along x
    (a tilt of 0.17°), with a level autopilot reporting at 50 Hz (or with every message 0.2 s old: still
    fresh, no longer recent)."""
    st = Stabilizer(StabilizerParams(vehicle_tilt_weight=weight))
    bias = 3e-3 * GRAVITY_M_S2
    acc = (LEVEL[0] + bias, LEVEL[1], LEVEL[2])
    t = 0.0
    while t < seconds:
        msg_t = round(t / 0.02) * 0.02 if rates_recent else t - 0.2
        st.update(sample(t, acc=acc), HOLD, carrier(msg_t, (0.0, 0.0, 0.0)), joints)
        t += DT
    return st.attitude.pitch_rad


def test_the_autopilots_vertical_takes_its_share_of_the_accelerometers_bias():
    alone = _tilt_error_after(0.0, joints=(0.0, 0.0))
    assert alone == pytest.approx(math.atan(3e-3), rel=0.05)  # the accelerometer alone: its whole bias
    for w in (0.5, 0.8):
        assert _tilt_error_after(w, joints=(0.0, 0.0)) == pytest.approx((1.0 - w) * alone, rel=0.05)


def test_the_autopilots_vertical_is_carried_through_the_measured_joints():
    # a tilted vehicle (roll 8°, pitch -6°) and the camera turned by both joints (yaw 40°, pitch -30°):
    # the accelerometer reads the pitch frame's specific force (built here from the rotation matrices)
    # plus 3 mg along its x axis. Carried through the joints right, the autopilot's vertical agrees with
    # that reading within the 0.05 g agreement limit and takes 0.95 of the bias away; carried wrong (a
    # sign, an axis order), it disagrees by several degrees, is not blended, and the bias stays whole.
    from mavgimbal.rotations import euler_to_matrix as e2m
    from mavgimbal.rotations import matmul, matrix_to_euler, mul_vec_t, rot_y, rot_z

    v_roll, v_pitch, jy, jp = D(8.0), D(-6.0), D(40.0), D(-30.0)
    r = matmul(matmul(e2m(v_roll, v_pitch, 0.0), rot_z(jy)), rot_y(jp))  # pitch frame -> earth
    f = mul_vec_t(r, (0.0, 0.0, -GRAVITY_M_S2))
    bias = 3e-3 * GRAVITY_M_S2
    acc = (f[0] + bias, f[1], f[2])
    true_roll, true_pitch, _ = matrix_to_euler(r)

    def pitch_error(weight: float) -> float:
        st = Stabilizer(StabilizerParams(vehicle_tilt_weight=weight))
        t = 0.0
        while t < 20.0:
            st.update(sample(t, acc=acc), HOLD,
                      carrier(round(t / 0.02) * 0.02, (0.0, 0.0, 0.0), roll=v_roll, pitch=v_pitch), (jp, jy))
            t += DT
        assert st.attitude.roll_rad == pytest.approx(true_roll, abs=D(0.02))
        return st.attitude.pitch_rad - true_pitch

    alone = pitch_error(0.0)
    assert abs(alone) > 0.5 * math.atan(3e-3)  # the bias's tilt (its share in pitch depends on the pose)
    assert abs(pitch_error(0.95)) < 0.1 * abs(alone)


def test_without_measured_joints_or_recent_rates_the_accelerometer_stands_alone():
    alone = _tilt_error_after(0.0, joints=(0.0, 0.0))
    assert _tilt_error_after(0.8, joints=None) == pytest.approx(alone, rel=0.05)
    assert _tilt_error_after(0.8, joints=(0.0, 0.0), rates_recent=False) == pytest.approx(
        _tilt_error_after(0.0, joints=(0.0, 0.0), rates_recent=False), abs=1e-9)


def test_servo_backends_default_to_the_accelerometer_alone():
    # they report the commanded joint angles, not measured ones
    for backend in ("ardupilot-servo", "px4-actuator"):
        assert with_backend_gains({"motors": {"backend": backend}})["stabilizer"]["vehicle_tilt_weight"] == 0.0
    assert config.check(with_backend_gains({"motors": {"backend": "ardupilot-servo"}}))["stabilizer"][
        "vehicle_tilt_weight"] == 0.0
    assert config.default_config()["stabilizer"]["vehicle_tilt_weight"] == 0.5
    with pytest.raises(config.ConfigError, match="stabilizer.vehicle_tilt_weight"):
        config.check({"stabilizer": {"vehicle_tilt_weight": 1.5}})


def _reported_attitudes(seed: int, error=None, seconds: float = 3.0) -> list[tuple[float, float]]:
    from pymavlink.dialects.v20 import common as mavlink2

    from mavgimbal.link import memory_pipe
    from sitl.autopilot import SimulatedAutopilot
    from sitl.motion import CarrierTruth

    ap_end, app_end = memory_pipe()
    kw = {} if error is None else {"attitude_error": error}
    ap = SimulatedAutopilot(ap_end, seed=seed, **kw)
    level = CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    out = []
    t = 0.0
    while t < seconds:
        ap.step(t, level._replace(t_s=t))
        for msg in parser.parse_buffer(app_end.read()) or []:
            if msg.get_type() == "ATTITUDE":
                out.append((msg.roll, msg.pitch))
        t += DT
    return out


def test_the_simulated_autopilot_reports_its_own_attitude_error_not_the_truth():
    from sitl.autopilot import AttitudeError

    att = _reported_attitudes(3)
    assert len(att) > 100
    roll, pitch = att[-1]
    # a level carrier: reported off by a turn-on error (0.1° 1σ) plus a slow wander, within 6σ
    assert 0.0 < abs(roll) < D(0.7) and 0.0 < abs(pitch) < D(0.7)
    assert max(abs(r - roll) for r, _ in att) < D(0.05)  # the wander is slow (60 s)
    assert _reported_attitudes(3) == att  # the run's seed decides it
    assert _reported_attitudes(4)[-1] != att[-1]
    assert all(a == (0.0, 0.0) for a in _reported_attitudes(3, AttitudeError.none()))


# ---------------------------------------------------------------- configuration rules and the reported state


def test_a_config_with_the_shared_gains_of_earlier_versions_sets_both_axes():
    """A config file written before the gains were per axis (``stabilizer.rate_p_gain``) keeps working:
    the value reaches both axes."""
    from mavgimbal.stabilizer import split_shared_gains

    data = split_shared_gains({"stabilizer": {"rate_p_gain": 1.5, "angle_gain_per_s": 12.0}})
    st = data["stabilizer"]
    assert st == {"pitch_rate_p_gain": 1.5, "yaw_rate_p_gain": 1.5, "pitch_angle_gain_per_s": 12.0,
                  "yaw_angle_gain_per_s": 12.0}


def _check(**stab):
    from mavgimbal.stabilizer import validate

    cfg = config.default_config()
    cfg["stabilizer"].update(stab)
    return validate(cfg["stabilizer"], cfg)


def test_the_neutral_position_may_sit_on_a_limit_but_not_beyond():
    """A neutral that looks straight down at the lower pitch stop (-90°, a mapping camera) is a valid
    config; one beyond the yaw limits is refused with the key and the allowed range, unless the heading
    joint turns without end (no yaw limits)."""
    assert _check(neutral_pitch_deg=-90.0, pitch_min_deg=-90.0) == []
    assert _check(neutral_pitch_deg=30.0, pitch_max_deg=30.0) == []
    assert _check(neutral_yaw_deg=160.0) == []
    assert _check(neutral_yaw_deg=170.0) == [
        "stabilizer.neutral_yaw_deg: 170 is outside the yaw limits (allowed: -160 .. 160)"]
    assert _check(neutral_yaw_deg=170.0, yaw_continuous=True) == []
    problems = _check(pitch_min_deg=0.0, pitch_max_deg=0.0, neutral_pitch_deg=0.0)
    assert problems and problems[0].startswith("stabilizer.pitch_min_deg: must be below pitch_max_deg")


def test_a_bad_lever_arm_is_refused_naming_the_key_and_what_is_allowed():
    from mavgimbal.schema import ConfigError

    with pytest.raises(ConfigError) as err:
        Stabilizer(StabilizerParams(imu_lever_arm_m=(0.04, math.nan, 0.07)))
    assert err.value.problems == ["stabilizer.imu_lever_arm_m: expected 3 finite numbers, got [0.04, nan, 0.07] "
                                  "(allowed: a list of 3 numbers)"]


def test_the_state_before_the_first_sample_is_a_centred_gimbal_without_faults():
    """What the gimbal reports at power-up, before the IMU's first sample, without encoders: joints at the
    centre the heading-joint estimate starts from, no limit flags, not retracted, vehicle frame."""
    st = Stabilizer()
    s = st.state(0.0, GimbalSetpoint(), None, None, GimbalDeviceError.NONE)
    assert (s.frame_pitch_rad, s.frame_yaw_rad) == (0.0, 0.0)
    assert s.failure_flags == GimbalDeviceError.NONE and s.yaw_frame is YawFrame.VEHICLE
    assert s.details["retracted"] is False and s.details["rates_expired"] is False


def test_a_limit_flag_adds_to_the_faults_it_is_reported_with():
    """A camera held at its pitch stop while the motor driver reports a fault: the status carries both
    (GIMBAL_DEVICE_ERROR_FLAGS_AT_PITCH_LIMIT | MOTOR_ERROR), neither hides the other."""
    st = Stabilizer()
    up = GimbalSetpoint(SetpointMode.ANGLE, pitch_rad=D(80.0), yaw_rad=0.0)  # beyond the 30° limit
    st.update(sample(0.0), up, None, (0.0, 0.0))
    s = st.state(0.0, up, None, (0.0, 0.0), GimbalDeviceError.MOTOR_ERROR)
    assert s.failure_flags == GimbalDeviceError.AT_PITCH_LIMIT | GimbalDeviceError.MOTOR_ERROR


def test_the_state_reports_the_vehicles_heading_rate_while_the_carrier_is_fresh():
    """delta_yaw_velocity of GIMBAL_DEVICE_ATTITUDE_STATUS: the vehicle turning at 0.3 rad/s."""
    st = Stabilizer()
    c = CarrierState(0.0, 0.0, euler_to_quat(0.0, 0.0, 0.5), (0.0, 0.0, 0.3), 0.5, 0.3, "ATTITUDE")
    st.update(sample(0.0), HOLD, c, (0.0, 0.0))
    s = st.state(0.0, HOLD, c, (0.0, 0.0), GimbalDeviceError.NONE)
    assert s.vehicle_heading_rad == pytest.approx(0.5, abs=1e-9)
    assert s.vehicle_heading_rate_rad_s == pytest.approx(0.3, abs=1e-9)


def test_a_parked_gimbal_stays_unpowered_when_its_joints_sag():
    """Once retracted, the motors are off; the camera then sinks under gravity (the joints move by 5°):
    the gimbal stays parked and unpowered, reported retracted, rather than driving back."""
    st = Stabilizer()
    retract = GimbalSetpoint(SetpointMode.RETRACT)
    cmd = None
    for k in range(int(3.0 / DT)):
        sh = st.shaper
        cmd = st.update(sample(k * DT), retract, None, (sh.pitch_rad, sh.yaw_rad))
    assert cmd.state is MotorState.OFF
    sagged = (st.shaper.pitch_rad + D(5.0), st.shaper.yaw_rad - D(5.0))
    for k in range(int(3.0 / DT), int(3.5 / DT)):
        cmd = st.update(sample(k * DT), retract, None, sagged)
        assert cmd.state is MotorState.OFF
    assert st.state(3.5, retract, None, sagged, GimbalDeviceError.NONE).details["retracted"] is True


def test_the_motors_switch_off_only_once_the_camera_is_parked():
    """Retract: while the pitch joint still moves towards its parking angle the motors drive (switched
    off mid-way the camera would fall the rest of the way); off once both joints are there, at rest."""
    st = Stabilizer()
    retract = GimbalSetpoint(SetpointMode.RETRACT)
    p = StabilizerParams()
    joints = (D(10.0), D(20.0))
    for k in range(int(3.0 / DT)):
        cmd = st.update(sample(k * DT), retract, None, joints)
        sh = st.shaper
        if abs(sh.pitch_rad - D(p.retract_pitch_deg)) > D(0.5):
            assert cmd.state is MotorState.DRIVE, k
        joints = (sh.pitch_rad, sh.yaw_rad)
    assert cmd.state is MotorState.OFF


def test_without_encoders_or_autopilot_the_pitch_joint_is_the_cameras_pitch():
    """A servo gimbal (no joint encoders) with the autopilot silent: the carrier is taken as level, so the
    pitch joint is the camera's pitch over the horizon; the loop runs and reports it."""
    st = Stabilizer()
    acc = tilted_accel(0.0, D(-20.0))
    for k in range(int(1.5 / DT)):
        cmd = st.update(sample(k * DT, acc=acc), HOLD, None, None)
    assert cmd.state is MotorState.DRIVE
    s = st.state(1.5, HOLD, None, None, GimbalDeviceError.NONE)
    assert s.pitch_rad == pytest.approx(D(-20.0), abs=D(0.5))
    assert s.frame_pitch_rad == pytest.approx(s.pitch_rad, abs=1e-9)


def test_new_parameters_of_the_running_estimator_take_effect_at_once_and_keep_its_attitude():
    """`estimator.<kind>` set at run time (a PARAM_SET through the parameter service): the running estimator is
    rebuilt from them and resumes where it was; another kind's parameters wait for a restart that
    selects it, and leave the running one as it is."""
    st = Stabilizer()
    t = 0.0
    tilted = (0.0, 0.0, 0.0), (-GRAVITY_M_S2 * math.sin(0.1), 0.0, -GRAVITY_M_S2 * math.cos(0.1))
    for _ in range(2000):
        t += SAMPLE_PERIOD_S
        st.update(ImuSample(t, tilted[0], tilted[1], 25.0, 5.0), HOLD, None, (0.0, 0.0))
    before = st.attitude
    q = before.quaternion
    section = dict(config.default_config()["estimator"][st.p.estimator], tau_acc_s=4.0)
    st.apply_estimator_config(st.p.estimator, section)
    assert st.attitude is not before and st.attitude.params["tau_acc_s"] == 4.0
    assert st.attitude.quaternion == pytest.approx(q, abs=1e-12)  # its state carried over
    running = st.attitude
    st.apply_estimator_config("mahony", dict(config.default_config()["estimator"]["mahony"]))
    assert st.attitude is running and st.attitude.KIND == st.p.estimator
