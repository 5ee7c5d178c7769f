"""Setpoint shaping: every mode, the limits, rate expiry, yaw frames and the heading fallback."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavgimbal import schema
from mavgimbal.rotations import wrap_pi
from mavgimbal.setpoints import CONFIG, SetpointShaper, ShaperParams
from mavgimbal.types import GimbalSetpoint, SetpointMode, YawFrame

DT = 1.0 / 819.2
D = math.radians
P = ShaperParams()


class Run:
    """Drive a shaper with a fixed measurement and record every step."""

    def __init__(self, params: ShaperParams = P, pitch=0.0, yaw=0.0, frame_pitch=0.0, frame_yaw=0.0):
        self.s = SetpointShaper(params)
        self.t = 0.0
        self.meas = dict(camera_pitch_rad=pitch, camera_yaw_vehicle_rad=yaw, frame_pitch_rad=frame_pitch,
                         frame_yaw_rad=frame_yaw)
        self.log: list[tuple[float, float, float, float, float]] = []

    def run(self, sp: GimbalSetpoint, seconds: float, heading=None, heading_rate=None, refresh=False):
        n = int(round(seconds / DT))
        for _ in range(n):
            self.t += DT
            if refresh:
                sp = GimbalSetpoint(sp.mode, sp.pitch_rad, sp.yaw_rad, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s,
                                    sp.yaw_frame, self.t)
            h = heading(self.t) if callable(heading) else heading
            self.s.update(sp, self.t, DT, heading_rad=h, heading_rate_rad_s=heading_rate, **self.meas)
            self.log.append((self.t, self.s.pitch_rad, self.s.pitch_rate_rad_s, self.s.yaw_rad,
                             self.s.yaw_rate_rad_s))
        return self.s


def angle(pitch=None, yaw=None, pitch_rate=None, yaw_rate=None, frame=YawFrame.VEHICLE, t=0.0):
    return GimbalSetpoint(SetpointMode.ANGLE, pitch, yaw, pitch_rate, yaw_rate, frame, t)


def rate(pitch_rate=None, yaw_rate=None, frame=YawFrame.VEHICLE, t=0.0):
    return GimbalSetpoint(SetpointMode.RATE, None, None, pitch_rate, yaw_rate, frame, t)


def assert_smooth(log, params: ShaperParams = P, wrap_yaw=False):
    """Rates and accelerations within the limits at every step; angles move only by rate·dt."""
    for (_, p0, pr0, y0, yr0), (_, p1, pr1, y1, yr1) in zip(log, log[1:], strict=False):
        assert abs(pr1) <= params.pitch_max_rate_rad_s * (1 + 1e-9)
        assert abs(yr1) <= params.yaw_max_rate_rad_s * (1 + 1e-9)
        assert abs(pr1 - pr0) <= params.pitch_max_accel_rad_s2 * DT * (1 + 1e-9)
        assert abs(yr1 - yr0) <= params.yaw_max_accel_rad_s2 * DT * (1 + 1e-9)
        assert p1 - p0 == pytest.approx(pr1 * DT, abs=1e-12)
        dy = wrap_pi(y1 - y0) if wrap_yaw else y1 - y0
        assert dy == pytest.approx(yr1 * DT, abs=1e-9)


# ---------------------------------------------------------------- angle targets


def test_angle_step_is_smooth_and_lands_without_overshoot():
    r = Run()
    s = r.run(angle(pitch=D(-30.0), yaw=D(45.0)), 2.0)
    assert s.pitch_rad == pytest.approx(D(-30.0), abs=1e-9)
    assert s.yaw_rad == pytest.approx(D(45.0), abs=1e-9)
    assert s.pitch_rate_rad_s == 0.0 and s.yaw_rate_rad_s == 0.0
    assert_smooth(r.log)
    pitches = [row[1] for row in r.log]
    # no overshoot beyond the one-step discretisation bound a·dt² (≈ 1e-5 rad = 0.0006°)
    tol = P.pitch_max_accel_rad_s2 * DT * DT
    assert min(pitches) >= D(-30.0) - tol
    assert all(b <= a + tol for a, b in zip(pitches, pitches[1:], strict=False))  # monotonic
    # the time-optimal move: 30° at 90°/s, 360°/s² takes 30/90 + 90/360 = 0.583 s
    t_arrive = next(t for t, p, *_ in r.log if abs(p - D(-30.0)) < 1e-6)
    assert t_arrive == pytest.approx(30 / 90 + 90 / 360, abs=0.01)
    assert not s.at_pitch_limit and not s.at_yaw_limit and s.stabilize


def test_angle_with_rate_moves_at_that_speed():
    r = Run()
    r.run(angle(pitch=D(20.0), pitch_rate=D(10.0)), 3.0)
    peak = max(row[2] for row in r.log)
    assert peak == pytest.approx(D(10.0), rel=1e-9)
    assert r.s.pitch_rad == pytest.approx(D(20.0), abs=1e-9)
    # a speed above the configured maximum is held to the maximum
    r2 = Run()
    r2.run(angle(pitch=D(-80.0), pitch_rate=D(500.0)), 2.0)
    assert max(abs(row[2]) for row in r2.log) == pytest.approx(P.pitch_max_rate_rad_s)


def test_zero_rate_with_angle_means_no_speed_limit():
    r = Run()
    r.run(angle(pitch=D(-60.0), pitch_rate=0.0), 2.0)
    assert max(abs(row[2]) for row in r.log) == pytest.approx(P.pitch_max_rate_rad_s)
    assert r.s.pitch_rad == pytest.approx(D(-60.0))
    r = Run()
    r.run(angle(yaw=D(80.0), yaw_rate=0.0), 2.0)
    assert max(abs(row[4]) for row in r.log) == pytest.approx(P.yaw_max_rate_rad_s)
    assert r.s.yaw_rad == pytest.approx(D(80.0))


@pytest.mark.parametrize("pitch_deg, clamped_deg, flag", [(-120.0, -90.0, True), (45.0, 30.0, True),
                                                          (-89.0, -89.0, False), (29.0, 29.0, False)])
def test_pitch_targets_are_clamped_and_flagged(pitch_deg, clamped_deg, flag):
    s = Run().run(angle(pitch=D(pitch_deg)), 3.0)
    assert s.pitch_rad == pytest.approx(D(clamped_deg))
    assert s.at_pitch_limit is flag


@pytest.mark.parametrize("yaw_deg, clamped_deg, flag", [(170.0, 160.0, True), (-175.0, -160.0, True),
                                                        (200.0, -160.0, True), (350.0, -10.0, False),
                                                        (100.0, 100.0, False)])
def test_yaw_targets_are_wrapped_then_clamped(yaw_deg, clamped_deg, flag):
    s = Run().run(angle(yaw=D(yaw_deg)), 5.0)
    assert s.yaw_rad == pytest.approx(D(clamped_deg))
    assert s.at_yaw_limit is flag


def test_limited_yaw_never_passes_behind_the_carrier():
    r = Run(yaw=D(150.0))
    r.run(angle(yaw=D(-150.0)), 5.0)
    yaws = [row[3] for row in r.log]
    assert all(D(-160.0) - 1e-9 <= y <= D(160.0) + 1e-9 for y in yaws)
    assert min(yaws) == pytest.approx(D(-150.0))
    assert any(abs(y) < D(1.0) for y in yaws)  # it went through the front


def test_continuous_yaw_goes_the_shortest_way_round():
    params = ShaperParams(yaw_continuous=True)
    r = Run(params, yaw=D(170.0))
    r.run(angle(yaw=D(-170.0)), 2.0)
    yaws = [row[3] for row in r.log]
    assert r.s.yaw_rad == pytest.approx(D(-170.0), abs=1e-9)
    assert all(abs(y) > D(160.0) for y in yaws)  # through ±180, never via the front
    assert_smooth(r.log, params, wrap_yaw=True)
    # a rate keeps turning with no limit
    r.run(rate(yaw_rate=D(60.0)), 10.0, refresh=True)
    assert not r.s.at_yaw_limit and r.s.yaw_rate_rad_s == pytest.approx(D(60.0))


def test_unset_angle_axis_holds():
    r = Run(pitch=D(10.0), yaw=D(-20.0))
    r.run(angle(yaw=D(30.0)), 2.0)
    assert r.s.pitch_rad == pytest.approx(D(10.0))
    assert r.s.yaw_rad == pytest.approx(D(30.0))


# ---------------------------------------------------------------- rates


def test_rate_setpoint_ramps_moves_and_stops_at_the_limit():
    r = Run()
    r.run(rate(pitch_rate=D(30.0)), 0.5, refresh=True)
    assert r.s.pitch_rate_rad_s == pytest.approx(D(30.0))
    assert not r.s.at_pitch_limit
    r.run(rate(pitch_rate=D(30.0)), 2.0, refresh=True)  # 30°/s for 2.5 s would be 75°; the limit is 30°
    tol = P.pitch_max_accel_rad_s2 * DT * DT  # the one-step discretisation bound
    assert r.s.pitch_rad == pytest.approx(D(30.0), abs=tol)
    assert max(row[1] for row in r.log) <= D(30.0) + tol
    assert r.s.pitch_rate_rad_s == pytest.approx(0.0, abs=1e-9)
    assert r.s.at_pitch_limit
    assert_smooth(r.log)
    # turning back releases the flag
    r.run(rate(pitch_rate=D(-30.0)), 0.2, refresh=True)
    assert not r.s.at_pitch_limit and r.s.pitch_rad < D(30.0)


def test_nan_angle_with_rate_in_angle_mode_is_continuous_motion():
    r = Run()
    r.run(angle(yaw_rate=D(20.0)), 1.0, refresh=True)
    assert r.s.yaw_rate_rad_s == pytest.approx(D(20.0))
    assert r.s.yaw_rad == pytest.approx(D(20.0) * (1.0 - 0.5 * D(20.0) / P.yaw_max_accel_rad_s2), abs=1e-3)


def test_rates_expire_after_the_timeout():
    r = Run()
    sp = rate(pitch_rate=D(-20.0), yaw_rate=D(40.0), t=0.0)  # never refreshed
    r.run(sp, 0.9)
    assert r.s.yaw_rate_rad_s == pytest.approx(D(40.0)) and not r.s.rates_expired
    r.run(sp, 0.2)  # now older than 1 s
    assert r.s.rates_expired
    assert r.s.yaw_rate_rad_s < D(40.0)  # decelerating, not stepping
    r.run(sp, 0.5)
    assert r.s.yaw_rate_rad_s == 0.0 and r.s.pitch_rate_rad_s == 0.0
    held = (r.s.pitch_rad, r.s.yaw_rad)
    r.run(sp, 1.0)
    assert (r.s.pitch_rad, r.s.yaw_rad) == held
    assert_smooth(r.log)


def test_refreshed_rates_do_not_expire():
    r = Run()
    r.run(rate(yaw_rate=D(10.0)), 3.0, refresh=True)
    assert r.s.yaw_rate_rad_s == pytest.approx(D(10.0)) and not r.s.rates_expired


def test_a_rate_integrates_over_the_time_that_actually_elapsed():
    # a loaded machine: cycles that come late (10..40 ms apart) while the caller still says one period;
    # the camera turns by rate × elapsed time, as a gimbal whose loop ran on time would
    s = SetpointShaper(P)
    meas = dict(camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0, frame_yaw_rad=0.0)
    t = 0.0
    gaps = [DT, 0.01, DT, 0.04, DT, DT, 0.025]
    k = 0
    while t < 2.0:
        t += gaps[k % len(gaps)]
        k += 1
        s.update(rate(pitch_rate=D(-10.0), t=t), t, DT, heading_rad=None, **meas)
    ramp = D(10.0) ** 2 / (2 * P.pitch_max_accel_rad_s2)  # lost while accelerating to the rate
    assert s.pitch_rad == pytest.approx(-D(10.0) * t + ramp, abs=D(0.2))


def test_a_rate_not_refreshed_stops_after_the_timeout_even_over_late_cycles():
    s = SetpointShaper(P)
    meas = dict(camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0, frame_yaw_rad=0.0)
    sp = rate(yaw_rate=D(10.0), t=0.0)  # its sender went away
    t = 0.0
    while t < 3.0:
        t += 0.03
        s.update(sp, t, DT, heading_rad=None, **meas)
    assert s.rates_expired and s.yaw_rate_rad_s == 0.0
    assert s.yaw_rad <= D(10.0) * P.rate_timeout_s + D(0.5)  # it ran for the timeout, not longer


def test_explicit_zero_rate_stops_at_once_within_the_acceleration_limit():
    r = Run()
    r.run(rate(yaw_rate=D(60.0)), 1.0, refresh=True)
    r.run(rate(yaw_rate=0.0), 60.0 / 360.0 + 0.01, refresh=True)
    assert r.s.yaw_rate_rad_s == 0.0
    assert_smooth(r.log)


def test_speed_limit_is_not_subject_to_expiry():
    r = Run()
    r.run(angle(pitch=D(-40.0), pitch_rate=D(20.0), t=0.0), 2.5)  # 40° at 20°/s takes > 2 s, never refreshed
    assert r.s.pitch_rad == pytest.approx(D(-40.0)) and not r.s.rates_expired


# ---------------------------------------------------------------- modes


def test_neutral_goes_forward_and_level_in_the_vehicle_frame():
    r = Run(pitch=D(-45.0), yaw=D(60.0))
    r.run(GimbalSetpoint(SetpointMode.NEUTRAL, yaw_frame=YawFrame.EARTH), 3.0, heading=D(90.0))
    s = r.s
    assert (s.pitch_rad, s.yaw_rad) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert s.yaw_frame is YawFrame.VEHICLE and s.stabilize
    assert s.yaw_earth_rad == pytest.approx(D(90.0))
    assert_smooth(r.log)


def test_retract_uses_joint_angles_without_stabilization_and_back():
    r = Run(pitch=D(-10.0), yaw=D(5.0), frame_pitch=D(-4.0), frame_yaw=D(3.0))
    r.run(angle(pitch=D(-10.0), yaw=D(5.0)), 0.1)
    r.run(GimbalSetpoint(SetpointMode.RETRACT), DT)
    # starts from the joint angles, at rest: no jump of the reference relative to the joints
    assert not r.s.stabilize
    assert r.s.pitch_rad == pytest.approx(D(-4.0), abs=1e-4)
    r.run(GimbalSetpoint(SetpointMode.RETRACT), 3.0)
    assert (r.s.pitch_rad, r.s.yaw_rad) == pytest.approx((P.retract_pitch_rad, P.retract_yaw_rad))
    assert r.s.yaw_earth_rad is None  # joint references are not earth-referenced
    r.meas.update(camera_pitch_rad=D(-88.0), camera_yaw_vehicle_rad=D(0.5))
    r.run(angle(pitch=D(0.0)), DT)
    assert r.s.stabilize and r.s.pitch_rad == pytest.approx(D(-88.0), abs=1e-4)


def test_hold_stops_and_keeps_the_line_of_sight():
    r = Run()
    r.run(angle(pitch=D(-60.0), yaw=D(90.0)), 0.3)
    moving = r.s.pitch_rate_rad_s
    assert moving != 0.0
    r.run(GimbalSetpoint(SetpointMode.HOLD), 0.5)
    assert r.s.pitch_rate_rad_s == 0.0 and r.s.yaw_rate_rad_s == 0.0
    held = (r.s.pitch_rad, r.s.yaw_rad)
    r.run(GimbalSetpoint(SetpointMode.HOLD), 1.0)
    assert (r.s.pitch_rad, r.s.yaw_rad) == held
    assert D(-60.0) < held[0] < 0.0
    assert_smooth(r.log)


# ---------------------------------------------------------------- yaw frames and heading


@pytest.mark.parametrize("frame, expect_vehicle_deg",
                         [(YawFrame.VEHICLE, 40.0), (YawFrame.EARTH, 40.0 - 100.0)])
def test_protocol_test_vectors_follow_and_lock(frame, expect_vehicle_deg):
    # §14 E 33: pitch −30°, yaw 40°: follow points 40° right of the nose, lock to heading 040°
    r = Run()
    r.run(angle(pitch=D(-30.0), yaw=D(40.0), frame=frame), 4.0, heading=D(100.0))
    assert r.s.pitch_rad == pytest.approx(D(-30.0))
    assert r.s.yaw_vehicle_rad == pytest.approx(D(expect_vehicle_deg))
    assert r.s.yaw_earth_rad == pytest.approx(D(expect_vehicle_deg + 100.0))
    assert r.s.yaw_frame is frame


def test_lock_holds_the_earth_direction_while_the_vehicle_turns():
    r = Run()
    def heading(t):
        return D(10.0) + D(20.0) * math.sin(t)
    r.run(angle(yaw=D(30.0), frame=YawFrame.EARTH), 2.0, heading=heading)
    for _ in range(50):
        r.run(angle(yaw=D(30.0), frame=YawFrame.EARTH), 0.02, heading=heading, heading_rate=0.0)
        assert r.s.yaw_earth_rad == pytest.approx(D(30.0))
        assert r.s.yaw_vehicle_rad == pytest.approx(wrap_pi(D(30.0) - heading(r.t)))
        assert r.s.yaw_earth_rate_rad_s == 0.0


def test_lock_target_beyond_the_vehicle_frame_limit_is_clamped():
    r = Run()
    r.run(angle(yaw=D(0.0), frame=YawFrame.EARTH), 5.0, heading=D(170.0))  # North is 170° left of the nose
    assert r.s.yaw_vehicle_rad == pytest.approx(D(-160.0))
    assert r.s.at_yaw_limit


def test_follow_to_lock_switch_is_continuous():
    r = Run(yaw=D(20.0))
    r.run(angle(yaw=D(20.0)), 0.1, heading=D(50.0), heading_rate=0.0)
    before = r.s.yaw_earth_rad
    r.run(angle(yaw=D(70.0), frame=YawFrame.EARTH), DT, heading=D(50.0), heading_rate=0.0)
    assert r.s.yaw_frame is YawFrame.EARTH
    assert r.s.yaw_earth_rad == pytest.approx(before, abs=1e-6)
    r.run(GimbalSetpoint(SetpointMode.HOLD, yaw_frame=YawFrame.VEHICLE), DT, heading=D(50.0),
          heading_rate=0.0)
    assert r.s.yaw_frame is YawFrame.VEHICLE
    assert r.s.yaw_vehicle_rad == pytest.approx(D(20.0), abs=1e-3)


def test_switch_carries_the_vehicle_yaw_rate_into_the_earth_frame():
    # camera following a vehicle that turns at 30°/s: in the earth frame that is a 30°/s reference rate
    r = Run()
    r.run(angle(yaw=0.0), 0.1, heading=0.0, heading_rate=D(30.0))
    r.run(GimbalSetpoint(SetpointMode.HOLD, yaw_frame=YawFrame.EARTH), DT, heading=0.0, heading_rate=D(30.0))
    # carried over, then HOLD starts braking by one step of the acceleration limit
    assert r.s.yaw_earth_rate_rad_s == pytest.approx(D(30.0) - P.yaw_max_accel_rad_s2 * DT, rel=1e-9)


def test_lock_without_heading_freezes_then_resumes():
    r = Run()
    sp = angle(yaw=D(80.0), frame=YawFrame.EARTH)
    r.run(sp, 0.3, heading=D(0.0))
    moving_at = r.s.yaw_earth_rad
    assert 0.0 < moving_at < D(80.0)
    r.run(sp, 0.5, heading=None)  # autopilot data stale
    assert r.s.yaw_earth_unavailable
    assert r.s.yaw_rate_rad_s == 0.0
    assert r.s.yaw_vehicle_rad is None
    frozen = r.s.yaw_earth_rad
    r.run(sp, 1.0, heading=None)
    assert r.s.yaw_earth_rad == frozen
    assert r.s.pitch_rad == pytest.approx(0.0)  # pitch unaffected
    r.run(sp, 3.0, heading=D(0.0))
    assert not r.s.yaw_earth_unavailable
    assert r.s.yaw_earth_rad == pytest.approx(D(80.0))
    assert_smooth(r.log)


def test_switch_to_lock_without_heading_is_postponed():
    r = Run(yaw=D(10.0))
    r.run(angle(yaw=D(10.0)), 0.1)
    r.run(angle(yaw=D(-90.0), frame=YawFrame.EARTH), 0.5, heading=None)
    assert r.s.yaw_frame is YawFrame.VEHICLE and r.s.yaw_earth_unavailable
    assert r.s.yaw_vehicle_rad == pytest.approx(D(10.0))
    r.run(angle(yaw=D(-90.0), frame=YawFrame.EARTH), 3.0, heading=D(-45.0))
    assert r.s.yaw_frame is YawFrame.EARTH and r.s.yaw_earth_rad == pytest.approx(D(-90.0))
    assert r.s.yaw_vehicle_rad == pytest.approx(D(-45.0))


def test_leaving_frozen_lock_restarts_from_the_measured_yaw():
    r = Run(yaw=D(12.0))
    r.run(angle(yaw=D(30.0), frame=YawFrame.EARTH), 0.1, heading=D(0.0))
    r.run(angle(yaw=D(30.0), frame=YawFrame.EARTH), 0.1, heading=None)
    r.run(angle(pitch=D(0.0), frame=YawFrame.VEHICLE), DT, heading=None)
    assert r.s.yaw_frame is YawFrame.VEHICLE
    assert r.s.yaw_vehicle_rad == pytest.approx(D(12.0), abs=1e-6)


# ---------------------------------------------------------------- config and random sequences


def test_config_defaults_build_params_and_reject_inverted_limits():
    cfg = schema.validate(CONFIG, {})
    assert ShaperParams.from_config(cfg) == ShaperParams()
    bad = schema.validate(CONFIG, {"yaw_min_deg": 0.0, "yaw_max_deg": 0.0})
    with pytest.raises(schema.ConfigError) as err:
        ShaperParams.from_config(bad)
    assert "setpoints.yaw_min_deg" in str(err.value)
    with pytest.raises(schema.ConfigError):
        schema.validate(CONFIG, {"pitch_max_rate_dps": 0.0})


step = st.one_of(
    st.builds(lambda p, y, pr, yr, f: GimbalSetpoint(SetpointMode.ANGLE, p, y, pr, yr, f),
              st.one_of(st.none(), st.floats(-2.0, 2.0)), st.one_of(st.none(), st.floats(-3.2, 6.3)),
              st.one_of(st.none(), st.floats(-3.0, 3.0)), st.one_of(st.none(), st.floats(-3.0, 3.0)),
              st.sampled_from(YawFrame)),
    st.builds(lambda pr, yr, f: GimbalSetpoint(SetpointMode.RATE, None, None, pr, yr, f),
              st.one_of(st.none(), st.floats(-5.0, 5.0)), st.one_of(st.none(), st.floats(-5.0, 5.0)),
              st.sampled_from(YawFrame)),
    st.builds(GimbalSetpoint, st.sampled_from([SetpointMode.NEUTRAL, SetpointMode.HOLD]),
              yaw_frame=st.sampled_from(YawFrame)),
)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(step, st.floats(0.05, 0.6), st.booleans()), min_size=1, max_size=6),
       st.booleans())
def test_random_setpoint_sequences_stay_smooth_and_inside_the_limits(steps, continuous):
    params = ShaperParams(yaw_continuous=continuous)
    r = Run(params)
    tol = params.pitch_max_accel_rad_s2 * DT * DT  # the one-step discretisation bound
    for sp, seconds, has_heading in steps:
        r.run(sp, seconds, heading=D(35.0) if has_heading else None, heading_rate=0.0, refresh=True)
        s = r.s
        assert params.pitch_min_rad - tol <= s.pitch_rad <= params.pitch_max_rad + tol
        if not continuous and s.yaw_vehicle_rad is not None:
            assert params.yaw_min_rad - tol <= s.yaw_vehicle_rad <= params.yaw_max_rad + tol
    # yaw angles jump by the heading at frame switches, so angles are not compared step by step here;
    # rates and accelerations are (the heading rate is 0, so a switch carries the rate over unchanged)
    for (_, _, pr0, _, yr0), (_, _, pr1, _, yr1) in zip(r.log, r.log[1:], strict=False):
        assert abs(pr1 - pr0) <= params.pitch_max_accel_rad_s2 * DT * (1 + 1e-9)
        assert abs(pr1) <= params.pitch_max_rate_rad_s * (1 + 1e-9)
        assert abs(yr1 - yr0) <= params.yaw_max_accel_rad_s2 * DT * (1 + 1e-9)
        assert abs(yr1) <= params.yaw_max_rate_rad_s * (1 + 1e-9)


def test_one_set_of_defaults_from_the_schema():
    """The shaper, the stabilizer's params and the protocol's advertised limits all read the schema."""
    from dataclasses import asdict

    from mavgimbal import stabilizer
    from mavgimbal.gimbal_protocol import GimbalProtocol

    d = schema.defaults(CONFIG)
    assert ShaperParams() == ShaperParams.from_config(d)
    sp = asdict(stabilizer.StabilizerParams())
    sp["imu_lever_arm_m"] = list(sp["imu_lever_arm_m"])
    assert sp == schema.defaults(stabilizer.CONFIG)
    assert (d["yaw_min_deg"], d["yaw_max_deg"]) == (-160.0, 160.0)
    info = GimbalProtocol(own_system=1).device_information(0.0)
    assert (info.yaw_min, info.yaw_max) == (math.radians(-160.0), math.radians(160.0))
    assert GimbalProtocol(own_system=1).limits == ShaperParams()


@settings(max_examples=300, deadline=None)
@given(error=st.floats(-4.0, 4.0) | st.sampled_from([0.0, -0.0, 1e-9, -1e-9]), rate=st.floats(-3.0, 3.0),
       max_rate=st.floats(0.02, 10.0), max_accel=st.floats(0.02, 1000.0), dt=st.sampled_from([DT, 4 * DT, 0.01]))
def test_step_towards_is_speed_towards_then_step(error, rate, max_rate, max_accel, dt):
    """The per-cycle step towards a target, written out, is `_speed_towards` then `step`, bit for bit."""
    from mavgimbal.setpoints import _Axis, _speed_towards

    a, b = _Axis(), _Axis()
    a.reset(0.3, rate)
    b.reset(0.3, rate)
    for _ in range(3):
        e = error - (a.angle_rad - 0.3)
        a.step_towards(e, max_rate, max_accel, dt)
        v = _speed_towards(abs(e), max_rate, max_accel, dt)
        b.step(v if e >= 0.0 else -v, max_accel, dt)
        assert (a.angle_rad, a.rate_rad_s, a.accel_rad_s2) == (b.angle_rad, b.rate_rad_s, b.accel_rad_s2)


def _observed(s: SetpointShaper) -> tuple:
    """Everything an update leaves behind, floats by their bits (0.0 and -0.0 differ, NaN equals NaN)."""
    import struct

    def bits(x):
        return None if x is None else struct.pack("d", x)

    refs = [bits(v) for ax in (s.pitch_ref, s.yaw_ref) for v in (ax.angle_rad, ax.rate_rad_s, ax.accel_rad_s2)]
    views = [bits(v) for v in (s.yaw_vehicle_rad, s.yaw_vehicle_rate_rad_s, s.yaw_earth_rad,
                               s.yaw_earth_rate_rad_s)]
    return (*refs, *views, s.at_pitch_limit, s.at_yaw_limit, s.yaw_earth_unavailable, s.rates_expired, s.mode,
            s.stabilize, s.yaw_frame)


def _hold_both(fast: SetpointShaper, full: SetpointShaper, sp: GimbalSetpoint, t: float, dt: float, cycles: int,
               heading: str, meas: dict) -> float:
    """`sp` held for `cycles` updates of both shapers, `full` made to run the full cycle every time, their
    states compared after each; the heading "none", "fixed" (35°) or "turning" (0.3 rad/s). The end time."""
    for _ in range(cycles):
        t += dt
        h = None if heading == "none" else D(35.0) if heading == "fixed" else D(35.0) + 0.3 * t
        hr = None if heading == "none" else 0.0 if heading == "fixed" else 0.3
        fast.update(sp, t, dt, **meas, heading_rad=h, heading_rate_rad_s=hr)
        full._still = None
        full.update(sp, t, dt, **meas, heading_rad=h, heading_rate_rad_s=hr)
        assert _observed(fast) == _observed(full)
    return t


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(step, st.integers(1, 900), st.sampled_from(["none", "fixed", "turning"]),
                          st.sampled_from([DT, DT, 2 * DT]), st.booleans()), min_size=1, max_size=6),
       st.booleans())
def test_an_update_at_rest_on_the_target_equals_the_full_update(steps, continuous):
    """The shortcut for references at rest at their targets (the same setpoint value held) leaves every
    state and output exactly as the full cycle does: one shaper takes it, the other is made to run the
    full cycle every time, through setpoint changes, headings that come and go or turn, a changed cycle
    time and new parameters."""
    params = ShaperParams(yaw_continuous=continuous)
    fast, full = SetpointShaper(params), SetpointShaper(params)
    meas = dict(camera_pitch_rad=D(-3.0), camera_yaw_vehicle_rad=D(2.0), frame_pitch_rad=D(-1.0),
                frame_yaw_rad=D(1.5))
    t = 0.0
    for sp, cycles, heading, dt, new_params in steps:
        if new_params:
            changed = ShaperParams(yaw_continuous=continuous, neutral_pitch_rad=D(-10.0))
            fast.apply_params(changed)
            full.apply_params(changed)
        t = _hold_both(fast, full, sp, t, dt, cycles, heading, meas)


def test_a_held_setpoint_takes_the_shortcut_once_the_references_rest():
    s = SetpointShaper(P)
    sp = angle(pitch=D(-20.0), yaw=D(30.0))
    meas = dict(camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0, frame_yaw_rad=0.0)
    t = 0.0
    for _ in range(int(5.0 / DT)):  # long enough to arrive and come to rest
        t += DT
        s.update(sp, t, DT, **meas, heading_rad=D(10.0), heading_rate_rad_s=0.0)
    assert s._still is not None and s.pitch_rad == D(-20.0) and s.pitch_rate_rad_s == 0.0
    s.update(sp, t + DT, DT, **meas, heading_rad=D(11.0), heading_rate_rad_s=0.1)
    assert s.yaw_earth_rad == pytest.approx(wrap_pi(D(30.0) + D(11.0)), abs=1e-12)
    assert s.yaw_earth_rate_rad_s == 0.1
    same = angle(pitch=D(-20.0), yaw=D(30.0))  # an equal value, another object: the full cycle runs
    s.update(same, t + 2 * DT, DT, **meas, heading_rad=D(11.0))
    assert s._still is not None and s._still[0] is same  # (it found nothing moved, and holds the new one)
    s.apply_params(ShaperParams(pitch_max_rad=D(-30.0)))  # a new limit below the target: it must move
    s.update(same, t + 3 * DT, DT, **meas, heading_rad=D(11.0))
    assert s.pitch_rate_rad_s < 0.0 and s.at_pitch_limit


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("heading", ["none", "fixed", "turning"])
@pytest.mark.parametrize("sp", [angle(pitch=D(-20.0), yaw=D(30.0)),
                                angle(pitch=D(-20.0), yaw=D(30.0), frame=YawFrame.EARTH),
                                angle(pitch=D(10.0)), rate(pitch_rate=0.0, yaw_rate=0.0),
                                GimbalSetpoint(SetpointMode.NEUTRAL), GimbalSetpoint(SetpointMode.RETRACT),
                                GimbalSetpoint(SetpointMode.HOLD)])
def test_a_long_hold_with_the_shortcut_equals_the_full_update(sp, heading, continuous):
    """Each mode and frame held long enough for the references to come to rest (where the shortcut may
    start), against the full cycle every time."""
    params = ShaperParams(yaw_continuous=continuous)
    fast, full = SetpointShaper(params), SetpointShaper(params)
    meas = dict(camera_pitch_rad=D(-3.0), camera_yaw_vehicle_rad=D(2.0), frame_pitch_rad=D(-1.0),
                frame_yaw_rad=D(1.5))
    _hold_both(fast, full, sp, 0.0, DT, int(6.0 / DT), heading, meas)


def test_a_pitch_rate_beside_a_yaw_angle_stops_at_the_limit_and_expires():
    """PITCHYAW with pitch NaN, a pitch rate and a yaw angle: the pitch turns up until the 30° limit and
    stays, reported at the limit while the rate pushes (GIMBAL_DEVICE_ERROR_FLAGS_AT_PITCH_LIMIT); the
    rate not refreshed for 1 s (§12) no longer pushes: the flag clears and the expiry is reported."""
    r = Run()
    sp = angle(yaw=0.0, pitch_rate=D(90.0), t=0.0)  # yaw: straight ahead, where the camera is
    r.run(sp, 0.9)
    assert r.s.pitch_rad == pytest.approx(P.pitch_max_rad, abs=1e-4) and r.s.pitch_rate_rad_s == 0.0
    assert r.s.at_pitch_limit and not r.s.rates_expired
    assert r.s.yaw_rad == 0.0
    r.run(sp, 0.2)  # the rate is 1.1 s old
    assert r.s.rates_expired and not r.s.at_pitch_limit
    assert r.s.pitch_rad == pytest.approx(P.pitch_max_rad, abs=1e-4)  # stays where it stopped


def test_starting_up_retracted_starts_from_the_joint_angles():
    """The first setpoint is RETRACT (a gimbal parked at power-up) on a carrier pitched up 20°: the joint
    reference starts where the pitch joint is (-30°), not at the camera's horizon pitch (-10°), so the
    motors see no step."""
    r = Run(pitch=D(-10.0), yaw=D(4.0), frame_pitch=D(-30.0), frame_yaw=D(6.0))
    r.run(GimbalSetpoint(SetpointMode.RETRACT), DT)
    assert not r.s.stabilize
    assert r.s.pitch_rad == pytest.approx(D(-30.0), abs=1e-4)
    assert r.s.yaw_rad == pytest.approx(D(6.0), abs=1e-4)


def test_the_status_before_the_first_imu_sample_is_in_the_vehicle_frame():
    """The app publishes the gimbal's state before the IMU's first sample has arrived (the ADIS16350
    needs its start-up time): the stabilizer then reports its shaper not yet updated, in the vehicle
    frame, and the protocol sends that status."""
    from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
    from mavgimbal.stabilizer import Stabilizer
    from mavgimbal.types import GimbalDeviceError

    st = Stabilizer()
    state = st.state(0.0, GimbalSetpoint(), None, None, GimbalDeviceError.NONE)
    assert state.yaw_frame is YawFrame.VEHICLE
    assert state.details["rates_expired"] is False and state.details["yaw_earth_unavailable"] is False
    out = GimbalProtocol(mode=ProtocolMode.STANDALONE, own_system=1, own_component=154).tick(0.0, state)
    status = [o.msg for o in out if o.msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    assert len(status) == 1 and status[0].flags & 32  # GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME


def test_new_limits_set_by_parameter_apply_from_the_next_cycle():
    """PARAM_SET of the stabilizer's pitch limit (apply_config with the section): a camera at 20° above the
    horizon is brought down to the new 10° maximum at the slew limits, reported at the limit meanwhile."""
    r = Run()
    r.run(angle(pitch=D(20.0), yaw=0.0), 1.0)
    assert r.s.pitch_rad == pytest.approx(D(20.0)) and not r.s.at_pitch_limit
    cfg = schema.defaults(CONFIG)
    cfg["pitch_max_deg"] = 10.0
    r.s.apply_config(cfg, "stabilizer")
    r.run(angle(pitch=D(20.0), yaw=0.0), DT)
    assert r.s.at_pitch_limit and r.s.pitch_rate_rad_s < 0.0
    r.run(angle(pitch=D(20.0), yaw=0.0), 1.0)
    assert r.s.pitch_rad == pytest.approx(D(10.0), abs=1e-6) and r.s.at_pitch_limit
    with pytest.raises(schema.ConfigError) as err:
        r.s.apply_config({**cfg, "pitch_min_deg": 0.0, "pitch_max_deg": 0.0}, "stabilizer")
    assert err.value.problems[0].startswith("stabilizer.pitch_min_deg: must be below pitch_max_deg")


def test_the_references_acceleration_is_their_rate_change_per_second():
    """What the onboard log records as the reference's acceleration (`ref_*_accel_rad_s2`): the rate's
    change over the cycle divided by its length; a slew from rest starts at the configured limit
    (360 °/s², 2 % of it per cycle at 819.2 Hz), and at the top speed it is zero."""
    r = Run()
    r.run(angle(pitch=D(-60.0), yaw=D(60.0)), 5 * DT)
    for axis, limit in ((r.s.pitch_ref, P.pitch_max_accel_rad_s2), (r.s.yaw_ref, P.yaw_max_accel_rad_s2)):
        assert abs(axis.accel_rad_s2) == pytest.approx(limit, rel=1e-9)
    (_, _, pr0, _, yr0), (_, _, pr1, _, yr1) = r.log[-2], r.log[-1]
    assert r.s.pitch_ref.accel_rad_s2 == pytest.approx((pr1 - pr0) / DT, rel=1e-9)
    assert r.s.yaw_ref.accel_rad_s2 == pytest.approx((yr1 - yr0) / DT, rel=1e-9)
    r.run(angle(pitch=D(-60.0), yaw=D(60.0)), 0.3)  # at 90 °/s, the limit, by now
    assert abs(r.s.pitch_rate_rad_s) == pytest.approx(P.pitch_max_rate_rad_s, rel=1e-9)
    assert r.s.pitch_ref.accel_rad_s2 == pytest.approx(0.0, abs=1e-9)
