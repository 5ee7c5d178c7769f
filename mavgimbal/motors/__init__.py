"""Motor backends: where the stabilizer's joint-rate commands go.

* `odrive` (`mavgimbal.motors.odrive`): gimbal BLDC motors with encoders on an ODrive (firmware 0.5.x)
  over its ASCII protocol on USB CDC or a UART; joint angles from the encoders;
* `ardupilot-servo` / `px4-actuator` (`mavgimbal.motors.servo`): hobby servos on the autopilot's
  outputs (MAV_CMD_DO_SET_SERVO / MAV_CMD_DO_SET_ACTUATOR); joint angles are the commanded ones;
* the simulation's ideal driver, `sitl.plant.SimulatedMotors`, for comparisons.

`make_motor_output` builds the configured one; `validate` is the section's cross-field check, run by
`config.load` (the line's byte budget, the servo calibration and ranges against the advertised
limits); `budget_text` is what `config --check` prints.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from mavgimbal.motors import odrive, servo
from mavgimbal.motors.base import MotorCommand, MotorOutput, MotorState
from mavgimbal.schema import ConfigError, Key, Section

__all__ = ["BACKENDS", "CONFIG", "MOTOR_TRANSPORT", "ODRIVE", "MotorCommand", "MotorLineMissing", "MotorOutput",
           "MotorState", "budget_text", "make_motor_output", "open_motor_transport", "validate"]

ODRIVE = "odrive"
MOTOR_TRANSPORT = "motors"  # the name of the motor driver's line among the composition root's transports
BACKENDS = (ODRIVE, servo.ARDUPILOT, servo.PX4)

CONFIG: Section = {
    "backend": Key(ODRIVE, "what drives the joints: odrive = gimbal BLDC motors on an ODrive (ASCII protocol, "
                   "USB CDC or UART; encoder feedback); ardupilot-servo / px4-actuator = hobby servos on the "
                   "autopilot's outputs (MAV_CMD_DO_SET_SERVO / MAV_CMD_DO_SET_ACTUATOR; slow pointing only; "
                   "their default gains, both axes: stabilizer <axis>_angle_gain_per_s 5, <axis>_rate_p_gain 0.3, "
                   "<axis>_rate_i_gain_per_s 10; vehicle_tilt_weight 0, as their joint angles are the commanded ones)",
                   str, choices=BACKENDS),
    "odrive": odrive.CONFIG,
    "servo": servo.CONFIG,
}

# The control gains each backend is stable with (stabilizer keys; the schema's defaults are the ODrive's,
# a velocity-controlled drive). A servo behind the autopilot is a position servo reached at 25 Hz
# through a 50 Hz output frame and its own ~8 Hz position loop: the rate loop must be slow and its
# integral small, or it winds up against that lag and diverges (with the ODrive's gains it does).
SERVO_GAINS = {f"{axis}_{key}": value for axis in ("pitch", "yaw")
               for key, value in (("angle_gain_per_s", 5.0), ("rate_p_gain", 0.3), ("rate_i_gain_per_s", 10.0))}
# Servo backends report the commanded joint angles, not measured ones, so the autopilot's vertical
# cannot be carried through them into the pitch frame (stabilizer.vehicle_tilt_weight)
SERVO_DEFAULTS = {**SERVO_GAINS, "vehicle_tilt_weight": 0.0}
DEFAULT_GAINS: dict[str, dict[str, float]] = {ODRIVE: {}, servo.ARDUPILOT: SERVO_DEFAULTS, servo.PX4: SERVO_DEFAULTS}


def with_backend_gains(data: Any) -> Any:
    """Raw config data with the configured backend's default gains for every gain it does not set."""
    if not isinstance(data, dict) or not isinstance(data.get("motors"), dict):
        return data
    gains = DEFAULT_GAINS.get(data["motors"].get("backend"), {})
    stab = data.get("stabilizer")
    if not gains or (stab is not None and not isinstance(stab, dict)):
        return data
    return {**data, "stabilizer": {**gains, **(stab or {})}}


class MotorLineMissing(RuntimeError):
    """The motor driver's serial line cannot be opened; the message names the port and the key."""


def validate(section: dict[str, Any], full: dict[str, Any] | None = None, path: str = "motors") -> list[str]:
    """Cross-field problems of a validated `motors` section (each names its key and what is allowed)."""
    backend = section["backend"]
    if backend == ODRIVE:
        problems = odrive.config_problems(section["odrive"], f"{path}.odrive")
        try:  # the servo calibration is checked whatever the backend: a file is right or wrong as a whole
            servo.ServoParams.from_config(section["servo"], servo.ARDUPILOT, f"{path}.servo")
        except ConfigError as exc:
            problems += exc.problems
        return problems
    problems = []
    try:
        params = servo.ServoParams.from_config(section["servo"], backend, f"{path}.servo")
    except ConfigError as exc:
        return list(exc.problems)
    limits = (full or {}).get("stabilizer") or {}
    for axis, p in (("pitch", params.pitch), ("yaw", params.yaw)):
        lo_key, hi_key = f"{axis}_min_deg", f"{axis}_max_deg"
        lo, hi = math.degrees(p.angle_min_rad), math.degrees(p.angle_max_rad)
        if lo_key in limits and lo > limits[lo_key] + 1e-9:
            problems.append(f"{path}.servo.{axis}.angle_min_deg: {lo:g}° does not reach the advertised "
                            f"stabilizer.{lo_key} {limits[lo_key]:g}° (allowed: <= {limits[lo_key]:g}, or raise "
                            f"stabilizer.{lo_key} to {lo:g})")
        if hi_key in limits and hi < limits[hi_key] - 1e-9:
            problems.append(f"{path}.servo.{axis}.angle_max_deg: {hi:g}° does not reach the advertised "
                            f"stabilizer.{hi_key} {limits[hi_key]:g}° (allowed: >= {limits[hi_key]:g}, or lower "
                            f"stabilizer.{hi_key} to {hi:g})")
    return problems


def budget_text(section: dict[str, Any]) -> str:
    """One line on what the backend sends and how much of its line that takes."""
    backend = section["backend"]
    if backend == ODRIVE:
        return "motors: " + odrive.line_budget(section["odrive"]).text()
    rate = section["servo"]["send_rate_hz"]
    return (f"motors: {backend}: at most {rate:g} command batches/s through the autopilot (one COMMAND_LONG "
            f"{'per axis' if backend == servo.ARDUPILOT else 'for both axes'}, only on change)")


def open_motor_transport(section: dict[str, Any]) -> Any:
    """The byte line to the motor driver (None for the servo backends, which go through the autopilot)."""
    if section["backend"] != ODRIVE:
        return None
    from mavgimbal.link import LinkError, open_transport

    cfg = section["odrive"]
    try:
        return open_transport(f"{cfg['port']},{cfg['baud']}")
    except LinkError as exc:
        raise MotorLineMissing(f"no ODrive on {cfg['port']}: {exc} (motors.odrive.port)") from None


def make_motor_output(section: dict[str, Any], clock: Any, *, transport: Any = None,
                      autopilot_send: Callable[[Any], None] | None = None, identity: Any = None) -> MotorOutput:
    """The backend named by `section["backend"]`: the ODrive on `transport`, or the servos through
    `autopilot_send` (addressed to `identity.system_id`)."""
    backend = section["backend"]
    if backend == ODRIVE:
        if transport is None:
            raise MotorLineMissing(f"motors.backend odrive needs its line ({section['odrive']['port']}, "
                                   "motors.odrive.port)")
        return odrive.OdriveOutput(odrive.OdriveParams.from_config(section["odrive"]), clock, transport)
    if autopilot_send is None:
        raise ValueError(f"motors.backend {backend} sends through the autopilot link: autopilot_send is needed")
    params = servo.ServoParams.from_config(section["servo"], backend)
    return servo.ServoOutput(params, clock, autopilot_send, identity=identity)
