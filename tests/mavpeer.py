"""Test helpers: real pymavlink endpoints (other MAVLink components) and gimbal states.

Not a test module. A `Peer` packs messages with its own sysid/compid exactly as a ground station or
autopilot would and decodes what it receives with pymavlink's own parser, so tests exercise real
MAVLink 2 bytes, never hand-built message objects with faked headers.
"""

from __future__ import annotations

import math
from typing import Any

from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.types import GimbalDeviceError, GimbalState, SetpointMode, YawFrame

NAN = float("nan")
m = mavlink


class Peer:
    """Another MAVLink component: encodes with its ids, decodes with pymavlink's parser."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.sysid, self.compid = sysid, compid
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.confirmation = 0

    def encode(self, msg: Any) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def wire(self, msg: Any) -> Any:
        """`msg` as the receiver sees it: packed with our ids, decoded from the bytes."""
        out = self.parse(self.encode(msg))
        assert len(out) == 1, out
        return out[0]

    def parse(self, data: bytes) -> list[Any]:
        msgs = self.parser.parse_buffer(data) or []
        return [x for x in msgs if x.get_type() != "BAD_DATA"]

    # command builders --------------------------------------------------------------------------
    def long(self, cmd: int, *params: float, target_system: int = 1, target_component: int = 154,
             confirmation: int = 0) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        return self.wire(m.MAVLink_command_long_message(target_system, target_component, cmd,
                                                        confirmation, *p))

    def int_(self, cmd: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0, x: int = 0,
             y: int = 0, z: float = 0, frame: int = 0, target_system: int = 1,
             target_component: int = 154) -> Any:
        return self.wire(m.MAVLink_command_int_message(target_system, target_component, frame, cmd, 0,
                                                       0, p1, p2, p3, p4, x, y, z))

    def heartbeat(self, mav_type: int = m.MAV_TYPE_QUADROTOR,
                  autopilot: int = m.MAV_AUTOPILOT_PX4) -> Any:
        return self.wire(m.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, m.MAV_STATE_ACTIVE, 3))


def gimbal_state(t_s: float = 0.0, pitch_deg: float = 0.0, yaw_vehicle_deg: float = 0.0,
                 heading_deg: float | None = 0.0, heading_rate: float | None = 0.0,
                 yaw_frame: YawFrame = YawFrame.VEHICLE, mode: SetpointMode = SetpointMode.ANGLE,
                 failure: GimbalDeviceError = GimbalDeviceError.NONE,
                 rate: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> GimbalState:
    """A GimbalState as the stabilizer would report it (angles in degrees for readability)."""
    d = math.pi / 180.0
    yaw_v = yaw_vehicle_deg * d
    heading = None if heading_deg is None else heading_deg * d
    yaw_e = None if heading is None else math.atan2(math.sin(yaw_v + heading), math.cos(yaw_v + heading))
    return GimbalState(t_s=t_s, roll_rad=0.0, pitch_rad=pitch_deg * d, yaw_vehicle_rad=yaw_v,
                       yaw_earth_rad=yaw_e, rate_rad_s=rate, vehicle_heading_rad=heading,
                       vehicle_heading_rate_rad_s=heading_rate if heading is not None else None,
                       yaw_frame=yaw_frame, mode=mode, failure_flags=failure)


def of_type(out: list[Any], name: str) -> list[Any]:
    """Messages of one type in a protocol output list (Outgoing items or messages)."""
    res = []
    for o in out:
        msg = getattr(o, "msg", o)
        if msg.get_type() == name:
            res.append(msg)
    return res


def acks(out: list[Any]) -> list[Any]:
    return of_type(out, "COMMAND_ACK")


_GIMBAL_SIDE = mavlink.MAVLink(None, 1, 154)


def on_wire(msg: Any, sysid: int = 1, compid: int = 154) -> Any:
    """A message our side emits, as a receiver decodes it (MAVLink 2 bytes, float32, extensions)."""
    _GIMBAL_SIDE.srcSystem, _GIMBAL_SIDE.srcComponent = sysid, compid
    buf = msg.pack(_GIMBAL_SIDE)
    parser = mavlink.MAVLink(None)
    out = parser.parse_buffer(buf)
    assert out and len(out) == 1
    return out[0]


class GimbalSide:
    """Our component as the app runs it: Link(s) + the vehicle's trust filter + GimbalProtocol, through
    the app's own `LinkService`, stepped by hand (lockstep).

    The gimbal's reported state is supplied by the test (`state_fn`); the stabilizer is not part of
    these tests. The vehicle believes the "autopilot" link and speaks as the links' identity.
    """

    def __init__(self, links: dict[str, Any], proto: Any, clock: Any, state_fn: Any = None,
                 vehicle: Any = None) -> None:
        from mavgimbal.app import LinkService
        from mavgimbal.vehicle import Vehicle

        self.links, self.proto, self.clock = links, proto, clock
        self.state_fn = state_fn or (lambda t: gimbal_state(t_s=t))
        first = next(iter(links.values()))
        self.vehicle = vehicle or Vehicle(first.cfg, first.identity, signing=first.signing is not None)
        self.service = LinkService(links, self.vehicle, proto)
        self.received: list[Any] = []
        for link in links.values():  # what the protocol was handed, for the tests to inspect
            link.poll = self._recording(link.poll)

    def _recording(self, poll: Any) -> Any:
        def recorded() -> Any:
            got = poll()
            self.received.extend(got)
            return got
        return recorded

    def carrier(self) -> Any:
        return self.vehicle.state(self.clock.now_s()).attitude

    def step(self) -> None:
        now = self.clock.now_s()
        self.service.service(now)
        self._send(self.proto.tick(now, self.state_fn(now)))

    def _send(self, out: list[Any]) -> None:
        from mavgimbal.app import route

        route(self.links, out)

    def run(self, seconds: float, dt: float = 0.01, each: Any = None) -> None:
        n = int(round(seconds / dt))
        for _ in range(n):
            self.clock.advance_by(dt)
            self.step()
            if each is not None:
                each()


def frames(data: bytes) -> list[bytes]:
    """Split a byte stream of valid MAVLink 2 frames (what we emit) into frames; asserts v2 only."""
    out, i = [], 0
    while i < len(data):
        assert data[i] == 0xFD, f"not a MAVLink 2 frame at {i}: 0x{data[i]:02x}"
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        out.append(data[i:i + n])
        i += n
    return out


class RealtimeGimbal:
    """Our component on real sockets in real time: a thread running poll/handle/tick every ~1 ms."""

    def __init__(self, connections: dict[str, str], mode: Any = None, sysid: int = 1,
                 state_fn: Any = None, **proto_kw: Any) -> None:
        import threading

        from mavgimbal.clock import MonotonicClock
        from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
        from mavgimbal.link import Link, open_transport
        from mavgimbal.vehicle import Identity

        self.clock = MonotonicClock()
        self.identity = Identity(sysid)
        self.links = {name: Link(open_transport(conn), self.clock, name=name, identity=self.identity)
                      for name, conn in connections.items()}
        self.proto = GimbalProtocol(mode=mode or ProtocolMode.STANDALONE, identity=self.identity, **proto_kw)
        self.side = GimbalSide(self.links, self.proto, self.clock, state_fn)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.stopped_at: float | None = None

    def _run(self) -> None:
        import time

        while not self._stop.is_set():
            self.side.step()
            time.sleep(0.0005)

    def __enter__(self) -> RealtimeGimbal:
        self.thread.start()
        return self

    def stop(self) -> None:
        import time

        self._stop.set()
        self.thread.join(timeout=5)
        self.stopped_at = time.monotonic()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
        for link in self.links.values():
            link.close()


class UdpPeer:
    """A pymavlink peer on a real loopback UDP socket."""

    def __init__(self, sysid: int = 255, compid: int = 190, bind_port: int = 0) -> None:
        import socket

        self.peer = Peer(sysid, compid)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.dest: tuple[str, int] | None = None

    def send(self, msg: Any, dest: tuple[str, int] | None = None) -> None:
        self.sock.sendto(self.peer.encode(msg), dest or self.dest)

    def recv(self, timeout: float = 1.0, name: str | None = None, pred: Any = None) -> list[Any]:
        """Messages until `timeout`, or until one named `name` (matching `pred`) arrived."""
        import time

        out: list[Any] = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            if self.dest is None:
                self.dest = addr
            for msg in self.peer.parse(data):
                msg._rx_time = time.monotonic()
                out.append(msg)
                if name and msg.get_type() == name and (pred is None or pred(msg)):
                    return out
        return out

    def close(self) -> None:
        self.sock.close()


def free_udp_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
