"""`mavgimbal point`: the ground-station side, for people without QGroundControl.

It speaks the gimbal manager protocol like any GCS: finds the gimbal by its HEARTBEAT
(MAV_TYPE_GIMBAL), finds the manager responsible for it (GIMBAL_MANAGER_INFORMATION: the gimbal
itself in modes A/C, the autopilot in mode B), then takes control, points (angles, rates, a
location, neutral), releases control, and with ``--watch`` shows the attitude and control state live.
Every command's COMMAND_ACK result is reported in words.

Exit codes: 0 every command accepted; 1 a command was not accepted (or not answered); 2 bad
arguments; 3 no gimbal or no manager found.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from typing import Any, TextIO

from mavgimbal.clock import MonotonicClock
from mavgimbal.link import Link, LinkError, open_transport, quat_to_euler
from mavgimbal.mavlink_dialect import mavlink

NAN = float("nan")

RESULT_WORDS = {
    mavlink.MAV_RESULT_ACCEPTED: "accepted",
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected (the gimbal cannot do it right now, "
                                             "e.g. no vehicle position or heading yet; try again)",
    mavlink.MAV_RESULT_DENIED: "denied",
    mavlink.MAV_RESULT_UNSUPPORTED: "unsupported (the gimbal manager does not implement this command)",
    mavlink.MAV_RESULT_FAILED: "failed (valid, but it could not be executed)",
    mavlink.MAV_RESULT_IN_PROGRESS: "in progress",
}

DEVICE_FLAG_NAMES = [(1, "RETRACT"), (2, "NEUTRAL"), (4, "ROLL_LOCK"), (8, "PITCH_LOCK"), (16, "YAW_LOCK"),
                     (32, "YAW_IN_VEHICLE_FRAME"), (64, "YAW_IN_EARTH_FRAME"),
                     (128, "ACCEPTS_YAW_IN_EARTH_FRAME")]
ERROR_FLAG_NAMES = [(1, "AT_ROLL_LIMIT"), (2, "AT_PITCH_LIMIT"), (4, "AT_YAW_LIMIT"), (8, "ENCODER_ERROR"),
                    (16, "POWER_ERROR"), (32, "MOTOR_ERROR"), (64, "SOFTWARE_ERROR"), (128, "COMMS_ERROR"),
                    (256, "CALIBRATION_RUNNING"), (512, "NO_MANAGER")]


def flag_names(value: int, names: list[tuple[int, str]]) -> str:
    parts = [n for bit, n in names if value & bit]
    return "|".join(parts) if parts else "none"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "point", help="point the camera, take/release control, watch the gimbal (a tiny ground station)",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
        epilog="examples: mavgimbal point --take-control --pitch -30 --yaw 40;  "
               "mavgimbal point --roi 47.3980 8.5456 488;  mavgimbal point --watch")
    _add_arguments(p)
    p.set_defaults(func=run)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpin:127.0.0.1:14550", metavar="CONNECTION",
                   help="where the gimbal (or the vehicle) is, as a pymavlink connection string "
                   "(default udpin:127.0.0.1:14550, where `mavgimbal sim --realtime` sends)")
    p.add_argument("--sysid", type=int, default=255, help="our system id (default 255, like QGC)")
    p.add_argument("--compid", type=int, default=190, help="our component id (default 190)")
    p.add_argument("--gimbal", type=int, default=None, metavar="COMPID",
                   help="the gimbal's component id (default: the first MAV_TYPE_GIMBAL heartbeat)")
    p.add_argument("--pitch", type=float, metavar="DEG", help="pitch angle, positive up (-180..180)")
    p.add_argument("--yaw", type=float, metavar="DEG", help="yaw angle, positive right (-180..360)")
    p.add_argument("--yaw-frame", choices=("vehicle", "earth"), default="vehicle",
                   help="yaw relative to the vehicle nose (follow) or to North (lock); default vehicle")
    p.add_argument("--pitch-rate", type=float, metavar="DEG/S",
                   help="pitch rate; alone: keep turning; with --pitch: speed limit")
    p.add_argument("--yaw-rate", type=float, metavar="DEG/S",
                   help="yaw rate; alone: keep turning; with --yaw: speed limit")
    p.add_argument("--roi", type=float, nargs=3, metavar=("LAT", "LON", "ALT"),
                   help="point at a location (degrees, degrees, metres)")
    p.add_argument("--roi-alt", choices=("amsl", "home"), default="amsl",
                   help="ALT of --roi is above mean sea level (default) or above home")
    p.add_argument("--roi-none", action="store_true", help="stop pointing at a location")
    p.add_argument("--neutral", action="store_true", help="forward and level")
    p.add_argument("--take-control", action="store_true", help="become the primary controller first")
    p.add_argument("--release-control", action="store_true", help="release control at the end")
    p.add_argument("--watch", action="store_true", help="show the gimbal's attitude and state live")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="with --watch: stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="how long to wait for the gimbal to appear (default 5)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mavgimbal point", description=__doc__.split("\n\n")[1])
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


def _validate(args: argparse.Namespace) -> str | None:
    for name in ("pitch", "yaw", "pitch_rate", "yaw_rate", "duration", "timeout"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            return f"--{name.replace('_', '-')} must be a finite number"
    if args.pitch is not None and not -180.0 <= args.pitch <= 180.0:
        return "--pitch must be within -180 .. 180 degrees"
    if args.yaw is not None and not -180.0 <= args.yaw < 360.0:
        return "--yaw must be within -180 .. 360 degrees"
    if args.roi is not None:
        lat, lon, alt = args.roi
        if not all(math.isfinite(v) for v in args.roi):
            return "--roi needs three finite numbers"
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return "--roi: latitude must be within -90..90 and longitude within -180..180 degrees"
        if not -1000.0 < alt < 100000.0:
            return "--roi: altitude out of range"
    if not 1 <= args.sysid <= 255 or not 7 <= args.compid <= 255:
        return "--sysid must be within 1..255 and --compid within 7..255"
    if args.timeout <= 0 or (args.duration is not None and args.duration <= 0):
        return "--timeout and --duration must be positive"
    pointing = [args.pitch is not None or args.yaw is not None or args.pitch_rate is not None
                or args.yaw_rate is not None, args.roi is not None, args.roi_none, args.neutral]
    if sum(pointing) > 1:
        return "give one of: angles/rates, --roi, --roi-none, --neutral"
    return None


@dataclass
class Target:
    system: int
    gimbal: int  # the gimbal device's compid
    manager: int  # the manager's compid (the gimbal itself in modes A/C, the autopilot in mode B)
    device_id: int  # gimbal_device_id the manager advertises


class GroundStation:
    """A minimal GCS over one `Link`: discovery, commands with retries, status tracking."""

    def __init__(self, link: Link, out: TextIO) -> None:
        self.link = link
        self.out = out
        self.attitude: Any = None
        self.manager_status: Any = None
        self.target: Target | None = None
        self._confirm = 0

    def pump(self, seconds: float, until: Any = None) -> list[Any]:
        """Receive for up to `seconds` (returns early when `until(msg)` is true)."""
        got: list[Any] = []
        end = time.monotonic() + seconds
        while True:
            for msg in self.link.poll():
                got.append(msg)
                kind = msg.get_type()
                if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS" and self._from_gimbal(msg):
                    self.attitude = msg
                elif kind == "GIMBAL_MANAGER_STATUS" and self._from_manager(msg):
                    self.manager_status = msg
                if until is not None and until(msg):
                    return got
            self.link.tick()
            if time.monotonic() >= end:
                return got
            time.sleep(0.002)

    def _from_gimbal(self, msg: Any) -> bool:
        t = self.target
        return t is None or (msg.get_srcSystem() == t.system and msg.get_srcComponent() == t.gimbal)

    def _from_manager(self, msg: Any) -> bool:
        t = self.target
        return t is not None and msg.get_srcSystem() == t.system and msg.get_srcComponent() == t.manager

    def discover(self, gimbal_compid: int | None, timeout_s: float) -> str | None:
        """Find the gimbal and its manager; None on success, else what is missing."""
        found: list[tuple[int, int]] = []

        def is_gimbal(msg: Any) -> bool:
            if msg.get_type() != "HEARTBEAT":
                return False
            if gimbal_compid is not None:
                ok = msg.get_srcComponent() == gimbal_compid
            else:
                ok = msg.type == mavlink.MAV_TYPE_GIMBAL
            if ok:
                found.append((msg.get_srcSystem(), msg.get_srcComponent()))
            return ok

        self.pump(timeout_s, is_gimbal)
        if not found:
            what = f"component {gimbal_compid}" if gimbal_compid is not None else "a MAV_TYPE_GIMBAL component"
            return f"no HEARTBEAT from {what} within {timeout_s:g} s on {self.link.transport.description}"
        sysid, gimbal = found[0]
        # the gimbal itself as manager (modes A/C)?
        result, info = self.request(sysid, gimbal, 280, "GIMBAL_MANAGER_INFORMATION")
        if info is not None:
            self.target = Target(sysid, gimbal, gimbal, info.gimbal_device_id)
            return None
        # mode B: some other component (the autopilot) manages it
        infos: list[Any] = []

        def manages(msg: Any) -> bool:
            if msg.get_type() == "GIMBAL_MANAGER_INFORMATION" and msg.get_srcSystem() == sysid and \
                    (msg.gimbal_device_id == gimbal or 1 <= msg.gimbal_device_id <= 6):
                infos.append(msg)
                return True
            return False

        self._send_long(sysid, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 280)
        self.pump(1.5, manages)
        if infos:
            info = infos[0]
            self.target = Target(sysid, gimbal, info.get_srcComponent(), info.gimbal_device_id)
            return None
        return (f"gimbal {sysid}/{gimbal} found, but no gimbal manager answered for it (the gimbal said "
                f"{_words(result)} to GIMBAL_MANAGER_INFORMATION)")

    def _send_long(self, sysid: int, compid: int, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.link.send(mavlink.MAVLink_command_long_message(sysid, compid, cmd, self._confirm, *p))

    def request(self, sysid: int, compid: int, msg_id: int, name: str) -> tuple[int | None, Any]:
        """MAV_CMD_REQUEST_MESSAGE; (ACK result or None, the message or None)."""
        result: int | None = None
        for _ in range(3):
            self._send_long(sysid, compid, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
            got = self.pump(0.6, lambda m: m.get_type() == name and m.get_srcComponent() == compid)
            for m in got:
                if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and \
                        m.get_srcComponent() == compid:
                    result = m.result
                if m.get_type() == name and m.get_srcComponent() == compid:
                    return result if result is not None else mavlink.MAV_RESULT_ACCEPTED, m
            if result is not None and result != mavlink.MAV_RESULT_ACCEPTED:
                return result, None
        return result, None

    def command(self, label: str, cmd: int, params: tuple[float, ...], as_int: dict[str, Any] | None = None
                ) -> int | None:
        """Send a command to the manager (3 tries, 0.5 s each) and report its ACK in words."""
        t = self.target
        assert t is not None
        result: int | None = None
        for attempt in range(3):
            self._confirm = attempt
            if as_int is not None:
                self.link.send(mavlink.MAVLink_command_int_message(
                    t.system, t.manager, as_int["frame"], cmd, 0, 0, params[0], params[1], params[2],
                    params[3], as_int["x"], as_int["y"], params[6]))
            else:
                self._send_long(t.system, t.manager, cmd, *params)
            acks: list[Any] = []

            def acked(m: Any, acks: list[Any] = acks) -> bool:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd and m.get_srcComponent() == t.manager \
                        and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    acks.append(m)
                    return True
                return False

            self.pump(0.5, acked)
            if acks:
                result = acks[0].result
                break
        self._confirm = 0
        self.out.write(f"{label}: {self._explain(result)}\n")
        self.out.flush()
        return result

    def _explain(self, result: int | None) -> str:
        text = _words(result)
        if result == mavlink.MAV_RESULT_DENIED:
            if self.manager_status is None and self.target is not None:  # who has control?
                self.request(self.target.system, self.target.manager, 281, "GIMBAL_MANAGER_STATUS")
            st = self.manager_status
            me = (self.link.system_id, self.link.component_id)
            if st is not None and (st.primary_control_sysid, st.primary_control_compid) not in ((0, 0), me) \
                    and (st.secondary_control_sysid, st.secondary_control_compid) != me:
                text += (f": {st.primary_control_sysid}/{st.primary_control_compid} has control "
                         "(use --take-control)")
            else:
                text += ": invalid parameters or another gimbal device id"
        return text

    def watch_line(self) -> str | None:
        a = self.attitude
        if a is None:
            return None
        _, pitch, yaw = quat_to_euler(a.q)
        frame = "earth" if a.flags & 64 else "vehicle" if a.flags & 32 else \
            ("earth" if a.flags & 16 else "vehicle")
        parts = [f"pitch {math.degrees(pitch):+7.2f}°", f"yaw {math.degrees(yaw):+7.2f}° ({frame})"]
        if frame == "vehicle" and math.isfinite(a.delta_yaw) and a.flags & (32 | 64):
            earth = math.degrees(math.remainder(yaw + a.delta_yaw, 2 * math.pi))
            parts.append(f"= {earth:+7.2f}° true")
        parts.append(f"flags {flag_names(a.flags, DEVICE_FLAG_NAMES)}")
        parts.append(f"failures {flag_names(a.failure_flags, ERROR_FLAG_NAMES)}")
        st = self.manager_status
        if st is not None:
            prim = f"{st.primary_control_sysid}/{st.primary_control_compid}"
            parts.append("control: " + ("nobody" if prim == "0/0" else f"primary {prim}"))
        return " | ".join(parts)


def _words(result: int | None) -> str:
    if result is None:
        return "no answer (3 tries)"
    return RESULT_WORDS.get(result, f"result {result}")


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    problem = _validate(args)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        transport = open_transport(args.connect)
    except LinkError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    clock = MonotonicClock()
    link = Link(transport, clock, source_system=args.sysid, source_component=args.compid, name="gcs",
                mav_type=mavlink.MAV_TYPE_GCS)
    gcs = GroundStation(link, out)
    try:
        problem = gcs.discover(args.gimbal, args.timeout)
        if problem:
            print(f"error: {problem}", file=sys.stderr)
            return 3
        t = gcs.target
        assert t is not None
        out.write(f"gimbal {t.system}/{t.gimbal}, manager {t.system}/{t.manager}, device id {t.device_id}\n")
        results = _act(gcs, args)
        if args.watch:
            _watch(gcs, args.duration, out)
        if args.release_control:
            results.append(gcs.command("release control", mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                       (-3, -3, -3, -3, NAN, NAN, t.device_id)))
        return 0 if all(r == mavlink.MAV_RESULT_ACCEPTED for r in results) else 1
    finally:
        link.close()


def _act(gcs: GroundStation, args: argparse.Namespace) -> list[int | None]:
    t = gcs.target
    assert t is not None
    results: list[int | None] = []
    me_s, me_c = gcs.link.system_id, gcs.link.component_id
    dev = t.device_id
    if args.take_control:
        results.append(gcs.command("take control", mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                   (me_s, me_c, -1, -1, NAN, NAN, dev)))
    earth = args.yaw_frame == "earth"
    flags = 4 | 8 | (16 | 64 if earth else 32)
    if args.neutral:
        results.append(gcs.command("neutral", mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                   (0.0, 0.0, NAN, NAN, 2 | 4 | 8 | 32, 0, dev)))
    elif args.roi is not None:
        lat, lon, alt = args.roi
        frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if args.roi_alt == "home" else mavlink.MAV_FRAME_GLOBAL
        results.append(gcs.command(f"point at {lat:.7f}, {lon:.7f}, {alt:g} m ({args.roi_alt})",
                                   mavlink.MAV_CMD_DO_SET_ROI_LOCATION, (dev, 0, 0, 0, 0, 0, alt),
                                   as_int={"frame": frame, "x": int(round(lat * 1e7)),
                                           "y": int(round(lon * 1e7))}))
    elif args.roi_none:
        results.append(gcs.command("stop pointing at a location", mavlink.MAV_CMD_DO_SET_ROI_NONE,
                                   (dev, 0, 0, 0, 0, 0, 0)))
    elif any(v is not None for v in (args.pitch, args.yaw, args.pitch_rate, args.yaw_rate)):
        def f(v: float | None) -> float:
            return NAN if v is None else float(v)

        what = []
        if args.pitch is not None:
            what.append(f"pitch {args.pitch:+g}°")
        if args.yaw is not None:
            what.append(f"yaw {args.yaw:+g}° ({args.yaw_frame})")
        if args.pitch_rate is not None:
            what.append(f"pitch rate {args.pitch_rate:+g}°/s")
        if args.yaw_rate is not None:
            what.append(f"yaw rate {args.yaw_rate:+g}°/s")
        results.append(gcs.command(", ".join(what), mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                                   (f(args.pitch), f(args.yaw), f(args.pitch_rate), f(args.yaw_rate), flags, 0,
                                    dev)))
    return results


def _watch(gcs: GroundStation, duration: float | None, out: TextIO) -> None:
    t0 = time.monotonic()
    next_line = t0
    try:
        while duration is None or time.monotonic() - t0 < duration:
            gcs.pump(0.05)
            now = time.monotonic()
            if now >= next_line:
                next_line = now + 0.2
                line = gcs.watch_line()
                if line is not None:
                    out.write(f"{now - t0:6.1f} s | {line}\n")
                    out.flush()
    except KeyboardInterrupt:
        pass
