"""§14 A (transport and identity, statements 1-7), H (autopilot state, 53-55) and J (pymavlink
usage, 64-66), plus framing robustness, signing, .tlog and link loss, driven through `Link` over
in-memory pipes carrying real MAVLink 2 bytes, with pymavlink peers on the other end.

Real sockets, serial ptys and a threaded real-time loop are in tests/test_link_io.py.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavgimbal.clock import SimClock
from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
from mavgimbal.link import (
    CONFIG,
    Link,
    LinkError,
    Signing,
    TlogWriter,
    euler_to_quat,
    memory_pipe,
    quat_to_euler,
)
from mavgimbal.mavlink_dialect import mavutil
from mavgimbal.schema import ConfigError, validate
from mavgimbal.vehicle import Identity
from tests.mavpeer import NAN, GimbalSide, Peer, frames, gimbal_state, m, on_wire

MODES = [ProtocolMode.STANDALONE, ProtocolMode.DEVICE, ProtocolMode.MANAGER_WITH_PX4_CLIENT]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def setup(mode=ProtocolMode.STANDALONE, sysid=0, compid=154, **link_kw):
    clock = SimClock()
    a, b = memory_pipe()
    link = Link(a, clock, source_system=sysid, source_component=compid, name="autopilot", **link_kw)
    proto = GimbalProtocol(mode=mode, identity=link.identity)
    return clock, b, link, GimbalSide({"autopilot": link}, proto, clock)


def autopilot_hb(peer: Peer) -> bytes:
    return peer.encode(m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, 4, 3))


# ---------------------------------------------------------------- A: transport and identity


@pytest.mark.parametrize("mode", MODES)
def test_s01_every_emitted_frame_is_mavlink2(mode):
    clock, far, link, side = setup(mode)
    ap, gcs = Peer(1, 1), Peer(255, 190)
    far.write(autopilot_hb(ap))
    out = bytearray()
    side.run(0.5, each=lambda: out.extend(far.read()))
    for cmd in (gcs.encode(m.MAVLink_command_long_message(1, 154, 512, 0, mid, 0, 0, 0, 0, 0, 0))
                for mid in (280, 281, 283, 285)):
        far.write(cmd)
    side.run(3.0, each=lambda: out.extend(far.read()))
    fr = frames(bytes(out))
    assert len(fr) > 30 and all(f[0] == 0xFD for f in fr)


def test_s01_a_mavlink1_only_link_is_reported():
    clock, far, link, side = setup()
    v1 = m.MAVLink(None, 1, 1)
    for _ in range(5):
        far.write(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(v1, force_mavlink1=True))
        side.run(1.0)
    assert link.counters["mavlink1_frames"] == 5 and link.counters["received"] == 0
    assert side.received == []
    problems = link.problems()
    assert problems and "MAVLink 1" in problems[0]
    clock2, far2, link2, side2 = setup()
    far2.write(autopilot_hb(Peer(1, 1)))
    side2.run(0.1)
    assert link2.problems() == []


def test_s02_sysid_learned_from_the_autopilot_and_nothing_else_emitted():
    clock, far, link, side = setup()
    out = bytearray()
    # GCS heartbeats (autopilot INVALID) and a compid-1 non-autopilot do not teach the sysid
    far.write(Peer(255, 190).encode(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    far.write(Peer(9, 1).encode(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)))
    side.run(1.0, each=lambda: out.extend(far.read()))
    assert out == b"" and not link.identity.known  # silent while unknown
    far.write(autopilot_hb(Peer(42, 1)))
    side.run(3.0, each=lambda: out.extend(far.read()))
    fr = frames(bytes(out))
    assert fr and all(f[5] == 42 and f[6] == 154 for f in fr)
    assert link.system_id == 42 and side.proto.own_system == 42


def test_s02_configured_sysid_is_kept_and_fallback_after_wait():
    clock, far, link, side = setup(sysid=7)
    far.write(autopilot_hb(Peer(42, 1)))
    out = bytearray()
    side.run(2.0, each=lambda: out.extend(far.read()))
    assert {f[5] for f in frames(bytes(out))} == {7}
    clock, far, link, side = setup()
    out = bytearray()
    side.run(2.9, each=lambda: out.extend(far.read()))
    assert out == b""
    side.run(0.5, each=lambda: out.extend(far.read()))
    assert out and {f[5] for f in frames(bytes(out))} == {1} and link.identity.fallback
    far.write(autopilot_hb(Peer(5, 1)))  # the autopilot shows up late: adopt its sysid
    out.clear()
    side.run(1.5, each=lambda: out.extend(far.read()))
    assert {f[5] for f in frames(bytes(out))[1:]} == {5}


def test_s03_component_id_default_configurable_never_0_to_6():
    assert Identity().component_id == 154
    for c in (171, 172, 173, 174, 175):
        clock, far, link, side = setup(sysid=1, compid=c)
        out = bytearray()
        side.run(1.5, each=lambda out=out, far=far: out.extend(far.read()))
        assert {f[6] for f in frames(bytes(out))} == {c}
    for bad in range(0, 7):
        with pytest.raises(ValueError):
            Identity(1, bad)
        with pytest.raises(ConfigError):
            validate(CONFIG, {"component_id": bad})
        with pytest.raises(ValueError):
            GimbalProtocol(own_component=bad)


@pytest.mark.parametrize("mode", MODES)
def test_s04_heartbeat(mode):
    clock, far, link, side = setup(mode, sysid=1)
    seen = []
    peer = Peer(1, 1)

    far.write(autopilot_hb(peer))  # a link that hears its peer beats at heartbeat_hz

    def collect():
        if abs(math.remainder(clock.now_s(), 1.0)) < 0.0025:
            far.write(autopilot_hb(peer))
        for msg in peer.parse(far.read()):
            if msg.get_type() == "HEARTBEAT":
                seen.append((clock.now_s(), msg))

    side.run(10.0, dt=0.005, each=collect)
    per = [b[0] - a[0] for a, b in zip(seen, seen[1:], strict=False)]
    assert len(per) >= 8 and all(0.8 <= p <= 1.2 for p in per), per
    for _, hb in seen:
        assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (26, 8, 0, 0)
        assert hb.system_status in (1, 3, 4)
        assert hb.get_srcComponent() == 154
    assert seen[-1][1].system_status == 4  # stabilising (the state says ANGLE mode)


def heartbeats_sent(far, clock, out: list[float]) -> None:
    out.extend(clock.now_s() for msg in Peer().parse(far.read()) if msg.get_type() == "HEARTBEAT")


def running_link(**cfg):
    """A link that has heard its autopilot and settled into its 1 Hz HEARTBEAT."""
    clock = SimClock()
    a, far = memory_pipe()
    link = Link(a, clock, source_system=1, config=cfg or None)
    far.write(autopilot_hb(Peer(1, 1)))
    link.poll()
    link.tick()
    far.read()
    return clock, far, link


def step_link(clock, far, link, seconds: float, dt: float = 0.005, each=None) -> list[float]:
    sent: list[float] = []
    for _ in range(int(round(seconds / dt))):
        clock.advance_by(dt)
        if each is not None:
            each()
        link.poll()
        link.tick()
        heartbeats_sent(far, clock, sent)
    return sent


def test_heartbeat_goes_at_once_to_a_new_peer_and_not_again_to_a_known_one():
    clock, far, link = running_link()
    assert step_link(clock, far, link, 0.4) == []  # between two periodic ones (1 Hz)
    gcs = Peer(255, 190)
    far.write(gcs.encode(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)))
    t_heard = clock.now_s()
    sent = step_link(clock, far, link, 0.1)
    assert len(sent) == 1 and sent[0] - t_heard <= 0.0051, (t_heard, sent)
    clock.advance_by(1.0)  # the same peer's next HEARTBEAT is no news: only the periodic ones follow
    link.tick()
    far.read()
    far.write(gcs.encode(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)))
    sent = step_link(clock, far, link, 0.5)
    assert sent == [], sent


def test_a_flood_of_new_peers_cannot_raise_our_heartbeat_rate_past_the_limit():
    from mavgimbal.link import ANNOUNCE_MIN_INTERVAL_S

    clock, far, link = running_link()
    n = [0]

    def flood():  # 40 fresh (sysid, compid) pairs every 5 ms: 8000 new peers a second
        for _ in range(40):
            n[0] += 1
            spoof = Peer(2 + n[0] % 250, 1 + (n[0] // 250) % 250)
            far.write(spoof.encode(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))

    seconds = 5.0
    sent = step_link(clock, far, link, seconds, each=flood)
    gaps = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    assert len(sent) <= seconds / ANNOUNCE_MIN_INTERVAL_S + seconds + 1, len(sent)
    assert len(sent) >= seconds / ANNOUNCE_MIN_INTERVAL_S - 1, len(sent)  # it does keep announcing
    assert min(gaps) >= 0.0, gaps
    short = [g for g in gaps if g < ANNOUNCE_MIN_INTERVAL_S - 1e-9]
    assert len(short) <= seconds + 1, short  # only into a periodic one, which is never delayed
    assert len(link._peer_heard_s) <= 64  # memory stays bounded too


def test_a_link_that_has_heard_nobody_announces_at_the_discovery_rate():
    clock = SimClock()
    a, far = memory_pipe()
    link = Link(a, clock, source_system=1)
    sent = step_link(clock, far, link, 2.0)
    assert sent[0] <= 0.0051  # the first tick, not after a period
    per = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    assert per and all(abs(p - 0.2) < 0.011 for p in per), per  # discovery_heartbeat_hz 5
    far.write(autopilot_hb(Peer(1, 1)))
    sent = step_link(clock, far, link, 2.5, each=lambda: far.write(autopilot_hb(Peer(1, 1)))
                     if abs(math.remainder(clock.now_s(), 1.0)) < 0.0025 else None)
    per = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    assert per and all(abs(p - 1.0) < 0.011 for p in per), (sent, per)  # heartbeat_hz once heard
    clock2 = SimClock()
    a2, far2 = memory_pipe()
    steady = Link(a2, clock2, source_system=1, config={"discovery_heartbeat_hz": 0.5})
    sent = step_link(clock2, far2, steady, 3.0)
    assert len(sent) == 3, sent  # no faster than heartbeat_hz when discovery is set below it


def test_s05_heartbeat_stops_with_the_loop_and_waits_for_it():
    clock = SimClock()
    a, b = memory_pipe()
    link = Link(a, clock, source_system=1)
    for _ in range(300):  # the loop has not polled yet: no heartbeat even though tick() runs
        clock.advance_by(0.01)
        link.tick()
    assert b.read() == b""
    link.poll()
    link.tick()
    assert Peer().parse(b.read())[0].get_type() == "HEARTBEAT"
    clock.advance_by(10.0)  # the dispatch loop stops: nothing is sent by anything else
    assert b.read() == b""


@pytest.mark.parametrize("mode", MODES)
def test_s06_never_emits_vehicle_messages(mode):
    clock, far, link, side = setup(mode)
    ap, gcs = Peer(1, 1), Peer(255, 190)
    far.write(autopilot_hb(ap))
    out = bytearray()
    q = list(euler_to_quat(0, -0.3, 0.2))
    for i in range(100):
        far.write(ap.encode(m.MAVLink_attitude_message(i * 20, 0.1, 0.05, 0.3, 0, 0, 0)))
        far.write(ap.encode(m.MAVLink_gimbal_device_set_attitude_message(1, 154, 12, q, NAN, NAN, NAN)))
        far.write(gcs.encode(m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, q, NAN, NAN, NAN)))
        far.write(gcs.encode(m.MAVLink_command_long_message(1, 154, 1000, 0, -10, 5, NAN, NAN, 12, 0, 0)))
        side.run(0.05, each=lambda: out.extend(far.read()))
    ids = {f[7] | f[8] << 8 | f[9] << 16 for f in frames(bytes(out))}
    assert ids and not ids & {30, 31, 33, 284}


@pytest.mark.parametrize("mode", MODES)
def test_s07_messages_for_others_are_neither_acted_upon_nor_acked(mode):
    clock, far, link, side = setup(mode, sysid=1)
    gcs, ap = Peer(255, 190), Peer(1, 1)
    side.run(0.1)
    far.read()
    for tsys, tcomp in ((2, 154), (1, 155), (1, 1), (3, 0)):
        far.write(gcs.encode(m.MAVLink_command_long_message(tsys, tcomp, 512, 0, 283, 0, 0, 0, 0, 0, 0)))
        far.write(gcs.encode(m.MAVLink_command_long_message(tsys, tcomp, 1000, 0, -40, 0, NAN, NAN, 12, 0,
                                                            0)))
        far.write(ap.encode(m.MAVLink_gimbal_device_set_attitude_message(
            tsys, tcomp, 12, list(euler_to_quat(0, -0.5, 0)), NAN, NAN, NAN)))
        far.write(gcs.encode(m.MAVLink_gimbal_manager_set_pitchyaw_message(tsys, tcomp, 12, 0, -0.5, 0,
                                                                           NAN, NAN)))
    side.run(0.05)
    replies = [x.get_type() for x in gcs.parse(far.read())]
    assert "COMMAND_ACK" not in replies and "GIMBAL_DEVICE_INFORMATION" not in replies
    assert side.proto.setpoint.mode.value == "neutral"
    assert link.counters["not_for_us"] == 16
    # the pure state machine filters on its own too (messages handed to it by other means)
    proto = GimbalProtocol(mode=mode, own_system=1)
    assert proto.handle(gcs.long(512, 283, target_system=2), 1.0, "gcs") == []
    assert proto.handle(gcs.long(512, 283, target_component=1), 1.0, "gcs") == []


# ---------------------------------------------------------------- framing robustness


def valid_stream(n: int):
    ap = Peer(1, 1)
    return [ap.encode(m.MAVLink_attitude_message(i, 0.01 * i, 0.0, 0.0, 0, 0, 0)) for i in range(n)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=60), min_size=6, max_size=6),
       st.integers(min_value=1, max_value=97))
def test_garbage_between_frames_is_counted_and_dropped(garbage, chunk):
    clock = SimClock()
    a, b = memory_pipe()
    link = Link(a, clock, source_system=1)
    good = valid_stream(5)
    stream = b"".join(g + f for g, f in zip(garbage, good + [b""], strict=True))
    got = []
    for i in range(0, len(stream), chunk):  # arbitrary split points, as serial reads give them
        b.write(stream[i:i + chunk])
        got += link.poll()
    b.write(good[0] * 40)  # > 280 bytes: completes any frame the garbage left half-open
    got += link.poll()
    stamps = [x.time_boot_ms for x in got if x.get_type() == "ATTITUDE"]
    it = iter(stamps)
    assert all(any(s == k for s in it) for k in range(5)), stamps  # every valid frame, in order
    if any(garbage):
        c = link.counters
        assert c["junk_bytes"] + c["bad_frames"] > 0


def test_corrupted_frame_dropped_and_next_received():
    clock = SimClock()
    a, b = memory_pipe()
    link = Link(a, clock, source_system=1)
    good = valid_stream(3)
    bad = bytearray(good[1])
    bad[12] ^= 0x40  # a payload bit flipped: the CRC no longer matches
    b.write(good[0] + bytes(bad) + good[2])
    got = link.poll()
    assert [x.time_boot_ms for x in got] == [0, 2]
    assert link.counters["bad_crc"] >= 1 and link.counters["bad_frames"] >= 1
    truncated = good[0][:-3]
    b.write(truncated + good[2])
    got = link.poll()
    assert [x.time_boot_ms for x in got] == [2]


# ---------------------------------------------------------------- H: autopilot state


def state_286(peer, t_us, roll=0.0, pitch=0.0, yaw=0.0, target=(0, 0), wz=0.0):
    return peer.encode(m.MAVLink_autopilot_state_for_gimbal_device_message(
        target[0], target[1], t_us, list(euler_to_quat(roll, pitch, yaw)), 0, NAN, NAN, NAN, 0, NAN, 0, 0,
        wz))


@pytest.mark.parametrize("target", [(0, 0), (1, 154), (1, 0)])
def test_s53_286_consumed_with_target_0_or_own(target):
    clock, far, link, side = setup(sysid=1)
    far.write(state_286(Peer(1, 1), 5_000_000, 0.1, 0.2, 1.0, target))
    side.run(0.01)
    cs = side.carrier()
    assert cs is not None and cs.source == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE"
    assert cs.heading_rad == pytest.approx(1.0, abs=1e-5)
    clock, far, link, side = setup(sysid=1)
    far.write(state_286(Peer(1, 1), 5_000_000, target=(1, 155)))
    far.write(state_286(Peer(1, 190), 5_000_000))  # not from the autopilot
    side.run(0.01)
    assert side.carrier() is None


def test_s54_request_286_after_2s_repeat_every_5s_fallback_attitude():
    clock, far, link, side = setup(sysid=1)
    ap = Peer(1, 1)
    requests = []

    def collect():
        for msg in ap.parse(far.read()):
            if msg.get_type() == "COMMAND_LONG" and msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
                requests.append((clock.now_s(), msg))

    side.run(0.5, each=collect)
    far.write(autopilot_hb(ap))
    t_hb = clock.now_s()
    for i in range(130):  # 13 s of heartbeats and 50 Hz ATTITUDE_QUATERNION only
        for _ in range(5):
            q = euler_to_quat(0.05, -0.02, 0.7)
            far.write(ap.encode(m.MAVLink_attitude_quaternion_message(int(clock.now_s() * 1000), *q, 0.01,
                                                                      0.02, 0.1)))
            side.run(0.02, each=collect)
        if i % 10 == 0:
            far.write(autopilot_hb(ap))
    r286 = [(t, r) for t, r in requests if r.param1 == 286]
    assert r286, requests
    assert r286[0][0] - t_hb == pytest.approx(2.0, abs=0.05)
    assert (r286[0][1].target_system, r286[0][1].target_component) == (1, 1)
    assert r286[0][1].param2 == 20000
    gaps = [b[0] - a[0] for a, b in zip(r286, r286[1:], strict=False)]
    assert len(gaps) >= 2 and all(g == pytest.approx(5.0, abs=0.05) for g in gaps)
    cs = side.carrier()
    assert cs.source == "ATTITUDE_QUATERNION"
    assert quat_to_euler(cs.q_earth_body)[2] == pytest.approx(0.7, abs=1e-5)
    assert cs.rate_body_rad_s == pytest.approx((0.01, 0.02, 0.1), abs=1e-6)
    # 286 arrives: it wins, and the requests stop
    n = len(r286)
    for _ in range(400):
        far.write(state_286(ap, int(clock.now_s() * 1e6), yaw=-0.4))
        side.run(0.02, each=collect)
    assert side.carrier().source == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE"
    assert len([1 for _, r in requests if r.param1 == 286]) == n


def test_s54_attitude_fallback_and_asks_for_attitude_when_nothing_comes():
    clock, far, link, side = setup(sysid=1)
    ap = Peer(1, 1)
    far.write(autopilot_hb(ap))
    got = []
    side.run(2.5, each=lambda: got.extend(ap.parse(far.read())))
    asked = {msg.param1 for msg in got if msg.get_type() == "COMMAND_LONG"}
    # 286 for the attitude, ATTITUDE for the body rates the feedforward needs
    assert asked == {286, m.MAVLINK_MSG_ID_ATTITUDE}
    far.write(ap.encode(m.MAVLink_attitude_message(1000, 0.1, -0.1, 2.0, 0.0, 0.0, 0.3)))
    side.run(0.01)
    cs = side.carrier()
    assert cs.source == "ATTITUDE" and cs.heading_rad == pytest.approx(2.0, abs=1e-6)
    assert cs.heading_rate_rad_s == pytest.approx(0.3 * math.cos(0.1) / math.cos(-0.1), abs=1e-6)


def test_s55_stale_attitude():
    clock, far, link, side = setup(sysid=1)
    ap = Peer(1, 1)
    far.write(state_286(ap, 1_000_000, yaw=0.5))
    side.run(0.01)
    assert side.carrier() is not None
    side.run(0.45)
    assert side.carrier() is not None
    side.run(0.1)
    assert side.carrier() is None  # older than 0.5 s
    # ...which the app turns into an unknown heading: 285 then drops 128 and sends NaN delta_yaw
    p = GimbalProtocol(own_system=1)
    st = on_wire(p.tick(0.0, gimbal_state(heading_deg=None))[1].msg)
    assert not st.flags & 128 and math.isnan(st.delta_yaw)


def test_286_time_aligned_to_the_app_clock():
    clock, far, link, side = setup(sysid=1)
    ap = Peer(1, 1)
    import random

    rng = random.Random(1)
    # the autopilot booted 100 s before us; messages arrive 1-20 ms after they were stamped
    for i in range(200):
        t_valid = 0.5 + i * 0.02
        arrival = t_valid + rng.uniform(0.001, 0.020)
        clock.advance_to(arrival)
        far.write(state_286(ap, int((t_valid + 100.0) * 1e6)))
        side.step()
        cs = side.carrier()
        assert cs.t_s <= cs.received_s == arrival
    assert cs.t_s == pytest.approx(t_valid, abs=0.003)


# ---------------------------------------------------------------- J: pymavlink usage


def test_s64_mavlink20_before_mavutil_and_dialect_has_gimbal_messages():
    code = ("import os, sys\n"
            "assert 'pymavlink.mavutil' not in sys.modules\n"
            "import mavgimbal.link\n"
            "assert os.environ['MAVLINK20'] == '1'\n"
            "from pymavlink import mavutil\n"
            "assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == '2.0'\n"
            "assert all(i in mavutil.mavlink.mavlink_map for i in range(280, 289))\n"
            "print('ok')\n")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    env["PYTHONPATH"] = ROOT
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "ok", out.stderr
    from mavgimbal.mavlink_dialect import mavlink
    assert mavlink.__name__.endswith((".common", ".ardupilotmega", ".all"))


def test_s65_explicit_source_ids_never_255_0():
    clock, far, link, side = setup()
    far.write(autopilot_hb(Peer(1, 1)))
    far.write(Peer(255, 190).encode(m.MAVLink_command_long_message(1, 154, 512, 0, 283, 0, 0, 0, 0, 0, 0)))
    out = bytearray()
    side.run(3.0, each=lambda: out.extend(far.read()))
    ids = {(f[5], f[6]) for f in frames(bytes(out))}
    assert ids == {(1, 154)}


def test_s66_char_fields_bytes_and_extension_floats_explicit():
    from mavgimbal.gimbal_protocol import _name

    assert isinstance(_name("mavgimbal"), bytes)
    with pytest.raises(TypeError):  # why: pymavlink 2.4.50 refuses str for char[32]
        m.MAVLink_gimbal_device_information_message(0, "a", "b", "", 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    p = GimbalProtocol(own_system=1)
    assert on_wire(p.device_information(1.0)).vendor_name == "mavgimbal"
    st = p.attitude_status(gimbal_state(heading_deg=None, heading_rate=None), 1.0)
    assert math.isnan(st.delta_yaw) and math.isnan(st.delta_yaw_velocity)
    w = on_wire(st)
    assert math.isnan(w.delta_yaw) and math.isnan(w.delta_yaw_velocity)


# ---------------------------------------------------------------- signing


def key_file(tmp_path, content: bytes = b"correct horse battery staple") -> str:
    path = tmp_path / "signing.key"
    path.write_bytes(content)
    return str(path)


def signed_peer(key: bytes, sysid=255, compid=190) -> Peer:
    peer = Peer(sysid, compid)
    peer.mav.signing.secret_key = key
    peer.mav.signing.sign_outgoing = True
    peer.mav.signing.link_id = 3
    from mavgimbal.link import signing_time_now
    peer.mav.signing.timestamp = signing_time_now()
    peer.parser.signing.secret_key = key
    return peer


def test_signing_outgoing_verified_by_pymavlink_and_unsigned_commands_rejected(tmp_path):
    kf = key_file(tmp_path)
    sig = Signing.from_config({"enabled": True, "key_file": kf})
    clock, far, link, side = setup(sysid=1, signing=sig)
    good = signed_peer(sig.key)
    side.run(1.1)
    got = good.parse(far.read())
    assert got and all(x.get_signed() for x in got)  # pymavlink checked our signatures
    assert good.parser.signing.goodsig_count == len(got) and good.parser.signing.badsig_count == 0
    plain, wrong = Peer(255, 190), signed_peer(b"\x01" * 32, 250, 190)
    far.write(plain.encode(m.MAVLink_command_long_message(1, 154, 1000, 0, -40, 0, NAN, NAN, 12, 0, 0)))
    far.write(wrong.encode(m.MAVLink_command_long_message(1, 154, 1000, 0, -40, 0, NAN, NAN, 12, 0, 0)))
    far.write(plain.encode(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, -0.7, 0, NAN, NAN)))
    far.write(plain.encode(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))  # unsigned telemetry: fine
    side.run(0.05)
    assert side.proto.setpoint.mode.value == "neutral"
    c = link.counters
    assert c["unsigned_rejected"] == 2 and c["bad_signature_rejected"] == 1
    assert not [x for x in plain.parse(far.read()) if x.get_type() == "COMMAND_ACK"]
    frame = good.encode(m.MAVLink_command_long_message(1, 154, 1000, 0, -40, 0, NAN, NAN, 12, 0, 0))
    far.write(frame)
    side.run(0.05)
    acks = [x for x in good.parse(far.read()) if x.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [0] and side.proto.setpoint.pitch_rad == pytest.approx(-40 * math.pi
                                                                                               / 180)
    far.write(frame)  # replayed: same timestamp
    side.run(0.05)
    assert link.counters["bad_signature_rejected"] == 2


def test_signing_timestamp_survives_restart(tmp_path):
    kf = key_file(tmp_path, bytes(range(32)))
    s1 = Signing.from_config({"enabled": True, "key_file": kf})
    assert s1.key == bytes(range(32))
    clock, far, link, side = setup(sysid=1, signing=s1)
    s1.timestamp += 10**9  # as if we had signed for a long time, or a peer pushed it forward
    side.run(1.5)
    last_sent = s1.timestamp
    link.close()
    s2 = Signing.from_config({"enabled": True, "key_file": kf})
    assert s2.timestamp > last_sent
    hexkey = key_file(tmp_path, (bytes(range(32)).hex() + "\n").encode())
    assert Signing.from_config({"enabled": True, "key_file": hexkey}).key == bytes(range(32))
    with pytest.raises(LinkError):
        Signing.from_config({"enabled": True, "key_file": str(tmp_path / "missing.key")})
    with pytest.raises(LinkError):
        Signing.from_config({"enabled": True, "key_file": None})


# ---------------------------------------------------------------- tlog


def test_tlog_readable_by_pymavlink(tmp_path):
    clock = SimClock(0.0)
    a, b = memory_pipe()
    tlog = TlogWriter(str(tmp_path), clock)
    path = tlog.path
    assert os.path.dirname(path) == str(tmp_path) and path.endswith(".tlog")
    link = Link(a, clock, source_system=1, tlog=tlog)
    side = GimbalSide({"autopilot": link}, GimbalProtocol(own_system=1), clock)
    gcs = Peer(255, 190)
    b.write(gcs.encode(m.MAVLink_command_long_message(1, 154, 512, 0, 283, 0, 0, 0, 0, 0, 0)))
    side.run(2.0)
    b.read()
    link.close()
    tlog.close()
    mlog = mavutil.mavlink_connection(path)
    seen = []
    while True:
        msg = mlog.recv_match()
        if msg is None:
            break
        seen.append((msg._timestamp, msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent()))
    types = [s[1] for s in seen]
    assert "COMMAND_LONG" in types and "COMMAND_ACK" in types and "GIMBAL_DEVICE_INFORMATION" in types
    assert types.count("HEARTBEAT") == 2 and types.count("GIMBAL_DEVICE_ATTITUDE_STATUS") >= 19
    stamps = [s[0] for s in seen]
    assert stamps == sorted(stamps) and 1.85 <= stamps[-1] - stamps[0] <= 2.0  # sim time, not wall
    assert ("COMMAND_LONG", 255, 190) in {(s[1], s[2], s[3]) for s in seen}


# ---------------------------------------------------------------- link loss


def test_peer_silence_is_link_loss_and_return_is_reconnect():
    clock, far, link, side = setup(sysid=1)
    ap = Peer(1, 1)
    for _ in range(20):
        far.write(autopilot_hb(ap))
        side.run(0.1)
    assert link.connected
    side.run(3.5)
    assert not link.connected and link.counters["link_lost"] == 1
    far.write(autopilot_hb(ap))
    side.run(0.1)
    assert link.connected and link.counters["reconnects"] == 1
    # the 286 request restarts: 2 s after the autopilot's heartbeat
    got = []
    side.run(2.5, each=lambda: got.extend(ap.parse(far.read())))
    assert any(x.get_type() == "COMMAND_LONG" and x.param1 == 286 for x in got)


def test_failed_transport_is_reopened():
    clock = SimClock()
    a, b = memory_pipe()
    link = Link(a, clock, source_system=1)
    b.write(autopilot_hb(Peer(1, 1)))
    assert link.poll()
    a.closed = True  # the device went away: reads fail
    b.write(autopilot_hb(Peer(1, 1)))
    assert link.poll() == () and not link.transport_ok
    for _ in range(50):
        clock.advance_by(0.1)
        link.tick()
    assert link.transport_ok and link.counters["transport_reopened"] == 1
    b.write(autopilot_hb(Peer(1, 1)))
    assert len(link.poll()) == 1


def test_sim_writes_a_tlog_of_all_links_when_configured(tmp_path):
    from mavgimbal import config
    from sitl.simulation import SimOptions, Simulation

    cfg = config.default_config()
    cfg["link"]["tlog_dir"] = str(tmp_path)
    sim = Simulation(SimOptions(duration_s=1.5, pitch_deg=-10.0, config=cfg))
    try:
        sim.run()
    finally:
        sim.close()
    (path,) = tmp_path.glob("*.tlog")  # one file for the session, named by its start time
    mlog = mavutil.mavlink_connection(str(path))
    kinds = set()
    statuses = []
    while (msg := mlog.recv_match()) is not None:
        kinds.add((msg.get_type(), msg.get_srcComponent()))
        if msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            statuses.append(msg.time_boot_ms)
    assert {("AUTOPILOT_STATE_FOR_GIMBAL_DEVICE", 1), ("GIMBAL_DEVICE_ATTITUDE_STATUS", 154),
            ("COMMAND_LONG", 190), ("COMMAND_ACK", 154), ("HEARTBEAT", 154)} <= kinds
    # the status broadcast to both links (autopilot, simulated ground station) is logged once per send
    assert len(statuses) == len(set(statuses))


def test_tlog_rotates_by_size_and_each_file_reads_whole(tmp_path):
    clock = SimClock(0.0)
    tlog = TlogWriter(str(tmp_path), clock, max_bytes=4000)
    ap = Peer(1, 1)
    for _ in range(300):
        clock.advance_by(0.01)
        tlog.write(autopilot_hb(ap))
    tlog.close()
    assert len(tlog.files) >= 3 and len(set(tlog.files)) == len(tlog.files)
    total = 0
    for path in tlog.files:
        assert os.path.getsize(path) <= 4000
        mlog = mavutil.mavlink_connection(path)
        while mlog.recv_match() is not None:
            total += 1
    assert total == tlog.frames
