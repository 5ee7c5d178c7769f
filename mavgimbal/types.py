"""Value types that cross module boundaries.

They live here, below every module, so that data can flow sensor -> estimator -> stabilizer -> motors
and MAVLink -> protocol -> setpoints without any module importing one that sits higher in the flow.

Frames and units (see docs/ARCHITECTURE.md):
* body/camera axes are FRD (x forward, y right, z down); the earth frame is NED;
* quaternions are (w, x, y, z), Hamilton, rotating a vector from the named child frame to the parent;
* angles in radians and rates in rad/s unless the name says otherwise (``_deg``, ``_dps``);
* accelerations are specific force in m/s^2 (an axis pointing up reads +9.80665 at rest).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import NamedTuple

GRAVITY_M_S2 = 9.80665


class GimbalDeviceError(enum.IntFlag):
    """GIMBAL_DEVICE_ERROR_FLAGS, same bit values as MAVLink's enum."""

    NONE = 0
    AT_ROLL_LIMIT = 1
    AT_PITCH_LIMIT = 2
    AT_YAW_LIMIT = 4
    ENCODER_ERROR = 8
    POWER_ERROR = 16
    MOTOR_ERROR = 32
    SOFTWARE_ERROR = 64
    COMMS_ERROR = 128
    CALIBRATION_RUNNING = 256
    NO_MANAGER = 512


# ---------------------------------------------------------------- sensor -> estimator


class ImuSample(NamedTuple):
    """One fresh, validated sample set of the pitch-frame IMU, in the IMU's FRD axes (immutable; a
    NamedTuple, as one is made every IMU sample and it is built several times faster than a frozen
    dataclass)."""

    t_s: float
    gyro_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]
    temperature_c: float = float("nan")
    supply_v: float = float("nan")


class ImuFaultKind(enum.Enum):
    """Why a read produced no fresh sample. Each maps onto a gimbal failure flag in the app."""

    NO_NEW_DATA = "no_new_data"  # ND was 0: the sensor has not refreshed since the last read
    ALARM = "alarm"  # EA was 1: STATUS holds the conditions
    STUCK = "stuck"  # outputs bit-identical for longer than noise allows
    FRAME_ERROR = "frame_error"  # a frame that cannot be a valid answer (bus fault, corruption)
    SUPPLY = "supply"  # supply voltage out of the datasheet's range
    SELF_TEST = "self_test"  # self-test failed
    OVER_RANGE = "over_range"  # an axis saturated
    NOT_RESPONDING = "not_responding"  # nothing sensible comes back at all
    # executing a command the host issued (an autonull, a flash update): no data by design, not a fault
    BUSY = "busy"


@dataclass(frozen=True, slots=True)
class ImuFault:
    """A read that must not be used as a fresh sample."""

    t_s: float
    kind: ImuFaultKind
    detail: str = ""
    conditions: tuple[str, ...] = ()  # named STATUS conditions, datasheet names


# ---------------------------------------------------------------- autopilot -> stabilizer


@dataclass(frozen=True, slots=True)
class CarrierState:
    """The vehicle's attitude and rates as the autopilot reported them."""

    t_s: float  # when the data was valid, on the app's clock (aligned from the sender's timestamp)
    received_s: float  # when it arrived, on the app's clock
    q_earth_body: tuple[float, float, float, float]  # vehicle body FRD -> earth NED
    rate_body_rad_s: tuple[float, float, float]  # body rates p, q, r
    heading_rad: float  # vehicle yaw (NED), from q
    heading_rate_rad_s: float  # earth-frame yaw rate, NaN when unknown
    source: str  # the MAVLink message it came from


@dataclass(frozen=True, slots=True)
class VehiclePosition:
    """The vehicle's global position (GLOBAL_POSITION_INT), as the autopilot reported it."""

    t_s: float  # when it arrived, on the app's clock
    lat_deg: float
    lon_deg: float
    alt_m: float  # above mean sea level
    relative_alt_m: float = float("nan")  # above home (the home altitude is alt_m - relative_alt_m)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Everything the gimbal knows of its autopilot, published by one owner (the vehicle module).

    `attitude` and `position` are None while unknown or stale (one staleness rule, applied by the owner);
    `system_id`/`component_id` are the autopilot's, 0 until one has been heard on the autopilot link.
    """

    t_s: float  # when this value was made, on the app's clock
    system_id: int = 0
    component_id: int = 0
    link_name: str | None = None  # the link the autopilot speaks on
    attitude: CarrierState | None = None
    position: VehiclePosition | None = None

    @property
    def heading_rad(self) -> float | None:
        return None if self.attitude is None else self.attitude.heading_rad


# ---------------------------------------------------------------- protocol -> stabilizer


class YawFrame(enum.Enum):
    VEHICLE = "vehicle"  # yaw relative to the vehicle heading ("follow")
    EARTH = "earth"  # yaw relative to North ("lock")


class SetpointMode(enum.Enum):
    ANGLE = "angle"  # go to angles; rates (if set) are the speed limit
    RATE = "rate"  # move at rates; angles not set
    NEUTRAL = "neutral"  # forward and level, stabilized
    RETRACT = "retract"  # safe position, no stabilization
    HOLD = "hold"  # keep the current line of sight


@dataclass(frozen=True, slots=True)
class GimbalSetpoint:
    """What the camera should do. None = not set (MAVLink's NaN)."""

    mode: SetpointMode = SetpointMode.NEUTRAL
    pitch_rad: float | None = None  # relative to the horizon, positive up
    yaw_rad: float | None = None  # in `yaw_frame`, positive right
    pitch_rate_rad_s: float | None = None
    yaw_rate_rad_s: float | None = None
    yaw_frame: YawFrame = YawFrame.VEHICLE
    t_s: float = 0.0  # when it was given (rate setpoints expire)


# ---------------------------------------------------------------- stabilizer -> protocol


@dataclass(frozen=True, slots=True)
class GimbalState:
    """What the gimbal reports about itself (GIMBAL_DEVICE_ATTITUDE_STATUS and friends)."""

    t_s: float
    roll_rad: float  # camera attitude relative to the horizon
    pitch_rad: float
    yaw_vehicle_rad: float  # camera yaw relative to the vehicle heading
    yaw_earth_rad: float | None  # camera yaw relative to North, None while the heading is unknown
    rate_rad_s: tuple[float, float, float]  # camera angular velocity, earth-aligned axes (x, y, z)
    vehicle_heading_rad: float | None  # for delta_yaw; None when unknown
    vehicle_heading_rate_rad_s: float | None
    yaw_frame: YawFrame = YawFrame.VEHICLE  # the frame the current setpoint is held in
    mode: SetpointMode = SetpointMode.NEUTRAL
    failure_flags: GimbalDeviceError = GimbalDeviceError.NONE
    frame_pitch_rad: float = 0.0  # motor (joint) angles: pitch frame in heading frame
    frame_yaw_rad: float = 0.0  # heading frame in the carrier
    details: dict[str, object] = field(default_factory=dict)
