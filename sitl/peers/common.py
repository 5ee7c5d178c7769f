"""What the autopilot peers share: a flown carrier, a setpoint plan, what they observe, the I/O shell.

A peer is a pure core (`AutopilotPeer`: `handle(msg, now_s)`, `tick(now_s) -> messages`, `report()`)
that plays an autopilot's gimbal manager on the wire, and a thin shell (`run_peer`) that moves its
messages over a pymavlink connection in wall-clock time and prints the report as one JSON line.

The plan: once the autopilot has found the gimbal device, each target frame in turn (vehicle = yaw
relative to the nose, earth = yaw relative to North) is held for `phase_s`; an optional rate phase and
retract phase follow. While a phase runs, every GIMBAL_DEVICE_ATTITUDE_STATUS is judged the way that
autopilot reads it (subclass `reported_angles`), after `settle_s` into the phase.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from mavgimbal.mavlink_dialect import NAN, mavlink, mavutil
from mavgimbal.rotations import euler_to_quat, quat_to_euler, wrap_pi
from sitl.motion import CarrierMotion, CarrierTruth, EulerSwayMotion, SineAxis
from sitl.peers.traffic import AutopilotTraffic, Forwarded, ForwardingEncoder

GIMBAL_COMPID = mavlink.MAV_COMP_ID_GIMBAL
CRITICAL_FAILURES = (mavlink.GIMBAL_DEVICE_ERROR_FLAGS_ENCODER_ERROR | mavlink.GIMBAL_DEVICE_ERROR_FLAGS_POWER_ERROR
                     | mavlink.GIMBAL_DEVICE_ERROR_FLAGS_MOTOR_ERROR | mavlink.GIMBAL_DEVICE_ERROR_FLAGS_SOFTWARE_ERROR
                     | mavlink.GIMBAL_DEVICE_ERROR_FLAGS_COMMS_ERROR)
MANAGER_MESSAGES = ("GIMBAL_MANAGER_INFORMATION", "GIMBAL_MANAGER_STATUS")
# what a gimbal device must never send (reference §14 A6)
FORBIDDEN_FROM_DEVICE = ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GIMBAL_DEVICE_SET_ATTITUDE")


def yawing_carrier(yaw_amplitude_deg: float = 15.0, yaw_hz: float = 0.05, sway_deg: float = 0.5,
                   yaw0_deg: float = 30.0) -> CarrierMotion:
    """A hovering multicopter slowly sweeping its heading, swaying a little in roll and pitch."""
    return EulerSwayMotion(
        "yawing", roll=[SineAxis(math.radians(sway_deg), 0.25)],
        pitch=[SineAxis(math.radians(0.7 * sway_deg), 0.2, 1.0)],
        yaw=[SineAxis(math.radians(yaw_amplitude_deg), yaw_hz)], yaw0_rad=math.radians(yaw0_deg))


@dataclass(frozen=True)
class Phase:
    kind: str  # "angle" | "rate" | "retract"
    duration_s: float
    earth: bool = False  # yaw frame of the target
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    pitch_rate_dps: float = 0.0
    yaw_rate_dps: float = 0.0

    @property
    def name(self) -> str:
        if self.kind == "angle":
            return "earth" if self.earth else "vehicle"
        return self.kind


class _ErrorStats:
    """Errors of the judged reports: max, RMS, last, the 90th percentile of |error|, the share within 1°."""

    def __init__(self) -> None:
        self.values: list[float] = []
        self.n = 0
        self.sum_sq = 0.0
        self.max_abs = 0.0
        self.last = math.nan
        self.max_at_s = math.nan

    def add(self, x: float, t_s: float) -> None:
        self.n += 1
        self.values.append(x)
        self.sum_sq += x * x
        if abs(x) >= self.max_abs:
            self.max_abs = abs(x)
            self.max_at_s = t_s
        self.last = x

    def as_dict(self) -> dict[str, float | None]:
        if not self.n:
            return {"max_abs": None, "rms": None, "last": None, "max_at_s": None, "p90_abs": None, "within_1deg": None}
        ranked = sorted(abs(v) for v in self.values)
        return {"max_abs": round(self.max_abs, 4), "rms": round(math.sqrt(self.sum_sq / self.n), 4),
                "last": round(self.last, 4), "max_at_s": round(self.max_at_s, 3),
                "p90_abs": round(ranked[min(len(ranked) - 1, int(0.9 * len(ranked)))], 4),
                "within_1deg": round(sum(1 for v in ranked if v <= 1.0) / len(ranked), 3)}


@dataclass
class _PhaseRecord:
    phase: Phase
    start_s: float
    flags_sent: set[int] = field(default_factory=set)
    pitch_err: _ErrorStats = field(default_factory=_ErrorStats)
    yaw_err: _ErrorStats = field(default_factory=_ErrorStats)
    status_flags: set[int] = field(default_factory=set)
    last_reported_deg: tuple[float, float] | None = None
    first_pitch_deg: float | None = None  # the first and last reported pitch in the phase (rate phases)
    last_pitch_deg: float | None = None
    excursions: list[tuple[float, float, float]] = field(default_factory=list)  # (t, pitch, yaw error) > 1°


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, nd)


class AutopilotPeer:
    """The shared core of an autopilot as the gimbal device sees it. Subclasses fill in the policy."""

    peer_name = "autopilot"
    heartbeat_autopilot = mavlink.MAV_AUTOPILOT_GENERIC
    health_timeout_s = 1.0
    traffic_flavour = "generic"  # the non-gimbal traffic it sends (`traffic.AutopilotTraffic`)

    def __init__(self, motion: CarrierMotion, phases: list[Phase], system_id: int = 1,
                 settle_s: float = 2.5) -> None:
        self.motion = motion
        self.phases = phases
        self.system_id = system_id
        self.settle_s = settle_s
        self.truth: CarrierTruth = motion.truth(0.0)
        self.device_compid: int | None = None  # the gimbal we manage, once found
        self.found_s: float | None = None  # device found (answered GIMBAL_DEVICE_INFORMATION)
        self.info: dict[str, Any] | None = None
        self.device_heartbeat: dict[str, int] | None = None
        self.info_requests_sent = 0
        self.acks: dict[str, int] = {}
        self.status_times_s: list[float] = []
        self.failure_flags_seen = 0
        self.frames_seen: dict[str, int] = {"vehicle": 0, "earth": 0, "legacy_vehicle": 0, "legacy_earth": 0}
        self.gimbal_device_ids: set[int] = set()
        self.last_status: dict[str, Any] | None = None
        self._last_failure_flags = 0
        self.failure_changes: list[tuple[float, int]] = []  # (t, failure_flags) at each change
        self.health: list[tuple[float, bool]] = []
        self.manager_announced: dict[str, int] = {}
        self.forbidden_from_device: dict[str, int] = {}
        self.stream_requests: list[dict[str, Any]] = []
        self.setpoints_sent = 0
        self.setpoint_flags: set[int] = set()
        self._setpoint_times: list[float] = []
        self.records: list[_PhaseRecord] = []
        self._next_heartbeat_s = 0.0
        self.done = False
        self.traffic = AutopilotTraffic(self.traffic_flavour, prearm_failure=self.prearm_failure)

    def prearm_failure(self, now_s: float) -> str | None:
        """The failing pre-arm check it reports (ArduPilot repeats it as STATUSTEXT), None when none."""
        return None

    # ------------------------------------------------------------------ helpers for subclasses

    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, self.heartbeat_autopilot,
                                                 mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                                                 mavlink.MAV_STATE_STANDBY, 3)

    def attitude_q(self) -> list[float]:
        t = self.truth
        return list(euler_to_quat(t.roll_rad, t.pitch_rad, t.yaw_rad))

    def earth_yaw_rate_rad_s(self) -> float:
        t = self.truth
        _, q, r = t.rate_body_rad_s
        return (q * math.sin(t.roll_rad) + r * math.cos(t.roll_rad)) / max(math.cos(t.pitch_rad), 1e-3)

    def attitude_message(self, now_s: float) -> Any:
        t = self.truth
        p, q, r = t.rate_body_rad_s
        return mavlink.MAVLink_attitude_message(int(now_s * 1000) & 0xFFFFFFFF, t.roll_rad, t.pitch_rad, t.yaw_rad,
                                                p, q, r)

    def attitude_quaternion_message(self, now_s: float) -> Any:
        p, q, r = self.truth.rate_body_rad_s
        w, x, y, z = self.attitude_q()
        return mavlink.MAVLink_attitude_quaternion_message(int(now_s * 1000) & 0xFFFFFFFF, w, x, y, z, p, q, r)

    # streams: a subclass keeps `intervals_s` / `_next_stream_s` ({msg id: s}) and builds its own messages

    intervals_s: dict[int, float]
    _next_stream_s: dict[int, float]

    def streams_due(self, now_s: float) -> list[Any]:
        """Every stream whose interval has come round, built by `stream_message`."""
        out = []
        for msg_id, interval in self.intervals_s.items():
            if not math.isfinite(interval) or now_s < self._next_stream_s[msg_id]:
                continue
            self._next_stream_s[msg_id] = max(self._next_stream_s[msg_id] + interval, now_s - interval)
            out.append(self.stream_message(msg_id, now_s))
        return out

    def stream_message(self, msg_id: int, now_s: float) -> Any:
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return self.attitude_message(now_s)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return self.attitude_quaternion_message(now_s)
        raise ValueError(f"no stream for message id {msg_id}")

    def current_phase(self, now_s: float) -> _PhaseRecord | None:
        """The running phase once the device is found; None before, and after the last one."""
        if self.found_s is None:
            return None
        starts = [self.found_s]
        for phase in self.phases:
            starts.append(starts[-1] + phase.duration_s)
        for i in range(len(self.phases)):
            if now_s < starts[i + 1]:
                while len(self.records) <= i:
                    k = len(self.records)
                    self.records.append(_PhaseRecord(self.phases[k], starts[k]))
                return self.records[i]
        self.done = True
        return None

    def set_attitude_for(self, phase: Phase, flags_vehicle: int, flags_earth: int, target: tuple[int, int]) -> Any:
        """GIMBAL_DEVICE_SET_ATTITUDE for a phase, with this autopilot's flags."""
        flags = flags_earth if phase.earth else flags_vehicle
        if phase.kind == "retract":
            return mavlink.MAVLink_gimbal_device_set_attitude_message(
                target[0], target[1], mavlink.GIMBAL_DEVICE_FLAGS_RETRACT, [NAN] * 4, 0.0, 0.0, 0.0)
        if phase.kind == "rate":
            return mavlink.MAVLink_gimbal_device_set_attitude_message(
                target[0], target[1], flags, [NAN] * 4, 0.0, math.radians(phase.pitch_rate_dps),
                math.radians(phase.yaw_rate_dps))
        q = list(euler_to_quat(0.0, math.radians(phase.pitch_deg), math.radians(phase.yaw_deg)))
        return mavlink.MAVLink_gimbal_device_set_attitude_message(target[0], target[1], flags, q, NAN, NAN, NAN)

    def note_setpoint(self, msg: Any, now_s: float, record: _PhaseRecord) -> None:
        self.setpoints_sent += 1
        self.setpoint_flags.add(msg.flags)
        record.flags_sent.add(msg.flags)
        self._setpoint_times.append(now_s)

    # ------------------------------------------------------------------ the core

    def reported_angles(self, msg: Any) -> tuple[float, float, float]:
        """(pitch, vehicle-relative yaw, earth yaw) in rad as this autopilot reads a 285; subclasses."""
        raise NotImplementedError

    def healthy(self, now_s: float) -> bool:
        if self.found_s is None or not self.status_times_s:
            return False
        if now_s - self.status_times_s[-1] > self.health_timeout_s:
            return False
        return not self._last_failure_flags & CRITICAL_FAILURES

    def from_device(self, msg: Any) -> bool:
        return msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == (self.device_compid or GIMBAL_COMPID)

    def handle(self, msg: Any, now_s: float) -> list[Any]:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and src[1] != mavlink.MAV_COMP_ID_AUTOPILOT1 and self.device_heartbeat is None \
                and msg.type == mavlink.MAV_TYPE_GIMBAL:
            self.device_heartbeat = {"sysid": src[0], "compid": src[1], "type": msg.type,
                                     "autopilot": msg.autopilot, "system_status": msg.system_status,
                                     "t_s": round(now_s, 3)}
        if kind in MANAGER_MESSAGES and src[1] != mavlink.MAV_COMP_ID_AUTOPILOT1:
            self.manager_announced[kind] = self.manager_announced.get(kind, 0) + 1
        if kind in FORBIDDEN_FROM_DEVICE and src[1] != mavlink.MAV_COMP_ID_AUTOPILOT1:
            self.forbidden_from_device[kind] = self.forbidden_from_device.get(kind, 0) + 1
        if kind == "COMMAND_ACK":
            key = f"{msg.command}:{msg.result}"
            self.acks[key] = self.acks.get(key, 0) + 1
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS" and self.from_device(msg):
            self._on_status(msg, now_s)
        return self.handle_more(msg, now_s)

    def handle_more(self, msg: Any, now_s: float) -> list[Any]:
        return []

    def _on_status(self, msg: Any, now_s: float) -> None:
        self.status_times_s.append(now_s)
        self.failure_flags_seen |= msg.failure_flags
        if msg.failure_flags != self._last_failure_flags and len(self.failure_changes) < 20:
            self.failure_changes.append((round(now_s, 3), msg.failure_flags))
        self._last_failure_flags = msg.failure_flags
        self.gimbal_device_ids.add(msg.gimbal_device_id)
        f = msg.flags
        if f & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
            self.frames_seen["vehicle"] += 1
        elif f & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
            self.frames_seen["earth"] += 1
        elif f & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK:
            self.frames_seen["legacy_earth"] += 1
        else:
            self.frames_seen["legacy_vehicle"] += 1
        pitch, yaw_vehicle, yaw_earth = self.reported_angles(msg)
        roll = quat_to_euler(tuple(msg.q))[0]  # type: ignore[arg-type]
        self.last_status = {"t_s": round(now_s, 3), "flags": f, "failure_flags": msg.failure_flags,
                            "roll_deg": _r(math.degrees(roll)), "pitch_deg": _r(math.degrees(pitch)),
                            "yaw_vehicle_deg": _r(math.degrees(yaw_vehicle)),
                            "yaw_earth_deg": _r(math.degrees(yaw_earth)),
                            "delta_yaw_deg": _r(math.degrees(msg.delta_yaw)),
                            "vehicle_yaw_deg": _r(math.degrees(self.truth.yaw_rad)),
                            "gimbal_device_id": msg.gimbal_device_id}
        record = self.current_phase(now_s)
        if record is None:
            return
        record.status_flags.add(f)
        if record.first_pitch_deg is None:
            record.first_pitch_deg = math.degrees(pitch)
        record.last_pitch_deg = math.degrees(pitch)
        phase = record.phase
        if phase.kind != "angle" or now_s < record.start_s + self.settle_s:
            return
        err_pitch = math.degrees(pitch) - phase.pitch_deg
        yaw = yaw_earth if phase.earth else yaw_vehicle
        err_yaw = math.degrees(wrap_pi(yaw - math.radians(phase.yaw_deg)))
        record.pitch_err.add(err_pitch, now_s)
        record.yaw_err.add(err_yaw, now_s)
        if max(abs(err_pitch), abs(err_yaw)) > 1.0 and len(record.excursions) < 20:
            record.excursions.append((round(now_s, 3), round(err_pitch, 3), round(err_yaw, 3)))
        record.last_reported_deg = (math.degrees(pitch), math.degrees(yaw))

    def tick(self, now_s: float) -> list[Any]:
        self.truth = self.motion.truth(now_s)
        out: list[Any] = []
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s += 1.0
            out.append(self.heartbeat())
        healthy = self.healthy(now_s)
        if not self.health or self.health[-1][1] != healthy:
            self.health.append((round(now_s, 3), healthy))
        out += self.tick_more(now_s)
        out += self.traffic.tick(now_s)
        return out

    def tick_more(self, now_s: float) -> list[Any]:
        return []

    # ------------------------------------------------------------------ the report

    @staticmethod
    def _rate(times: list[float]) -> float | None:
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else None

    def report(self, now_s: float) -> dict[str, Any]:
        times = self.status_times_s
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        after_found = [t for t in times if self.found_s is not None and t >= self.found_s]
        unhealthy_after_found = [t for t, ok in self.health if not ok and self.found_s is not None
                                 and t > self.found_s and any(ok2 for t2, ok2 in self.health if t2 <= t)]
        return {
            "peer": self.peer_name,
            "ran_s": round(now_s, 3),
            "device": {"found_s": _r(self.found_s), "compid": self.device_compid, "heartbeat": self.device_heartbeat,
                       "information": self.info},
            "info_requests_sent": self.info_requests_sent,
            "acks_received": self.acks,
            "health": {"transitions": self.health, "healthy_at_end": self.healthy(now_s),
                       "lost_after_healthy": len(unhealthy_after_found)},
            "attitude_status": {"count": len(times), "rate_hz": _r(self._rate(after_found), 2),
                                "max_gap_s": _r(max(gaps), 3) if gaps else None,
                                "failure_flags_seen": self.failure_flags_seen,
                                "failure_flag_changes": self.failure_changes, "frames_seen": self.frames_seen,
                                "gimbal_device_ids": sorted(self.gimbal_device_ids), "last": self.last_status},
            "setpoints_sent": {"count": self.setpoints_sent, "rate_hz": _r(self._rate(self._setpoint_times), 2),
                               "flags": sorted(self.setpoint_flags)},
            "stream_requests_received": self.stream_requests,
            "manager_announced_by_device": self.manager_announced,
            "forbidden_from_device": self.forbidden_from_device,
            "phases": [{"name": r.phase.name, "kind": r.phase.kind, "start_s": round(r.start_s, 3),
                        "target": {"pitch_deg": r.phase.pitch_deg, "yaw_deg": r.phase.yaw_deg,
                                   "yaw_frame": "earth" if r.phase.earth else "vehicle"},
                        "flags_sent": sorted(r.flags_sent), "status_flags": sorted(r.status_flags),
                        "samples": r.pitch_err.n, "pitch_error_deg": r.pitch_err.as_dict(),
                        "yaw_error_deg": r.yaw_err.as_dict(),
                        "last_reported_deg": None if r.last_reported_deg is None
                        else [round(v, 3) for v in r.last_reported_deg],
                        "reported_pitch_first_last_deg": [_r(r.first_pitch_deg), _r(r.last_pitch_deg)],
                        "excursions_over_1deg": r.excursions}
                       for r in self.records],
            "completed": self.done,
            "other_traffic_sent": self.traffic.sent,
        }


# ---------------------------------------------------------------------- the shell


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="CONNECTION",
                   help="pymavlink connection string to the gimbal (e.g. udpout:127.0.0.1:14560)")
    p.add_argument("--duration", type=float, default=30.0, metavar="S",
                   help="run at most this long (default 30); ends earlier once the plan is done")
    p.add_argument("--sysid", type=int, default=1, help="our MAVLink system id (default 1)")
    p.add_argument("--pitch", type=float, default=-30.0, metavar="DEG", help="target pitch (default -30)")
    p.add_argument("--yaw", type=float, default=20.0, metavar="DEG", help="target yaw (default 20)")
    p.add_argument("--yaw-frame", default="vehicle,earth", metavar="LIST",
                   help="comma list of target frames held in turn, vehicle and/or earth (default vehicle,earth)")
    p.add_argument("--phase-s", type=float, default=6.0, metavar="S", help="seconds per target frame (default 6)")
    p.add_argument("--settle-s", type=float, default=2.5, metavar="S",
                   help="errors are judged from this long into each phase (default 2.5)")
    p.add_argument("--rate-s", type=float, default=0.0, metavar="S",
                   help="then a rate phase (pitch +5°/s, NaN quaternion) this long (default 0: none)")
    p.add_argument("--retract-s", type=float, default=0.0, metavar="S",
                   help="then a RETRACT phase this long (default 0: none)")
    p.add_argument("--yaw-sweep", default="15:0.05", metavar="DEG:HZ",
                   help="carrier heading sweep amplitude and frequency (default 15:0.05, peak 4.7°/s)")
    p.add_argument("--sway-deg", type=float, default=0.5, help="carrier roll sway amplitude (default 0.5)")


def phases_from_args(args: argparse.Namespace) -> list[Phase]:
    frames = [f.strip() for f in args.yaw_frame.split(",") if f.strip()]
    bad = [f for f in frames if f not in ("vehicle", "earth")]
    if bad or not frames:
        raise ValueError(f"--yaw-frame: {','.join(bad) or 'empty'} (allowed: vehicle, earth)")
    phases = [Phase("angle", args.phase_s, f == "earth", args.pitch, args.yaw) for f in frames]
    if args.rate_s > 0:
        phases.append(Phase("rate", args.rate_s, False, pitch_rate_dps=5.0))
    if args.retract_s > 0:
        phases.append(Phase("retract", args.retract_s))
    return phases


def motion_from_args(args: argparse.Namespace) -> CarrierMotion:
    try:
        amp, hz = (float(x) for x in args.yaw_sweep.split(":"))
    except ValueError:
        raise ValueError(f"--yaw-sweep {args.yaw_sweep!r}: expected DEG:HZ") from None
    return yawing_carrier(amp, hz, args.sway_deg)


def run_peer(peer: AutopilotPeer, connection: str, duration_s: float, period_s: float = 0.002) -> dict[str, Any]:
    """Move the peer's messages over `connection` in wall-clock time; return its report."""
    conn = mavutil.mavlink_connection(connection, source_system=peer.system_id,
                                      source_component=mavlink.MAV_COMP_ID_AUTOPILOT1)
    forwarding = ForwardingEncoder()

    def send(out: Any) -> None:
        if isinstance(out, Forwarded):
            conn.write(forwarding.frame(out))
        else:
            conn.mav.send(out)

    t0 = time.monotonic()
    now = 0.0
    try:
        while now < duration_s and not peer.done:
            now = time.monotonic() - t0
            while True:
                msg = conn.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    continue
                for out in peer.handle(msg, now):
                    send(out)
            for out in peer.tick(now):
                send(out)
            time.sleep(period_s)
    finally:
        conn.close()
    return peer.report(time.monotonic() - t0)


def main_for(peer_factory: Any, description: str, add_arguments: Any, argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=description)
    add_common_arguments(p)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        peer = peer_factory(args, motion_from_args(args), phases_from_args(args))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        report = run_peer(peer, args.connect, args.duration)
    except (OSError, ValueError, OverflowError) as exc:
        print(f"error: cannot open '{args.connect}': {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps(report, allow_nan=False, default=str), flush=True)
    return 0
