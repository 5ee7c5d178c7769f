"""The motor-output interface: where the stabilizer's joint commands go, and what comes back.

The stabilizer commands joint *rates* (pitch joint θp about the heading frame's y, heading joint θh
about the carrier's z, docs/ARCHITECTURE.md). A backend (`MotorOutput`) turns them into what its
driver understands and reports the joint angles it knows, and its own faults as GIMBAL_DEVICE_ERROR_FLAGS
bits.

Off, hold and neutral are explicit states so a fault never leaves the motors half-driven:
OFF = no torque / no pulses (retracted, or driving is unsafe), HOLD = keep the joints where they are
(the app uses it when the IMU falls silent), NEUTRAL = joints to 0° without steps, DRIVE = follow the
commanded joint rates.

This module imports nothing of the backends: they import it.
"""

from __future__ import annotations

import enum
from typing import NamedTuple, Protocol

from mavgimbal.types import GimbalDeviceError


class MotorState(enum.Enum):
    OFF = "off"  # no torque (retract, or a fault that makes driving unsafe)
    HOLD = "hold"  # keep the joints where they are
    NEUTRAL = "neutral"  # joints to their neutral angles
    DRIVE = "drive"  # follow the commanded joint rates


class MotorCommand(NamedTuple):
    """What the motors are told each control cycle (immutable; a NamedTuple, built several times faster
    than a frozen dataclass)."""

    state: MotorState
    pitch_joint_rate_rad_s: float = 0.0
    yaw_joint_rate_rad_s: float = 0.0


class MotorOutput(Protocol):
    """A motor backend. `command` is called once per control cycle; it never blocks and never raises
    for a driver or line fault (those become `failure_flags`)."""

    def command(self, cmd: MotorCommand) -> None: ...

    def joint_angles_rad(self) -> tuple[float, float] | None:
        """(pitch, yaw) joint angles, from encoders where the backend has them (None: not known)."""
        ...

    def joint_rates_rad_s(self) -> tuple[float, float] | None: ...

    def driving(self) -> bool:
        """True while the joints follow the commands (False: a driver starting up, faulted or lost)."""
        ...

    def failure_flags(self) -> GimbalDeviceError:
        """The backend's current faults (driver errors, a silent line), GIMBAL_DEVICE_ERROR_FLAGS bits."""
        ...

    def close(self) -> None:
        """Leave the motors safe (no torque where the driver can be told) and release the line."""
        ...

    def describe(self) -> dict[str, object]:
        """What the backend is and how fast it commands (for run logs and the simulation summary)."""
        ...
