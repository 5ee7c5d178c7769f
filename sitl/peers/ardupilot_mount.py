"""ArduPilot Copter with the AP_Mount MAVLink backend (MNT1_TYPE 6), as the gimbal device sees it.

    python -m sitl.peers.ardupilot_mount --connect udpout:127.0.0.1:14560 [--search-after 10] ...

Behaviour on the wire (reference §10.2, AP_Mount_MAVLink.cpp / AP_Mount_Gremsy.cpp):

* HEARTBEAT 1 Hz from (sysid, 1): MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA.
* `find_gimbal()`: nothing for the first `--search-after` seconds after boot (10 s in ArduPilot); then the
  gimbal is the component that sent a HEARTBEAT with MAV_TYPE_GIMBAL and compid 154 from our sysid
  (the routing table); to it, every 1 s, COMMAND_LONG MAV_CMD_REQUEST_MESSAGE(283) (params 2-7 zero,
  confirmation 0) until a GIMBAL_DEVICE_INFORMATION from exactly (sysid, 154) arrives ("Mount: vendor
  model fw:a.b.c.d").
* Then it sets its own AUTOPILOT_STATE_FOR_GIMBAL_DEVICE stream on that link to 50 Hz and sends
  GIMBAL_DEVICE_SET_ATTITUDE every mount update (50 Hz): angles as a quaternion with NaN rates, flags
  0 for a body-frame (vehicle) yaw target and ROLL_LOCK|PITCH_LOCK|YAW_LOCK = 28 for an earth-frame one
  (the quaternion's yaw is then earth-relative); rates with a NaN quaternion; RETRACT as flags 1, NaN
  quaternion, zero rates.
* No ATTITUDE / ATTITUDE_QUATERNION on the port unless asked: MAV_CMD_SET_MESSAGE_INTERVAL for 30, 31
  or 286 is ACCEPTED and honoured (−1 stops, 0 = default), anything else DENIED.
* `healthy()`: device information received, a GIMBAL_DEVICE_ATTITUDE_STATUS from (sysid, 154) within
  the last 1 s, and none of the ENCODER/POWER/MOTOR/SOFTWARE/COMMS failure flags ("Mount: not healthy"
  pre-arm failure otherwise).
* It reads the status quaternion's yaw as body-frame yaw whatever the flags say: earth yaw = that + the
  vehicle's own yaw.
* Besides, what ArduPilot sends every link (`traffic.AutopilotTraffic`, flavour ``ardupilot``): boot
  STATUSTEXTs, "PreArm: Mount: not healthy" every 2.5 s until the mount is healthy, the "Mount: …"
  announcement, PARAM_VALUE broadcasts, TIMESYNC, HOME_POSITION / GPS_GLOBAL_ORIGIN, and what the
  ground station broadcasts.

At the end it prints one JSON report (see `sitl.peers.common.AutopilotPeer.report`).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from mavgimbal.mavlink_dialect import NAN, mavlink
from mavgimbal.rotations import quat_to_euler, wrap_pi
from sitl.motion import CarrierMotion
from sitl.peers.common import GIMBAL_COMPID, AutopilotPeer, Phase, main_for

UPDATE_PERIOD_S = 0.02  # AP_MOUNT_UPDATE_DT: the mount library runs at 50 Hz
ATTITUDE_INTERVAL_US = 20000  # AP_MOUNT_MAVLINK_ATTITUDE_INTERVAL_US
DEVINFO_REQUEST_PERIOD_S = 1.0
SEARCH_STOP_S = 60.0  # stops searching after this once armed (we are never armed here)
STREAMABLE = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
              mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE)
FLAGS_BODY_FRAME = 0
FLAGS_EARTH_FRAME = (mavlink.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                     | mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)


class ArduPilotMount(AutopilotPeer):
    peer_name = "ardupilot"
    heartbeat_autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    traffic_flavour = "ardupilot"

    def __init__(self, motion: CarrierMotion, phases: list[Phase], system_id: int = 1, settle_s: float = 2.5,
                 search_after_s: float = 10.0) -> None:
        super().__init__(motion, phases, system_id, settle_s)
        self.search_after_s = search_after_s
        self.link_found_s: float | None = None  # gimbal seen in the routing table
        self.statustext: list[str] = []
        self._routing: set[tuple[int, int]] = set()  # (sysid, compid) that heartbeat as MAV_TYPE_GIMBAL
        self._last_devinfo_req_s = -math.inf
        self._next_update_s = 0.0
        self.intervals_s: dict[int, float] = dict.fromkeys(STREAMABLE, math.inf)
        self._next_stream_s: dict[int, float] = dict.fromkeys(STREAMABLE, 0.0)

    # ------------------------------------------------------------------ receive

    def handle_more(self, msg: Any, now_s: float) -> list[Any]:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GIMBAL:
            self._routing.add(src)
        elif kind == "GIMBAL_DEVICE_INFORMATION" and self.device_compid is not None \
                and src == (self.system_id, self.device_compid) and self.found_s is None:
            fw = msg.firmware_version
            self.info = {"vendor": msg.vendor_name, "model": msg.model_name, "firmware_version": fw,
                         "cap_flags": msg.cap_flags, "cap_flags2": msg.cap_flags2,
                         "gimbal_device_id": msg.gimbal_device_id,
                         "pitch_limits_deg": [round(math.degrees(v), 2) for v in (msg.pitch_min, msg.pitch_max)],
                         "yaw_limits_deg": [round(math.degrees(v), 2) for v in (msg.yaw_min, msg.yaw_max)]}
            text = (f"Mount: {msg.vendor_name} {msg.model_name} fw:{fw & 0xFF}.{(fw >> 8) & 0xFF}."
                    f"{(fw >> 16) & 0xFF}.{(fw >> 24) & 0xFF}")
            self.statustext.append(text)
            self.found_s = now_s
            # start_sending_attitude_to_gimbal(): our own stream, set locally, always accepted
            self.intervals_s[mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE] = ATTITUDE_INTERVAL_US * 1e-6
            return [self.traffic.statustext(text)]  # sent to every link, the gimbal's too
        elif kind == "COMMAND_LONG" and msg.target_system in (0, self.system_id) \
                and msg.target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1):
            return self._command(msg, now_s)
        return []

    def _command(self, msg: Any, now_s: float) -> list[Any]:
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        else:
            msg_id = int(msg.param1) if math.isfinite(msg.param1) else -1
            interval_us = msg.param2
            if msg_id in STREAMABLE:
                if interval_us < 0:
                    self.intervals_s[msg_id] = math.inf
                elif interval_us == 0:  # default: 286 at 50 Hz once initialised, the others off
                    on = msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE and self.found_s
                    self.intervals_s[msg_id] = ATTITUDE_INTERVAL_US * 1e-6 if on else math.inf
                else:
                    self.intervals_s[msg_id] = max(interval_us * 1e-6, 0.0025)
                self._next_stream_s[msg_id] = now_s
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
            self.stream_requests.append({"t_s": round(now_s, 3), "msg_id": msg_id, "interval_us": interval_us,
                                         "from": [msg.get_srcSystem(), msg.get_srcComponent()], "result": result})
        return [mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent())]

    def prearm_failure(self, now_s: float) -> str | None:
        return None if self.healthy(now_s) else "Mount: not healthy"

    def reported_angles(self, msg: Any) -> tuple[float, float, float]:
        # AP_Mount_Backend: the device quaternion's yaw is body-frame yaw; yaw_ef = yaw_bf + ahrs yaw
        _, pitch, yaw_bf = quat_to_euler(tuple(msg.q))  # type: ignore[arg-type]
        return pitch, yaw_bf, wrap_pi(yaw_bf + self.truth.yaw_rad)

    # ------------------------------------------------------------------ send

    def _find_gimbal(self, now_s: float) -> list[Any]:
        if now_s < self.search_after_s:
            return []
        if self.device_compid is None:
            if (self.system_id, GIMBAL_COMPID) not in self._routing:
                return []
            self.device_compid = GIMBAL_COMPID
            self.link_found_s = now_s
        if now_s - self._last_devinfo_req_s > DEVINFO_REQUEST_PERIOD_S:
            self._last_devinfo_req_s = now_s
            self.info_requests_sent += 1
            return [mavlink.MAVLink_command_long_message(
                self.system_id, self.device_compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                float(mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION), 0, 0, 0, 0, 0, 0)]
        return []

    def stream_message(self, msg_id: int, now_s: float) -> Any:
        if msg_id != mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE:
            return super().stream_message(msg_id, now_s)
        return mavlink.MAVLink_autopilot_state_for_gimbal_device_message(
            self.system_id, self.device_compid or GIMBAL_COMPID, int(now_s * 1e6), self.attitude_q(), 0,
            0.0, 0.0, 0.0, 0, NAN,
            mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT,
            mavlink.MAV_LANDED_STATE_IN_AIR, self.earth_yaw_rate_rad_s() or 1e-5)

    def tick_more(self, now_s: float) -> list[Any]:
        out = self.streams_due(now_s)
        if now_s < self._next_update_s:
            return out
        self._next_update_s = max(self._next_update_s + UPDATE_PERIOD_S, now_s - UPDATE_PERIOD_S)
        if self.found_s is None:
            return out + self._find_gimbal(now_s)
        record = self.current_phase(now_s)
        if record is None or self.device_compid is None:
            return out
        msg = self.set_attitude_for(record.phase, FLAGS_BODY_FRAME, FLAGS_EARTH_FRAME,
                                    (self.system_id, self.device_compid))
        self.note_setpoint(msg, now_s, record)
        return out + [msg]

    def report(self, now_s: float) -> dict[str, Any]:
        out = super().report(now_s)
        out["gimbal_link_found_s"] = None if self.link_found_s is None else round(self.link_found_s, 3)
        out["search_after_s"] = self.search_after_s
        out["statustext"] = self.statustext
        return out


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--search-after", type=float, default=10.0, metavar="S",
                   help="find_gimbal() waits this long after boot (ArduPilot: 10 s; default 10)")


def _factory(args: argparse.Namespace, motion: CarrierMotion, phases: list[Phase]) -> ArduPilotMount:
    return ArduPilotMount(motion, phases, args.sysid, args.settle_s, args.search_after)


def main(argv: list[str] | None = None) -> int:
    return main_for(_factory, "Play ArduPilot Copter with MNT1_TYPE 6 (AP_Mount MAVLink backend) for a "
                    "MAVLink gimbal device; print what it observed as one JSON line.", _arguments, argv)


if __name__ == "__main__":
    raise SystemExit(main())
