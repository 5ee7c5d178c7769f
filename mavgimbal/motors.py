"""The motor-output interface: where the stabilizer's joint commands go.

The stabilizer commands joint *rates* (pitch joint θp about the heading frame's y, heading joint θh
about the carrier's z, docs/ARCHITECTURE.md). Two backends implement `MotorOutput`:

* `sitl.plant.SimulatedMotors`: the simulated two-frame plant (motor drivers with a joint-velocity loop
  on 14-bit encoders), which reports the encoder angles;
* `mavgimbal.servo_output.ServoOutput`: hobby servos on the autopilot's outputs, driven with
  MAV_CMD_DO_SET_SERVO (ArduPilot) or MAV_CMD_DO_SET_ACTUATOR (PX4), per-axis PWM range, direction and
  angle calibration from the config (`motors.servo`); it reports the commanded angles.

Off, hold and neutral are explicit states so a fault never leaves the motors half-driven:
OFF = no torque / no pulses (retracted, or driving is unsafe), HOLD = keep the joints where they are
(the app uses it when the IMU falls silent), NEUTRAL = joints to 0° without steps, DRIVE = follow the
commanded joint rates.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from mavgimbal.vehicle import Identity


class MotorState(enum.Enum):
    OFF = "off"  # no torque (retract, or a fault that makes driving unsafe)
    HOLD = "hold"  # keep the joints where they are
    NEUTRAL = "neutral"  # joints to their neutral angles
    DRIVE = "drive"  # follow the commanded joint rates


@dataclass(frozen=True, slots=True)
class MotorCommand:
    state: MotorState
    pitch_joint_rate_rad_s: float = 0.0
    yaw_joint_rate_rad_s: float = 0.0


class MotorOutput(Protocol):
    def command(self, cmd: MotorCommand) -> None: ...

    def joint_angles_rad(self) -> tuple[float, float] | None:
        """(pitch, yaw) joint angles from encoders, or None where the backend cannot know them."""
        ...

    def joint_rates_rad_s(self) -> tuple[float, float] | None: ...


def hardware_motor_output(motors_config: dict[str, Any], clock: Any, send: Callable[[Any], None],
                          target_system: int = 1, *, identity: Identity | None = None) -> MotorOutput:
    """The hardware backend named by the config's `motors` section (`backend`, `servo`).

    `send` takes the pymavlink messages for the autopilot (its link's `send`); they are addressed to
    `identity`'s system (the autopilot's) when given, else to `target_system`.
    """
    from mavgimbal.servo_output import ServoOutput, ServoParams  # the backend imports this module

    params = ServoParams.from_config(motors_config["servo"], motors_config["backend"])
    return ServoOutput(params, clock, send, target_system, identity=identity)
