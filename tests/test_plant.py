"""The simulated two-frame plant: consistent truth, lever arm, motor limits, hard stops, states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.rotations import euler_to_quat, quat_to_matrix
from sitl.motion import CarrierTruth, EulerSwayMotion, SineAxis
from sitl.plant import GimbalPlant, PlantParams, SimulatedMotors

DT = 1.0 / 819.2
D = math.radians


def camera_matrix(plant: GimbalPlant, carrier: CarrierTruth) -> np.ndarray:
    """R_ep = R_eb R_bp: the carrier's Z-Y-X attitude, then the joints (heading about z, pitch about y)."""
    r_eb = np.array(quat_to_matrix(euler_to_quat(carrier.roll_rad, carrier.pitch_rad, carrier.yaw_rad)))
    r_bp = np.array(quat_to_matrix(euler_to_quat(0.0, plant.pitch_rad, plant.yaw_rad)))
    return r_eb @ r_bp


def test_gyro_truth_is_the_derivative_of_the_camera_attitude():
    motion = EulerSwayMotion("t", roll=[SineAxis(D(8.0), 0.7)], pitch=[SineAxis(D(5.0), 1.1)],
                             yaw=[SineAxis(D(20.0), 0.3)])
    plant = GimbalPlant(pitch0_rad=D(-20.0), yaw0_rad=D(35.0))
    plant.command = MotorCommand(MotorState.DRIVE, D(10.0), D(-15.0))
    t = 0.0
    for _ in range(400):  # let the velocity loops settle onto the commanded rates
        t += DT
        plant.step(DT, motion.truth(t))
    before = plant.truth(motion.truth(t))
    r0 = camera_matrix(plant, motion.truth(t))
    t += DT
    after = plant.step(DT, motion.truth(t))
    r1 = camera_matrix(plant, motion.truth(t))
    # the line of sight the truth reports is the camera's x axis
    np.testing.assert_allclose(before.camera_x_ned, r0[:, 0], atol=1e-12)
    np.testing.assert_allclose(after.camera_x_ned, r1[:, 0], atol=1e-12)
    skew = r1.T @ (r1 - r0) / DT  # ≈ [ω]× over one step
    omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    mid = 0.5 * (np.array(before.imu_rate_rad_s) + np.array(after.imu_rate_rad_s))
    np.testing.assert_allclose(omega, mid, atol=5e-3)


def test_specific_force_at_rest_and_on_the_lever_arm():
    plant = GimbalPlant()
    rest = plant.truth(CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert rest.imu_specific_force_m_s2 == pytest.approx((0.0, 0.0, -9.80665))
    # spinning about the carrier's z at 2 rad/s: centripetal ω²·r towards the axis on the IMU's x offset
    spin = plant.truth(CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    rx = PlantParams().imu_lever_arm_m[0]
    assert spin.imu_specific_force_m_s2[0] == pytest.approx(-4.0 * rx)
    # angular acceleration about y: tangential α×r
    alpha = plant.truth(CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 3.0, 0.0), (0.0, 0.0, 0.0)))
    rx, _, rz = PlantParams().imu_lever_arm_m
    assert alpha.imu_specific_force_m_s2[0] == pytest.approx(3.0 * rz)
    assert alpha.imu_specific_force_m_s2[2] == pytest.approx(-9.80665 - 3.0 * rx)


def still() -> CarrierTruth:
    return CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_joint_rate_and_torque_limits():
    p = PlantParams()
    plant = GimbalPlant()
    plant.command = MotorCommand(MotorState.DRIVE, D(2000.0), 0.0)
    rates = []
    for _ in range(int(0.2 / DT)):
        plant.step(DT, still())
        rates.append(plant.pitch_rate_rad_s)
    assert max(rates) == pytest.approx(p.max_joint_rate_rad_s, rel=0.02)
    # acceleration bounded by torque / inertia
    accel = max(b - a for a, b in zip(rates, rates[1:], strict=False)) / DT
    assert accel <= p.max_torque_nm / p.pitch_inertia_kg_m2 * 1.01


def test_hard_stop_and_motor_states():
    plant = GimbalPlant()
    motors = SimulatedMotors(plant)
    motors.command(MotorCommand(MotorState.DRIVE, D(300.0), 0.0))
    for _ in range(int(1.0 / DT)):
        plant.step(DT, still())
    assert plant.pitch_rad == pytest.approx(PlantParams().pitch_limits_rad[1]) and plant.at_pitch_stop
    motors.command(MotorCommand(MotorState.NEUTRAL))
    for _ in range(int(3.0 / DT)):
        plant.step(DT, still())
    assert abs(plant.pitch_rad) < D(0.5)
    motors.command(MotorCommand(MotorState.HOLD))
    held = plant.pitch_rad
    for _ in range(200):
        plant.step(DT, still())
    assert plant.pitch_rad == pytest.approx(held, abs=D(0.05))
    # OFF: no torque; a carrier spinning up (5 rad/s² in yaw) drags the heading frame only through
    # friction (Coulomb 2e-3 N m / 6e-4 kg m² = 3.3 rad/s²), so the joint runs backwards
    motors.command(MotorCommand(MotorState.OFF))
    spin_up = CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    for _ in range(200):
        plant.step(DT, spin_up)
    assert -5.0 * 200 * DT < plant.yaw_rate_rad_s < -0.2
    lsb = PlantParams().encoder_lsb_rad
    pitch, yaw = motors.joint_angles_rad()
    assert abs(pitch - plant.pitch_rad) <= lsb / 2 + 1e-12 and abs(yaw - plant.yaw_rad) <= lsb / 2 + 1e-12
