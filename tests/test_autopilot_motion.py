"""The carrier that follows a real autopilot, the link's requests for absent streams, the peers' cores."""

from __future__ import annotations

import math

import pytest

from mavgimbal.clock import SimClock
from mavgimbal.link import Link, memory_pipe
from mavgimbal.mavlink_dialect import NAN, mavlink
from mavgimbal.rotations import euler_to_quat, wrap_pi
from mavgimbal.types import CarrierState
from mavgimbal.vehicle import Vehicle
from sitl.autopilot_motion import MAX_EXTRAPOLATION_S, AutopilotMotion, body_rates_to_euler
from sitl.mav import mav_on
from sitl.motion import EulerSwayMotion, SineAxis, euler_rates_to_body
from sitl.peers.ardupilot_mount import FLAGS_EARTH_FRAME, ArduPilotMount
from sitl.peers.common import Phase, yawing_carrier
from sitl.peers.traffic import Forwarded

MOTION = EulerSwayMotion("test", roll=[SineAxis(math.radians(4.0), 0.3)], pitch=[SineAxis(math.radians(3.0), 0.2, 1.0)],
                         yaw=[SineAxis(math.radians(30.0), 0.1)], yaw0_rad=math.radians(50.0))


def _report(t_s: float, with_rates: bool) -> CarrierState:
    tr = MOTION.truth(t_s)
    q = euler_to_quat(tr.roll_rad, tr.pitch_rad, tr.yaw_rad)
    if with_rates:
        return CarrierState(t_s, t_s, q, tr.rate_body_rad_s, tr.yaw_rad, NAN, "ATTITUDE")
    return CarrierState(t_s, t_s, q, (0.0, 0.0, 0.0), tr.yaw_rad, NAN, "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE")


class _Feed:
    """The latest report the 'link' has at a given time, for reports every `period_s`."""

    def __init__(self, period_s: float, with_rates: bool) -> None:
        self.period_s = period_s
        self.with_rates = with_rates
        self.now_s = 0.0
        self._cache: dict[int, CarrierState] = {}

    def __call__(self) -> CarrierState | None:
        k = int(self.now_s / self.period_s + 1e-9)
        if k not in self._cache:
            self._cache[k] = _report(k * self.period_s, self.with_rates)
        return self._cache[k]


def test_still_and_level_until_the_first_report() -> None:
    motion = AutopilotMotion(lambda: None)
    tr = motion.truth(3.0)
    assert (tr.roll_rad, tr.pitch_rad, tr.yaw_rad, tr.rate_body_rad_s) == (0.0, 0.0, 0.0, (0.0, 0.0, 0.0))


def test_body_rates_to_euler_inverts_euler_rates_to_body() -> None:
    for roll, pitch, rates in [(0.3, -0.4, (0.1, -0.2, 0.5)), (-1.0, 0.8, (1.0, 0.0, -0.3))]:
        back = euler_rates_to_body(roll, pitch, *body_rates_to_euler(roll, pitch, rates))
        assert back == pytest.approx(rates, abs=1e-12)


@pytest.mark.parametrize("period_s, with_rates, tol_deg", [(0.02, True, 0.02), (0.02, False, 0.05), (0.05, False, 0.2)])
def test_follows_the_reported_attitude_between_reports(period_s: float, with_rates: bool, tol_deg: float) -> None:
    feed = _Feed(period_s, with_rates)
    motion = AutopilotMotion(feed)
    worst = {"roll": 0.0, "pitch": 0.0, "yaw": 0.0, "rate": 0.0}
    t = 0.0
    while t < 8.0:
        feed.now_s = t
        got, want = motion.truth(t), MOTION.truth(t)
        if t > 1.0:
            worst["roll"] = max(worst["roll"], abs(math.degrees(got.roll_rad - want.roll_rad)))
            worst["pitch"] = max(worst["pitch"], abs(math.degrees(got.pitch_rad - want.pitch_rad)))
            worst["yaw"] = max(worst["yaw"], abs(math.degrees(wrap_pi(got.yaw_rad - want.yaw_rad))))
            worst["rate"] = max(worst["rate"], max(abs(a - b) for a, b in zip(got.rate_body_rad_s,
                                                                             want.rate_body_rad_s, strict=True)))
        t += 1.0 / 819.2
    assert max(worst["roll"], worst["pitch"], worst["yaw"]) < tol_deg, worst
    # reported rates are held for one report period (this motion's rates change by < 0.3°/s in 20 ms);
    # differenced ones also lag half a period
    assert math.degrees(worst["rate"]) < (0.5 if with_rates else 1.5 * 100 * period_s), worst
    assert abs(motion.reports - 8.0 / period_s) <= 1  # each new report taken once


def test_extrapolation_stops_after_max_extrapolation_and_world_time_maps_by_epoch() -> None:
    report = _report(2.0, True)
    motion = AutopilotMotion(lambda: report, epoch_s=10.0)  # world time 0 = app clock 10
    true = MOTION.truth(2.0)
    droll, _, dyaw = body_rates_to_euler(true.roll_rad, true.pitch_rad, report.rate_body_rad_s)
    at_report = motion.truth(-8.0)  # app clock 2.0: exactly the report
    assert at_report.yaw_rad == pytest.approx(true.yaw_rad, abs=1e-9)
    late = motion.truth(-5.0)  # app clock 5.0: 3 s after the report
    assert late.yaw_rad == pytest.approx(true.yaw_rad + dyaw * MAX_EXTRAPOLATION_S, abs=1e-9)
    assert late.roll_rad == pytest.approx(true.roll_rad + droll * MAX_EXTRAPOLATION_S, abs=1e-9)


def test_late_and_bunched_reports_turn_the_carrier_smoothly_and_consistently() -> None:
    """Reports every 20 ms, but none from 3.0 s to 3.4 s, then all of them at once: the carrier never
    jumps, its rates are exactly what its attitude does, and it is back on the motion 0.3 s later."""
    clock = {"t": 0.0}
    arrived: list[CarrierState] = []

    def source() -> CarrierState | None:
        t = clock["t"]
        k = int(t / 0.02 + 1e-9)
        if 3.0 <= t < 3.4:
            k = int(3.0 / 0.02) - 1
        while len(arrived) <= k:
            arrived.append(_report(len(arrived) * 0.02, False))
        return arrived[k]

    motion = AutopilotMotion(source)
    dt = 1.0 / 819.2
    prev = motion.truth(0.0)
    worst_step_deg = 0.0
    worst_consistency_deg = 0.0
    t = dt
    while t < 4.5:
        clock["t"] = t
        tr = motion.truth(t)
        d = body_rates_to_euler(tr.roll_rad, tr.pitch_rad, tr.rate_body_rad_s)
        moved = (tr.roll_rad - prev.roll_rad, tr.pitch_rad - prev.pitch_rad, wrap_pi(tr.yaw_rad - prev.yaw_rad))
        worst_step_deg = max(worst_step_deg, *(abs(math.degrees(m)) for m in moved))
        worst_consistency_deg = max(worst_consistency_deg, *(abs(math.degrees(m - r * dt)) for m, r in zip(moved, d,
                                                                                                         strict=True)))
        if 3.7 < t < 4.5:
            assert abs(math.degrees(wrap_pi(tr.yaw_rad - MOTION.truth(t).yaw_rad))) < 0.1
        prev = tr
        t += dt
    assert motion.snaps == 1  # only the first report is taken at once
    assert worst_step_deg < 0.1  # at most ~0.1° per 1.2 ms step: no jump, even after the 0.4 s gap
    assert worst_consistency_deg < 1e-9


def _autopilot_heartbeat(mav: object) -> None:
    mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,  # type: ignore
                       mavlink.MAV_STATE_STANDBY)


def _requests(mav: object, transport: object) -> list[tuple[float, int, float]]:
    out = []
    for msg in mav.parse_buffer(transport.read()) or []:  # type: ignore[attr-defined]
        if msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            out.append((msg.target_system, msg.target_component, int(msg.param1), msg.param2))
    return out


def test_vehicle_asks_for_absent_attitude_streams_and_repeats_every_5_s() -> None:
    clock = SimClock()
    ap_end, app_end = memory_pipe()
    ap = mav_on(ap_end, 7, 1)
    link = Link(app_end, clock, 0, 154, "autopilot")
    vehicle = Vehicle(link.cfg, link.identity)
    asked: list[tuple[float, tuple]] = []

    def run_until(t_end: float, send_286: bool) -> None:
        while clock.now_s() < t_end - 1e-9:
            clock.advance_by(0.02)
            now = clock.now_s()
            if abs(now - round(now)) < 1e-6:
                _autopilot_heartbeat(ap)
            if send_286:
                ap.autopilot_state_for_gimbal_device_send(0, 0, int(now * 1e6), [1, 0, 0, 0], 0, NAN, NAN, NAN, 0,
                                                          NAN, 0, 0, 0.0)
            for msg in link.poll():
                vehicle.admit(msg, "autopilot", now)
            link.tick()
            for msg in vehicle.tick(now):
                link.send(msg)
            asked.extend((round(now, 2), r) for r in _requests(ap, ap_end))

    run_until(1.9, send_286=False)
    assert asked == []  # the autopilot's HEARTBEAT came at 1 s: nothing before 2 s after it
    run_until(3.1, send_286=False)
    assert [r for _, r in asked] == [(7, 1, 286, 20000.0), (7, 1, 30, 20000.0)]
    assert all(2.9 <= t <= 3.1 for t, _ in asked)
    asked.clear()
    run_until(9.0, send_286=True)  # 286 now arrives; ATTITUDE still does not: only 30 again, 5 s later
    assert [r for _, r in asked] == [(7, 1, 30, 20000.0)] and 7.9 <= asked[0][0] <= 8.1
    assert vehicle.stats()["autopilot_state_requests"] == 1
    assert vehicle.stats()["attitude_requests"] == 2


def test_ardupilot_core_searches_requests_and_judges_health_as_ap_mount() -> None:
    peer = ArduPilotMount(yawing_carrier(), [Phase("angle", 5.0, True, -30.0, 20.0)], system_id=1, search_after_s=10.0)
    gimbal = mav_on(memory_pipe()[0], 1, 154)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    hb.pack(gimbal)
    sent: list = []
    for k in range(0, 1300):
        now = k * 0.01
        if k % 100 == 0:
            peer.handle(hb, now)
        sent += [(now, m) for m in peer.tick(now) if not isinstance(m, Forwarded)]  # its own, not routed ones
    requests = [t for t, m in sent if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE]
    # nothing in the first 10 s, then once a second (unanswered), to (1, 154), param1 = 283
    assert requests and requests[0] >= 10.0 and len(requests) == 3
    assert all(b - a > 1.0 for a, b in zip(requests, requests[1:], strict=False))
    req = next(m for _, m in sent if m.get_type() == "COMMAND_LONG")
    assert (req.target_system, req.target_component, int(req.param1)) == (1, 154, 283)
    assert not any(m.get_type() == "GIMBAL_DEVICE_SET_ATTITUDE" for _, m in sent)
    assert peer.healthy(13.0) is False
    info = mavlink.MAVLink_gimbal_device_information_message(0, b"v", b"m", b"", 0x00000201, 0, 0, 0, 0, NAN, NAN,
                                                            -1.5, 0.5, -3.0, 3.0, 0, 0)
    info.pack(gimbal)
    peer.handle(info, 13.0)
    status = mavlink.MAVLink_gimbal_device_attitude_status_message(0, 0, 0, 44, [1, 0, 0, 0], NAN, NAN, NAN, 0,
                                                                  NAN, NAN, 0)
    status.pack(gimbal)
    peer.handle(status, 13.05)
    out = peer.tick(13.1)
    setpoint = next(m for m in out if m.get_type() == "GIMBAL_DEVICE_SET_ATTITUDE")
    assert setpoint.flags == FLAGS_EARTH_FRAME == 28 and math.isnan(setpoint.angular_velocity_y)
    assert peer.statustext == ["Mount: v m fw:1.2.0.0"]
    assert peer.healthy(13.9) and not peer.healthy(14.1)  # no 285 for more than 1 s
    bad = mavlink.MAVLink_gimbal_device_attitude_status_message(0, 0, 0, 44, [1, 0, 0, 0], NAN, NAN, NAN,
                                                               mavlink.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR,
                                                               NAN, NAN, 0)
    bad.pack(gimbal)
    peer.handle(bad, 14.2)
    assert not peer.healthy(14.3)
