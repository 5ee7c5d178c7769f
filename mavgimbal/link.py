"""The MAVLink side: byte transports, framing, heartbeat, health, signing, .tlog.

A `Link` turns a byte `Transport` (serial, UDP, TCP, or an in-memory pipe for lockstep simulation)
into decoded pymavlink messages and back. It owns everything that is about the *link* rather than
about the gimbal protocol or the vehicle (`vehicle.Vehicle` decodes what the autopilot says):

* framing with resynchronisation: junk and corrupted frames are counted and dropped, a bad CRC only
  skips one byte so a valid frame right behind garbage is still found; MAVLink 1 frames are counted
  and dropped (gimbal v2 needs MAVLink 2, see `problems()`);
* speaking as our `vehicle.Identity` (configured, or learned by `vehicle.Vehicle` from the autopilot's
  HEARTBEAT); until it is known nothing is sent, for at most ``sysid_wait_s``, after which sysid 1 is
  used (and replaced as soon as the autopilot shows up);
* HEARTBEAT at ``heartbeat_hz`` from `tick()` — the same loop that dispatches, so it stops when the
  loop stops and never starts before the first `poll()`. A ground station discovers components by
  their HEARTBEAT (MAVSDK requests GIMBAL_MANAGER_INFORMATION only when it has one), so we do not make
  it wait a whole period: the first one goes on the first tick; while the link has heard nobody (a
  ground station listening on UDP sends nothing until it has seen us) they go at
  ``discovery_heartbeat_hz``; and one more goes at once when a HEARTBEAT arrives from a (sysid,
  compid) not heard within ``link_timeout_s`` (at most one per `ANNOUNCE_MIN_INTERVAL_S`);
* target filtering: messages addressed to another system or component never leave `poll()`;
* link loss (nothing valid for ``link_timeout_s``) and re-opening of transports that failed (a serial
  device that disappears and returns, a TCP peer that went away);
* MAVLink 2 signing (`Signing`): outgoing frames signed, unsigned or wrongly signed commands and
  setpoints dropped and counted, the timestamp persisted across restarts;
* optional `.tlog` files (`TlogWriter`, one per session in a log directory, rotated by size) of every
  frame sent and received, in the format of pymavlink's ``mavlogfile`` and QGroundControl's telemetry
  logs (8-byte big-endian µs epoch time + raw frame).

Everything reads time from the `Clock` given to it, so it runs unchanged in lockstep simulation.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import re
import select
import socket
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from mavgimbal.clock import Clock
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.rotations import euler_to_quat, quat_to_euler  # MAVLink's Z-Y-X, Hamilton (w, x, y, z)
from mavgimbal.schema import Key, Section, folder_problem, unit_folder
from mavgimbal.vehicle import CONFIG as VEHICLE_CONFIG
from mavgimbal.vehicle import MAV_COMP_ID_GIMBAL, Identity

log = logging.getLogger("mavgimbal.link")

__all__ = ["CONFIG", "ByteTransport", "Link", "LinkError", "Signing", "TlogWriter", "Transport",
           "euler_to_quat", "make_links", "memory_pipe", "open_link_transports", "open_transport", "parse_connection",
           "quat_to_euler"]

NAN = float("nan")

CONFIG: Section = {
    "autopilot": Key("udpin:0.0.0.0:14540", "connection to the flight controller: a serial device "
                     "('/dev/ttyUSB0' or '/dev/ttyUSB0,921600'), 'udpin:HOST:PORT', 'udpout:HOST:PORT' "
                     "or 'tcp:HOST:PORT', as pymavlink takes them"),
    "gcs": Key(None, "optional direct ground-station endpoint, same syntax (e.g. udpout:192.168.1.10:14550)",
               kind=str, nullable=True),
    "baud": Key(115200, "serial baud rate when the connection string does not name one", min=1200,
                max=12_000_000),
    "system_id": Key(0, "our MAVLink system id; 0 = learn it from the autopilot's HEARTBEAT", int, min=0,
                     max=255),
    "component_id": Key(154, "our MAVLink component id (154 = MAV_COMP_ID_GIMBAL; 171-175 for gimbals "
                        "2-6; 0-6 are not allowed)", int, min=7, max=255),
    "sysid_wait_s": Key(3.0, "how long to stay silent waiting for the autopilot's HEARTBEAT before "
                        "falling back to system id 1", min=0.0, max=600.0),
    "link_timeout_s": Key(3.0, "a link with no valid message for this long is reported lost",
                          min=0.5, max=60.0),
    "reconnect_interval_s": Key(1.0, "how often a failed transport is re-opened", min=0.1, max=60.0),
    "heartbeat_hz": Key(1.0, "rate of our HEARTBEAT on every link (MAVLink's default is 1 Hz; some test tools "
                        "expect the type within 0.1 s of connecting and need 10)", min=0.1, max=50.0),
    "discovery_heartbeat_hz": Key(5.0, "rate of our HEARTBEAT on a link that has heard nobody yet or lost "
                                  "its peer (a ground station that discovers components by their HEARTBEAT "
                                  "lists us within 1/rate of connecting); at most heartbeat_hz makes the "
                                  "rate constant", min=0.1, max=50.0),
    **VEHICLE_CONFIG,  # the autopilot side's keys (vehicle.Vehicle reads them)
    "signing": {
        "enabled": Key(False, "sign outgoing frames and reject unsigned/wrongly signed commands and "
                       "setpoints"),
        "key_file": Key(None, "file with the 32-byte secret key: raw 32 bytes, 64 hex digits, or a "
                        "passphrase (key = SHA-256 of it, as MAVProxy and QGroundControl do)", kind=str,
                        nullable=True, exists="file"),
        "timestamp_file": Key(None, "where the signing timestamp is kept across restarts (default: "
                              "the key file + '.timestamp')", kind=str, nullable=True),
        "link_id": Key(0, "signing link id of our outgoing frames", min=0, max=255),
        "require_all": Key(False, "reject every unsigned message, not only commands and setpoints"),
    },
    "tlog_dir": Key(None, "write all traffic of all links to a .tlog per session in this existing "
                    "directory, named by the start time (null: no log)", kind=str, nullable=True,
                    exists="dir"),
    "tlog_max_mb": Key(64.0, "a session's .tlog continues in a new file past this size (MiB)", float,
                       min=0.01, max=1e6),
}


class LinkError(RuntimeError):
    """A link that cannot be opened or used; the message is one line naming what is missing."""


def validate(section_cfg: dict[str, Any], full_cfg: dict[str, Any]) -> list[str]:
    """Cross-field rules of the ``link`` section (config.load runs them): connection strings that
    parse, signing with a usable key and a timestamp file that can be written."""
    problems = []
    for name in ("autopilot", "gcs"):
        conn = section_cfg[name]
        if conn is None:
            continue
        problem = connection_problem(conn)
        if problem:
            problems.append(f"link.{name}: {problem}" + ("" if "(allowed:" in problem else
                                                         f" (allowed: {ALLOWED_CONNECTIONS})"))
    sig = section_cfg["signing"]
    if sig["enabled"]:
        if not sig["key_file"]:
            problems.append("link.signing.key_file: signing is enabled but no key file is given (allowed: the "
                            "path of an existing file)")
        else:
            try:
                load_signing_key(sig["key_file"])
            except LinkError as exc:
                problems.append(f"link.signing.key_file: {exc} (allowed: 32 raw bytes, 64 hex digits or a "
                                "passphrase)")
            ts_file = sig["timestamp_file"] or sig["key_file"] + ".timestamp"
            folder = os.path.dirname(os.path.abspath(ts_file))
            if folder_problem(folder):
                problems.append(f"link.signing.timestamp_file: {ts_file}: its folder {folder} is missing or not "
                                "writable (allowed: a file in an existing, writable directory)")
    return problems


# ---------------------------------------------------------------- transports


class Transport(Protocol):
    """Bytes in and out, never blocking. `read` returns b"" when nothing is waiting."""

    description: str

    def read(self) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...

    def reopen(self) -> None:
        """Try to open again after a failure; raise OSError (or LinkError) while it is not back."""
        ...


ByteTransport = Transport  # the name the simulated peers use

# One poll never reads more than this: bounded work per cycle against a flood, and never a queue for a
# link's real traffic: polled every control cycle it is 53 MB/s, where a 921,600-baud serial line carries
# 92 kB/s and a busy UDP link a few hundred kB/s, so what is waiting is read at once, all of it.
_MAX_READ_BYTES = 65536


class MemoryTransport:
    """One end of an in-memory pipe: what one end writes, the other reads (same MAVLink bytes)."""

    description = "memory pipe"

    def __init__(self) -> None:
        self.inbox = bytearray()
        self.peer: MemoryTransport | None = None
        self.closed = False

    def read(self) -> bytes:
        if self.closed:
            raise OSError(errno.EBADF, "memory pipe closed")
        if not self.inbox:
            return b""
        data = bytes(self.inbox)
        self.inbox.clear()
        return data

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "memory pipe closed")
        peer = self.peer
        if peer is not None and not peer.closed:
            peer.inbox += data

    def close(self) -> None:
        self.closed = True

    def reopen(self) -> None:
        self.closed = False


def memory_pipe() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory byte transports (lockstep simulation: no sockets, same bytes)."""
    a, b = MemoryTransport(), MemoryTransport()
    a.peer, b.peer = b, a
    a.description, b.description = "memory pipe (a)", "memory pipe (b)"
    return a, b


class UdpTransport:
    """UDP, as pymavlink's ``udpin:`` (listen; answer the peers heard from) or ``udpout:`` (send to)."""

    PEER_EXPIRY_S = 10.0
    MAX_PEERS = 8
    datagram = True  # whole frames per datagram: the parser never waits for a frame's rest

    def __init__(self, host: str, port: int, listen: bool, description: str, broadcast: bool = False) -> None:
        self.description = description
        self._host, self._port, self._listen = host, port, listen
        # pymavlink's ``udpbcast:``: send to the broadcast address until a MAVLink peer answers, then to it
        self._broadcast = broadcast
        self._peers: dict[tuple[str, int], float] = {}
        self._dest = (host, port)
        self._sock = self._open()

    def _open(self) -> socket.socket:
        family = socket.AF_INET6 if ":" in self._host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if self._broadcast:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            if self._listen:  # no SO_REUSEADDR: two listeners on one UDP port would split the traffic
                sock.bind((self._host, self._port))
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        return sock

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def read(self) -> bytes:
        chunks: list[bytes] = []
        total = 0
        recvfrom = self._sock.recvfrom
        while total < _MAX_READ_BYTES:
            try:
                data, addr = recvfrom(65535)
            except BlockingIOError:
                break
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send: not fatal
                continue
            if self._listen and data[:1] in (b"\xfd", b"\xfe"):  # answer MAVLink senders, not junk
                self._peers[addr[:2]] = time.monotonic()
            elif self._broadcast and data[:1] in (b"\xfd", b"\xfe"):
                self._dest = addr[:2]
                self._broadcast = False
            chunks.append(data)
            total += len(data)
        if not chunks:
            return b""
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)

    def write(self, data: bytes) -> None:
        try:
            if not self._listen:
                self._sock.sendto(data, self._dest)
                return
            if not self._peers:
                return
            now = time.monotonic()
            if len(self._peers) > 1:
                newest = max(self._peers.values())
                for addr, seen in list(self._peers.items()):
                    if seen < newest and now - seen > self.PEER_EXPIRY_S:
                        del self._peers[addr]
                while len(self._peers) > self.MAX_PEERS:
                    del self._peers[min(self._peers, key=self._peers.__getitem__)]
            for addr in self._peers:
                self._sock.sendto(data, addr)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # a full socket buffer or a peer not listening (yet): UDP may lose frames

    def close(self) -> None:
        self._sock.close()

    def reopen(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()
        self._sock = self._open()


class McastTransport:
    """UDP multicast, as pymavlink's ``mcast:[GROUP:]PORT`` (default group 239.255.145.50, port 14550):
    joins the group to receive, sends to it from a second socket, and drops its own datagrams (those from
    the sending socket's port)."""

    datagram = True
    DEFAULT_GROUP = "239.255.145.50"

    def __init__(self, group: str, port: int, description: str, interface: str | None = None) -> None:
        """`interface`: the IPv4 address of the interface to join and send on (None: the kernel's choice,
        as pymavlink's; "127.0.0.1" keeps the group on this host)."""
        self.description = description
        self._group, self._port = group, port
        self._interface = interface
        self._rx, self._tx = self._open()

    def _open(self) -> tuple[socket.socket, socket.socket]:
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            rx.bind((self._group, self._port))
            group = socket.inet_aton(self._group)
            if self._interface is None:
                mreq = struct.pack("4sl", group, socket.INADDR_ANY)
            else:
                iface = socket.inet_aton(self._interface)
                mreq = struct.pack("4s4s", group, iface)
                tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
                tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            rx.setblocking(False)
            tx.setblocking(False)
            tx.connect((self._group, self._port))
        except OSError:
            rx.close()
            tx.close()
            raise
        return rx, tx

    def read(self) -> bytes:
        chunks: list[bytes] = []
        total = 0
        own_port = self._tx.getsockname()[1]
        while total < _MAX_READ_BYTES:
            try:
                data, addr = self._rx.recvfrom(65535)
            except BlockingIOError:
                break
            if addr[1] == own_port:
                continue
            chunks.append(data)
            total += len(data)
        return b"".join(chunks)

    def write(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
            self._tx.send(data)

    def close(self) -> None:
        self._rx.close()
        self._tx.close()

    def reopen(self) -> None:
        self.close()
        self._rx, self._tx = self._open()


class TcpTransport:
    """A TCP client (pymavlink ``tcp:HOST:PORT``); re-connects after the peer went away.

    The first connect blocks (at start-up, up to `connect_timeout_s`); re-connects never do: `reopen`
    starts a non-blocking connect that `read` completes, so the control loop is not held up.
    """

    def __init__(self, host: str, port: int, description: str, connect_timeout_s: float = 2.0) -> None:
        self.description = description
        self._addr = (host, port)
        self._sock: socket.socket | None = None
        self._connecting = False
        sock = socket.create_connection(self._addr, timeout=connect_timeout_s)
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def _finish_connect(self) -> bool:
        import select

        assert self._sock is not None
        _, writable, _ = select.select([], [self._sock], [], 0)
        if not writable:
            return False
        err = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            raise OSError(err, os.strerror(err))
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._connecting = False
        return True

    def read(self) -> bytes:
        if self._sock is None:
            raise OSError(errno.ENOTCONN, "not connected")
        if self._connecting and not self._finish_connect():
            return b""
        try:
            data = self._sock.recv(_MAX_READ_BYTES)
        except BlockingIOError:
            return b""
        if not data:
            raise OSError(errno.ECONNRESET, "peer closed the connection")
        return data

    def write(self, data: bytes) -> None:
        if self._sock is None:
            raise OSError(errno.ENOTCONN, "not connected")
        if self._connecting:
            return  # not connected yet: UDP-like loss rather than blocking
        try:
            self._sock.sendall(data)
        except BlockingIOError:
            pass

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
        self._connecting = False

    def reopen(self) -> None:
        self.close()
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        err = sock.connect_ex(self._addr)
        if err not in (0, errno.EINPROGRESS):
            sock.close()
            raise OSError(err, os.strerror(err))
        self._sock = sock
        self._connecting = err != 0


class TcpServerTransport:
    """pymavlink ``tcpin:HOST:PORT``: listen, talk to the latest client."""

    def __init__(self, host: str, port: int, description: str) -> None:
        self.description = description
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
            self._listener.listen(1)
        except OSError:
            self._listener.close()
            raise
        self._listener.setblocking(False)
        self._client: socket.socket | None = None

    @property
    def local_address(self) -> tuple[str, int]:
        return self._listener.getsockname()[:2]

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        client.setblocking(False)
        if self._client is not None:
            self._client.close()
        self._client = client

    def read(self) -> bytes:
        self._accept()
        if self._client is None:
            return b""
        try:
            data = self._client.recv(_MAX_READ_BYTES)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self._client.close()
            self._client = None
        return data

    def write(self, data: bytes) -> None:
        if self._client is None:
            return
        try:
            self._client.sendall(data)
        except BlockingIOError:
            pass
        except OSError:
            self._client.close()
            self._client = None

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        self._listener.close()

    def reopen(self) -> None:  # the listener never fails on its own
        return


class SerialTransport:
    """A serial device through pyserial; when it disappears (USB unplugged) it is re-opened by path."""

    def __init__(self, device: str, baud: int, description: str) -> None:
        self.description = description
        self._device, self._baud = device, baud
        self._port: Any = None
        self._open()

    def _open(self) -> None:
        import serial

        self._port = serial.Serial(self._device, self._baud, timeout=0, write_timeout=0,
                                   exclusive=True)

    def read(self) -> bytes:
        """What has arrived, in one read(2) of the descriptor pyserial opened non-blocking: one system
        call when there is data, where pyserial's own read adds an ioctl, a select and a second ioctl
        (measured on a pseudo-terminal: 29 µs against 43 µs per read with data).

        pyserial sets VMIN = VTIME = 0 (termios(3): a read returns at once, 0 bytes when there is
        nothing), so an empty read is either "nothing yet" or a hang-up; a select(2) tells them apart,
        as pyserial does: a hung-up device (a USB adapter unplugged) is readable and still gives
        nothing."""
        if self._port is None:
            raise OSError(errno.ENODEV, f"serial device {self._device} is closed")
        fd = self._port.fd
        try:
            data = os.read(fd, _MAX_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        if data:
            return data
        readable, _, _ = select.select([fd], [], [], 0)
        if not readable:
            return b""
        data = os.read(fd, _MAX_READ_BYTES)  # it may have arrived since the first read
        if not data:
            raise OSError(errno.ENODEV, f"serial device {self._device} hung up")
        return data

    def write(self, data: bytes) -> None:
        if self._port is None:
            raise OSError(errno.ENODEV, f"serial device {self._device} is closed")
        import serial

        try:
            self._port.write(data)
        except serial.SerialTimeoutException:
            pass  # output buffer full: drop, like a UDP link would

    def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.close()
            self._port = None

    def reopen(self) -> None:
        self.close()
        try:
            self._open()
        except Exception as exc:  # serial.SerialException derives from OSError, but be safe
            raise OSError(errno.ENODEV, str(exc)) from exc


_HOSTPORT = re.compile(r"^(?P<host>\[[^\]]+\]|[^:]+):(?P<port>[^:]*)$")
_SCHEME = re.compile(r"^(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*):(?P<rest>.*)$")
_NETWORK_SCHEMES = ("udpin", "udp", "udpout", "udpbcast", "tcp", "tcpout", "tcpin", "mcast")
_LISTENERS = ("udpin", "udp", "tcpin")
BAUD_MIN, BAUD_MAX = 1200, 12_000_000  # link.baud's range: what a UART or a USB CDC device is set to
ALLOWED_CONNECTIONS = ("udpin:/udp:/udpout:/udpbcast:/tcp:/tcpout:/tcpin:HOST:PORT, mcast:[GROUP:]PORT or a "
                       "serial device [serial:]PATH[,BAUD]")


@dataclass(frozen=True)
class Connection:
    """A parsed connection string: a network endpoint (`scheme`, `host`, `port`) or a serial `device`
    at `baud` (scheme "serial")."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def _port(text: str, conn: str, scheme: str, any_port: bool) -> int:
    if not text.isdigit():
        raise LinkError(f"{conn}: expected HOST:PORT after '{scheme}:' with PORT a number 1-65535, got port {text!r}")
    port = int(text)
    if port == 0 and any_port and scheme in _LISTENERS:
        return 0  # listen on any free port (the caller reads which one)
    if not 1 <= port <= 65535:
        raise LinkError(f"{conn}: port {port} out of range 1-65535")
    return port


def _host_port(rest: str, conn: str, scheme: str, any_port: bool) -> tuple[str, int]:
    m = _HOSTPORT.match(rest)
    if not m:
        raise LinkError(f"{conn}: expected HOST:PORT after '{scheme}:', got {rest!r}")
    return m.group("host").strip("[]"), _port(m.group("port"), conn, scheme, any_port)


def parse_connection(connection: str, baud: int = 115200, any_port: bool = False) -> Connection:
    """The one reading of a pymavlink-style connection string (config validation, `sim`, `point`, `run`
    and `open_transport` all use it), judged without opening anything; LinkError with a one-line reason.

    ``udpin:HOST:PORT`` (also ``udp:``), ``udpout:``, ``udpbcast:``, ``tcp:`` (also ``tcpout:``),
    ``tcpin:``; ``mcast:[GROUP:]PORT`` (pymavlink's default group 239.255.145.50, port 14550); anything
    else is a serial device, optionally with its baud: ``/dev/ttyACM0,921600`` or ``/dev/ttyACM0:921600``
    (``serial:`` prefix allowed; `baud` when none is named). Ports are 1-65535; ``any_port`` lets a
    listener take port 0 (any free one). A scheme that is none of these (pymavlink's websockets ``ws://``,
    MAVSDK's ``udpin://``) is refused by name rather than taken for a device path."""
    conn = connection.strip()
    if not conn:
        raise LinkError(f"empty connection string (allowed: {ALLOWED_CONNECTIONS})")
    m = _SCHEME.match(conn)
    # `name:digits` is a device and its baud (ttyUSB0:921600) unless name is one of ours; a path never
    # starts a scheme
    if m and (m.group("scheme").lower() in (*_NETWORK_SCHEMES, "serial") or not m.group("rest").isdigit()):
        scheme, rest = m.group("scheme").lower(), m.group("rest")
        if rest.startswith("//"):
            hint = f" (MAVSDK's form; here it is {scheme}:{rest[2:]})" if scheme in _NETWORK_SCHEMES else ""
            raise LinkError(f"{conn}: unsupported scheme '{scheme}://'{hint} (allowed: {ALLOWED_CONNECTIONS})")
        if scheme == "mcast":
            if not rest:
                return Connection("mcast", McastTransport.DEFAULT_GROUP, 14550)
            if ":" not in rest:
                if not rest.isdigit():
                    raise LinkError(f"{conn}: expected [GROUP:]PORT after 'mcast:', got {rest!r}")
                return Connection("mcast", McastTransport.DEFAULT_GROUP, _port(rest, conn, "mcast", any_port))
            group, port = _host_port(rest, conn, "mcast", any_port)
            return Connection("mcast", group, port)
        if scheme in _NETWORK_SCHEMES:
            host, port = _host_port(rest, conn, scheme, any_port)
            return Connection(scheme, host, port)
        if scheme == "serial":
            conn = rest
        elif not re.fullmatch(r"com\d+", scheme):  # a Windows COM port is a device
            raise LinkError(f"{conn}: unsupported scheme '{scheme}:' (allowed: {ALLOWED_CONNECTIONS})")
    device, dev_baud = conn, baud
    if not os.path.exists(device):  # a device whose name holds the separator is taken whole
        sep = re.match(r"^(?P<dev>.+?),(?P<baud>[^,]*)$", device) or re.match(r"^(?P<dev>.+?):(?P<baud>\d+)$", device)
        if sep:
            device, text = sep.group("dev"), sep.group("baud").strip()
            if not text.isdigit() or not BAUD_MIN <= int(text) <= BAUD_MAX:
                raise LinkError(f"{connection.strip()}: bad baud rate {text!r} (allowed: a whole number "
                                f"{BAUD_MIN} .. {BAUD_MAX}, e.g. /dev/ttyACM0,921600)")
            dev_baud = int(text)
    if not device:
        raise LinkError(f"{connection.strip()}: no device named (allowed: {ALLOWED_CONNECTIONS})")
    return Connection("serial", device=device, baud=dev_baud)


def connection_problem(connection: str) -> str | None:
    """Why a connection string cannot be used, judged without opening it (None: it parses)."""
    try:
        parse_connection(connection)
    except LinkError as exc:
        return str(exc)
    return None


def open_transport(connection: str, baud: int = 115200) -> Transport:
    """Open a byte transport from a connection string (`parse_connection`: the forms it takes; a
    listener may take port 0, any free port). Raises `LinkError` with a one-line reason."""
    c = parse_connection(connection, baud, any_port=True)
    conn = connection.strip()
    try:
        if c.scheme in ("udpin", "udp"):
            return UdpTransport(c.host, c.port, listen=True, description=f"udpin {c.host}:{c.port}")
        if c.scheme == "udpout":
            return UdpTransport(c.host, c.port, listen=False, description=f"udpout {c.host}:{c.port}")
        if c.scheme == "udpbcast":
            return UdpTransport(c.host, c.port, listen=False, broadcast=True,
                                description=f"udpbcast {c.host}:{c.port}")
        if c.scheme in ("tcp", "tcpout"):
            return TcpTransport(c.host, c.port, description=f"tcp {c.host}:{c.port}")
        if c.scheme == "tcpin":
            return TcpServerTransport(c.host, c.port, description=f"tcpin {c.host}:{c.port}")
        if c.scheme == "mcast":
            return McastTransport(c.host, c.port, description=f"mcast {c.host}:{c.port}")
    except OSError as exc:
        raise LinkError(f"{conn}: {exc.strerror or exc}") from exc
    device, dev_baud = c.device, c.baud
    if not os.path.exists(device):
        raise LinkError(f"serial device {device} not found (connection {conn!r}; allowed: {ALLOWED_CONNECTIONS})")
    try:
        return SerialTransport(device, dev_baud, description=f"serial {device} at {dev_baud} baud")
    except ImportError as exc:
        raise LinkError(f"serial device {device}: pyserial is not installed ({exc})") from exc
    except Exception as exc:
        raise LinkError(f"serial device {device}: cannot open ({exc})") from exc


# ---------------------------------------------------------------- signing


SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC; signing time unit = 10 µs
# messages whose unsigned or wrongly signed copies are never acted upon
SIGNED_ONLY_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
    mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE, mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW, mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_MANUAL_CONTROL,
})


def signing_time_now() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def load_signing_key(path: str) -> bytes:
    """32-byte key from a file: raw 32 bytes, 64 hex digits, or a passphrase (SHA-256 of it)."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise LinkError(f"signing key file {path}: {exc.strerror or exc}") from exc
    text = raw.strip()
    if len(raw) == 32 and len(text) != 64:
        return raw
    if len(text) == 64 and re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode())
    if not text:
        raise LinkError(f"signing key file {path}: empty")
    return hashlib.sha256(text).digest()


class Signing:
    """MAVLink 2 signing state shared by the links of one component: key, timestamp, replay windows."""

    SAVE_EVERY_S = 10.0
    # after a restart, start this far (10 µs units) beyond the saved value: covers what was sent
    # between the last save and the end of the previous run
    RESTART_MARGIN = int(SAVE_EVERY_S * 100_000) * 2

    def __init__(self, key: bytes, timestamp_file: str | None = None, link_id: int = 0,
                 require_all: bool = False) -> None:
        if len(key) != 32:
            raise LinkError(f"signing key must be 32 bytes, got {len(key)}")
        self.key = key
        self.link_id = link_id
        self.require_all = require_all
        self.timestamp_file = timestamp_file
        self.timestamp = signing_time_now()
        saved = self._load_timestamp()
        if saved is not None:
            self.timestamp = max(self.timestamp, saved + self.RESTART_MARGIN)
        self._streams: dict[tuple[int, int, int], int] = {}
        self._last_save_wall = 0.0
        self.save()

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> Signing | None:
        if not cfg.get("enabled"):
            return None
        key_file = cfg.get("key_file")
        if not key_file:
            raise LinkError("signing.enabled is true but signing.key_file is not set")
        ts_file = cfg.get("timestamp_file") or key_file + ".timestamp"
        return cls(load_signing_key(key_file), ts_file, int(cfg.get("link_id", 0)),
                   bool(cfg.get("require_all", False)))

    def _load_timestamp(self) -> int | None:
        if not self.timestamp_file:
            return None
        try:
            with open(self.timestamp_file) as f:
                return int(f.read().strip())
        except (OSError, ValueError):
            return None

    def save(self) -> None:
        self._last_save_wall = time.monotonic()
        if not self.timestamp_file:
            return
        tmp = self.timestamp_file + ".tmp"
        try:
            folder = os.path.dirname(os.path.abspath(tmp))
            if not os.path.exists(folder) and unit_folder(folder):
                os.makedirs(folder, mode=0o755, exist_ok=True)  # as the systemd unit would have (StateDirectory=)
            with open(tmp, "w") as f:
                f.write(f"{self.timestamp}\n")
            os.replace(tmp, self.timestamp_file)
        except OSError as exc:
            log.warning("cannot save the signing timestamp to %s: %s", self.timestamp_file, exc)

    def tick(self) -> None:
        # the timestamp follows wall time (it only has to grow; a sane clock keeps it near 'now')
        now = signing_time_now()
        if now > self.timestamp:
            self.timestamp = now
        if time.monotonic() - self._last_save_wall >= self.SAVE_EVERY_S:
            self.save()

    def check(self, frame: bytes | bytearray, sysid: int, compid: int) -> bool:
        """Verify a signed frame: signature and a timestamp newer than the stream's last one."""
        link_id = frame[-13]
        tlow, thigh = struct.unpack_from("<IH", frame, len(frame) - 12)
        ts = tlow | (thigh << 32)
        if hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6] != bytes(frame[-6:]):
            return False
        stream = (link_id, sysid, compid)
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return False
        elif ts + 6_000_000 < self.timestamp:  # a new stream more than a minute in the past: replay
            return False
        self._streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        return True


# ---------------------------------------------------------------- tlog


class TlogWriter:
    """Per-session .tlog files in a log directory: each frame preceded by its time as 8-byte big-endian
    µs since the Unix epoch (pymavlink's ``mavlogfile``; QGroundControl, MAVExplorer and mavlogdump read
    it). A session's file is named by its start time, as QGroundControl and MAVProxy do
    (``2026-12-16_14-03-07.tlog``); past `max_bytes` the log continues in a new file named by the time
    of the switch. Each frame is written whole in one call, so a log closed at any frame boundary reads
    to its last frame. A message sent on several links is logged once (the first link's frame)."""

    def __init__(self, directory: str, clock: Clock, max_bytes: int = 64 << 20) -> None:
        self.directory = directory
        self.max_bytes = max_bytes
        self._clock = clock
        self._epoch0 = time.time() - clock.now_s()  # wall time at clock zero: stamps follow the clock
        self._pack = struct.Struct(">Q").pack
        self._last_flush = clock.now_s()
        self._last_sent: tuple[Any, Any, float] | None = None
        self.frames = 0
        self.files: list[str] = []
        self._size = 0
        self._f = self._open_next()

    @classmethod
    def from_config(cls, link_cfg: dict[str, Any], clock: Clock) -> TlogWriter | None:
        """The writer the ``link`` section asks for (``tlog_dir``, ``tlog_max_mb``), or None."""
        directory = link_cfg.get("tlog_dir")
        if not directory:
            return None
        if not os.path.exists(directory) and unit_folder(directory):
            # a folder the systemd unit creates (LogsDirectory=), here run outside the unit
            try:
                os.makedirs(directory, mode=0o755, exist_ok=True)
            except OSError as exc:
                raise LinkError(f"link.tlog_dir {directory}: cannot create it ({exc.strerror or exc}); the "
                                f"systemd unit creates it ({unit_folder(directory)})") from exc
        return cls(directory, clock, int(float(link_cfg.get("tlog_max_mb", 64)) * (1 << 20)))

    @property
    def path(self) -> str:
        """The file being written."""
        return self.files[-1]

    def _open_next(self) -> Any:
        stamp = time.strftime("%Y-%m-%d_%H-%M-%S", time.localtime(self._epoch0 + self._clock.now_s()))
        base = os.path.join(self.directory, stamp)
        path, n = base + ".tlog", 1
        while os.path.exists(path) or path in self.files:
            path, n = f"{base}_{n}.tlog", n + 1
        try:
            f = open(path, "xb")  # noqa: SIM115 - closed in close() or at rotation
        except OSError as exc:
            raise LinkError(f"tlog {path} (link.tlog_dir): {exc.strerror or exc}") from exc
        self.files.append(path)
        self._size = 0
        return f

    def write(self, frame: bytes | bytearray) -> None:
        record = self._pack(int((self._epoch0 + self._clock.now_s()) * 1e6)) + frame
        if self._size + len(record) > self.max_bytes and self._size:
            self._rotate()
        self._f.write(record)
        self._size += len(record)
        self.frames += 1

    def write_sent(self, msg: Any, frame: bytes | bytearray, link: Any) -> None:
        """An outgoing frame. The same message object routed to several links in one pass is logged
        once; the same object sent again on the same link (a resend) is logged again."""
        now = self._clock.now_s()
        last = self._last_sent
        if last is not None and last[0] is msg and last[1] is not link and now - last[2] < 0.005:
            return
        self._last_sent = (msg, link, now)
        self.write(frame)

    def _rotate(self) -> None:
        try:
            nxt = self._open_next()
        except LinkError as exc:
            log.warning("%s; logging continues in %s", exc, self.path)
            self._size = 0
            return
        with contextlib.suppress(OSError):
            self._f.close()
        self._f = nxt

    def tick(self) -> None:
        now = self._clock.now_s()
        if now - self._last_flush >= 1.0:
            self._last_flush = now
            self._f.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.close()


# ---------------------------------------------------------------- the link


_FRAME_START = re.compile(b"[\xfd\xfe]")
_HEARTBEAT = mavlink.MAVLink_heartbeat_message
ANNOUNCE_MIN_INTERVAL_S = 0.2
"""At most one extra HEARTBEAT per this interval per link, however many new peers appear (a flood of
spoofed HEARTBEATs from fresh ids must not turn into a flood of ours)."""
_PEERS_MAX = 64  # peers remembered per link; beyond that the ones not heard recently are forgotten
_UNKNOWN = mavlink.MAVLink_unknown
_EMPTY: tuple[()] = ()


class Link:
    """One MAVLink link of the gimbal component. See the module docstring for its duties."""

    def __init__(self, transport: Transport, clock: Clock, source_system: int = 0,
                 source_component: int = MAV_COMP_ID_GIMBAL, name: str = "autopilot", *,
                 identity: Identity | None = None, signing: Signing | None = None,
                 tlog: TlogWriter | None = None, config: dict[str, Any] | None = None,
                 heartbeat: bool = True, mav_type: int = mavlink.MAV_TYPE_GIMBAL) -> None:
        from mavgimbal.schema import defaults

        cfg = defaults(CONFIG)
        if config:
            cfg.update({k: v for k, v in config.items() if k in cfg})
        self.cfg = cfg
        self.transport = transport
        self.clock = clock
        self.name = name
        self.identity = identity if identity is not None else Identity(source_system, source_component)
        self.signing = signing
        self.tlog = tlog
        self.heartbeat_enabled = heartbeat
        self.mav_type = mav_type
        self.system_status = mavlink.MAV_STATE_ACTIVE
        self.heartbeat_period_s = 1.0 / float(cfg["heartbeat_hz"])
        self.discovery_period_s = min(self.heartbeat_period_s, 1.0 / float(cfg["discovery_heartbeat_hz"]))

        self._tx = mavlink.MAVLink(None, self.identity.effective_system_id, self.identity.component_id)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self._decode = self._rx.decode
        self._buf = bytearray()
        self._datagram = bool(getattr(transport, "datagram", False))
        self._t0 = clock.now_s()

        self.counters: dict[str, int] = {
            "received": 0, "sent": 0, "bytes_received": 0, "bytes_sent": 0, "bad_frames": 0,
            "bad_crc": 0, "junk_bytes": 0, "unknown_msgid": 0, "mavlink1_frames": 0,
            "not_for_us": 0, "own_echo": 0, "unsigned_rejected": 0, "bad_signature_rejected": 0,
            "signed_ok": 0, "held_no_sysid": 0, "send_errors": 0, "read_errors": 0, "link_lost": 0,
            "reconnects": 0, "transport_reopened": 0,
            "encode_errors": 0, "handler_errors": 0, "untrusted_refused": 0,
        }
        self._polled = False
        self._next_heartbeat = 0.0
        self._peer_heard_s: dict[tuple[int, int], float] = {}  # last HEARTBEAT per (sysid, compid)
        self._announce_due = False
        self._last_announce_s = -float("inf")
        self._last_rx_s: float | None = None
        self.connected = False
        self.transport_ok = True
        self._next_reopen = 0.0
        self._sysid_deadline = self._t0 + float(cfg["sysid_wait_s"])
        self._v1_warned = False

    # ------------------------------------------------------------ identity

    @property
    def system_id(self) -> int:
        return self.identity.effective_system_id

    @property
    def component_id(self) -> int:
        return self.identity.component_id

    @property
    def system_id_known(self) -> bool:
        """True once the system id is configured, learned, or fallen back to 1."""
        return self.identity.known

    def _may_send(self, now: float) -> bool:
        ident = self.identity
        if ident.known:
            return True
        if now >= self._sysid_deadline:
            ident.fall_back()
            log.warning("%s: no autopilot HEARTBEAT within %.1f s: using system id 1", self.name,
                        self.cfg["sysid_wait_s"])
            return True
        return False

    # ------------------------------------------------------------ receive

    def poll(self) -> Sequence[Any]:
        """Every message received since the last poll, decoded; bad frames counted and dropped."""
        self._polled = True
        if not self.transport_ok:
            return _EMPTY
        try:
            data = self.transport.read()
        except OSError as exc:
            self._transport_failed(exc)
            return _EMPTY
        if not data:
            return _EMPTY
        self.counters["bytes_received"] += len(data)
        if self._buf:
            self._buf += data
            buf: bytes | bytearray = self._buf
        else:
            buf = data
        out = self._parse(buf)
        return out

    def _parse(self, buf: bytes | bytearray) -> list[Any]:
        out: list[Any] = []
        c = self.counters
        n = len(buf)
        i = 0
        search = _FRAME_START.search
        datagram = self._datagram
        while True:
            m = search(buf, i)
            if m is None:
                c["junk_bytes"] += n - i
                i = n
                break
            j = m.start()
            if j > i:
                c["junk_bytes"] += j - i
            i = j
            if n - i < 3:
                if datagram:  # frames never span datagrams: a short tail is junk
                    c["junk_bytes"] += n - i
                    i = n
                break  # wait for the rest
            magic = buf[i]
            plen = buf[i + 1]
            if magic == 0xFD:
                iflags = buf[i + 2]
                if iflags & ~1:
                    c["bad_frames"] += 1
                    i += 1
                    continue
                flen = 12 + plen + (13 if iflags & 1 else 0)
            else:
                flen = 8 + plen
            if n - i < flen:
                if datagram:  # not a frame: frames never span datagrams
                    c["bad_frames"] += 1
                    i += 1
                    continue
                break  # incomplete: wait for more bytes
            frame = buf[i:i + flen]
            if not isinstance(frame, bytearray):
                frame = bytearray(frame)
            try:
                msg = self._decode(frame)
            except mavlink.MAVError:
                c["bad_frames"] += 1
                c["bad_crc"] += 1
                i += 1  # resynchronise from the next byte: a valid frame may start inside
                continue
            except Exception:  # anything pymavlink may raise on garbage it half-understood
                c["bad_frames"] += 1
                i += 1
                continue
            if type(msg) is _UNKNOWN:  # id not in the dialect: its CRC cannot be checked
                c["unknown_msgid"] += 1
                c["bad_frames"] += 1
                i += 1
                continue
            i += flen
            if magic == 0xFE:
                c["mavlink1_frames"] += 1
                continue
            if self._accept(msg, frame, iflags & 1):
                out.append(msg)
        if i >= n:
            if self._buf:
                self._buf = bytearray()
        else:
            rest = buf[i:]
            if len(rest) > 4096:  # never hold more than a few frames of an unfinished tail
                c["junk_bytes"] += len(rest) - 300
                rest = rest[-300:]
            self._buf = bytearray(rest)
        return out

    def _accept(self, msg: Any, frame: bytearray, signed: int) -> bool:
        c = self.counters
        hdr = msg._header
        src_sys, src_comp = hdr.srcSystem, hdr.srcComponent
        signing = self.signing
        if signing is not None:
            if signed:
                if signing.check(frame, src_sys, src_comp):
                    msg._signed = True
                    c["signed_ok"] += 1
                else:
                    c["bad_signature_rejected"] += 1
                    return False
            elif signing.require_all or msg.get_msgId() in SIGNED_ONLY_IDS:
                c["unsigned_rejected"] += 1
                return False
        ident = self.identity
        if src_sys == ident.effective_system_id and src_comp == ident.component_id:
            c["own_echo"] += 1
            return False
        now = self.clock.now_s()
        if self.tlog is not None:
            self.tlog.write(frame)
        self._last_rx_s = now
        if not self.connected:
            self.connected = True
            if c["received"]:
                c["reconnects"] += 1
                log.info("%s: link back (%s)", self.name, self.transport.description)
        c["received"] += 1
        if type(msg) is _HEARTBEAT:
            self._heard_peer((src_sys, src_comp), now)
        # target filtering (§14 A7)
        tsys = getattr(msg, "target_system", 0)
        if tsys and not ident.addresses_us(tsys, now):
            c["not_for_us"] += 1
            return False
        tcomp = getattr(msg, "target_component", 0)
        if tcomp and tcomp != ident.component_id:
            c["not_for_us"] += 1
            return False
        return True

    def _heard_peer(self, peer: tuple[int, int], now: float) -> None:
        """Note a peer's HEARTBEAT; a new (or returning) peer makes the next tick announce us."""
        heard = self._peer_heard_s
        last = heard.get(peer)
        if last is None or now - last > self.cfg["link_timeout_s"]:
            self._announce_due = True
            if last is None and len(heard) >= _PEERS_MAX:
                horizon = now - self.cfg["link_timeout_s"]
                for old in [p for p, t in heard.items() if t < horizon]:
                    del heard[old]
                if len(heard) >= _PEERS_MAX:  # all recent (a flood of fresh ids): forget the oldest
                    del heard[min(heard, key=heard.__getitem__)]
        heard[peer] = now

    # ------------------------------------------------------------ send

    def send(self, msg: Any) -> bool:
        """Encode with our ids (MAVLink 2, signed if enabled) and write; False if it was not sent."""
        now = self.clock.now_s()
        if not self._may_send(now):
            self.counters["held_no_sysid"] += 1
            return False
        if not self.transport_ok:
            self.counters["send_errors"] += 1
            return False
        tx = self._tx
        sysid = self.identity.effective_system_id
        if tx.srcSystem != sysid:
            tx.srcSystem = sysid
        signing = self.signing
        try:
            if signing is not None:
                st = tx.signing
                st.secret_key, st.sign_outgoing, st.link_id = signing.key, True, signing.link_id
                st.timestamp = signing.timestamp + 1
                frame = msg.pack(tx)
                signing.timestamp = st.timestamp
            else:
                frame = msg.pack(tx)
        except (struct.error, TypeError, ValueError, OverflowError) as exc:  # a field out of its type
            self.counters["encode_errors"] += 1
            if self.counters["encode_errors"] == 1:
                log.error("%s: cannot encode %s: %s", self.name, msg.get_type(), exc)
            return False
        tx.seq = (tx.seq + 1) & 0xFF
        try:
            self.transport.write(frame)
        except OSError as exc:
            self.counters["send_errors"] += 1
            self._transport_failed(exc)
            return False
        c = self.counters
        c["sent"] += 1
        c["bytes_sent"] += len(frame)
        if self.tlog is not None:
            self.tlog.write_sent(msg, frame, self)
        return True

    # ------------------------------------------------------------ periodic duties

    def tick(self, system_status: int | None = None) -> None:
        """HEARTBEAT at ``heartbeat_hz``, link-loss detection, transport re-open, signing and .tlog upkeep."""
        now = self.clock.now_s()
        if system_status is not None:
            self.system_status = system_status
        if not self.transport_ok:
            if now >= self._next_reopen:
                self._try_reopen(now)
            if not self.transport_ok:
                return
        if self._last_rx_s is not None and self.connected and \
                now - self._last_rx_s > self.cfg["link_timeout_s"]:
            self.connected = False
            self.counters["link_lost"] += 1
            log.warning("%s: link lost (nothing valid for %.1f s on %s)", self.name,
                        self.cfg["link_timeout_s"], self.transport.description)
            if isinstance(self.transport, (SerialTransport, TcpTransport)):
                self._transport_failed(OSError(errno.ETIMEDOUT, "silent"), quiet=True)
                return
        if self.heartbeat_enabled and self._polled and (self.identity.known or now >= self._sysid_deadline):
            if now >= self._next_heartbeat:
                period = self.heartbeat_period_s if self.connected else self.discovery_period_s
                self._next_heartbeat = max(self._next_heartbeat + period, now + 0.5 * period) \
                    if self._next_heartbeat else now + period
                self._send_heartbeat(now)
            elif self._announce_due and now - self._last_announce_s >= ANNOUNCE_MIN_INTERVAL_S:
                self._send_heartbeat(now)
        if self.signing is not None:
            self.signing.tick()
        if self.tlog is not None:
            self.tlog.tick()
        if not self._v1_warned and self.counters["mavlink1_frames"] >= 3 and now - self._t0 > 2.0:
            if self.counters["received"] == 0:
                self._v1_warned = True
                log.error("%s: %s", self.name, self.problems()[0])

    def _send_heartbeat(self, now: float) -> None:
        self._last_announce_s = now
        self._announce_due = False  # whichever one goes announces us to the new peer too
        self.send(_HEARTBEAT(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, self.system_status, 3))

    def _transport_failed(self, exc: BaseException, quiet: bool = False) -> None:
        self.counters["read_errors"] += 1
        if self.transport_ok and not quiet:
            log.warning("%s: transport failed (%s): %s; re-opening every %.1f s", self.name,
                        self.transport.description, exc, self.cfg["reconnect_interval_s"])
        self.transport_ok = False
        if self.connected:
            self.connected = False
            self.counters["link_lost"] += 1
        with contextlib.suppress(Exception):
            self.transport.close()
        self._buf = bytearray()
        self._next_reopen = self.clock.now_s() + float(self.cfg["reconnect_interval_s"])

    def _try_reopen(self, now: float) -> None:
        try:
            self.transport.reopen()
        except (OSError, LinkError):
            self._next_reopen = now + float(self.cfg["reconnect_interval_s"])
            return
        self.transport_ok = True
        self.counters["transport_reopened"] += 1
        log.info("%s: %s re-opened", self.name, self.transport.description)

    # ------------------------------------------------------------ reporting

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out["connected"] = self.connected
        out["transport_ok"] = self.transport_ok
        out["system_id"] = self.identity.effective_system_id
        out["system_id_known"] = self.identity.known
        out["system_id_fallback"] = self.identity.fallback
        return out

    def problems(self) -> list[str]:
        """Configuration problems visible on this link (for the start-up self-check)."""
        out: list[str] = []
        c = self.counters
        if c["mavlink1_frames"] and not c["received"]:
            out.append(f"{self.transport.description} carries only MAVLink 1 frames: gimbal protocol v2 "
                       "needs MAVLink 2 (ArduPilot: SERIALn_PROTOCOL=2; PX4: MAV_PROTO_VER=2)")
        return out

    def close(self) -> None:
        if self.signing is not None:
            self.signing.save()
        if self.tlog is not None:
            self.tlog.tick()
        with contextlib.suppress(Exception):
            self.transport.close()


LINK_NAMES = ("autopilot", "gcs")  # the connection keys of the ``link`` section, in service order


def open_link_transports(cfg: dict[str, Any],
                         opener: Callable[[str, int], Transport] = open_transport) -> dict[str, Transport]:
    """The byte transports named by the ``link`` section (``autopilot`` and, if set, ``gcs``).

    A connection that cannot be opened raises `LinkError` naming its key; what was already opened is
    closed again."""
    baud = int(cfg.get("baud", 115200))
    out: dict[str, Transport] = {}
    for name in LINK_NAMES:
        conn = cfg.get(name)
        if not conn:
            continue
        try:
            out[name] = opener(conn, baud)
        except LinkError as exc:
            for t in out.values():
                with contextlib.suppress(OSError):
                    t.close()
            raise LinkError(f"{exc} (link.{name})") from None
    return out


def make_links(cfg: dict[str, Any], clock: Clock, transports: dict[str, Transport],
               identity: Identity) -> dict[str, Link]:
    """One `Link` per transport, all with the ``link`` section's settings and sharing one identity,
    signing state and .tlog."""
    signing = Signing.from_config(cfg.get("signing") or {})
    tlog = TlogWriter.from_config(cfg, clock)
    return {name: Link(transport, clock, name=name, identity=identity, signing=signing, tlog=tlog, config=cfg)
            for name, transport in transports.items()}

