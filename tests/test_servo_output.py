"""Servo backend: calibration, the ArduPilot and PX4 commands, send rate, only-on-change, states."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavgimbal import schema
from mavgimbal.clock import SimClock
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.motors.servo import (
    ARDUPILOT,
    CONFIG,
    PX4,
    ServoAxis,
    ServoOutput,
    ServoParams,
    set_actuator_message,
    set_servo_message,
)

D = math.radians
DT = 1.0 / 819.2
PITCH = ServoAxis(9, 1000, 2000, D(-90.0), D(30.0))


def test_calibration_endpoints_middle_and_clamping():
    assert PITCH.pwm_us(D(-90.0)) == 1000
    assert PITCH.pwm_us(D(30.0)) == 2000
    assert PITCH.pwm_us(D(-30.0)) == 1500
    assert PITCH.pwm_us(D(-120.0)) == 1000 and PITCH.pwm_us(D(60.0)) == 2000
    assert PITCH.normalised(D(-90.0)) == -1.0 and PITCH.normalised(D(30.0)) == 1.0
    assert PITCH.normalised(D(-30.0)) == 0.0


def test_reversed_axis_swaps_the_direction():
    rev = ServoAxis(9, 1100, 1900, D(-45.0), D(45.0), reversed=True)
    assert rev.pwm_us(D(45.0)) == 1100 and rev.pwm_us(D(-45.0)) == 1900
    assert rev.pwm_us(D(10.0)) < rev.pwm_us(D(0.0)) == 1500


@given(st.floats(-89.0, 29.0), st.booleans(), st.integers(800, 1400), st.integers(1600, 2200))
def test_pwm_and_angle_are_inverse_within_one_microsecond(angle_deg, rev, lo, hi):
    axis = ServoAxis(9, lo, hi, D(-90.0), D(30.0), rev)
    pwm = axis.pwm_us(D(angle_deg))
    assert lo <= pwm <= hi
    per_us = (axis.angle_max_rad - axis.angle_min_rad) / (hi - lo)
    assert axis.angle_rad(pwm) == pytest.approx(D(angle_deg), abs=0.5 * per_us + 1e-12)
    n = axis.normalised(D(angle_deg))
    assert -1.0 <= n <= 1.0
    assert lo + (n + 1.0) / 2.0 * (hi - lo) == pytest.approx(pwm)


def test_message_builders():
    m = set_servo_message(3, 1, 9, 1500)
    assert m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_SERVO == 183
    assert (m.target_system, m.target_component, m.param1, m.param2) == (3, 1, 9.0, 1500.0)
    m = set_actuator_message(3, 1, {2: 0.25, 5: -1.0}, actuator_set=1)
    assert m.command == mavlink.MAV_CMD_DO_SET_ACTUATOR == 187
    params = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6]
    assert params[1] == 0.25 and params[4] == -1.0
    assert all(math.isnan(params[i]) for i in (0, 2, 3, 5))
    assert m.param7 == 1.0
    # they survive packing and parsing as MAVLink 2
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)
    for msg in (set_servo_message(3, 1, 9, 1500), m):
        data = msg.pack(mav)
        parsed = mavlink.MAVLink(None).parse_char(data)
        assert parsed.command == msg.command and parsed.param1 == msg.param1 or math.isnan(parsed.param1)


class Rig:
    def __init__(self, params: ServoParams | None = None, initial=(0.0, 0.0)):
        self.clock = SimClock()
        self.sent: list = []
        self.out = ServoOutput(params or ServoParams(), self.clock, self.sent.append, target_system=7,
                               initial_angles_rad=initial)

    def run(self, cmd: MotorCommand, seconds: float) -> list:
        before = len(self.sent)
        for _ in range(int(round(seconds / DT))):
            self.clock.advance_by(DT)
            self.out.command(cmd)
        return self.sent[before:]


def pwm_of(msgs, channel):
    return [m.param2 for m in msgs if m.command == mavlink.MAV_CMD_DO_SET_SERVO and m.param1 == channel]


def test_drive_integrates_rates_into_angles_and_pwm():
    rig = Rig()
    msgs = rig.run(MotorCommand(MotorState.DRIVE, D(-20.0), D(10.0)), 1.0)
    assert rig.out.joint_rates_rad_s() == pytest.approx((D(-20.0), D(10.0)))
    msgs += rig.run(MotorCommand(MotorState.HOLD), 0.1)  # the last position goes out at the next slot
    pitch, yaw = rig.out.joint_angles_rad()
    # (the first command has no elapsed time to integrate over: one sample period less)
    moved_s = (round(1.0 / DT) - 1) * DT
    assert pitch == pytest.approx(D(-20.0) * moved_s) and yaw == pytest.approx(D(10.0) * moved_s)
    assert all(m.target_system == 7 and m.target_component == 1 for m in msgs)
    p = ServoParams()
    assert pwm_of(msgs, 9)[-1] == pytest.approx(p.pitch.pwm_us(pitch), abs=1)
    assert pwm_of(msgs, 10)[-1] == pytest.approx(p.yaw.pwm_us(yaw), abs=1)


def test_send_rate_is_bounded_and_pulses_move_in_small_steps():
    rig = Rig()
    msgs = rig.run(MotorCommand(MotorState.DRIVE, D(30.0), D(-45.0)), 0.9)  # inside the travel throughout
    rate = ServoParams().send_rate_hz
    for channel in (9, 10):
        pulses = pwm_of(msgs, channel)
        assert 0.9 * rate - 2 <= len(pulses) <= 0.9 * rate + 1  # bounded, and it does keep up
        # each batch moves the pulse by about rate/send_rate, never a jump
        assert max(abs(b - a) for a, b in zip(pulses, pulses[1:], strict=False)) <= 45.0 / 180.0 * 1000 / rate + 2


def test_only_on_change():
    rig = Rig()
    first = rig.run(MotorCommand(MotorState.HOLD), 0.1)
    assert sorted(m.param1 for m in first) == [9.0, 10.0]  # the initial position, once
    assert rig.run(MotorCommand(MotorState.HOLD), 2.0) == []
    assert rig.run(MotorCommand(MotorState.DRIVE, 0.0, 0.0), 2.0) == []
    # a rate too small to change the pulse by 1 µs sends nothing either
    assert rig.run(MotorCommand(MotorState.DRIVE, D(0.01), 0.0), 1.0) == []
    moved = rig.run(MotorCommand(MotorState.DRIVE, D(5.0), 0.0), 0.5)
    assert pwm_of(moved, 9) and not pwm_of(moved, 10)


def test_refresh_resends_unchanged_values():
    rig = Rig(ServoParams(refresh_s=0.5))
    rig.run(MotorCommand(MotorState.HOLD), 0.05)
    again = rig.run(MotorCommand(MotorState.HOLD), 2.0)
    assert 6 <= len(again) <= 10  # both axes every 0.5 s


def test_joints_stop_at_the_calibrated_travel():
    rig = Rig()
    rig.run(MotorCommand(MotorState.DRIVE, D(200.0), D(-200.0)), 2.0)
    assert rig.out.joint_angles_rad() == pytest.approx((D(30.0), D(-160.0)))
    assert rig.out.joint_rates_rad_s() == (0.0, 0.0)
    assert pwm_of(rig.sent, 9)[-1] == 2000 and pwm_of(rig.sent, 10)[-1] == 1000


def test_neutral_slews_to_zero_without_steps():
    rig = Rig(initial=(D(-60.0), D(40.0)))
    rig.run(MotorCommand(MotorState.HOLD), 0.05)
    msgs = rig.run(MotorCommand(MotorState.NEUTRAL), 2.0)
    assert rig.out.joint_angles_rad() == (0.0, 0.0)
    p = ServoParams()
    steps = [abs(b - a) for a, b in zip(pwm_of(msgs, 9), pwm_of(msgs, 9)[1:], strict=False)]
    per_batch_us = p.neutral_rate_rad_s / p.send_rate_hz / (p.pitch.angle_max_rad - p.pitch.angle_min_rad) * 1000
    assert max(steps) <= per_batch_us + 2
    assert pwm_of(msgs, 9)[-1] == p.pitch.pwm_us(0.0) and pwm_of(msgs, 10)[-1] == p.yaw.pwm_us(0.0)


def test_off_sends_zero_pulses_on_ardupilot_once():
    rig = Rig()
    rig.run(MotorCommand(MotorState.DRIVE, D(5.0), 0.0), 0.2)
    off = rig.run(MotorCommand(MotorState.OFF), 1.0)
    assert sorted((m.param1, m.param2) for m in off) == [(9.0, 0.0), (10.0, 0.0)]
    assert rig.out.joint_rates_rad_s() == (0.0, 0.0)
    back = rig.run(MotorCommand(MotorState.HOLD), 0.1)  # leaving OFF drives the held position again
    assert sorted(m.param1 for m in back) == [9.0, 10.0] and all(m.param2 > 0 for m in back)


def px4_params() -> ServoParams:
    cfg = schema.validate(CONFIG, {"pitch": {"channel": 1}, "yaw": {"channel": 2}, "actuator_set": 0})
    return ServoParams.from_config(cfg, PX4)


def test_px4_sends_one_normalised_actuator_command_per_batch():
    rig = Rig(px4_params())
    msgs = rig.run(MotorCommand(MotorState.DRIVE, D(-30.0), D(20.0)), 1.0)
    assert msgs and all(m.command == mavlink.MAV_CMD_DO_SET_ACTUATOR for m in msgs)
    assert len(msgs) <= ServoParams().send_rate_hz + 1
    msgs += rig.run(MotorCommand(MotorState.HOLD), 0.1)
    last = msgs[-1]
    pitch, yaw = rig.out.joint_angles_rad()
    p = rig.out.p
    assert last.param1 == pytest.approx(p.pitch.normalised(pitch), abs=2e-3)
    assert last.param2 == pytest.approx(p.yaw.normalised(yaw), abs=2e-3)
    assert all(math.isnan(x) for x in (last.param3, last.param4, last.param5, last.param6))
    # only the axis that changed carries a value
    rig.run(MotorCommand(MotorState.HOLD), 0.1)
    only_yaw = rig.run(MotorCommand(MotorState.DRIVE, 0.0, D(10.0)), 0.5)
    assert only_yaw and all(math.isnan(m.param1) and not math.isnan(m.param2) for m in only_yaw)
    # OFF: no off value exists, nothing is sent
    assert rig.run(MotorCommand(MotorState.OFF), 1.0) == []


def test_config_defaults_and_errors():
    cfg = schema.validate(CONFIG, {})
    assert ServoParams.from_config(cfg) == ServoParams()
    bad = schema.validate(CONFIG, {"pitch": {"pwm_min_us": 2000, "pwm_max_us": 1000, "angle_min_deg": 10.0},
                                   "yaw": {"channel": 9}})
    with pytest.raises(schema.ConfigError) as err:
        ServoParams.from_config(bad)
    text = str(err.value)
    assert "motors.servo.pitch.pwm_min_us" in text and "motors.servo.yaw.channel" in text
    assert "motors.servo.pitch.angle_min_deg" in text
    with pytest.raises(schema.ConfigError) as err:
        ServoParams.from_config(cfg, PX4)  # default channels 9/10 do not exist on PX4's actuator set
    assert "motors.servo.pitch.channel" in str(err.value)
    assert ServoParams.from_config(cfg, ARDUPILOT).autopilot == ARDUPILOT


def test_factory_builds_the_configured_servo_backend_addressed_to_the_identity():
    from mavgimbal import config
    from mavgimbal.link import Identity
    from mavgimbal.motors import make_motor_output

    cfg = config.default_config()["motors"]
    cfg["backend"] = ARDUPILOT
    sent: list = []
    identity = Identity(0)
    out = make_motor_output(cfg, SimClock(), autopilot_send=sent.append, identity=identity)
    assert isinstance(out, ServoOutput) and out.p.autopilot == ARDUPILOT
    identity.learn(3)  # the autopilot is heard: commands go to it
    out.command(MotorCommand(MotorState.HOLD))
    assert {m.param1 for m in sent} == {9.0, 10.0} and {m.target_system for m in sent} == {3}
    cfg["backend"] = PX4
    cfg["servo"]["pitch"]["channel"], cfg["servo"]["yaw"]["channel"] = 1, 2
    assert make_motor_output(cfg, SimClock(), autopilot_send=sent.append).p.autopilot == PX4
