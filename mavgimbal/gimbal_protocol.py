"""Gimbal Protocol v2 as a pure state machine: MAVLink messages in, actions and messages out, no I/O.

Three operating modes (docs/protocol.md, reference §1.3):

* **A** `ProtocolMode.STANDALONE` — we are gimbal manager *and* device in one component (compid 154):
  answer 280/283, stream 281 (5 Hz) and 285 (10 Hz), arbitrate control (1001), accept 1000, 282,
  287, 288, ROI (195/197).
* **B** `ProtocolMode.DEVICE` — a device behind the autopilot's manager (PX4 ``MNT_MODE_OUT=2``,
  ArduPilot ``MNT1_TYPE=6``): answer 283, stream 285 in the vehicle frame, execute
  GIMBAL_DEVICE_SET_ATTITUDE (284) from the configured manager only; never answer as a manager.
* **C** `ProtocolMode.MANAGER_WITH_PX4_CLIENT` — as A, with PX4 ``MNT_MODE_OUT=3`` as a client that
  acquires control and streams 287; PX4 "releases" with −2, which (only in this mode, by default) is
  honoured as a release when the sender is the current primary.

`handle(msg, now_s, link_name)` returns `Outgoing` items: a reply goes back on the link it came from,
a broadcast (``link=None``) on every link. `tick(now_s, state)` produces the status streams.
`setpoint` is what the stabilizer should do now.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mavgimbal import __version__
from mavgimbal.link import euler_to_quat, quat_to_euler
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.schema import Key, Section, defaults
from mavgimbal.types import GimbalDeviceError, GimbalSetpoint, GimbalState, SetpointMode, VehicleState, YawFrame
from mavgimbal.vehicle import Identity

log = logging.getLogger("mavgimbal.protocol")

NAN = float("nan")
DEG = math.pi / 180.0
TWO_PI = 2.0 * math.pi


class ProtocolMode(enum.Enum):
    STANDALONE = "standalone"  # A: manager + device
    DEVICE = "device"  # B: device behind the autopilot's manager
    MANAGER_WITH_PX4_CLIENT = "manager"  # C: manager, PX4 MNT_MODE_OUT=3 is a client


CONFIG: Section = {
    "mode": Key("standalone", "operating mode: standalone (A: manager + device), device (B: behind "
                "PX4's or ArduPilot's gimbal manager), manager (C: manager, PX4 MNT_MODE_OUT=3 as its "
                "client)", choices=tuple(m.value for m in ProtocolMode)),
    "device_id_encoding": Key("own_compid", "gimbal_device_id in manager messages: own_compid (E1: "
                              "advertise our compid, device messages say 0) or small_id (E2: "
                              "advertise small_device_id in both; mode B always uses 0)",
                              choices=("own_compid", "small_id")),
    "small_device_id": Key(1, "the id advertised with device_id_encoding small_id", min=1, max=6),
    "has_retract": Key(False, "the mechanics have a retracted position (advertised as HAS_RETRACT)"),
    "earth_frame_yaw": Key(True, "offer heading lock / earth-frame yaw (needs the vehicle heading)"),
    "roi": Key(True, "point at a location (MAV_CMD_DO_SET_ROI_LOCATION); needs GLOBAL_POSITION_INT"),
    "vendor_name": Key("mavgimbal", "GIMBAL_DEVICE_INFORMATION.vendor_name (ASCII, <= 31 chars)"),
    "model_name": Key("2-axis IMU gimbal", "GIMBAL_DEVICE_INFORMATION.model_name (ASCII, <= 31)"),
    "custom_name": Key("", "GIMBAL_DEVICE_INFORMATION.custom_name (ASCII, <= 31)"),
    "hardware_version": Key(1, "hardware version (major)", min=0, max=255),
    "uid": Key(0, "hardware UID (0 = unknown)", min=0),
    "status_rate_hz": Key(10.0, "default rate of GIMBAL_DEVICE_ATTITUDE_STATUS (SET_MESSAGE_INTERVAL "
                          "changes it at run time)", float, min=1.0, max=50.0),
    "manager_status_rate_hz": Key(5.0, "default rate of GIMBAL_MANAGER_STATUS (modes A and C)", float,
                                  min=0.2, max=50.0),
    "stream_timeout_s": Key(1.0, "rates from streamed setpoints (282/287/288/284) stop after this "
                            "long without a refresh", min=0.1, max=10.0),
    "no_manager_timeout_s": Key(5.0, "mode B: report NO_MANAGER after this long without 284",
                                min=0.5, max=60.0),
    "manager_system_id": Key(0, "mode B: system id of the manager (0 = our own)", min=0, max=255),
    "manager_component_id": Key(1, "mode B: component id of the manager (1 = autopilot)", min=1,
                                max=255),
    "status_yaw_frame": Key("auto", "frame of the attitude in 285: auto (A/C: the setpoint's frame; "
                            "B: vehicle, which ArduPilot requires), vehicle, earth",
                            choices=("auto", "vehicle", "earth")),
    "minus2_releases": Key(None, "CONFIGURE -2 from the current primary releases control (PX4's "
                           "MNT_MODE_OUT=3 client does that); null = only in mode C", kind=bool,
                           nullable=True),
    "vehicle_position_timeout_s": Key(2.0, "GLOBAL_POSITION_INT older than this is unknown (ROI)",
                                      min=0.1, max=60.0),
}


# Mechanical limits and the fastest rate belong to the stabilizer's config section; the app passes them
# in (`from_config(..., stabilizer_cfg)`), these are the defaults for a protocol made on its own.
LIMIT_DEFAULTS: dict[str, float] = {"pitch_min_deg": -90.0, "pitch_max_deg": 30.0, "yaw_min_deg": -170.0,
                                    "yaw_max_deg": 170.0, "max_rate_dps": 90.0}


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message to send: on the named link (a reply) or, with ``link_name=None``, on every link."""

    msg: Any
    link_name: str | None = None


# ---------------------------------------------------------------- flag names

GMF_RETRACT = 1
GMF_NEUTRAL = 2
GMF_ROLL_LOCK = 4
GMF_PITCH_LOCK = 8
GMF_YAW_LOCK = 16
GMF_YAW_IN_VEHICLE_FRAME = 32
GMF_YAW_IN_EARTH_FRAME = 64
GMF_ACCEPTS_YAW_IN_EARTH_FRAME = 128

CAP_HAS_RETRACT = 1
CAP_HAS_NEUTRAL = 2
CAP_HAS_PITCH_AXIS = 32
CAP_HAS_PITCH_LOCK = 128
CAP_HAS_YAW_AXIS = 256
CAP_HAS_YAW_FOLLOW = 512
CAP_HAS_YAW_LOCK = 1024
CAP_SUPPORTS_YAW_IN_EARTH_FRAME = 4096
CAP_CAN_POINT_LOCATION_GLOBAL = 131072

R_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
R_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
R_DENIED = mavlink.MAV_RESULT_DENIED
R_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
R_FAILED = mavlink.MAV_RESULT_FAILED

MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE = 1001
MAV_CMD_DO_SET_ROI_LOCATION = 195
MAV_CMD_DO_SET_ROI_NONE = 197

EARTH_RADIUS_M = 6378137.0


def yaw_frame_from_flags(flags: int) -> YawFrame:
    """§7.2: 32 -> vehicle, 64 -> earth, neither (or both, which is not allowed) -> YAW_LOCK rule."""
    v = flags & GMF_YAW_IN_VEHICLE_FRAME
    e = flags & GMF_YAW_IN_EARTH_FRAME
    if v and not e:
        return YawFrame.VEHICLE
    if e and not v:
        return YawFrame.EARTH
    return YawFrame.EARTH if flags & GMF_YAW_LOCK else YawFrame.VEHICLE


def wrap_pi(a: float) -> float:
    """Wrap to (-pi, pi]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def _f(x: float | None) -> float:
    return NAN if x is None else x


def _as_int_param(v: float, lo: int, hi: int, nan_value: int | None = 0) -> int | None:
    """An integer-valued command param; NaN -> `nan_value`; None when invalid."""
    if math.isnan(v):
        return nan_value
    if not math.isfinite(v) or v != math.floor(v) or not lo <= v <= hi:
        return None
    return int(v)


@dataclass(slots=True)
class _Request:
    """A validated setpoint request, before arbitration."""

    flags: int
    pitch: float | None  # rad
    yaw: float | None  # rad, in `frame`
    pitch_rate: float | None  # rad/s
    yaw_rate: float | None
    frame: YawFrame


class GimbalProtocol:
    """The Gimbal Protocol v2 state machine for one gimbal component. No I/O; time comes in."""

    def __init__(self, mode: ProtocolMode | str = ProtocolMode.STANDALONE, own_system: int = 0,
                 own_component: int = 154, config: dict[str, Any] | None = None, *,
                 identity: Identity | None = None, **overrides: Any) -> None:
        cfg = defaults(CONFIG)
        cfg.update(LIMIT_DEFAULTS)
        if config:
            cfg.update({k: v for k, v in config.items() if k in cfg})
        cfg.update(overrides)
        if isinstance(mode, str):
            mode = ProtocolMode(mode)
        self.cfg = cfg
        self.mode = mode
        self.is_manager = mode is not ProtocolMode.DEVICE
        # our ids: a view of the component's one Identity (shared with the links when given)
        self.identity = identity if identity is not None else Identity(own_system, own_component)
        self.own_component = self.identity.component_id
        small = cfg["device_id_encoding"] == "small_id"
        self.advertised_id = int(cfg["small_device_id"]) if small else own_component
        self.device_msg_id = int(cfg["small_device_id"]) if (small and self.is_manager) else 0
        self.pitch_min = cfg["pitch_min_deg"] * DEG
        self.pitch_max = cfg["pitch_max_deg"] * DEG
        self.yaw_min = cfg["yaw_min_deg"] * DEG
        self.yaw_max = cfg["yaw_max_deg"] * DEG
        self.max_rate = cfg["max_rate_dps"] * DEG
        self.has_retract = bool(cfg["has_retract"])
        self.earth_yaw = bool(cfg["earth_frame_yaw"])
        self.roi_enabled = bool(cfg["roi"]) and self.is_manager
        m2 = cfg["minus2_releases"]
        self.minus2_releases = (mode is ProtocolMode.MANAGER_WITH_PX4_CLIENT) if m2 is None else bool(m2)
        self.stream_timeout = float(cfg["stream_timeout_s"])

        caps = (CAP_HAS_NEUTRAL | CAP_HAS_PITCH_AXIS | CAP_HAS_PITCH_LOCK | CAP_HAS_YAW_AXIS
                | CAP_HAS_YAW_FOLLOW)
        if self.earth_yaw:
            caps |= CAP_HAS_YAW_LOCK | CAP_SUPPORTS_YAW_IN_EARTH_FRAME
        if self.has_retract:
            caps |= CAP_HAS_RETRACT
        self.device_caps = caps
        self.manager_caps = caps | (CAP_CAN_POINT_LOCATION_GLOBAL if self.roi_enabled else 0)

        # control
        self.primary: tuple[int, int] = (0, 0)
        self.secondary: tuple[int, int] = (0, 0)
        # setpoint
        self._sp = GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0, yaw_rad=0.0)
        self._req_pitch: float | None = None  # the requested (unclamped) angles of the setpoint
        self._req_yaw: float | None = None
        self._rate_deadline: float | None = None  # streamed rates stop at this time
        self._manual_sp: GimbalSetpoint | None = None  # what ROI_NONE returns to
        self._roi: tuple[float, float, float, bool] | None = None  # lat, lon, alt, alt relative to home
        self._next_roi_update = 0.0
        self._vpos: tuple[float, float, float, float, float] | None = None  # t, lat, lon, amsl, home
        self.vehicle = VehicleState(t_s=0.0)  # the autopilot as the vehicle module last published it
        # streams
        self.default_interval = {285: int(round(1e6 / cfg["status_rate_hz"]))}
        if self.is_manager:
            self.default_interval[281] = int(round(1e6 / cfg["manager_status_rate_hz"]))
        self.interval_us = dict(self.default_interval)
        self._due: dict[int, float | None] = {k: None for k in self.interval_us}
        self._last_281_flags: int | None = None
        self._last_state: GimbalState | None = None
        self._heading_known = False
        self._clamp_flags = 0
        # mode B
        self._last_284_s: float | None = None
        self._t_start: float | None = None
        self._warn_next_s = -math.inf
        self.warnings: list[str] = []
        self.counters: dict[str, int] = {
            "commands": 0, "acks": 0, "unsupported": 0, "denied": 0, "denied_not_in_control": 0,
            "denied_bad_device_id": 0, "denied_invalid": 0, "not_for_us": 0, "streamed_ignored": 0,
            "streamed_not_in_control": 0, "setpoints": 0, "device_setpoints_ignored": 0,
            "second_manager_warnings": 0,
        }
        self._commands: dict[int, Callable[..., tuple[int | None, list[Any]]]] = {
            MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
        }
        if self.is_manager:
            self._commands[MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW] = self._cmd_pitchyaw
            self._commands[MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE] = self._cmd_configure
            if self.roi_enabled:
                self._commands[MAV_CMD_DO_SET_ROI_LOCATION] = self._cmd_roi_location
                self._commands[MAV_CMD_DO_SET_ROI_NONE] = self._cmd_roi_none

    @classmethod
    def from_config(cls, cfg: dict[str, Any], own_system: int = 0, own_component: int = 154,
                    stabilizer_cfg: dict[str, Any] | None = None, *,
                    identity: Identity | None = None) -> GimbalProtocol:
        """From the ``protocol`` config section; limits and max rate from the ``stabilizer`` one."""
        limits = {k: stabilizer_cfg[k] for k in LIMIT_DEFAULTS if stabilizer_cfg and k in stabilizer_cfg}
        return cls(ProtocolMode(cfg.get("mode", "standalone")), own_system, own_component, cfg,
                   identity=identity, **limits)

    def apply_config(self, cfg: dict[str, Any], stabilizer_cfg: dict[str, Any] | None = None) -> None:
        """New values of the ``protocol`` section (and the stabilizer's limits it reports), from a MAVLink
        PARAM_SET: stream rates (unless SET_MESSAGE_INTERVAL changed them), status frame, stream timeout.
        Mode, ids and capabilities are fixed for the run."""
        for k in ("status_rate_hz", "manager_status_rate_hz", "status_yaw_frame", "stream_timeout_s"):
            if k in cfg:
                self.cfg[k] = cfg[k]
        self.stream_timeout = float(self.cfg["stream_timeout_s"])
        rates = {285: self.cfg["status_rate_hz"], 281: self.cfg["manager_status_rate_hz"]}
        for mid in self.default_interval:
            iv = int(round(1e6 / rates[mid]))
            if self.interval_us[mid] == self.default_interval[mid]:
                self.interval_us[mid] = iv
            self.default_interval[mid] = iv
        if stabilizer_cfg:
            for k in LIMIT_DEFAULTS:
                if k in stabilizer_cfg:
                    self.cfg[k] = stabilizer_cfg[k]
            self.pitch_min = self.cfg["pitch_min_deg"] * DEG
            self.pitch_max = self.cfg["pitch_max_deg"] * DEG
            self.yaw_min = self.cfg["yaw_min_deg"] * DEG
            self.yaw_max = self.cfg["yaw_max_deg"] * DEG
            self.max_rate = self.cfg["max_rate_dps"] * DEG

    def may_configure(self, src: tuple[int, int], now_s: float) -> bool:
        """Whether `src` may change parameters: while a client holds control (CONFIGURE) only it; in mode
        B, while the autopilot's manager drives us (284 within no_manager_timeout_s), only that manager."""
        if self.mode is ProtocolMode.DEVICE:
            last = self._last_284_s
            if last is None or now_s - last > float(self.cfg["no_manager_timeout_s"]):
                return True
            sysid = int(self.cfg["manager_system_id"]) or self.own_system
            return src == (sysid, int(self.cfg["manager_component_id"]))
        return self._in_control(src)

    # ------------------------------------------------------------ public state

    @property
    def own_system(self) -> int:
        """Our system id, 0 while unknown."""
        return self.identity.system_id

    @property
    def setpoint(self) -> GimbalSetpoint:
        return self._sp

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status: BOOT before the first state, STANDBY retracted, else ACTIVE."""
        st = self._last_state
        if st is None:
            return mavlink.MAV_STATE_BOOT
        if st.mode is SetpointMode.RETRACT:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_ACTIVE

    @property
    def roi_active(self) -> bool:
        return self._roi is not None

    def set_vehicle(self, vehicle: VehicleState) -> None:
        """What the vehicle module believes of the autopilot; its position is where ROI pointing starts."""
        self.vehicle = vehicle
        pos = vehicle.position
        if pos is not None:
            self._vpos = (pos.t_s, pos.lat_deg, pos.lon_deg, pos.alt_m, pos.alt_m - pos.relative_alt_m)

    # ------------------------------------------------------------ input

    def handle(self, msg: Any, now_s: float, link_name: str | None = None) -> list[Outgoing]:
        mid = msg.get_msgId()
        if mid == 76:
            return self._on_command(msg, now_s, link_name, False)
        if mid == 75:
            return self._on_command(msg, now_s, link_name, True)
        if mid == 0:
            self._on_heartbeat(msg)
            return []
        if mid in (282, 287, 288):
            if self.is_manager and self._for_us(msg, now_s):
                self._on_stream(msg, now_s)
            return []
        if mid == 284:
            if self._for_us(msg, now_s):
                return self._on_device_set_attitude(msg, now_s)
            return []
        if mid == 33:
            self._on_global_position(msg, now_s)
        elif mid == 281 and self.is_manager:
            if msg.gimbal_device_id == self.own_component and \
                    msg.get_srcComponent() != self.own_component:
                self._second_manager(now_s, f"component {msg.get_srcSystem()}/{msg.get_srcComponent()}"
                                     " reports GIMBAL_MANAGER_STATUS for our device")
        return []

    def _for_us(self, msg: Any, now_s: float) -> bool:
        tsys = msg.target_system
        tcomp = msg.target_component
        if (tsys and not self.identity.addresses_us(tsys, now_s)) or \
                (tcomp and tcomp != self.own_component):
            self.counters["not_for_us"] += 1
            return False
        return True

    def _on_heartbeat(self, msg: Any) -> None:
        if self.own_system == 0 and msg.get_srcComponent() == 1 and \
                msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.identity.learn(msg.get_srcSystem())

    def _second_manager(self, now_s: float, what: str) -> None:
        self.counters["second_manager_warnings"] += 1
        if now_s >= self._warn_next_s:
            self._warn_next_s = now_s + 10.0
            text = f"second gimbal manager: {what} (mode {self.mode.value}: is the autopilot's " \
                   "gimbal manager enabled too?)"
            self.warnings.append(text)
            del self.warnings[:-20]
            log.warning(text)

    def _on_global_position(self, msg: Any, now_s: float) -> None:
        if msg.get_srcComponent() != 1 or (self.own_system and msg.get_srcSystem() != self.own_system):
            return
        amsl = msg.alt * 1e-3
        home = amsl - msg.relative_alt * 1e-3
        self._vpos = (now_s, msg.lat * 1e-7, msg.lon * 1e-7, amsl, home)

    # ------------------------------------------------------------ commands

    def _on_command(self, msg: Any, now_s: float, link: str | None, is_int: bool) -> list[Outgoing]:
        tsys, tcomp = msg.target_system, msg.target_component
        if (tsys and not self.identity.addresses_us(tsys, now_s)) or \
                (tcomp and tcomp != self.own_component):
            self.counters["not_for_us"] += 1
            return []
        addressed = tcomp == self.own_component
        cmd = msg.command
        self.counters["commands"] += 1
        if is_int:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        handler = self._commands.get(cmd)
        if handler is None:
            if not addressed:
                return []
            self.counters["unsupported"] += 1
            return [self._ack(cmd, R_UNSUPPORTED, src, link)]
        result, extra = handler(params, src, now_s, addressed, msg if is_int else None)
        if result is None:
            return []
        out = [self._ack(cmd, result, src, link)]
        if result == R_DENIED:
            self.counters["denied"] += 1
        for m in extra:
            out.append(m if isinstance(m, Outgoing) else Outgoing(m, link))
        return out

    def _ack(self, cmd: int, result: int, src: tuple[int, int], link: str | None) -> Outgoing:
        self.counters["acks"] += 1
        return Outgoing(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1]), link)

    def _device_id_ok(self, v: float) -> bool:
        return math.isnan(v) or v == 0 or v == self.advertised_id

    def _in_control(self, src: tuple[int, int]) -> bool:
        return self.primary == (0, 0) or src == self.primary or src == self.secondary

    def _refused(self, device_id_param: float, src: tuple[int, int] | None) -> bool:
        """A command for another gimbal device, or (with `src`) from a sender without control: counted."""
        if not self._device_id_ok(device_id_param):
            self.counters["denied_bad_device_id"] += 1
            return True
        if src is not None and not self._in_control(src):
            self.counters["denied_not_in_control"] += 1
            return True
        return False

    # REQUEST_MESSAGE
    def _cmd_request_message(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                             addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        mid = _as_int_param(p[0], 0, 16777215, nan_value=None)
        if mid is None:
            return (R_DENIED if addressed else None), []
        if mid == 283:
            return R_ACCEPTED, [self.device_information(now)]
        if mid in (280, 281):
            if not self.is_manager:
                return (R_UNSUPPORTED if addressed else None), []
            return R_ACCEPTED, [self.manager_information(now) if mid == 280 else self.manager_status(now)]
        if mid == 285:
            if self._last_state is None:
                return (R_TEMP_REJECTED if addressed else None), []
            return R_ACCEPTED, [self.attitude_status(self._last_state, now)]
        return (R_DENIED if addressed else None), []

    def _stream_id(self, v: float, addressed: bool) -> tuple[int | None, int | None]:
        """(message id, None) for a stream we have, else (None, result or None for no answer)."""
        mid = _as_int_param(v, 0, 16777215, nan_value=None)
        if mid is None:
            return None, (R_DENIED if addressed else None)
        if mid in self.interval_us:
            return mid, None
        if mid == 281 and not self.is_manager:
            return None, (R_UNSUPPORTED if addressed else None)
        return None, (R_DENIED if addressed else None)

    def _cmd_set_message_interval(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                                  addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        mid, res = self._stream_id(p[0], addressed)
        if mid is None:
            return res, []
        iv = p[1]
        if not math.isfinite(iv) or iv < -1:
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
        if iv == -1:
            self.interval_us[mid] = -1
            self._due[mid] = None
        else:
            self.interval_us[mid] = self.default_interval[mid] if iv == 0 else max(20000, int(round(iv)))
            self._due[mid] = now  # (re)start now
        return R_ACCEPTED, []

    def _cmd_get_message_interval(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                                  addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        mid = _as_int_param(p[0], 0, 65535, nan_value=None)  # MESSAGE_INTERVAL.message_id is uint16
        if mid is None:
            return (R_DENIED if addressed else None), []
        if mid in self.interval_us:
            return R_ACCEPTED, [mavlink.MAVLink_message_interval_message(mid, self.interval_us[mid])]
        if not addressed:
            return None, []
        return R_ACCEPTED, [mavlink.MAVLink_message_interval_message(mid, 0)]  # 0 = not available

    # CONFIGURE
    def _cmd_configure(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                       addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        if self._refused(p[6], None):
            return R_DENIED, []
        vals = []
        for v in p[:4]:
            iv = _as_int_param(v, -3, 255, nan_value=None)
            if iv is None:
                self.counters["denied_invalid"] += 1
                return R_DENIED, []
            vals.append(iv)
        before = (self.primary, self.secondary)
        if self.minus2_releases and vals[0] == -2 and vals[1] == -2 and src == self.primary:
            prim = (0, 0)
        else:
            prim = (self._apply_field(vals[0], self.primary[0], src[0]),
                    self._apply_field(vals[1], self.primary[1], src[1]))
        sec = (self._apply_field(vals[2], self.secondary[0], src[0]),
               self._apply_field(vals[3], self.secondary[1], src[1]))
        self.primary, self.secondary = prim, sec
        extra: list[Any] = []
        if (prim, sec) != before:
            log.info("gimbal control: primary %d/%d secondary %d/%d (by %d/%d)", *prim, *sec, *src)
            extra.append(Outgoing(self.manager_status(now), None))
        return R_ACCEPTED, extra

    @staticmethod
    def _apply_field(v: int, current: int, sender: int) -> int:
        if v >= 0:
            return v
        if v == -1:
            return current
        if v == -2:
            return sender
        return 0 if current == sender else current  # -3

    # PITCHYAW
    def _cmd_pitchyaw(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                      addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        if self._refused(p[6], src):
            return R_DENIED, []
        flags = _as_int_param(p[4], 0, 0xFFFFFFFF)
        if flags is None:
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
        pitch, yaw, prate, yrate = p[0], p[1], p[2], p[3]
        for v in (pitch, yaw, prate, yrate):
            if math.isinf(v):
                self.counters["denied_invalid"] += 1
                return R_DENIED, []
        if (not math.isnan(pitch) and not -180.0 <= pitch <= 180.0) or \
                (not math.isnan(yaw) and not -180.0 <= yaw < 360.0):
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
        req = _Request(flags, None if math.isnan(pitch) else pitch * DEG,
                       None if math.isnan(yaw) else yaw * DEG,
                       None if math.isnan(prate) else prate * DEG,
                       None if math.isnan(yrate) else yrate * DEG, yaw_frame_from_flags(flags))
        return self._apply_request(req, now, streamed=False), []

    def _apply_request(self, req: _Request, now: float, streamed: bool) -> int:
        """Turn a valid request into the setpoint; returns the MAV_RESULT (streams ignore it)."""
        flags = req.flags
        if flags & GMF_RETRACT:
            if not self.has_retract:
                self.counters["denied_invalid"] += 1
                return R_DENIED
            self._set(GimbalSetpoint(mode=SetpointMode.RETRACT, t_s=now), None, None, None)
            return R_ACCEPTED
        if flags & GMF_NEUTRAL:
            self._set(GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0, yaw_rad=0.0,
                                     yaw_frame=YawFrame.VEHICLE, t_s=now), None, None, None)
            return R_ACCEPTED
        frame = req.frame
        if frame is YawFrame.EARTH and not self.earth_yaw:
            self.counters["denied_invalid"] += 1
            return R_DENIED
        if frame is YawFrame.EARTH and req.yaw is not None and not self._heading_known:
            return R_TEMP_REJECTED  # earth-frame yaw needs the vehicle heading
        if req.pitch is None and req.yaw is None and req.pitch_rate is None and req.yaw_rate is None:
            self.counters["denied_invalid"] += 1
            return R_DENIED
        mr = self.max_rate
        prate = None if req.pitch_rate is None else max(-mr, min(mr, req.pitch_rate))
        yrate = None if req.yaw_rate is None else max(-mr, min(mr, req.yaw_rate))
        if req.pitch is None and req.yaw is None:
            sp = GimbalSetpoint(mode=SetpointMode.RATE, pitch_rate_rad_s=prate or 0.0,
                                yaw_rate_rad_s=yrate or 0.0, yaw_frame=frame, t_s=now)
            deadline = now + self.stream_timeout if (streamed and (prate or yrate)) else None
            self._set(sp, None, None, deadline)
            return R_ACCEPTED
        pitch = req.pitch
        yaw = None if req.yaw is None else wrap_pi(req.yaw)
        cp = None if pitch is None else max(self.pitch_min, min(self.pitch_max, pitch))
        cy = yaw
        if yaw is not None and frame is YawFrame.VEHICLE:
            cy = max(self.yaw_min, min(self.yaw_max, yaw))
        lim_p = abs(prate) if prate is not None and abs(prate) > 1e-9 else None
        lim_y = abs(yrate) if yrate is not None and abs(yrate) > 1e-9 else None
        sp = GimbalSetpoint(mode=SetpointMode.ANGLE, pitch_rad=cp, yaw_rad=cy, pitch_rate_rad_s=lim_p,
                            yaw_rate_rad_s=lim_y, yaw_frame=frame, t_s=now)
        self._set(sp, pitch, yaw, None)
        return R_ACCEPTED

    def _set(self, sp: GimbalSetpoint, req_pitch: float | None, req_yaw: float | None,
             rate_deadline: float | None, roi: bool = False) -> None:
        self._sp = sp
        self._req_pitch, self._req_yaw = req_pitch, req_yaw
        self._rate_deadline = rate_deadline
        self.counters["setpoints"] += 1
        if not roi:
            self._roi = None
            self._manual_sp = None

    # ROI
    def _cmd_roi_location(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                          addressed: bool, cmd_int: Any) -> tuple[int | None, list[Any]]:
        if self._refused(p[0], src):
            return R_DENIED, []
        if cmd_int is not None:
            frame = cmd_int.frame
            if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
                relative = False
            elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                relative = True
            else:
                self.counters["denied_invalid"] += 1
                return R_DENIED, []
            lat, lon, alt = cmd_int.x * 1e-7, cmd_int.y * 1e-7, cmd_int.z
        else:
            relative = False
            lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)) or \
                not -90.0 <= lat <= 90.0 or not -180.0 <= lon <= 180.0 or not -1e4 < alt < 1e5:
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
        if not self._vehicle_position_known(now) or not self._heading_known:
            return R_TEMP_REJECTED, []
        if self._roi is None:
            self._manual_sp = self._sp
        manual = self._manual_sp
        self._roi = (lat, lon, alt, relative)
        self._update_roi(now)
        self._manual_sp = manual
        return R_ACCEPTED, []

    def _cmd_roi_none(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                      addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        if self._refused(p[0], src):
            return R_DENIED, []
        if self._roi is not None:
            back = self._manual_sp or GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0,
                                                     yaw_rad=0.0, t_s=now)
            self._set(back, back.pitch_rad, back.yaw_rad, None)
        return R_ACCEPTED, []

    def _vehicle_position_known(self, now: float) -> bool:
        v = self._vpos
        return v is not None and now - v[0] <= self.cfg["vehicle_position_timeout_s"]

    def roi_angles(self) -> tuple[float, float] | None:
        """(pitch, earth yaw) in rad towards the ROI from the last vehicle position."""
        if self._roi is None or self._vpos is None:
            return None
        lat, lon, alt, relative = self._roi
        _, vlat, vlon, vamsl, home = self._vpos
        target_amsl = alt + home if relative else alt
        dn = (lat - vlat) * DEG * EARTH_RADIUS_M
        de = (lon - vlon) * DEG * EARTH_RADIUS_M * math.cos(vlat * DEG)
        up = target_amsl - vamsl
        yaw = math.atan2(de, dn)
        pitch = math.atan2(up, math.hypot(dn, de))
        return pitch, yaw

    def _update_roi(self, now: float) -> None:
        ang = self.roi_angles()
        if ang is None:
            return
        pitch, yaw = ang
        cp = max(self.pitch_min, min(self.pitch_max, pitch))
        self._sp = GimbalSetpoint(mode=SetpointMode.ANGLE, pitch_rad=cp, yaw_rad=yaw,
                                  yaw_frame=YawFrame.EARTH, t_s=now)
        self._req_pitch, self._req_yaw = pitch, yaw
        self._rate_deadline = None
        self._next_roi_update = now + 0.05

    # ------------------------------------------------------------ streamed setpoints (A, C)

    def _on_stream(self, msg: Any, now: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        c = self.counters
        if msg.gimbal_device_id not in (0, self.advertised_id):
            c["streamed_ignored"] += 1
            return
        if not self._in_control(src):
            c["streamed_not_in_control"] += 1
            return
        req = self._stream_request(msg)
        if req is None:
            c["streamed_ignored"] += 1
            return
        if self._apply_request(req, now, streamed=True) != R_ACCEPTED:
            c["streamed_ignored"] += 1

    def _stream_request(self, msg: Any) -> _Request | None:
        flags = msg.flags
        frame = yaw_frame_from_flags(flags)
        mid = msg.get_msgId()
        if mid == 282:
            q = msg.q
            pitch = yaw = None
            if all(math.isfinite(v) for v in q):
                n = math.sqrt(sum(v * v for v in q))
                if abs(n - 1.0) > 0.1:
                    return None
                _, pitch, yaw = quat_to_euler([v / n for v in q])
            elif not all(math.isnan(v) for v in q) and any(math.isinf(v) for v in q):
                return None
            prate, yrate = msg.angular_velocity_y, msg.angular_velocity_z
        elif mid == 287:
            pitch, yaw, prate, yrate = msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate
            if (math.isfinite(pitch) and abs(pitch) > math.pi) or \
                    (math.isfinite(yaw) and not -math.pi <= yaw < TWO_PI):
                return None
        else:  # 288, unitless -1..1
            vals = (msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate)
            if any(math.isinf(v) or (math.isfinite(v) and abs(v) > 1.0) for v in vals):
                return None
            up, uy, upr, uyr = vals
            pitch = None if math.isnan(up) else (up * self.pitch_max if up >= 0 else -up * self.pitch_min)
            yaw = None if math.isnan(uy) else (uy * self.yaw_max if uy >= 0 else -uy * self.yaw_min)
            prate = NAN if math.isnan(upr) else upr * self.max_rate
            yrate = NAN if math.isnan(uyr) else uyr * self.max_rate
            return _Request(flags, pitch, yaw, None if math.isnan(prate) else prate,
                            None if math.isnan(yrate) else yrate, frame)
        for v in (pitch, yaw, prate, yrate):
            if v is not None and math.isinf(v):
                return None
        return _Request(flags, None if pitch is None or math.isnan(pitch) else pitch,
                        None if yaw is None or math.isnan(yaw) else yaw,
                        None if math.isnan(prate) else prate, None if math.isnan(yrate) else yrate,
                        frame)

    # ------------------------------------------------------------ device setpoints (B)

    def _on_device_set_attitude(self, msg: Any, now: float) -> list[Outgoing]:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.is_manager:
            if msg.target_component == self.own_component:
                self._second_manager(now, f"component {src[0]}/{src[1]} sends GIMBAL_DEVICE_SET_ATTITUDE"
                                     " to us")
            return []
        msys = self.cfg["manager_system_id"] or self.own_system
        if src[1] != self.cfg["manager_component_id"] or (msys and src[0] != msys):
            self.counters["device_setpoints_ignored"] += 1
            return []
        self._last_284_s = now
        flags = msg.flags
        if flags & GMF_RETRACT:
            mode = SetpointMode.RETRACT if self.has_retract else SetpointMode.NEUTRAL
            if self._sp.mode is not mode:
                self._set(GimbalSetpoint(mode=mode, pitch_rad=0.0, yaw_rad=0.0, t_s=now), None, None,
                          None)
            return []
        q = msg.q
        pitch = yaw = None
        if all(math.isfinite(v) for v in q):
            n = math.sqrt(sum(v * v for v in q))
            if abs(n - 1.0) > 0.1:
                self.counters["device_setpoints_ignored"] += 1
                return []
            _, pitch, yaw = quat_to_euler([v / n for v in q])
        prate, yrate = msg.angular_velocity_y, msg.angular_velocity_z
        if math.isinf(prate) or math.isinf(yrate):
            self.counters["device_setpoints_ignored"] += 1
            return []
        if pitch is not None:
            prate = yrate = NAN  # with an attitude the rates are feed-forward, not a speed limit
        req = _Request(flags & ~GMF_RETRACT, pitch, yaw, None if math.isnan(prate) else prate,
                       None if math.isnan(yrate) else yrate, yaw_frame_from_flags(flags))
        if req.pitch is None and req.pitch_rate is None and req.yaw_rate is None and \
                not flags & GMF_NEUTRAL:
            self.counters["device_setpoints_ignored"] += 1
            return []
        if flags & GMF_NEUTRAL and self._sp.mode is SetpointMode.NEUTRAL:
            return []
        if self._apply_request(req, now, streamed=True) != R_ACCEPTED:
            self.counters["device_setpoints_ignored"] += 1
        return []

    # ------------------------------------------------------------ periodic output

    def tick(self, now_s: float, state: GimbalState | None) -> list[Outgoing]:
        if self._t_start is None:
            self._t_start = now_s
        out: list[Outgoing] = []
        if state is not None:
            self._last_state = state
            self._heading_known = state.vehicle_heading_rad is not None
        dl = self._rate_deadline
        if dl is not None and now_s >= dl:
            sp = self._sp
            self._sp = GimbalSetpoint(mode=SetpointMode.RATE, pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0,
                                      yaw_frame=sp.yaw_frame, t_s=now_s)
            self._rate_deadline = None
        if self._roi is not None and now_s >= self._next_roi_update:
            self._update_roi(now_s)
        due = self._due
        if self.is_manager:
            flags = self._manager_flags()
            iv = self.interval_us[281]
            d = due[281]
            if iv > 0 and (d is None or now_s >= d or flags != self._last_281_flags):
                out.append(Outgoing(self.manager_status(now_s), None))
                due[281] = self._next_due(d, now_s, iv)
        iv = self.interval_us[285]
        d = due[285]
        if iv > 0 and state is not None and (d is None or now_s >= d):
            out.append(Outgoing(self.attitude_status(state, now_s), None))
            due[285] = self._next_due(d, now_s, iv)
        return out

    @staticmethod
    def _next_due(d: float | None, now: float, iv_us: int) -> float:
        period = iv_us * 1e-6
        if d is None:
            return now + period
        nxt = d + period
        return nxt if nxt > now else now + period

    def _update_clamp_flags(self, state: GimbalState | None) -> None:
        f = 0
        sp = self._sp
        if sp.mode is SetpointMode.ANGLE:
            rp = self._req_pitch
            if rp is not None and not self.pitch_min <= rp <= self.pitch_max:
                f |= GimbalDeviceError.AT_PITCH_LIMIT
            ry = self._req_yaw
            if ry is not None:
                if sp.yaw_frame is YawFrame.EARTH:
                    if state is not None and state.vehicle_heading_rad is not None:
                        ry = wrap_pi(ry - state.vehicle_heading_rad)
                    else:
                        ry = None
                if ry is not None and not self.yaw_min <= ry <= self.yaw_max:
                    f |= GimbalDeviceError.AT_YAW_LIMIT
        self._clamp_flags = int(f)

    def _manager_flags(self) -> int:
        sp = self._sp
        if sp.mode is SetpointMode.RETRACT:
            return GMF_RETRACT
        f = GMF_ROLL_LOCK | GMF_PITCH_LOCK
        if sp.mode is SetpointMode.NEUTRAL:
            f |= GMF_NEUTRAL
        if sp.yaw_frame is YawFrame.EARTH:
            f |= GMF_YAW_LOCK | GMF_YAW_IN_EARTH_FRAME
        else:
            f |= GMF_YAW_IN_VEHICLE_FRAME
        return f

    # ------------------------------------------------------------ message builders

    @staticmethod
    def _ms(now: float) -> int:
        return int(now * 1000.0) & 0xFFFFFFFF

    def device_information(self, now: float) -> Any:
        cfg = self.cfg
        major, minor, patch = (int(x) for x in (__version__.split(".") + ["0", "0"])[:3])
        fw = (major & 0xFF) | (minor & 0xFF) << 8 | (patch & 0xFF) << 16
        return mavlink.MAVLink_gimbal_device_information_message(
            self._ms(now), _name(cfg["vendor_name"]), _name(cfg["model_name"]), _name(cfg["custom_name"]),
            fw, int(cfg["hardware_version"]) & 0xFF, int(cfg["uid"]), self.device_caps & 0xFFFF, 0,
            0.0, 0.0, self.pitch_min, self.pitch_max, self.yaw_min, self.yaw_max,
            self.device_msg_id, self.device_caps)

    def manager_information(self, now: float) -> Any:
        return mavlink.MAVLink_gimbal_manager_information_message(
            self._ms(now), self.manager_caps, self.advertised_id, 0.0, 0.0, self.pitch_min,
            self.pitch_max, self.yaw_min, self.yaw_max)

    def manager_status(self, now: float) -> Any:
        flags = self._manager_flags()
        self._last_281_flags = flags
        p, s = self.primary, self.secondary
        return mavlink.MAVLink_gimbal_manager_status_message(
            self._ms(now), flags, self.advertised_id, p[0], p[1], s[0], s[1])

    def status_frame(self, state: GimbalState) -> YawFrame:
        want = self.cfg["status_yaw_frame"]
        if want == "auto":
            want = "vehicle" if not self.is_manager else state.yaw_frame.value
        if want == "earth" and state.yaw_earth_rad is not None:
            return YawFrame.EARTH
        return YawFrame.VEHICLE

    def attitude_status(self, state: GimbalState, now: float) -> Any:
        mode = state.mode
        if mode is SetpointMode.RETRACT:
            flags = GMF_RETRACT
        else:
            flags = GMF_ROLL_LOCK | GMF_PITCH_LOCK
            if mode is SetpointMode.NEUTRAL:
                flags |= GMF_NEUTRAL
        if state.yaw_frame is YawFrame.EARTH:
            flags |= GMF_YAW_LOCK
        frame = self.status_frame(state)
        heading = state.vehicle_heading_rad
        hrate = state.vehicle_heading_rate_rad_s
        if hrate is not None and not math.isfinite(hrate):
            hrate = None
        if heading is not None and self.earth_yaw:
            flags |= GMF_ACCEPTS_YAW_IN_EARTH_FRAME
        rx, ry, rz = state.rate_rad_s
        if frame is YawFrame.EARTH:
            flags |= GMF_YAW_IN_EARTH_FRAME
            yaw = state.yaw_earth_rad if state.yaw_earth_rad is not None else state.yaw_vehicle_rad
            wx, wy, wz = rx, ry, rz
        else:
            flags |= GMF_YAW_IN_VEHICLE_FRAME
            yaw = state.yaw_vehicle_rad
            if heading is not None:
                ch, sh = math.cos(heading), math.sin(heading)
                wx, wy = ch * rx + sh * ry, -sh * rx + ch * ry
                wz = rz - hrate if hrate is not None else NAN
            else:
                wx = wy = wz = NAN
        q = euler_to_quat(0.0, state.pitch_rad, yaw)  # two-axis: no roll axis, roll reported 0 (§14.44)
        self._update_clamp_flags(state)
        failure = int(state.failure_flags) | self._clamp_flags
        if self.is_manager:
            failure &= ~int(GimbalDeviceError.NO_MANAGER)
        else:
            last = self._last_284_s if self._last_284_s is not None else self._t_start
            if last is not None and now - last > self.cfg["no_manager_timeout_s"]:
                failure |= int(GimbalDeviceError.NO_MANAGER)
            else:
                failure &= ~int(GimbalDeviceError.NO_MANAGER)
        return mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, self._ms(now), flags, q, wx, wy, wz, failure, _f(heading), _f(hrate),
            self.device_msg_id)


def _name(text: str) -> bytes:
    """char[32] fields are bytes in pymavlink 2.4.50; ASCII, at most 31 characters + NUL."""
    return text.encode("ascii", "replace")[:31]
