"""Carrier (vehicle) motion profiles: the ground truth the simulated world is driven by.

A profile answers `truth(t_s)` with the carrier's attitude, body rates, angular acceleration and the
linear acceleration of its reference point, all analytic so that every consumer (plant, simulated
autopilot, simulated IMU through the lever arm) sees one consistent motion.
"""

from __future__ import annotations

import functools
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


# every field given, in order: tuple.__new__ without the NamedTuple's generated __new__ (a Python frame
# per simulation step)
_new_carrier_truth = functools.partial(tuple.__new__, CarrierTruth)
_NO_ACCEL = (0.0, 0.0, 0.0)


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
        a = self.amplitude_rad
        s = math.sin(arg)
        return (a * s, a * w * math.cos(arg), -a * w * w * s)


_STILL = (0.0, 0.0, 0.0)  # angle, rate and acceleration of an axis without sines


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
        # (an axis without sines is still: most profiles sway one or two axes)
        return euler_truth(t_s, self._sum(self.roll, t_s) if self.roll else _STILL,
                           self._sum(self.pitch, t_s) if self.pitch else _STILL,
                           self._sum(self.yaw, t_s) if self.yaw else _STILL, self.yaw0_rad)


def euler_truth(t_s: float, roll_d: tuple[float, float, float], pitch_d: tuple[float, float, float],
                yaw_d: tuple[float, float, float], yaw0_rad: float = 0.0) -> CarrierTruth:
    """The carrier's truth from Z-Y-X Euler angles and their first and second time derivatives."""
    roll, droll, ddroll = roll_d
    pitch, dpitch, ddpitch = pitch_d
    yaw, dyaw, ddyaw = yaw_d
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
    return _new_carrier_truth((t_s, roll, pitch, yaw + yaw0_rad, rates, rate_dot, _NO_ACCEL))


def still(yaw0_rad: float = 0.0) -> EulerSwayMotion:
    return EulerSwayMotion("still", yaw0_rad=yaw0_rad)


def _quintic(tau: float) -> tuple[float, float, float]:
    """The minimum-jerk profile 10τ³ − 15τ⁴ + 6τ⁵ and its first two derivatives (τ in 0..1): a move
    that starts and ends at rest with no step in acceleration."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - tau) ** 2,
            60.0 * tau - 180.0 * t2 + 120.0 * t2 * tau)


class HandledMotion:
    """The carrier in a person's hands: at rest in an attitude until `move_to` turns it to another one
    (the Euler angles along a minimum-jerk profile, so the sensors see a real, smooth rotation).

    Moves run one after the other; a move starts `delay_s` after the present (the last time `truth`
    was asked for) or when the one before it ends, whichever is later."""

    name = "handled"

    def __init__(self, roll_rad: float = 0.0, pitch_rad: float = 0.0, yaw_rad: float = 0.0) -> None:
        self._from = (roll_rad, pitch_rad, yaw_rad)
        self._to = self._from
        self._t0_s = 0.0
        self._duration_s = 1.0
        self._now_s = 0.0
        self._queue: list[tuple[float, tuple[float, float, float], float]] = []

    def move_to(self, roll_rad: float, pitch_rad: float, yaw_rad: float, duration_s: float,
                delay_s: float = 0.0) -> float:
        """Queue a turn to the attitude; returns how long from the present until it is there."""
        end = self._queue[-1][0] + self._queue[-1][2] if self._queue else self._t0_s + self._duration_s
        start = max(self._now_s + delay_s, end)
        d = max(duration_s, 1e-3)
        self._queue.append((start, (roll_rad, pitch_rad, yaw_rad), d))
        return start + d - self._now_s

    def moving(self) -> bool:
        return bool(self._queue) or (self._now_s < self._t0_s + self._duration_s and self._from != self._to)

    def truth(self, t_s: float) -> CarrierTruth:
        self._now_s = t_s
        while self._queue and self._queue[0][0] <= t_s:
            start, to, d = self._queue.pop(0)
            self._from, self._to, self._t0_s, self._duration_s = self._to, to, start, d
        d = self._duration_s
        h, dh, ddh = _quintic((t_s - self._t0_s) / d)
        axes = [(a + (b - a) * h, (b - a) * dh / d, (b - a) * ddh / (d * d))
                for a, b in zip(self._from, self._to, strict=True)]
        return euler_truth(t_s, axes[0], axes[1], axes[2])
