"""PX4's gimbal module as manager of a MAVLink gimbal device (MNT_MODE_IN 4, MNT_MODE_OUT 2).

    python -m sitl.peers.px4_gimbal --connect udpout:127.0.0.1:14560 [--link-mode gimbal|onboard] ...

Behaviour on the wire (reference §10.1, src/modules/gimbal/output_mavlink.cpp, src/modules/mavlink):

* HEARTBEAT 1 Hz from (sysid, 1): MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4.
* Until a device is found: every 1 s MAV_CMD_REQUEST_MESSAGE(283) **broadcast** (target 0/0); the device
  id is the sender compid of the first GIMBAL_DEVICE_INFORMATION.
* Then GIMBAL_DEVICE_SET_ATTITUDE to (MNT_MAV_SYSID, device compid) from every gimbal-module loop (50 Hz),
  rate-limited by the link's stream: 20 Hz on a GIMBAL-mode link (`MAV_x_MODE` Gimbal, the default
  here), 5 Hz on NORMAL/ONBOARD links. Flags: ROLL_LOCK|PITCH_LOCK, + YAW_LOCK for an absolute (earth)
  yaw target; since PR #27198 also YAW_IN_VEHICLE_FRAME / YAW_IN_EARTH_FRAME (44 / 92; `--flags old`
  sends 12 / 28). The quaternion carries the target as PX4 holds it (earth yaw when absolute); rate
  targets go with a NaN quaternion; retract as RETRACT.
* Link streams: GIMBAL mode: AUTOPILOT_STATE_FOR_GIMBAL_DEVICE 20 Hz (target 0/0), and the receiver
  handles only HEARTBEAT, 282, 288, 283 and 285 — commands from the gimbal (SET_MESSAGE_INTERVAL) are not
  handled. ONBOARD mode: ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz, GIMBAL_MANAGER_STATUS 0.5 Hz, no 286
  unless asked with SET_MESSAGE_INTERVAL (ACCEPTED and honoured for any stream it has).
* GIMBAL_DEVICE_ATTITUDE_STATUS from the device is read by its flags (§7.2): vehicle frame (with
  delta_yaw when given, else the vehicle's own yaw) or earth frame.
* Besides (`traffic.AutopilotTraffic`, flavour ``px4``): MISSION_CURRENT at 1 Hz and what the ground
  station broadcasts (its HEARTBEAT, a REQUEST_MESSAGE to target 0), routed to every link.

At the end it prints one JSON report (see `sitl.peers.common.AutopilotPeer.report`).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.rotations import quat_to_euler, wrap_pi
from sitl.motion import CarrierMotion
from sitl.peers.common import AutopilotPeer, Phase, main_for

GIMBAL_LOOP_PERIOD_S = 0.02
DEVINFO_REQUEST_PERIOD_S = 1.0
SET_ATTITUDE_HZ = {"gimbal": 20.0, "onboard": 5.0}
DEFAULT_STREAMS_HZ = {
    "gimbal": {mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE: 20.0},
    "onboard": {mavlink.MAVLINK_MSG_ID_ATTITUDE: 100.0, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
                mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS: 0.5},
}
STREAMABLE = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
              mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE, mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS)
_LOCKS = mavlink.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
FLAGS = {
    "new": (_LOCKS | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
            _LOCKS | mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME),
    "old": (_LOCKS, _LOCKS | mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK),
}


class Px4GimbalModule(AutopilotPeer):
    peer_name = "px4"
    heartbeat_autopilot = mavlink.MAV_AUTOPILOT_PX4
    traffic_flavour = "px4"

    def __init__(self, motion: CarrierMotion, phases: list[Phase], system_id: int = 1, settle_s: float = 2.5,
                 link_mode: str = "gimbal", flags_revision: str = "new") -> None:
        super().__init__(motion, phases, system_id, settle_s)
        if link_mode not in SET_ATTITUDE_HZ:
            raise ValueError(f"link mode {link_mode!r} (allowed: gimbal, onboard)")
        if flags_revision not in FLAGS:
            raise ValueError(f"flags revision {flags_revision!r} (allowed: new, old)")
        self.link_mode = link_mode
        self.flags_vehicle, self.flags_earth = FLAGS[flags_revision]
        self.flags_revision = flags_revision
        self.intervals_s: dict[int, float] = dict.fromkeys(STREAMABLE, math.inf)
        for msg_id, hz in DEFAULT_STREAMS_HZ[link_mode].items():
            self.intervals_s[msg_id] = 1.0 / hz
        self._next_stream_s: dict[int, float] = dict.fromkeys(STREAMABLE, 0.0)
        self._last_devinfo_req_s = -math.inf
        self._next_loop_s = 0.0
        self._set_attitude_period_s = 1.0 / SET_ATTITUDE_HZ[link_mode]
        self._next_set_attitude_s = 0.0
        self.commands_ignored = 0

    # ------------------------------------------------------------------ receive

    def handle_more(self, msg: Any, now_s: float) -> list[Any]:
        kind = msg.get_type()
        if kind == "GIMBAL_DEVICE_INFORMATION" and self.device_compid is None \
                and msg.get_srcSystem() == self.system_id:
            # mavlink_receiver: gimbal_device_id = msg->compid of the first answer
            self.device_compid = msg.get_srcComponent()
            self.found_s = now_s
            self.info = {"vendor": msg.vendor_name, "model": msg.model_name, "firmware_version": msg.firmware_version,
                         "cap_flags": msg.cap_flags, "cap_flags2": msg.cap_flags2,
                         "gimbal_device_id": msg.gimbal_device_id}
        elif kind in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system in (0, self.system_id) \
                and msg.target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1):
            if self.link_mode == "gimbal":  # handle_messages_in_gimbal_mode(): commands are not handled
                self.commands_ignored += 1
                if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.stream_requests.append({"t_s": round(now_s, 3), "msg_id": int(msg.param1),
                                                 "interval_us": msg.param2, "result": None})
                return []
            return self._command(msg, now_s)
        return []

    def _command(self, msg: Any, now_s: float) -> list[Any]:
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(msg.param1) if math.isfinite(msg.param1) else -1
            interval_us = msg.param2
            if msg_id in STREAMABLE:
                if interval_us < 0:
                    self.intervals_s[msg_id] = math.inf
                elif interval_us == 0:
                    hz = DEFAULT_STREAMS_HZ[self.link_mode].get(msg_id)
                    self.intervals_s[msg_id] = 1.0 / hz if hz else math.inf
                else:
                    self.intervals_s[msg_id] = max(interval_us * 1e-6, 0.0025)
                self._next_stream_s[msg_id] = now_s
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
            self.stream_requests.append({"t_s": round(now_s, 3), "msg_id": msg_id, "interval_us": interval_us,
                                         "result": result})
        return [mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent())]

    def reported_angles(self, msg: Any) -> tuple[float, float, float]:
        _, pitch, yaw = quat_to_euler(tuple(msg.q))  # type: ignore[arg-type]
        f = msg.flags
        earth = bool(f & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) if f & (
            mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) \
            else bool(f & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        heading = msg.delta_yaw if math.isfinite(msg.delta_yaw) else self.truth.yaw_rad
        if earth:
            return pitch, wrap_pi(yaw - heading), yaw
        return pitch, yaw, wrap_pi(yaw + heading)

    # ------------------------------------------------------------------ send

    def stream_message(self, msg_id: int, now_s: float) -> Any:
        if msg_id == mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS:
            # PX4's own manager status: device id = the device's compid, nobody in control
            return mavlink.MAVLink_gimbal_manager_status_message(
                int(now_s * 1000) & 0xFFFFFFFF, _LOCKS, self.device_compid or 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE:
            # streams/AUTOPILOT_STATE_FOR_GIMBAL_DEVICE.hpp: targets 0/0, the extension not filled
            return mavlink.MAVLink_autopilot_state_for_gimbal_device_message(
                0, 0, int(now_s * 1e6), self.attitude_q(), 0, 0.0, 0.0, 0.0, 0, 0.0,
                mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ,
                mavlink.MAV_LANDED_STATE_IN_AIR, 0.0)
        return super().stream_message(msg_id, now_s)

    def tick_more(self, now_s: float) -> list[Any]:
        out = self.streams_due(now_s)
        if now_s < self._next_loop_s:
            return out
        self._next_loop_s = max(self._next_loop_s + GIMBAL_LOOP_PERIOD_S, now_s - GIMBAL_LOOP_PERIOD_S)
        if self.device_compid is None:
            if now_s - self._last_devinfo_req_s >= DEVINFO_REQUEST_PERIOD_S:
                self._last_devinfo_req_s = now_s
                self.info_requests_sent += 1
                out.append(mavlink.MAVLink_command_long_message(
                    0, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                    float(mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION), 0, 0, 0, 0, 0, 0))
            return out
        record = self.current_phase(now_s)
        if record is None or now_s < self._next_set_attitude_s:
            return out
        self._next_set_attitude_s = max(self._next_set_attitude_s + self._set_attitude_period_s,
                                        now_s - self._set_attitude_period_s)
        msg = self.set_attitude_for(record.phase, self.flags_vehicle, self.flags_earth,
                                    (self.system_id, self.device_compid))
        self.note_setpoint(msg, now_s, record)
        return out + [msg]

    def report(self, now_s: float) -> dict[str, Any]:
        out = super().report(now_s)
        out["link_mode"] = self.link_mode
        out["flags_revision"] = self.flags_revision
        out["commands_ignored_on_gimbal_link"] = self.commands_ignored
        return out


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link-mode", choices=("gimbal", "onboard"), default="gimbal",
                   help="MAV_x_MODE of the gimbal's link: gimbal (286 and 284 at 20 Hz) or onboard (ATTITUDE, "
                   "284 at 5 Hz, no 286 unless asked); default gimbal")
    p.add_argument("--flags", choices=("new", "old"), default="new",
                   help="GIMBAL_DEVICE_SET_ATTITUDE flags: new = with frame flags (44/92, PX4 after PR #27198), "
                   "old = 12/28; default new")


def _factory(args: argparse.Namespace, motion: CarrierMotion, phases: list[Phase]) -> Px4GimbalModule:
    return Px4GimbalModule(motion, phases, args.sysid, args.settle_s, args.link_mode, args.flags)


def main(argv: list[str] | None = None) -> int:
    return main_for(_factory, "Play PX4's gimbal module (MNT_MODE_IN 4, MNT_MODE_OUT 2) for a MAVLink gimbal "
                    "device; print what it observed as one JSON line.", _arguments, argv)


if __name__ == "__main__":
    raise SystemExit(main())
