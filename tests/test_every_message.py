"""One frame of every message of the ardupilotmega dialect, from the autopilot's and a ground station's
identity, through Link + GimbalProtocol and through the whole app, in every protocol mode.

Real autopilots send far more than the gimbal uses (STATUSTEXT, RAW_IMU, BATTERY_STATUS, HIGHRES_IMU,
…, several of them with a *field* named ``id``). Each must pass without an exception, and a message the
gimbal does not use must change nothing: no setpoint, no control, no stream interval, no reply.
Payloads are all-zero, all-0xFF (every NaN, every maximum) and, with hypothesis, random bytes.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

from mavgimbal.clock import SimClock
from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
from mavgimbal.link import Link, memory_pipe
from tests.mavpeer import GimbalSide, m

MODES = [ProtocolMode.STANDALONE, ProtocolMode.DEVICE, ProtocolMode.MANAGER_WITH_PX4_CLIENT]
ALL_IDS = sorted(m.mavlink_map)
# what the gimbal acts on (protocol, link, vehicle data); everything else must leave no trace
USED = {m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_COMMAND_LONG, m.MAVLINK_MSG_ID_COMMAND_INT,
        m.MAVLINK_MSG_ID_COMMAND_ACK, m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE,
        m.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE, m.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
        m.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_MANUAL_CONTROL, m.MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE,
        m.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS, m.MAVLINK_MSG_ID_TIMESYNC, m.MAVLINK_MSG_ID_SYSTEM_TIME}
AUTOPILOT = (1, 1)
GCS = (255, 190)


def raw_frame(msg_id: int, payload: bytes, src: tuple[int, int], seq: int = 0) -> bytes:
    """A MAVLink 2 frame carrying `payload` as the wire bytes of message `msg_id` (valid CRC)."""
    cls = m.mavlink_map[msg_id]
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, src[0], src[1], msg_id & 0xFFFF,
                      msg_id >> 16)
    crc = x25crc(hdr[1:])
    crc.accumulate(payload)
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


def payload_size(msg_id: int) -> int:
    return m.mavlink_map[msg_id].unpacker.size


def fingerprint(p: GimbalProtocol) -> tuple:
    streams = tuple((link, mid, p.interval_for(mid, link)) for link in (None, "autopilot", "gcs")
                    for mid in p.default_interval)
    return (p.setpoint, p.primary, p.secondary, streams, p.roi_active)


class Side:
    """Link + protocol on an in-memory pipe per link, with a known autopilot (sysid 1)."""

    def __init__(self, mode: ProtocolMode) -> None:
        self.clock = SimClock()
        self.far = {}
        links = {}
        for name in ("autopilot", "gcs"):
            a, b = memory_pipe()
            links[name] = Link(a, self.clock, source_system=1, name=name)
            self.far[name] = b
        self.proto = GimbalProtocol(mode=mode, identity=links["autopilot"].identity)
        self.side = GimbalSide(links, self.proto, self.clock)
        self.side.run(0.3)
        for b in self.far.values():
            b.read()

    def feed(self, link: str, frame: bytes) -> list:
        before = list(self.side.received)
        self.far[link].write(frame)
        self.clock.advance_by(0.001)
        self.side.step()
        return self.side.received[len(before):]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("fill", [0x00, 0xFF])
def test_every_message_through_link_and_protocol(mode, fill):
    s = Side(mode)
    unused_seen = 0
    for k, msg_id in enumerate(ALL_IDS):
        payload = bytes([fill]) * payload_size(msg_id)
        for link, src in (("autopilot", AUTOPILOT), ("gcs", GCS)):
            before = fingerprint(s.proto)
            for b in s.far.values():
                b.read()  # what went out before
            received = s.side.links[link].counters["received"]
            got = s.feed(link, raw_frame(msg_id, payload, src, k))
            assert s.side.links[link].counters["received"] == received + 1  # decoded, not dropped as bad
            if msg_id not in USED:
                unused_seen += 1
                assert fingerprint(s.proto) == before, m.mavlink_map[msg_id].msgname
                for b in s.far.values():  # nothing but the regular streams in reply
                    for f in m.MAVLink(None).parse_buffer(b.read()) or []:
                        assert f.get_type() in ("HEARTBEAT", "GIMBAL_DEVICE_ATTITUDE_STATUS",
                                                "GIMBAL_MANAGER_STATUS", "COMMAND_LONG"), f.get_type()
            assert all(g.get_msgId() == msg_id for g in got)
    assert unused_seen > 2 * 200  # the dialect really was covered


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(ALL_IDS), st.data(), st.sampled_from(MODES), st.sampled_from(["autopilot", "gcs"]))
def test_random_payloads_of_every_message(msg_id, data, mode, link):
    s = Side(mode)
    payload = data.draw(st.binary(min_size=payload_size(msg_id), max_size=payload_size(msg_id)))
    before = fingerprint(s.proto)
    s.feed(link, raw_frame(msg_id, payload, AUTOPILOT if link == "autopilot" else GCS))
    if msg_id not in USED:
        assert fingerprint(s.proto) == before
    for _ in range(5):  # and it keeps running
        s.clock.advance_by(0.01)
        s.side.step()
    sp = s.proto.setpoint
    for x in (sp.pitch_rad, sp.yaw_rad, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s):
        assert x is None or math.isfinite(x)


@pytest.mark.parametrize("mode", ["standalone", "device", "manager"])
def test_every_message_through_the_app(mode):
    """The whole app (lockstep simulation): every message, both fillings, on the autopilot link; the
    control loop keeps running and the camera keeps its setpoint."""
    from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation

    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, seed=0, protocol_mode=mode))
    clock = sim.clock
    t = clock.now_s()

    def run(n: int) -> None:
        nonlocal t
        for _ in range(n):
            t += SAMPLE_PERIOD_S
            clock.advance_to(t)
            sim.step(t, SAMPLE_PERIOD_S)

    try:
        run(820)
        app = sim.app
        sp0 = app.protocol.setpoint
        cycles0 = app.cycles
        received0 = app.links["autopilot"].counters["received"]
        for fill in (0x00, 0xFF):
            for k, msg_id in enumerate(ALL_IDS):
                if msg_id in USED:
                    continue
                frame = raw_frame(msg_id, bytes([fill]) * payload_size(msg_id), AUTOPILOT, k)
                sim.autopilot.transport.write(frame)
                if k % 8 == 0:
                    run(2)
        run(820)
        assert app.cycles - cycles0 >= 820 + 2 * len(ALL_IDS) // 8
        assert app.protocol.setpoint == sp0
        injected = 2 * len([i for i in ALL_IDS if i not in USED])
        assert app.links["autopilot"].counters["received"] - received0 >= injected
        assert app.state() is not None
        pitch, yaw = sim.last_camera_deg
        assert abs(pitch) < 2.0  # still stabilized at the start-up setpoint (level)
    finally:
        sim.close()
