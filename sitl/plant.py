"""A two-axis gimbal plant: a heading frame on the carrier, a pitch frame inside it, two motors.

Each joint is a rigid frame with inertia, viscous and Coulomb bearing friction, and a brushless motor
whose driver runs a joint-velocity loop off its encoder, limited in speed and torque. The frames'
inertia keeps them still in space while the carrier turns underneath, except for what friction and
the motors transmit, which is why the stabilizer must counter-rotate the joints.

Joint dynamics, per axis j with the carrier's rate projected on the joint axis c_j:
    inertial rate about the axis = c_j + dθ_j/dt, and J_j · d(inertial rate)/dt = τ_motor + τ_friction
    => d²θ_j/dt² = (τ_motor + τ_friction) / J_j - dc_j/dt
(gyroscopic cross-coupling between the frames is neglected: it is second order at these rates).

Default parameters are those of a small camera gimbal (a ~150 g camera on 2204-class gimbal motors).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.rotations import Vec3
from mavgimbal.types import GRAVITY_M_S2, GimbalDeviceError
from sitl.motion import CarrierTruth


@dataclass(frozen=True)
class PlantParams:
    """A small two-axis camera gimbal: a ~150 g camera (action-camera class) on 2204-class gimbal motors.

    Where the numbers come from (order of magnitude is what matters for the loop design):
    * inertia: a 150 g camera with a 20 g frame, ~4 cm from the pitch axis at most, is
      m·r²/3 ≈ 0.17·0.04²/3 ≈ 1e-4 kg m² plus the frame → 2.5e-4 kg m² about pitch; the yaw axis also
      carries the pitch motor (~25 g) and the frame's offset → 6e-4 kg m²;
    * friction: ball bearings of a brushless gimbal motor plus cable drag: Coulomb ~2 mN m, viscous
      ~1.5e-4 N m s/rad (so the carrier drags the frames along a little and the loops must counter it);
    * motor: a 2204 gimbal motor (~12 Ω winding on 12 V) makes ~0.1 N m peak torque; joint speed is
      limited to 400 °/s by the driver;
    * the driver runs a joint-velocity loop of 60 Hz bandwidth on a 14-bit magnetic encoder (AS5048-
      class), which is how this project's motor backend is commanded (joint rates);
    * mechanical stops a little outside the software limits: pitch −100°…+40°, yaw ±175°;
    * the IMU (ADIS16350, on the pitch frame) sits 4 cm forward of and 7 cm below the carrier's centre
      of rotation, so carrier rotation gives it tangential and centripetal acceleration (lever arm).
    """

    pitch_inertia_kg_m2: float = 2.5e-4  # camera + pitch frame about the pitch axis
    yaw_inertia_kg_m2: float = 6.0e-4  # everything below the yaw motor about its axis
    viscous_friction_nm_per_rad_s: float = 1.5e-4
    coulomb_friction_nm: float = 2.0e-3
    max_torque_nm: float = 0.10  # 2204-class gimbal motor
    max_joint_rate_rad_s: float = math.radians(400.0)
    velocity_loop_bandwidth_hz: float = 60.0  # motor driver's joint-velocity loop
    neutral_gain_per_s: float = 4.0  # NEUTRAL: joints return to 0 with this time constant's inverse
    pitch_limits_rad: tuple[float, float] = (math.radians(-100.0), math.radians(40.0))
    yaw_limits_rad: tuple[float, float] = (math.radians(-175.0), math.radians(175.0))
    imu_lever_arm_m: Vec3 = (0.04, 0.0, 0.07)  # IMU position from the carrier's reference point, body FRD
    encoder_lsb_rad: float = 2.0 * math.pi / 16384.0  # 14-bit magnetic encoders


class JointDriver(Protocol):
    """A motor driver on one joint (the ODrive twin's axes): the joint rate after one step.

    `other_accel_rad_s2` is everything but the motor: friction / inertia minus the carrier's angular
    acceleration about the joint axis. A driver that applies no torque returns
    ``rate + dt_s * other_accel_rad_s2``."""

    def joint_rate(self, rate_rad_s: float, angle_rad: float, inertia_kg_m2: float, other_accel_rad_s2: float,
                   dt_s: float) -> float: ...


class PlantTruth(NamedTuple):
    """What the plant produces each step: the IMU's true inputs and the camera's true attitude (immutable;
    a NamedTuple, built several times faster than a frozen dataclass)."""

    imu_rate_rad_s: Vec3  # pitch-frame inertial rate, pitch-frame axes
    imu_specific_force_m_s2: Vec3  # at the IMU, pitch-frame axes
    camera_x_ned: Vec3  # the camera's optical (x) axis in NED: the first column of R_ep (camera -> NED)


# every field given, in order: tuple.__new__ without the NamedTuple's generated __new__ (a Python frame
# per simulation step)
_new_plant_truth = functools.partial(tuple.__new__, PlantTruth)

# motor states read every step, as module constants (through the class, a descriptor call in CPython 3.11)
_OFF, _HOLD, _NEUTRAL = MotorState.OFF, MotorState.HOLD, MotorState.NEUTRAL


class GimbalPlant:
    def __init__(self, params: PlantParams | None = None, pitch0_rad: float = 0.0, yaw0_rad: float = 0.0) -> None:
        self.p = p = params or PlantParams()
        self._k_vel = 2.0 * math.pi * p.velocity_loop_bandwidth_hz  # the velocity loop's gain (rad/s)
        self.pitch_rad = pitch0_rad
        self.yaw_rad = yaw0_rad
        self.pitch_rate_rad_s = 0.0
        self.yaw_rate_rad_s = 0.0
        self.command = MotorCommand(MotorState.OFF)
        self.at_pitch_stop = False
        self.at_yaw_stop = False
        # None: the ideal driver below follows `command`; else (pitch, yaw) drivers (a simulated ODrive)
        self.drivers: tuple[JointDriver, JointDriver] | None = None

    def _friction(self, rate: float) -> float:
        p = self.p
        # tanh keeps Coulomb friction smooth through zero so the integration does not chatter
        return -p.viscous_friction_nm_per_rad_s * rate - p.coulomb_friction_nm * math.tanh(rate / 0.05)

    def _joint_rate(self, state: MotorState, rate: float, angle: float, rate_cmd: float, inertia: float,
                    carrier_accel: float, dt_s: float) -> float:
        """One step of a joint's rate under the ideal driver in `state`: no torque when off, else a
        velocity loop on the commanded rate (zero when holding, back to the neutral angle when neutral),
        within the joint-rate limit. The loop is integrated implicitly (stable for any dt, which
        real-time runs need when the machine stalls); at the torque limit the torque is constant."""
        other = self._friction(rate) / inertia - carrier_accel
        if state is _OFF:
            return rate + dt_s * other
        p = self.p
        if state is _HOLD:
            rate_cmd = 0.0
        elif state is _NEUTRAL:
            rate_cmd = -p.neutral_gain_per_s * angle
        lim = p.max_joint_rate_rad_s
        target = lim if rate_cmd > lim else (-lim if rate_cmd < -lim else rate_cmd)
        k = self._k_vel
        new_rate = (rate + dt_s * (k * target + other)) / (1.0 + dt_s * k)
        torque = inertia * k * (target - new_rate)
        t_max = p.max_torque_nm
        if torque > t_max or torque < -t_max:
            new_rate = rate + dt_s * (math.copysign(t_max, torque) / inertia + other)
        return new_rate

    def step(self, dt_s: float, carrier: CarrierTruth) -> PlantTruth:
        p = self.p
        wx, wy, wz = carrier.rate_body_rad_s
        ax, ay, az = carrier.rate_dot_body_rad_s2
        ch, sh = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        # carrier rate along the pitch axis (heading frame y) and its derivative
        c_pitch_dot = -ax * sh + ay * ch - self.yaw_rate_rad_s * (wx * ch + wy * sh)
        cmd = self.command
        drivers = self.drivers
        if drivers is not None:
            rp, ry = self.pitch_rate_rad_s, self.yaw_rate_rad_s
            fp = self._friction(rp) / p.pitch_inertia_kg_m2 - c_pitch_dot
            fy = self._friction(ry) / p.yaw_inertia_kg_m2 - az
            self.pitch_rate_rad_s = drivers[0].joint_rate(rp, self.pitch_rad, p.pitch_inertia_kg_m2, fp, dt_s)
            self.yaw_rate_rad_s = drivers[1].joint_rate(ry, self.yaw_rad, p.yaw_inertia_kg_m2, fy, dt_s)
        else:
            state = cmd.state
            self.pitch_rate_rad_s = self._joint_rate(state, self.pitch_rate_rad_s, self.pitch_rad,
                                                     cmd.pitch_joint_rate_rad_s, p.pitch_inertia_kg_m2,
                                                     c_pitch_dot, dt_s)
            self.yaw_rate_rad_s = self._joint_rate(state, self.yaw_rate_rad_s, self.yaw_rad, cmd.yaw_joint_rate_rad_s,
                                                   p.yaw_inertia_kg_m2, az, dt_s)
        self.pitch_rad += dt_s * self.pitch_rate_rad_s
        self.yaw_rad += dt_s * self.yaw_rate_rad_s
        lo, hi = p.pitch_limits_rad
        if lo <= self.pitch_rad <= hi:  # (inside the stops: `_stop` would change nothing)
            self.at_pitch_stop = False
        else:
            self.pitch_rad, self.pitch_rate_rad_s, self.at_pitch_stop = self._stop(
                self.pitch_rad, self.pitch_rate_rad_s, p.pitch_limits_rad)
        lo, hi = p.yaw_limits_rad
        if lo <= self.yaw_rad <= hi:
            self.at_yaw_stop = False
        else:
            self.yaw_rad, self.yaw_rate_rad_s, self.at_yaw_stop = self._stop(
                self.yaw_rad, self.yaw_rate_rad_s, p.yaw_limits_rad)
        return self.truth(carrier)

    @staticmethod
    def _stop(angle: float, rate: float, limits: tuple[float, float]) -> tuple[float, float, bool]:
        """A hard stop: the frame stops dead against it (inelastic)."""
        lo, hi = limits
        if angle < lo:
            return lo, (0.0 if rate < 0.0 else rate), True
        if angle > hi:
            return hi, (0.0 if rate > 0.0 else rate), True
        return angle, rate, False

    def truth(self, carrier: CarrierTruth) -> PlantTruth:
        """The IMU's true inputs and the camera's line of sight (plain floats: this runs every sample)."""
        # carrier attitude R_eb (Z-Y-X), joints R_bp = R_z(ψ) R_y(θ), camera R_ep = R_eb R_bp (of which
        # the line of sight, its first column, is all the simulation measures)
        cr, sr = math.cos(carrier.roll_rad), math.sin(carrier.roll_rad)
        cp, sp = math.cos(carrier.pitch_rad), math.sin(carrier.pitch_rad)
        cy, sy = math.cos(carrier.yaw_rad), math.sin(carrier.yaw_rad)
        e00, e01, e02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
        e10, e11, e12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
        e20, e21, e22 = -sp, cp * sr, cp * cr
        ch, sh = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        cq, sq = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        b00, b01, b02 = ch * cq, -sh, ch * sq
        b10, b11, b12 = sh * cq, ch, sh * sq
        b20, b22 = -sq, cq  # (b21 = 0)
        x_ned = (e00 * b00 + e01 * b10 + e02 * b20, e10 * b00 + e11 * b10 + e12 * b20,
                 e20 * b00 + e21 * b10 + e22 * b20)
        # pitch-frame inertial rate: R_y(θ)ᵀ (R_z(ψ)ᵀ ω_b + ψ̇ z) + θ̇ y   (eq. 13 of the paper, FRD)
        wx, wy, wz = carrier.rate_body_rad_s
        hx, hy, hz = ch * wx + sh * wy, -sh * wx + ch * wy, wz + self.yaw_rate_rad_s
        w_p = (cq * hx - sq * hz, hy + self.pitch_rate_rad_s, sq * hx + cq * hz)
        # specific force at the IMU, carrier axes: carrier acceleration + α×r + ω×(ω×r) − gravity
        rx, ry, rz = self.p.imu_lever_arm_m
        ax, ay, az = carrier.rate_dot_body_rad_s2
        c0, c1, c2 = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx  # ω×r
        nx, ny, nz = carrier.accel_earth_m_s2
        nz -= GRAVITY_M_S2
        fx = e00 * nx + e10 * ny + e20 * nz + ay * rz - az * ry + wy * c2 - wz * c1
        fy = e01 * nx + e11 * ny + e21 * nz + az * rx - ax * rz + wz * c0 - wx * c2
        fz = e02 * nx + e12 * ny + e22 * nz + ax * ry - ay * rx + wx * c1 - wy * c0
        # ... into pitch-frame axes: R_bpᵀ f
        f_p = (b00 * fx + b10 * fy + b20 * fz, b01 * fx + b11 * fy, b02 * fx + b12 * fy + b22 * fz)
        return _new_plant_truth((w_p, f_p, x_ned))  # type: ignore[no-any-return]


class SimulatedMotors:
    """`mavgimbal.motors.MotorOutput` for the simulated plant: commands in, encoder angles out.

    The ideal driver (no line, no faults): what the stabilizer could do with a perfect motor path,
    kept for comparisons with the simulated ODrive on its ASCII line (`sitl.odrive`)."""

    def __init__(self, plant: GimbalPlant) -> None:
        self.plant = plant

    def command(self, cmd: MotorCommand) -> None:
        self.plant.command = cmd

    def joint_angles_rad(self) -> tuple[float, float] | None:
        lsb = self.plant.p.encoder_lsb_rad
        return (round(self.plant.pitch_rad / lsb) * lsb, round(self.plant.yaw_rad / lsb) * lsb)

    def joint_rates_rad_s(self) -> tuple[float, float] | None:
        return (self.plant.pitch_rate_rad_s, self.plant.yaw_rate_rad_s)

    def driving(self) -> bool:
        return True

    def failure_flags(self) -> GimbalDeviceError:
        return GimbalDeviceError.NONE

    def close(self) -> None:
        self.plant.command = MotorCommand(MotorState.OFF)

    def describe(self) -> dict[str, object]:
        return {"backend": "ideal", "command_rate_hz": None}
