"""Carrier (vehicle) motion profiles: the ground truth the simulated world is driven by.

A profile answers `truth(t_s)` with the carrier's attitude, body rates, angular acceleration and the
linear acceleration of its reference point, all analytic so that every consumer (plant, simulated
autopilot, simulated IMU through the lever arm) sees one consistent motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol


class CarrierTruth(NamedTuple):
    """The carrier's true motion at `t_s` (immutable; a NamedTuple, as it is made every simulation step and
    a NamedTuple is built several times faster than a frozen dataclass)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rate_body_rad_s: tuple[float, float, float]  # p, q, r (FRD body axes)
    rate_dot_body_rad_s2: tuple[float, float, float]
    accel_earth_m_s2: tuple[float, float, float]  # linear acceleration of the reference point, NED


class CarrierMotion(Protocol):
    name: str

    def truth(self, t_s: float) -> CarrierTruth: ...


def euler_rates_to_body(roll_rad: float, pitch_rad: float, droll: float, dpitch: float,
                        dyaw: float) -> tuple[float, float, float]:
    """Z-Y-X Euler angle rates -> body rates (p, q, r)."""
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    p = droll - sp * dyaw
    q = cr * dpitch + sr * cp * dyaw
    r = -sr * dpitch + cr * cp * dyaw
    return (p, q, r)


@dataclass(frozen=True)
class SineAxis:
    """One Euler angle swaying as amplitude·sin(2π f t + phase)."""

    amplitude_rad: float
    frequency_hz: float
    phase_rad: float = 0.0

    def at(self, t_s: float) -> tuple[float, float, float]:
        w = 2.0 * math.pi * self.frequency_hz
        arg = w * t_s + self.phase_rad
        return (self.amplitude_rad * math.sin(arg), self.amplitude_rad * w * math.cos(arg),
                -self.amplitude_rad * w * w * math.sin(arg))


class EulerSwayMotion:
    """A carrier whose roll, pitch and yaw are each a sum of sines (zero sines: a still carrier).

    Body rates and their derivative follow from the Euler angles' analytic derivatives exactly.
    """

    def __init__(self, name: str, roll: list[SineAxis] | None = None, pitch: list[SineAxis] | None = None,
                 yaw: list[SineAxis] | None = None, yaw0_rad: float = 0.0) -> None:
        self.name = name
        self.roll = roll or []
        self.pitch = pitch or []
        self.yaw = yaw or []
        self.yaw0_rad = yaw0_rad

    @staticmethod
    def _sum(axes: list[SineAxis], t_s: float) -> tuple[float, float, float]:
        a = da = dda = 0.0
        for axis in axes:
            x, dx, ddx = axis.at(t_s)
            a += x
            da += dx
            dda += ddx
        return a, da, dda

    def truth(self, t_s: float) -> CarrierTruth:
        roll, droll, ddroll = self._sum(self.roll, t_s)
        pitch, dpitch, ddpitch = self._sum(self.pitch, t_s)
        yaw, dyaw, ddyaw = self._sum(self.yaw, t_s)
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        rates = (droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw)
        # time derivative of euler_rates_to_body, by the product rule
        rate_dot = (
            ddroll - cp * dpitch * dyaw - sp * ddyaw,
            -sr * droll * dpitch + cr * ddpitch + cr * droll * cp * dyaw - sr * sp * dpitch * dyaw
            + sr * cp * ddyaw,
            -cr * droll * dpitch - sr * ddpitch - sr * droll * cp * dyaw - cr * sp * dpitch * dyaw
            + cr * cp * ddyaw,
        )
        return CarrierTruth(t_s, roll, pitch, yaw + self.yaw0_rad, rates, rate_dot, (0.0, 0.0, 0.0))


def still(yaw0_rad: float = 0.0) -> EulerSwayMotion:
    return EulerSwayMotion("still", yaw0_rad=yaw0_rad)
