"""The servo path in simulation: the autopilot's servo outputs and two hobby servos on the plant.

`AutopilotServoOutputs` is what a flight controller does with the commands the servo backend sends:

* ArduPilot (`MAV_CMD_DO_SET_SERVO`, param1 = output SERVOn, param2 = pulse width µs): the output
  takes the whole-µs pulse width (0 = no pulses); outputs beyond the board's count are refused
  (MAV_RESULT_FAILED), as `AP_ServoRelayEvents::do_set_servo` does; the command is ACKed;
* PX4 (`MAV_CMD_DO_SET_ACTUATOR`, param1..6 = −1..1 or NaN = unchanged, param7 = actuator set): each
  output assigned "Peripheral via Actuator Set n" maps −1..1 linearly onto its PWM min..max, rounded
  to whole µs; ACKed;
* the output stage refreshes the pulse at its update rate (ArduPilot SERVO_RATE / PX4 PWM_MAIN_RATE,
  50 Hz for analog servos): a new value reaches the servo at the next frame.

`HobbyServo` is a position servo on one joint: it reads the pulse once per frame, ignores changes
within its deadband, drives the joint towards the commanded angle with a proportional position loop
limited to its speed (e.g. 0.10 s / 60° = 600 °/s) and its torque; without pulses (0 µs) it goes limp.
It is the plant's `JointDriver`, so the frames move by the same dynamics as with the ODrive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.motors.servo import ServoAxis


@dataclass(frozen=True)
class ServoModel:
    """A digital gimbal-class hobby servo (metal gears, ~0.1 s/60°)."""

    frame_s: float = 1.0 / 50.0  # reads the pulse once per output frame
    deadband_us: float = 2.0  # pulse changes smaller than this do not move it
    speed_rad_s: float = math.radians(600.0)  # 0.10 s / 60°
    position_gain_per_s: float = 2.0 * math.pi * 8.0  # ~8 Hz position loop
    max_torque_nm: float = 0.3
    velocity_bandwidth_hz: float = 60.0  # how fast its motor follows the loop's speed demand


class HobbyServo:
    """One servo on one joint, calibrated like the backend's `ServoAxis` (pulse ↔ angle)."""

    def __init__(self, axis: ServoAxis, model: ServoModel | None = None) -> None:
        self.axis = axis
        self.m = model or ServoModel()
        self.pulse_us = 0.0  # 0: no pulses, limp
        self._held_pulse_us = 0.0  # what the servo acts on (deadband applied)
        self._target_rad: float | None = None
        self._next_frame_s = 0.0
        self._t_s = 0.0

    def set_pulse(self, pulse_us: float) -> None:
        self.pulse_us = pulse_us

    def advance(self, now_s: float) -> None:
        if now_s < self._next_frame_s:
            return
        self._next_frame_s = max(self._next_frame_s + self.m.frame_s, now_s)
        p = self.pulse_us
        if p <= 0.0:
            self._held_pulse_us = 0.0
            self._target_rad = None
            return
        if self._held_pulse_us <= 0.0 or abs(p - self._held_pulse_us) >= self.m.deadband_us:
            self._held_pulse_us = p
            self._target_rad = self.axis.angle_rad(p)

    def joint_rate(self, rate_rad_s: float, angle_rad: float, inertia_kg_m2: float, other_accel_rad_s2: float,
                   dt_s: float) -> float:
        target = self._target_rad
        if target is None:
            return rate_rad_s + dt_s * other_accel_rad_s2
        m = self.m
        want = m.position_gain_per_s * (target - angle_rad)
        lim = m.speed_rad_s
        want = lim if want > lim else -lim if want < -lim else want
        k = 2.0 * math.pi * m.velocity_bandwidth_hz
        new = (rate_rad_s + dt_s * (k * want + other_accel_rad_s2)) / (1.0 + dt_s * k)
        torque = inertia_kg_m2 * k * (want - new)
        if abs(torque) > m.max_torque_nm:
            new = rate_rad_s + dt_s * (math.copysign(m.max_torque_nm, torque) / inertia_kg_m2 + other_accel_rad_s2)
        return new


class AutopilotServoOutputs:
    """The flight controller's servo outputs, driven by DO_SET_SERVO (ArduPilot) or DO_SET_ACTUATOR (PX4).

    `servos` maps an output (ArduPilot: SERVOn; PX4: actuator 1..6 of `actuator_set`) to its servo;
    PX4 maps −1..1 onto `pwm_min_us`..`pwm_max_us` of that output (PWM_MAIN_MINn / MAXn)."""

    def __init__(self, autopilot: str, servos: dict[int, HobbyServo], output_count: int = 16,
                 actuator_set: int = 0, pwm_range_us: dict[int, tuple[int, int]] | None = None) -> None:
        self.autopilot = autopilot
        self.servos = servos
        self.output_count = output_count
        self.actuator_set = actuator_set
        self.pwm_range_us = pwm_range_us or {}
        self.commands = 0
        self.refused = 0

    def handle(self, msg: Any) -> int | None:
        """The MAV_RESULT for a COMMAND_LONG this stage handles, None for any other command."""
        if msg.command == mavlink.MAV_CMD_DO_SET_SERVO and self.autopilot == "ardupilot-servo":
            channel, pwm = msg.param1, msg.param2
            if not (math.isfinite(channel) and math.isfinite(pwm)) or not 1 <= int(channel) <= self.output_count:
                self.refused += 1
                return mavlink.MAV_RESULT_FAILED
            self.commands += 1
            servo = self.servos.get(int(channel))
            if servo is not None:
                servo.set_pulse(float(int(pwm)))  # whole µs, 0 = no pulses
            return mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_DO_SET_ACTUATOR and self.autopilot == "px4-actuator":
            if int(msg.param7) != self.actuator_set:
                return mavlink.MAV_RESULT_ACCEPTED  # another set: no output of ours is assigned to it
            self.commands += 1
            for index, value in enumerate((msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6), start=1):
                servo = self.servos.get(index)
                if servo is None or math.isnan(value):
                    continue  # NaN: leave the output as it is
                lo, hi = self.pwm_range_us.get(index, (servo.axis.pwm_min_us, servo.axis.pwm_max_us))
                v = max(-1.0, min(1.0, value))
                servo.set_pulse(float(round(lo + (v + 1.0) * 0.5 * (hi - lo))))
            return mavlink.MAV_RESULT_ACCEPTED
        return None

    def advance(self, now_s: float) -> None:
        for servo in self.servos.values():
            servo.advance(now_s)


def servo_rig(motors_cfg: dict[str, Any], plant: Any) -> AutopilotServoOutputs:
    """The outputs and servos for the config's servo backend, each servo on its joint of `plant`, the
    servos calibrated as the config says (a correctly set-up gimbal)."""
    from mavgimbal.motors.servo import ServoParams

    p = ServoParams.from_config(motors_cfg["servo"], motors_cfg["backend"])
    pitch, yaw = HobbyServo(p.pitch), HobbyServo(p.yaw)
    plant.drivers = (pitch, yaw)
    return AutopilotServoOutputs(p.autopilot, {p.pitch.channel: pitch, p.yaw.channel: yaw},
                                 actuator_set=p.actuator_set)
