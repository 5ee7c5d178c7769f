"""Carrier fusion's named steps: extrapolation of the autopilot's data, lever arm, autopilot vertical, blend."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from mavgimbal import kinematics
from mavgimbal.carrier_fusion import (
    BLEND_AGREE_M_S2,
    DISAGREE_MAX_S,
    EXTRAPOLATE_S,
    SAMPLE_PERIOD_S,
    CarrierExtrapolator,
    VerticalBlend,
    autopilot_vertical,
    lever_arm_acceleration,
)
from mavgimbal.rotations import euler_to_quat, quat_to_matrix, rot_y, rot_z
from mavgimbal.types import GRAVITY_M_S2, CarrierState

NAN3 = (math.nan, math.nan, math.nan)


def message(t_s: float, rates=(0.0, 0.0, 0.0), heading: float = 0.0, heading_rate: float = 0.0,
            roll: float = 0.0, pitch: float = 0.0) -> CarrierState:
    return CarrierState(t_s, t_s, euler_to_quat(roll, pitch, heading), rates, heading, heading_rate, "ATTITUDE")


def test_rates_of_a_quadratic_motion_are_extrapolated_exactly():
    """Rates ω(t) = a·t² + b·t sent at 50 Hz: the rate of change between messages (valid half an interval
    back) and its own change give ω and ω̇ at any later sample exactly (second-order extrapolation)."""
    a, b = (0.3, -0.2, 0.5), (0.1, 0.05, -0.1)

    def w(t: float) -> tuple[float, ...]:
        return tuple(ai * t * t + bi * t for ai, bi in zip(a, b, strict=True))

    def w_dot(t: float) -> tuple[float, ...]:
        return tuple(2.0 * ai * t + bi for ai, bi in zip(a, b, strict=True))

    ex = CarrierExtrapolator()
    for k in range(4):
        ex.advance(k * 0.02, message(k * 0.02, w(k * 0.02)))
    last = message(0.06, w(0.06))
    for age in (0.0, 0.004, 0.013, 0.02):
        ex.advance(0.06 + age, last)
        assert ex.rate_rad_s == pytest.approx(w(0.06 + age), abs=1e-12)
        assert ex.rate_dot_rad_s2 == pytest.approx(w_dot(0.06 + age), abs=1e-10)
        assert ex.recent and ex.age_s == pytest.approx(age)


def test_extrapolation_is_bounded_and_never_runs_backwards():
    ex = CarrierExtrapolator()
    ex.advance(0.98, message(0.98, (0.0, 0.1, 0.0), heading=3.1, heading_rate=1.0))
    msg = message(1.0, (0.0, 0.2, 0.0), heading=3.1, heading_rate=1.0)
    ex.advance(0.9, msg)  # a message stamped after the sample: its own values
    assert ex.rate_rad_s == pytest.approx((0.0, 0.2, 0.0)) and ex.heading_rad == pytest.approx(3.1)
    ex.advance(1.2, msg)  # 200 ms old: extrapolated over 50 ms at most, and no longer recent
    assert ex.rate_rad_s == pytest.approx((0.0, 0.2 + 5.0 * EXTRAPOLATE_S, 0.0))
    assert ex.heading_rad == pytest.approx(3.1 + EXTRAPOLATE_S - 2.0 * math.pi)  # wrapped past π
    assert not ex.recent


def test_repeated_rates_are_no_new_rate_sample():
    """AUTOPILOT_STATE_FOR_GIMBAL_DEVICE repeats ATTITUDE's rates: the extrapolation runs from the rates'
    own time, not from the repeat's."""
    ex = CarrierExtrapolator()
    ex.advance(0.98, message(0.98, (0.0, 0.1, 0.0)))
    ex.advance(1.0, message(1.0, (0.0, 0.2, 0.0)))
    ex.advance(1.01, message(1.005, (0.0, 0.2, 0.0)))
    assert ex.rate_rad_s == pytest.approx((0.0, 0.2 + 5.0 * 0.01, 0.0))


def test_unknown_body_rates_keep_attitude_and_heading():
    ex = CarrierExtrapolator()
    ex.advance(1.0, message(1.0, NAN3, heading=0.5, pitch=0.2))
    assert ex.rate_rad_s is None and ex.rates is None and not ex.recent
    assert ex.heading_rad == pytest.approx(0.5) and ex.heading_msg_rad == pytest.approx(0.5)
    assert np.allclose(ex.m_earth_body, quat_to_matrix(euler_to_quat(0.0, 0.2, 0.5)))


def test_lever_arm_acceleration_is_tangential_plus_centripetal():
    rng = random.Random(3)
    for _ in range(50):
        w = np.array([rng.uniform(-3, 3) for _ in range(3)])
        al = np.array([rng.uniform(-20, 20) for _ in range(3)])
        r = np.array([rng.uniform(-0.2, 0.2) for _ in range(3)])
        expected = np.cross(al, r) + np.cross(w, np.cross(w, r))
        assert lever_arm_acceleration(tuple(w), tuple(al), tuple(r)) == pytest.approx(tuple(expected), abs=1e-12)
    # turning about z at 2 rad/s, 0.1 m out along x: 0.4 m/s² towards the axis
    assert lever_arm_acceleration((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.1, 0.0, 0.0)) == pytest.approx((-0.4, 0.0, 0.0))


def test_carrier_to_pitch_frame_is_the_joints_rotation_transposed():
    rng = random.Random(5)
    for _ in range(50):
        jp, jy = rng.uniform(-1.6, 0.7), rng.uniform(-3.0, 3.0)
        v = tuple(rng.uniform(-5, 5) for _ in range(3))
        r = np.array(rot_z(jy)) @ np.array(rot_y(jp))  # pitch frame -> carrier
        got = kinematics.carrier_to_pitch_frame(v, kinematics.joint_trig(jp, jy))
        assert got == pytest.approx(tuple(r.T @ np.array(v)), abs=1e-12)
        assert got == pytest.approx(kinematics.frame_rates_from_carrier(v, jy, jp)[1], abs=1e-15)


def test_autopilot_vertical_is_turned_forward_by_the_mean_rate():
    ex = CarrierExtrapolator()
    ex.advance(0.98, message(0.98, (0.5, 0.0, 0.0), roll=0.1))
    msg = message(1.0, (0.5, 0.0, 0.0), roll=0.1)
    ex.advance(1.0, msg)
    assert autopilot_vertical(ex) == pytest.approx(quat_to_matrix(msg.q_earth_body)[2])
    # 20 ms later at 0.5 rad/s of roll: the vertical of roll 0.11 (to first order in the turn)
    ex.advance(1.02, msg)
    later = quat_to_matrix(euler_to_quat(0.11, 0.0, 0.0))[2]
    assert autopilot_vertical(ex) == pytest.approx(later, abs=1e-4)


def test_vertical_blend_only_where_the_accelerometer_agrees():
    down_level = (0.0, 0.0, 1.0)
    at_rest = (0.0, 0.0, -GRAVITY_M_S2)
    blend = VerticalBlend()
    acc = (0.01, -0.02, -GRAVITY_M_S2 + 0.03)
    out = blend.blend(acc, down_level, 0.5)
    assert out == pytest.approx(tuple(a + 0.5 * (f - a) for a, f in zip(acc, at_rest, strict=True)))
    # the reading of a carrier that accelerates forward at 0.1 g (f = a - g, in a level frame: its
    # apparent vertical tilted by atan(0.1) = 5.7°, its magnitude 0.5 % above 1 g), once the 40 ms
    # low-pass has seen it: withheld, the estimator gets no reading
    off = (0.1 * GRAVITY_M_S2, 0.0, -GRAVITY_M_S2)
    outs = [blend.blend(off, down_level, 0.5) for _ in range(400)]
    assert outs[0] is not None  # (the first sample, not yet through the low-pass, still agrees)
    assert outs[-100:] == [None] * 100
    assert math.dist(blend.low_passed_m_s2, at_rest) > BLEND_AGREE_M_S2
    assert blend.withheld_samples > 300
    # agreeing again: blended again at once, and the disagreement's clock restarts
    for _ in range(200):
        out = blend.blend(acc, down_level, 0.5)
    assert out is not None and blend.disagree_s == 0.0
    # without a vertical to blend, the low-pass restarts from the reading: agreement at once
    blend.blend(off, down_level, 0.5)
    blend.bypass(acc)
    assert blend.blend(acc, down_level, 0.5) != acc


def test_a_disagreement_that_outlasts_any_acceleration_passes_the_accelerometer_on_whole():
    """An autopilot whose vertical stays 5.7° off the accelerometer's (a wrong attitude, a wrong joint
    zero) is believed for `DISAGREE_MAX_S`; after that the accelerometer goes to the estimator whole."""
    blend = VerticalBlend()
    off = (0.1 * GRAVITY_M_S2, 0.0, -GRAVITY_M_S2)
    n = int(DISAGREE_MAX_S / SAMPLE_PERIOD_S)
    outs = [blend.blend(off, (0.0, 0.0, 1.0), 0.5) for _ in range(n + 50)]
    assert outs[n - 50] is None
    assert outs[-1] == off
    # counted in the samples' own time: at a quarter of the rate (SMPL_PRD 0x07, 204.8 SPS) a quarter
    # of the samples
    slow = VerticalBlend()
    outs = [slow.blend(off, (0.0, 0.0, 1.0), 0.5, 4 * SAMPLE_PERIOD_S) for _ in range(n // 4 + 50)]
    assert outs[n // 4 - 50] is None and outs[-1] == off
