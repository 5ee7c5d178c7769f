"""The servo path end to end in simulation: the autopilot's outputs (ArduPilot DO_SET_SERVO, PX4
DO_SET_ACTUATOR), the hobby-servo model, per-backend default gains, ranges against advertised limits."""

from __future__ import annotations

import math

import pytest

from mavgimbal import config
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.motors.servo import ServoAxis, set_actuator_message, set_servo_message
from mavgimbal.schema import ConfigError
from sitl.servo import AutopilotServoOutputs, HobbyServo

D = math.radians
AXIS = ServoAxis(9, 1000, 2000, D(-90.0), D(30.0))


def test_ardupilot_outputs_take_whole_microseconds_ack_and_refuse_missing_outputs():
    servo = HobbyServo(AXIS)
    outputs = AutopilotServoOutputs("ardupilot-servo", {9: servo})
    assert outputs.handle(set_servo_message(1, 1, 9, 1500)) == mavlink.MAV_RESULT_ACCEPTED
    assert servo.pulse_us == 1500.0
    assert outputs.handle(set_servo_message(1, 1, 17, 1500)) == mavlink.MAV_RESULT_FAILED  # no SERVO17
    outputs.advance(0.0)
    assert servo._target_rad == pytest.approx(AXIS.angle_rad(1500))
    assert outputs.handle(set_servo_message(1, 1, 9, 1501)) == mavlink.MAV_RESULT_ACCEPTED
    outputs.advance(0.05)
    assert servo._target_rad == pytest.approx(AXIS.angle_rad(1500))  # inside the deadband: no move
    outputs.handle(set_servo_message(1, 1, 9, 0))
    outputs.advance(0.1)
    assert servo._target_rad is None  # no pulses: limp
    assert servo.joint_rate(0.5, 0.0, 1e-3, -1.0, 0.01) == pytest.approx(0.5 - 0.01)  # no torque


def test_px4_outputs_map_minus_one_to_one_onto_the_pwm_range_and_leave_nan_alone():
    a, b = HobbyServo(ServoAxis(1, 1000, 2000, D(-90.0), D(30.0))), HobbyServo(ServoAxis(2, 1100, 1900, D(-90), D(90)))
    outputs = AutopilotServoOutputs("px4-actuator", {1: a, 2: b})
    assert outputs.handle(set_actuator_message(1, 1, {1: 0.25, 2: -1.0})) == mavlink.MAV_RESULT_ACCEPTED
    assert (a.pulse_us, b.pulse_us) == (1625.0, 1100.0)
    outputs.handle(set_actuator_message(1, 1, {1: 1.0}))  # actuator 2 NaN: unchanged
    assert (a.pulse_us, b.pulse_us) == (2000.0, 1100.0)
    # ArduPilot's command means nothing to PX4's output stage
    assert outputs.handle(set_servo_message(1, 1, 1, 1500)) is None


def test_a_servo_moves_its_joint_with_its_speed_limit():
    servo = HobbyServo(AXIS)
    servo.set_pulse(AXIS.pwm_us(D(-60.0)))
    servo.advance(0.0)
    angle, rate, dt = 0.0, 0.0, 1.0 / 819.2
    peak = 0.0
    for _ in range(int(1.0 / dt)):
        rate = servo.joint_rate(rate, angle, 2.5e-4, 0.0, dt)
        angle += rate * dt
        peak = max(peak, abs(rate))
    assert math.degrees(angle) == pytest.approx(-60.0, abs=0.5)
    assert math.degrees(peak) <= 600.0 * 1.02


@pytest.mark.parametrize("backend", ["ardupilot-servo", "px4-actuator"])
def test_the_simulation_runs_the_servo_path_stably_with_its_default_gains(tmp_path, backend):
    from sitl.scenarios import parse_sway
    from sitl.simulation import SimOptions, Simulation

    f = tmp_path / "servo.yaml"
    channels = "" if backend == "ardupilot-servo" else ("  servo:\n    pitch:\n      channel: 1\n"
                                                         "    yaw:\n      channel: 2\n")
    f.write_text(f"motors:\n  backend: {backend}\n{channels}")
    cfg = config.load(f)
    assert cfg["stabilizer"]["pitch_rate_i_gain_per_s"] == 10.0  # the servo backends' own default
    sim = Simulation(SimOptions(scenario="sway", sways=[parse_sway("pitch:5:0.5")], duration_s=12.0, config=cfg))
    summary = sim.run()
    assert summary["motors"]["backend"] == backend
    assert sim.servo_outputs is not None and sim.servo_outputs.commands > 100
    assert summary["los_error_deg"]["pitch"]["rms"] < 0.5 * summary["carrier_motion_rms_deg"]["pitch"]
    assert summary["imu_faults"] == {}  # no over-range


def test_a_gain_the_file_sets_wins_over_the_backends_default(tmp_path):
    f = tmp_path / "servo.yaml"
    f.write_text("motors:\n  backend: ardupilot-servo\nstabilizer:\n  yaw_rate_p_gain: 0.2\n")
    cfg = config.load(f)
    assert cfg["stabilizer"]["yaw_rate_p_gain"] == 0.2 and cfg["stabilizer"]["pitch_rate_p_gain"] == 0.3
    assert cfg["stabilizer"]["yaw_angle_gain_per_s"] == 5.0
    assert config.load(None)["stabilizer"]["pitch_rate_i_gain_per_s"] == 200.0  # the ODrive's


def test_servo_travel_short_of_the_advertised_limits_is_an_error_naming_both_keys(tmp_path):
    f = tmp_path / "servo.yaml"
    f.write_text("motors:\n  backend: ardupilot-servo\n  servo:\n    yaw:\n      angle_min_deg: -90\n"
                 "      angle_max_deg: 90\n")
    with pytest.raises(ConfigError) as err:
        config.load(f)
    text = str(err.value)
    assert "motors.servo.yaw.angle_min_deg" in text and "stabilizer.yaw_min_deg" in text
    assert "motors.servo.yaw.angle_max_deg" in text and "stabilizer.yaw_max_deg" in text
    f.write_text("motors:\n  backend: ardupilot-servo\n  servo:\n    yaw:\n      angle_min_deg: -90\n"
                 "      angle_max_deg: 90\nstabilizer:\n  yaw_min_deg: -90\n  yaw_max_deg: 90\n")
    assert config.load(f)["motors"]["servo"]["yaw"]["angle_max_deg"] == 90.0
