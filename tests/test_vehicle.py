"""The vehicle module: identity and vehicle data only from the autopilot, its clock mapped onto ours.

Spoofing: a ground station (or anything on the GCS link) that claims to be the autopilot must not
re-target the gimbal, move its carrier attitude or ROI, or override the autopilot's device setpoint; an
unsigned copy is refused when signing is on. Clocks: an autopilot whose boot clock runs 5 % slow or fast,
reboots, or stamps zero keeps the carrier fresh; the PX4 recording (clock at 0.982x) likewise.
"""

from __future__ import annotations

import math
import os

import pytest

from mavgimbal.clock import SimClock
from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
from mavgimbal.link import Link, Signing, memory_pipe
from mavgimbal.rotations import euler_to_quat
from mavgimbal.vehicle import ClockAligner, Identity, Vehicle, normalised
from sitl.autopilot import SimulatedAutopilot
from sitl.motion import CarrierTruth, still
from tests.conftest import shared_data
from tests.mavpeer import NAN, GimbalSide, Peer, m

PX4_RECORDING = "data/px4/autopilot_to_gimbal.tlog"  # a recorded PX4 session, in the shared data beside the clone
AP, SPOOF = Peer(1, 1), Peer(1, 1)  # the spoofer claims the autopilot's ids on the other link
OTHER_AP = Peer(42, 1)


def world(mode=ProtocolMode.STANDALONE, signing=None, **link_cfg):
    """Our component with an autopilot link and a GCS link (one identity), the far ends, the side."""
    clock = SimClock()
    ident = Identity(0)
    ap_far, ap_end = memory_pipe()
    gcs_far, gcs_end = memory_pipe()
    links = {"autopilot": Link(ap_end, clock, name="autopilot", identity=ident, signing=signing, config=link_cfg),
             "gcs": Link(gcs_end, clock, name="gcs", identity=ident, signing=signing, config=link_cfg)}
    proto = GimbalProtocol(mode=mode, identity=ident)
    side = GimbalSide(links, proto, clock)
    return clock, ap_far, gcs_far, links, side


def hb(peer, mav_type=m.MAV_TYPE_QUADROTOR, autopilot=m.MAV_AUTOPILOT_PX4):
    return peer.encode(m.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, m.MAV_STATE_ACTIVE, 3))


def s286(peer, t_us, yaw=0.0, q=None):
    q = list(q) if q is not None else list(euler_to_quat(0.0, 0.0, yaw))
    return peer.encode(m.MAVLink_autopilot_state_for_gimbal_device_message(
        0, 0, t_us, q, 0, NAN, NAN, NAN, 0, NAN, 0, 0, 0.0))


def position(peer, lat_deg):
    return peer.encode(m.MAVLink_global_position_int_message(0, int(lat_deg * 1e7), 85_455_000, 500_000,
                                                             20_000, 0, 0, 0, 0))


def boot(clock, ap_far, side):
    ap_far.write(hb(AP))
    ap_far.write(s286(AP, 1_000_000, yaw=0.3))
    ap_far.write(position(AP, 47.0))
    side.run(0.05)
    assert side.vehicle.autopilot == (1, 1) and side.proto.own_system == 1


def test_identity_and_carrier_come_from_the_autopilot_link():
    clock, ap_far, gcs_far, links, side = world()
    gcs_far.write(hb(OTHER_AP))  # an "autopilot" on the GCS link first: not believed
    side.run(0.05)
    assert not side.proto.identity.known and side.vehicle.autopilot is None
    boot(clock, ap_far, side)
    assert side.carrier().heading_rad == pytest.approx(0.3, abs=1e-6)
    assert links["gcs"].counters["untrusted_refused"] == 1
    assert side.vehicle.refused["HEARTBEAT"] == 1


def test_spoofed_heartbeat_on_the_gcs_link_does_not_retarget_the_gimbal():
    clock, ap_far, gcs_far, links, side = world()
    boot(clock, ap_far, side)
    for _ in range(25):  # a 5 Hz spoofer for 5 s
        gcs_far.write(hb(OTHER_AP))
        ap_far.write(s286(AP, int((1.0 + clock.now_s()) * 1e6)))
        side.run(0.2)
    assert side.proto.own_system == 1 and links["gcs"].system_id == 1
    assert links["gcs"].counters["untrusted_refused"] == 25
    # a command to system 1 is still answered
    gcs = Peer(255, 190)
    gcs_far.write(gcs.encode(m.MAVLink_command_long_message(1, 154, m.MAV_CMD_REQUEST_MESSAGE, 0,
                                                            m.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION,
                                                            0, 0, 0, 0, 0, 0)))
    side.run(0.05)
    acks = [x for x in gcs.parse(gcs_far.read()) if x.get_type() == "COMMAND_ACK"]
    assert acks and acks[-1].result == m.MAV_RESULT_ACCEPTED


def test_spoofed_attitude_and_position_on_the_gcs_link_are_ignored_and_counted():
    clock, ap_far, gcs_far, links, side = world()
    boot(clock, ap_far, side)
    gcs_far.write(s286(SPOOF, 2_000_000, yaw=-1.2))
    gcs_far.write(SPOOF.encode(m.MAVLink_attitude_message(2000, 0.0, 0.0, -1.2, 0.0, 0.0, 0.0)))
    gcs_far.write(SPOOF.encode(m.MAVLink_attitude_quaternion_message(2000, *euler_to_quat(0.0, 0.0, -1.2),
                                                                      0.0, 0.0, 0.0)))
    gcs_far.write(position(SPOOF, 47.5))
    side.run(0.05)
    assert side.carrier().heading_rad == pytest.approx(0.3, abs=1e-6)
    assert side.vehicle.state(clock.now_s()).position.lat_deg == pytest.approx(47.0)
    assert side.proto.vehicle.position.lat_deg == pytest.approx(47.0)
    assert links["gcs"].counters["untrusted_refused"] == 4
    assert set(side.vehicle.refused) == {"AUTOPILOT_STATE_FOR_GIMBAL_DEVICE", "ATTITUDE", "ATTITUDE_QUATERNION",
                                         "GLOBAL_POSITION_INT"}


def test_spoofed_device_setpoint_on_the_gcs_link_does_not_override_the_autopilot():
    clock, ap_far, gcs_far, links, side = world(ProtocolMode.DEVICE)
    boot(clock, ap_far, side)

    def setpoint(peer, pitch_rad):
        return peer.encode(m.MAVLink_gimbal_device_set_attitude_message(
            1, 154, 0, list(euler_to_quat(0.0, pitch_rad, 0.0)), NAN, NAN, NAN))

    ap_far.write(setpoint(AP, -0.5))
    side.run(0.05)
    assert side.proto.setpoint.pitch_rad == pytest.approx(-0.5, abs=1e-4)
    gcs_far.write(setpoint(SPOOF, 0.2))
    side.run(0.05)
    assert side.proto.setpoint.pitch_rad == pytest.approx(-0.5, abs=1e-4)
    assert side.vehicle.refused["GIMBAL_DEVICE_SET_ATTITUDE"] == 1


def test_with_signing_on_unsigned_autopilot_data_is_refused(tmp_path):
    kf = tmp_path / "k"
    kf.write_bytes(b"correct horse battery staple")
    sig = Signing.from_config({"enabled": True, "key_file": str(kf)})
    clock, ap_far, gcs_far, links, side = world(signing=sig)
    side.vehicle.require_signed = True
    ap_far.write(hb(AP))
    ap_far.write(s286(AP, 1_000_000, yaw=0.3))
    side.run(0.05)
    assert side.vehicle.autopilot is None and side.carrier() is None
    assert links["autopilot"].counters["untrusted_refused"] == 2
    signed = Peer(1, 1)
    signed.mav.signing.secret_key, signed.mav.signing.sign_outgoing = sig.key, True
    signed.mav.signing.link_id = 1
    signed.mav.signing.timestamp = sig.timestamp
    ap_far.write(hb(signed))
    ap_far.write(s286(signed, 1_100_000, yaw=0.3))
    side.run(0.05)
    assert side.vehicle.autopilot == (1, 1) and side.carrier() is not None


def test_signing_on_is_read_from_the_link_config():
    v = Vehicle({"signing": {"enabled": True, "key_file": "x"}}, Identity(0))
    assert v.require_signed
    assert not Vehicle({}, Identity(0)).require_signed


def test_a_second_autopilot_is_followed_only_after_the_first_fell_silent():
    clock, ap_far, gcs_far, links, side = world(autopilot_lost_s=3.0)
    boot(clock, ap_far, side)
    for _ in range(10):
        ap_far.write(hb(AP))
        ap_far.write(hb(OTHER_AP))
        side.run(0.5)
    assert side.vehicle.autopilot == (1, 1) and side.proto.own_system == 1
    for _ in range(10):  # the first is gone
        ap_far.write(hb(OTHER_AP))
        side.run(0.5)
    assert side.vehicle.autopilot == (42, 1) and side.proto.own_system == 42


def test_not_an_autopilot_heartbeat_passes_and_teaches_nothing():
    clock, ap_far, gcs_far, links, side = world()
    ap_far.write(hb(Peer(1, 1), m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID))
    ap_far.write(hb(Peer(1, 1), m.MAV_TYPE_CAMERA, m.MAV_AUTOPILOT_PX4))
    side.run(0.05)
    assert side.vehicle.autopilot is None and links["autopilot"].counters["untrusted_refused"] == 0


def test_autopilot_quaternions_are_normalised_or_refused():
    q = euler_to_quat(0.1, -0.2, 0.7)
    assert normalised(tuple(1.05 * c for c in q)) == pytest.approx(q, abs=1e-9)
    assert normalised(tuple(1.2 * c for c in q)) is None
    assert normalised((NAN, 0.0, 0.0, 1.0)) is None
    clock, ap_far, gcs_far, links, side = world()
    boot(clock, ap_far, side)
    ap_far.write(s286(AP, 1_100_000, q=[1.08 * c for c in euler_to_quat(0.0, 0.0, 0.9)]))
    side.run(0.05)
    cs = side.carrier()
    assert cs.heading_rad == pytest.approx(0.9, abs=1e-6)
    assert math.sqrt(sum(c * c for c in cs.q_earth_body)) == pytest.approx(1.0, abs=1e-12)
    ap_far.write(s286(AP, 1_200_000, q=[1.15 * c for c in euler_to_quat(0.0, 0.0, -0.9)]))
    side.run(0.05)
    assert side.carrier().heading_rad == pytest.approx(0.9, abs=1e-6)
    assert side.vehicle.counters["bad_quaternion"] == 1


def test_requests_to_the_announced_id_are_answered_while_switching():
    clock, ap_far, gcs_far, links, side = world(sysid_wait_s=0.5)
    gcs = Peer(255, 190)
    side.run(1.0)  # no autopilot: we announce ourselves as system 1
    assert side.proto.identity.fallback
    ap33 = Peer(33, 1)
    ap_far.write(hb(ap33))
    side.run(0.05)
    assert side.proto.own_system == 33
    # a peer that found us as system 1 asks once more, addressed to 1
    gcs_far.write(gcs.encode(m.MAVLink_command_long_message(1, 154, m.MAV_CMD_REQUEST_MESSAGE, 0,
                                                            m.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION,
                                                            0, 0, 0, 0, 0, 0)))
    side.run(0.05)
    info = [x for x in gcs.parse(gcs_far.read()) if x.get_type() == "GIMBAL_DEVICE_INFORMATION"]
    assert info and info[-1].get_srcSystem() == 33


# ---------------------------------------------------------------- clocks


def _fly(clock_rate: float, minutes: float, reboot_at_s: float | None = None) -> tuple[float, float, int]:
    """An autopilot whose boot clock runs at `clock_rate` x ours, through Link + Vehicle; returns the
    worst age (now - t_s) after the first report, the worst time without an attitude, and resets."""
    clock = SimClock(5.0)
    ap_end, app_end = memory_pipe()
    autopilot = SimulatedAutopilot(ap_end, boot_s=-200.0, clock_rate=clock_rate)
    link = Link(app_end, clock, name="autopilot", identity=Identity(0))
    side = GimbalSide({"autopilot": link}, GimbalProtocol(identity=link.identity), clock)
    truth: CarrierTruth = still().truth(0.0)
    worst_age, worst_missing, missing_since = 0.0, 0.0, None
    seen = False
    dt = 0.01
    for k in range(int(minutes * 60 / dt)):
        now = clock.now_s()
        if reboot_at_s is not None and abs(now - 5.0 - reboot_at_s) < dt / 2:
            autopilot.reboot(now)
        autopilot.step(now, truth)
        side.service.service(now)
        cs = side.vehicle.state(now).attitude
        if cs is not None:
            seen = True
            worst_age = max(worst_age, now - cs.t_s)
            missing_since = None
        elif seen:
            missing_since = now if missing_since is None else missing_since
            worst_missing = max(worst_missing, now - missing_since)
        clock.advance_to(5.0 + (k + 1) * dt)
    return worst_age, worst_missing, side.vehicle._aligner286.resets


@pytest.mark.parametrize("rate", [0.95, 1.0, 1.05])
def test_carrier_stays_fresh_for_10_minutes_whatever_the_autopilots_clock_rate(rate):
    worst_age, worst_missing, resets = _fly(rate, 10.0)
    assert worst_missing == 0.0
    assert worst_age < 0.08, worst_age  # 50 Hz reports, stepped at 100 Hz: ~20 ms, never drifting
    assert resets == 0


def test_carrier_stays_fresh_across_an_autopilot_reboot():
    worst_age, worst_missing, resets = _fly(1.02, 2.0, reboot_at_s=60.0)
    assert worst_missing == 0.0 and worst_age < 0.08 and resets == 1


def test_aligner_finds_the_skew_despite_late_bursts():
    import random

    rng = random.Random(7)
    a = ClockAligner()
    steady = []
    prev = None
    for i in range(3000):  # 60 s at 50 Hz, sender clock 0.982x, 1-15 ms delay, 5 % of them 300 ms late
        t = 10.0 + i * 0.02
        delay = rng.uniform(0.001, 0.015) + (0.3 if rng.random() < 0.05 else 0.0)
        got = a.align(100.0 + 0.982 * t, t + delay)
        assert t - 1e-9 <= got + 0.2 + 1e-9 and got <= t + delay
        if prev is not None and i > 100:
            steady.append(abs(got - prev - 0.02))
        prev = got
    assert a.skew == pytest.approx(1 / 0.982 - 1, abs=2e-3)
    assert got == pytest.approx(t, abs=0.01)
    # consecutive aligned times are spaced as the messages were sent, not as they arrived: the
    # stabilizer differentiates the autopilot's rates over these intervals (the 5 % very late ones are
    # held at 0.2 s before their arrival, which changes the two intervals around each)
    steady.sort()
    assert steady[int(0.85 * len(steady))] < 2e-4


def test_aligner_line_equals_the_median_of_all_pairwise_slopes_as_the_window_moves():
    import random
    import statistics

    rng = random.Random(3)
    a = ClockAligner()
    for i in range(6000):  # 120 s at 50 Hz: the 60-bin window fills, then slides for another minute
        t = 10.0 + i * 0.02
        a.align(100.0 + 1.013 * t, t + rng.uniform(0.001, 0.02) + (0.25 if rng.random() < 0.03 else 0.0))
        pts = list(a._bins)
        if len(pts) >= 2 and i % 25 == 0:
            slopes = [(b[1] - p[1]) / (b[0] - p[0]) for j, p in enumerate(pts) for b in pts[j + 1:]
                      if b[0] - p[0] > 1e-6]
            assert a.skew == statistics.median(slopes)  # exactly: the same floats, the same median
            assert a._intercept == min(y - a.skew * x for x, y in pts)
    assert len(a._bins) == ClockAligner.WINDOW_BINS
    assert len(a._slopes) == ClockAligner.WINDOW_BINS * (ClockAligner.WINDOW_BINS - 1) // 2


def test_zero_or_repeated_stamps_mean_arrival_time():
    a = ClockAligner()
    assert a.align(0.0, 5.0) is None
    assert a.align(1.0, 5.01) == pytest.approx(5.01)
    assert a.align(1.0, 5.02) is None  # not after the previous one
    clock, ap_far, gcs_far, links, side = world()
    ap_far.write(hb(AP))
    for _ in range(100):  # a tester that stamps every report with time_boot_us = 0
        ap_far.write(s286(AP, 0, yaw=0.4))
        side.run(0.02)
        cs = side.carrier()
        assert cs is not None and clock.now_s() - cs.t_s < 0.03
    assert side.vehicle.counters["unknown_time"] == 100


def test_px4_recording_keeps_the_carrier_fresh_after_the_first_report():
    recording = shared_data(PX4_RECORDING)
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    rec = mavutil.mavlink_connection(str(recording), dialect="ardupilotmega")
    frames = []
    while (msg := rec.recv_match()) is not None:
        frames.append((msg._timestamp, bytes(msg.get_msgbuf())))
    rec.close()
    t0 = frames[0][0]
    clock = SimClock()
    far, app_end = memory_pipe()
    link = Link(app_end, clock, name="autopilot", identity=Identity(0))
    side = GimbalSide({"autopilot": link}, GimbalProtocol(ProtocolMode.DEVICE, identity=link.identity), clock)
    first = None
    worst_age = 0.0
    i = 0
    end = frames[-1][0] - t0
    t = 0.0
    while t <= end:
        while i < len(frames) and frames[i][0] - t0 <= t:
            far.write(frames[i][1])
            i += 1
        clock.advance_to(t)
        side.step()
        cs = side.carrier()
        if first is None and cs is not None:
            first = t
        if first is not None:
            assert cs is not None, f"carrier stale at {t:.2f} s"
            worst_age = max(worst_age, t - cs.t_s)
        t += 0.005
    assert first is not None and first < 2.0
    assert worst_age < 0.3, worst_age
    assert side.vehicle.autopilot == (1, 1)
    assert side.vehicle._aligner286.skew == pytest.approx(1 / 0.982 - 1, abs=5e-3)


# ---------------------------------------------------------------- the pure Vehicle, fed decoded messages


def _pinned(**link_cfg):
    v = Vehicle(link_cfg, Identity(0))
    assert v.admit(AP.heartbeat(), "autopilot", 1.0)
    return v


def test_attitude_fallback_heading_rate_from_the_body_rates():
    """ATTITUDE (no 286): the heading rate is ψ̇ of the Euler kinematics. A vehicle rolled 20°, pitched
    10°, turning at 0.2 rad/s about the vertical has body rates p = -ψ̇ sinθ, q = ψ̇ sinφ cosθ,
    r = ψ̇ cosφ cosθ (Z-Y-X Euler angles); the carrier reports ψ̇ = 0.2 rad/s back, and its source."""
    v = _pinned()
    roll, pitch, yaw, psi_dot = math.radians(20), math.radians(10), math.radians(30), 0.2
    p = -psi_dot * math.sin(pitch)
    q = psi_dot * math.sin(roll) * math.cos(pitch)
    r = psi_dot * math.cos(roll) * math.cos(pitch)
    assert v.admit(AP.wire(m.MAVLink_attitude_message(1000, roll, pitch, yaw, p, q, r)), "autopilot", 1.0)
    cs = v.state(1.01).attitude
    assert cs is not None and cs.source == "ATTITUDE"
    assert cs.heading_rad == pytest.approx(yaw, abs=1e-5)
    assert cs.heading_rate_rad_s == pytest.approx(psi_dot, abs=1e-5)
    assert cs.rate_body_rad_s == pytest.approx((p, q, r), abs=1e-6)
    assert v.stats()["autopilot_state_source"] == "ATTITUDE"
    quat = euler_to_quat(roll, pitch, yaw)
    v.admit(AP.wire(m.MAVLink_attitude_quaternion_message(1100, *quat, p, q, r, [0.0] * 4)), "autopilot", 1.1)
    cs = v.state(1.11).attitude
    assert cs.source == "ATTITUDE_QUATERNION" and cs.heading_rate_rad_s == pytest.approx(psi_dot, abs=1e-5)


def test_the_published_state_carries_the_time_it_was_made():
    v = _pinned()
    v.admit(AP.wire(m.MAVLink_autopilot_state_for_gimbal_device_message(
        0, 0, 1_000_000, list(euler_to_quat(0, 0, 0.3)), 0, NAN, NAN, NAN, 0, NAN, 0, 0, 0.0)), "autopilot", 2.0)
    st = v.state(2.0)
    assert st.t_s == 2.0 and (st.system_id, st.component_id) == (1, 1) and st.link_name == "autopilot"


def test_the_answer_to_our_stream_request_is_the_autopilots_only():
    """autopilot_state_ack: None until the autopilot answered SET_MESSAGE_INTERVAL, then its MAV_RESULT
    (an ArduPilot without 286 answers UNSUPPORTED); an ACK on another link is not the autopilot's."""
    v = _pinned()
    assert v.autopilot_state_ack is None
    ack = m.MAVLink_command_ack_message(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_RESULT_UNSUPPORTED, 0, 0, 0, 0)
    v.admit(Peer(255, 190).wire(ack), "gcs", 1.5)
    assert v.autopilot_state_ack is None
    v.admit(AP.wire(ack), "autopilot", 2.0)
    assert v.autopilot_state_ack == m.MAV_RESULT_UNSUPPORTED


def test_an_autopilot_change_is_logged_and_counted(caplog):
    """The operator's log says which system we joined, and which autopilot fell silent for how long
    before another was followed; stats count every autopilot pinned."""
    caplog.set_level("INFO", logger="mavgimbal.vehicle")
    v = _pinned(autopilot_lost_s=3.0)
    assert [r.getMessage() for r in caplog.records] == ["system id 1 learned from the autopilot's HEARTBEAT"]
    assert v.admit(OTHER_AP.heartbeat(), "autopilot", 5.5)
    assert "autopilot 1/1 silent for 4.5 s: now following 42/1" in caplog.text
    assert "system id 42 learned" in caplog.text
    assert v.stats()["autopilots_pinned"] == 2 and v.stats()["autopilot"] == [42, 1]


def test_an_unsigned_autopilot_message_is_refused_as_not_signed(caplog):
    caplog.set_level("WARNING", logger="mavgimbal.vehicle")
    v = Vehicle({}, Identity(0), signing=True)
    assert not v.admit(AP.heartbeat(), "autopilot", 1.0)
    assert "HEARTBEAT from 1/1 refused: not signed" in caplog.text
    assert v.refused["HEARTBEAT"] == 1 and v.autopilot is None


def test_stats_report_the_autopilot_clock_skew():
    """An autopilot whose boot clock runs 5 % fast: stats give the offset's slope against its clock,
    1/1.05 - 1 = -4.76 %, for 286 (and nothing measured for ATTITUDE, which did not come)."""
    v = _pinned()
    for i in range(1500):  # 30 s at 50 Hz
        now = 2.0 + i * 0.02
        msg = m.MAVLink_autopilot_state_for_gimbal_device_message(
            0, 0, int(1.05 * now * 1e6), list(euler_to_quat(0, 0, 0.3)), 0, NAN, NAN, NAN, 0, NAN, 0, 0, 0.0)
        v.admit(AP.wire(msg), "autopilot", now + 0.002)
    skew = v.stats()["clock_skew"]
    assert skew["286"] == pytest.approx(1 / 1.05 - 1, abs=1e-3)
    assert skew["attitude"] == 0.0


def test_component_ids_0_to_6_are_refused_7_is_the_first_allowed():
    """Our component id: 154 (MAV_COMP_ID_GIMBAL) by default; 0 is broadcast and 1-6 are taken by the
    autopilot's own components, so 7 is the lowest one may configure."""
    assert Identity(0, 7).component_id == 7
    for bad in (0, 1, 6, 256):
        with pytest.raises(ValueError):
            Identity(0, bad)


def test_a_configured_system_id_is_not_the_fallback():
    """Link stats report `system_id_fallback` (sysid 1 taken because no autopilot spoke): a configured id
    or a fresh unknown one is not that, until `fall_back` says so."""
    assert Identity(5).fallback is False and Identity(0).fallback is False
    ident = Identity(0)
    ident.fall_back()
    assert ident.fallback is True and ident.system_id == 1
    assert ident.learn(3) and ident.fallback is False


def test_286_carries_the_body_rates_of_the_attitude_message():
    """286 has no x/y rates: those of ATTITUDE (ArduPilot sends both) go with it as the carrier's rates
    while they are fresh."""
    v = _pinned()
    v.admit(AP.wire(m.MAVLink_attitude_message(1000, 0.0, 0.0, 0.3, 0.05, -0.02, 0.1)), "autopilot", 1.0)
    v.admit(AP.wire(m.MAVLink_autopilot_state_for_gimbal_device_message(
        0, 0, 1_010_000, list(euler_to_quat(0, 0, 0.3)), 0, NAN, NAN, NAN, 0, 0.1, 0, 0, 0.0)), "autopilot", 1.01)
    cs = v.state(1.02).attitude
    assert cs.source == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE"
    assert cs.rate_body_rad_s == pytest.approx((0.05, -0.02, 0.1), abs=1e-6)


def test_the_vehicle_position_is_read_in_degrees_and_metres():
    """GLOBAL_POSITION_INT: lat/lon in 1e-7 degrees, alt and relative_alt in mm (common.xml)."""
    v = _pinned()
    v.admit(AP.wire(m.MAVLink_global_position_int_message(0, 473_977_000, 85_455_000, 500_000, 20_000,
                                                          0, 0, 0, 0)), "autopilot", 1.0)
    pos = v.state(1.0).position
    assert (pos.lat_deg, pos.lon_deg) == pytest.approx((47.3977, 8.5455), abs=1e-9)
    assert (pos.alt_m, pos.relative_alt_m) == pytest.approx((500.0, 20.0), abs=1e-9)


def test_the_reasons_for_refusing_and_for_arrival_time_are_logged(caplog):
    caplog.set_level("INFO", logger="mavgimbal.vehicle")
    v = Vehicle({}, Identity(0))
    assert not v.admit(AP.wire(m.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), "autopilot", 0.5)
    assert "ATTITUDE from 1/1 refused: no autopilot HEARTBEAT heard yet" in caplog.text
    v.admit(AP.heartbeat(), "autopilot", 1.0)
    v.admit(AP.wire(m.MAVLink_autopilot_state_for_gimbal_device_message(
        0, 0, 0, list(euler_to_quat(0, 0, 0.3)), 0, NAN, NAN, NAN, 0, NAN, 0, 0, 0.0)), "autopilot", 1.1)
    assert ("AUTOPILOT_STATE_FOR_GIMBAL_DEVICE carries no usable boot time (0.000000 s): its arrival time is "
            "used") in caplog.text


def test_requests_go_2_s_after_the_heartbeat_and_every_5_s_and_are_counted():
    v = _pinned()  # HEARTBEAT at 1.0 s
    assert v.tick(2.9) == []
    assert len(v.tick(3.0)) == 2  # 286 and ATTITUDE, 2 s after the HEARTBEAT
    for t in (4.0, 6.0):
        v.admit(AP.heartbeat(), "autopilot", t)  # the autopilot is there, its attitude streams are not
    assert v.tick(7.9) == []
    assert len(v.tick(8.0)) == 2  # 5 s later, still absent
    assert v.counters["autopilot_state_requests"] == 2 and v.counters["attitude_requests"] == 2


def test_a_new_autopilot_lost_time_set_by_parameter_applies_at_once():
    v = _pinned()
    v.apply_config({"autopilot_lost_s": 2.0})
    v.tick(2.9)
    assert v.autopilot == (1, 1)
    v.tick(3.1)  # 2.1 s without a HEARTBEAT
    assert v.autopilot is None
