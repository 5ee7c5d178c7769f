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
from typing import Any, Protocol

from mavgimbal import __version__, setpoints
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.rotations import euler_to_quat, quat_to_euler
from mavgimbal.schema import Key, Section, defaults
from mavgimbal.setpoints import ShaperParams
from mavgimbal.types import (
    GimbalDeviceError,
    GimbalSetpoint,
    GimbalState,
    SetpointMode,
    VehicleState,
    YawFrame,
)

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
}


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message to send: on the named link (a reply) or, with ``link_name=None``, on every link except
    those in `exclude` (links that asked for their own rate of this stream)."""

    msg: Any
    link_name: str | None = None
    exclude: frozenset[str] = frozenset()


class IdentityView(Protocol):
    """Who we are on MAVLink: the one identity the links share (system id 0 while unknown)."""

    @property
    def system_id(self) -> int: ...

    @property
    def component_id(self) -> int: ...

    def addresses_us(self, target_system: int, now_s: float) -> bool: ...


@dataclass(frozen=True, slots=True)
class FixedIdentity:
    """An identity that does not change (a protocol made on its own, tests)."""

    system_id: int = 0
    component_id: int = mavlink.MAV_COMP_ID_GIMBAL

    def addresses_us(self, target_system: int, now_s: float) -> bool:
        return target_system == 0 or self.system_id == 0 or target_system == self.system_id


# ---------------------------------------------------------------- flag names (pymavlink's enums)

GMF_RETRACT = mavlink.GIMBAL_MANAGER_FLAGS_RETRACT
GMF_NEUTRAL = mavlink.GIMBAL_MANAGER_FLAGS_NEUTRAL
GMF_ROLL_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK
GMF_PITCH_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
GMF_YAW_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK
GMF_YAW_IN_VEHICLE_FRAME = mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
GMF_YAW_IN_EARTH_FRAME = mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
GMF_ACCEPTS_YAW_IN_EARTH_FRAME = mavlink.GIMBAL_MANAGER_FLAGS_ACCEPTS_YAW_IN_EARTH_FRAME

CAP_HAS_RETRACT = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_RETRACT
CAP_HAS_NEUTRAL = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_NEUTRAL
CAP_HAS_PITCH_AXIS = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS
CAP_HAS_PITCH_LOCK = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK
CAP_HAS_YAW_AXIS = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
CAP_HAS_YAW_FOLLOW = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW
CAP_HAS_YAW_LOCK = mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
CAP_SUPPORTS_YAW_IN_EARTH_FRAME = mavlink.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME
CAP_CAN_POINT_LOCATION_GLOBAL = mavlink.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL

R_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
R_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
R_DENIED = mavlink.MAV_RESULT_DENIED
R_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
R_FAILED = mavlink.MAV_RESULT_FAILED

# message ids
ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ID_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
ID_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
ID_MANAGER_INFORMATION = mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION
ID_MANAGER_STATUS = mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS
ID_MANAGER_SET_ATTITUDE = mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE
ID_DEVICE_INFORMATION = mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION
ID_DEVICE_SET_ATTITUDE = mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE
ID_DEVICE_ATTITUDE_STATUS = mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
ID_MANAGER_SET_PITCHYAW = mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW
ID_MANAGER_SET_MANUAL_CONTROL = mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_MANUAL_CONTROL
STREAMED_SETPOINT_IDS = (ID_MANAGER_SET_ATTITUDE, ID_MANAGER_SET_PITCHYAW, ID_MANAGER_SET_MANUAL_CONTROL)

# SET_MESSAGE_INTERVAL bounds: the fastest stream we run (50 Hz) and the slowest interval accepted
# (100 s; beyond that a request is more likely a unit error than a wish, and MESSAGE_INTERVAL.interval_us
# is an int32)
MIN_INTERVAL_US = 20000
MAX_INTERVAL_US = 100_000_000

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


def _possible_controller(ids: tuple[int, int]) -> bool:
    """(0, 0) is "no one"; otherwise both ids must be those a sender can have (1-255)."""
    return ids == (0, 0) or (1 <= ids[0] <= 255 and 1 <= ids[1] <= 255)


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
    """The Gimbal Protocol v2 state machine for one gimbal component. No I/O; time comes in.

    It passes on what was *requested* (`setpoint`: angles and rates as asked, not clamped); limits,
    slew rates, rate expiry and the AT_*_LIMIT flags are the setpoint shaper's (`setpoints`), and the
    flags reported in 285 are those of the `GimbalState` handed to `tick`.
    """

    def __init__(self, mode: ProtocolMode | str = ProtocolMode.STANDALONE, own_system: int = 0,
                 own_component: int = mavlink.MAV_COMP_ID_GIMBAL, config: dict[str, Any] | None = None,
                 *, identity: IdentityView | None = None, **overrides: Any) -> None:
        """`config`/`overrides`: keys of `CONFIG`, and of `setpoints.CONFIG` for the limits advertised
        and used to scale GIMBAL_MANAGER_SET_MANUAL_CONTROL. `identity` (shared with the links) replaces
        `own_system`/`own_component`."""
        cfg = defaults(CONFIG)
        lim = defaults(setpoints.CONFIG)
        for src in (config or {}), overrides:
            for k, v in src.items():
                if k in cfg:
                    cfg[k] = v
                elif k in lim:
                    lim[k] = v
                elif src is overrides:
                    raise TypeError(f"unknown protocol setting {k!r}")
        if isinstance(mode, str):
            mode = ProtocolMode(mode)
        self.cfg = cfg
        self.mode = mode
        self.is_manager = mode is not ProtocolMode.DEVICE
        self.identity: IdentityView = identity if identity is not None else \
            FixedIdentity(own_system, own_component)
        own_component = self.identity.component_id
        if not 7 <= own_component <= 255:
            raise ValueError(f"component id {own_component} not allowed (7-255)")
        self.limits = ShaperParams.from_config(lim, "stabilizer")
        small = cfg["device_id_encoding"] == "small_id"
        self.advertised_id = int(cfg["small_device_id"]) if small else own_component
        self.device_msg_id = int(cfg["small_device_id"]) if (small and self.is_manager) else 0
        self.has_retract = bool(cfg["has_retract"])
        self.earth_yaw = bool(cfg["earth_frame_yaw"])
        self.roi_enabled = bool(cfg["roi"]) and self.is_manager
        m2 = cfg["minus2_releases"]
        self.minus2_releases = (mode is ProtocolMode.MANAGER_WITH_PX4_CLIENT) if m2 is None else bool(m2)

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
        # the setpoint: a frozen value, replaced on each change (a plain attribute: the app reads it every
        # cycle)
        self.setpoint = GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0, yaw_rad=0.0)
        self._manual_sp: GimbalSetpoint | None = None  # what ROI_NONE returns to
        self._roi: tuple[float, float, float, bool] | None = None  # lat, lon, alt, alt relative to home
        self._next_roi_update = 0.0
        self.vehicle = VehicleState(t_s=0.0)  # the autopilot as the vehicle module last published it
        self._vehicle_set = False
        # streams: the configured intervals, and per link the ones that link asked for
        self.default_interval = {ID_DEVICE_ATTITUDE_STATUS: int(round(1e6 / cfg["status_rate_hz"]))}
        if self.is_manager:
            self.default_interval[ID_MANAGER_STATUS] = int(round(1e6 / cfg["manager_status_rate_hz"]))
        self._link_interval: dict[str | None, dict[int, int]] = {None: dict(self.default_interval)}
        self._due: dict[tuple[str | None, int], float | None] = {}
        # per stream id, the links with an interval of their own (rebuilt when SET_MESSAGE_INTERVAL
        # changes one): the status streams are scheduled on every control cycle
        self._own_links: dict[int, tuple[str, ...]] = {}
        # nothing is due before this while the setpoint is `_streamed_sp` (the manager status is also sent
        # when its flags change): `tick` is called every control cycle, the streams run at <= 50 Hz
        self._quiet_until_s = -math.inf
        self._streamed_sp: GimbalSetpoint | None = None
        self._cmd_link: str | None = None  # the link of the command being handled
        self._last_281_flags: int | None = None
        self._last_state: GimbalState | None = None
        self._heading_known = False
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
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
        }
        if self.is_manager:
            self._commands[mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW] = self._cmd_pitchyaw
            self._commands[mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE] = self._cmd_configure
            if self.roi_enabled:
                self._commands[mavlink.MAV_CMD_DO_SET_ROI_LOCATION] = self._cmd_roi_location
                self._commands[mavlink.MAV_CMD_DO_SET_ROI_NONE] = self._cmd_roi_none

    @classmethod
    def from_config(cls, cfg: dict[str, Any], own_system: int = 0,
                    own_component: int = mavlink.MAV_COMP_ID_GIMBAL,
                    stabilizer_cfg: dict[str, Any] | None = None, *,
                    identity: IdentityView | None = None) -> GimbalProtocol:
        """From the ``protocol`` config section; the mechanical limits from the ``stabilizer`` one."""
        limits = {k: v for k, v in (stabilizer_cfg or {}).items() if k in setpoints.CONFIG}
        return cls(ProtocolMode(cfg.get("mode", "standalone")), own_system, own_component,
                   {**cfg, **limits}, identity=identity)

    def apply_config(self, cfg: dict[str, Any], stabilizer_cfg: dict[str, Any] | None = None) -> None:
        """New values of the ``protocol`` section (and of the limits it advertises, from the stabilizer's),
        from a MAVLink PARAM_SET: stream rates (where SET_MESSAGE_INTERVAL did not set a link's own),
        status frame. Mode, ids and capabilities are fixed for the run."""
        for k in ("status_rate_hz", "manager_status_rate_hz", "status_yaw_frame"):
            if k in cfg:
                self.cfg[k] = cfg[k]
        rates = {ID_DEVICE_ATTITUDE_STATUS: self.cfg["status_rate_hz"],
                 ID_MANAGER_STATUS: self.cfg["manager_status_rate_hz"]}
        common = self._link_interval[None]
        self._quiet_until_s = -math.inf
        for mid in self.default_interval:
            iv = int(round(1e6 / rates[mid]))
            if common[mid] == self.default_interval[mid]:
                common[mid] = iv
            self.default_interval[mid] = iv
        if stabilizer_cfg:
            lim = {k: v for k, v in stabilizer_cfg.items() if k in setpoints.CONFIG}
            if lim:
                self.limits = ShaperParams.from_config({**defaults(setpoints.CONFIG), **lim}, "stabilizer")

    def may_configure(self, src: tuple[int, int], now_s: float) -> bool:
        """Whether `src` may change parameters: while a client holds control (CONFIGURE) only it; in mode
        B, while the autopilot's manager drives us (284 within no_manager_timeout_s), only that manager."""
        if self.mode is ProtocolMode.DEVICE:
            last = self._last_284_s
            if last is None or now_s - last > float(self.cfg["no_manager_timeout_s"]):
                return True
            vehicle_sys = self.vehicle.system_id
            sysid = int(self.cfg["manager_system_id"]) or vehicle_sys or self.own_system
            return src == (sysid, int(self.cfg["manager_component_id"]))
        return self._in_control(src)

    # ------------------------------------------------------------ identity and vehicle

    @property
    def own_system(self) -> int:
        """Our system id (0 while unknown: then any target system is taken as ours)."""
        return self.identity.system_id

    @property
    def own_component(self) -> int:
        return self.identity.component_id

    def set_vehicle(self, vehicle: VehicleState) -> None:
        """The autopilot's latest state (position and heading for ROI, earth-frame yaw; the id of the
        manager in mode B). Called by the app before each `handle` pass."""
        self.vehicle = vehicle
        self._vehicle_set = True
        self._heading_known = vehicle.heading_rad is not None

    @property
    def interval_us(self) -> dict[int, int]:
        """The stream intervals of the links that did not ask for their own (µs; -1 = off)."""
        return dict(self._link_interval[None])

    def interval_for(self, msg_id: int, link_name: str | None) -> int:
        """The interval of stream `msg_id` on `link_name` (µs; -1 = off)."""
        own = self._link_interval.get(link_name)
        if own is not None and msg_id in own:
            return own[msg_id]
        return self._link_interval[None][msg_id]

    # ------------------------------------------------------------ public state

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

    # ------------------------------------------------------------ input

    def handle(self, msg: Any, now_s: float, link_name: str | None = None) -> list[Outgoing]:
        """One received message; what the gimbal does not use is ignored (no state change)."""
        mid = msg.get_msgId()
        if mid == ID_COMMAND_LONG:
            return self._on_command(msg, now_s, link_name, False)
        if mid == ID_COMMAND_INT:
            return self._on_command(msg, now_s, link_name, True)
        if mid in STREAMED_SETPOINT_IDS:
            if self.is_manager and self._for_us(msg, now_s):
                self._on_stream(msg, now_s)
            return []
        if mid == ID_DEVICE_SET_ATTITUDE:
            if self._for_us(msg, now_s):
                return self._on_device_set_attitude(msg, now_s)
            return []
        if mid == ID_MANAGER_STATUS and self.is_manager:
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

    def _second_manager(self, now_s: float, what: str) -> None:
        self.counters["second_manager_warnings"] += 1
        if now_s >= self._warn_next_s:
            self._warn_next_s = now_s + 10.0
            text = f"second gimbal manager: {what} (mode {self.mode.value}: is the autopilot's " \
                   "gimbal manager enabled too?)"
            self.warnings.append(text)
            del self.warnings[:-20]
            log.warning(text)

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
        self._cmd_link = link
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
        if mid == ID_DEVICE_INFORMATION:
            return R_ACCEPTED, [self.device_information(now)]
        if mid in (ID_MANAGER_INFORMATION, ID_MANAGER_STATUS):
            if not self.is_manager:
                return (R_UNSUPPORTED if addressed else None), []
            return R_ACCEPTED, [self.manager_information(now) if mid == ID_MANAGER_INFORMATION
                                else self.manager_status(now)]
        if mid == ID_DEVICE_ATTITUDE_STATUS:
            if self._last_state is None:
                return (R_TEMP_REJECTED if addressed else None), []
            return R_ACCEPTED, [self.attitude_status(self._last_state, now)]
        return (R_DENIED if addressed else None), []

    def _stream_id(self, v: float, addressed: bool) -> tuple[int | None, int | None]:
        """(message id, None) for a stream we have, else (None, result or None for no answer)."""
        mid = _as_int_param(v, 0, 16777215, nan_value=None)
        if mid is None:
            return None, (R_DENIED if addressed else None)
        if mid in self.default_interval:
            return mid, None
        if mid == ID_MANAGER_STATUS and not self.is_manager:
            return None, (R_UNSUPPORTED if addressed else None)
        return None, (R_DENIED if addressed else None)

    def _cmd_set_message_interval(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                                  addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the stream's rate on the link the command came in on only
        (a ground station asking for 1 Hz must not slow the autopilot's stream). −1 off, 0 default,
        else MIN_INTERVAL_US … MAX_INTERVAL_US (faster requests run at the fastest rate)."""
        mid, res = self._stream_id(p[0], addressed)
        if mid is None:
            return res, []
        iv = p[1]
        if not math.isfinite(iv) or iv != math.floor(iv) or (iv < 0 and iv != -1) or iv > MAX_INTERVAL_US:
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
        link = self._cmd_link
        own = self._link_interval.setdefault(link, {})
        self._own_links.clear()
        self._quiet_until_s = -math.inf
        if iv == 0:
            if link is None:
                own[mid] = self.default_interval[mid]
            else:
                own.pop(mid, None)  # back to the common schedule
        else:
            own[mid] = -1 if iv == -1 else max(MIN_INTERVAL_US, int(iv))
        self._due[(link, mid)] = now if self.interval_for(mid, link) > 0 else None  # (re)start now
        return R_ACCEPTED, []

    def _cmd_get_message_interval(self, p: tuple[float, ...], src: tuple[int, int], now: float,
                                  addressed: bool, _int: Any) -> tuple[int | None, list[Any]]:
        mid = _as_int_param(p[0], 0, 65535, nan_value=None)  # MESSAGE_INTERVAL.message_id is uint16
        if mid is None:
            return (R_DENIED if addressed else None), []
        if mid in self.default_interval:
            iv = self.interval_for(mid, self._cmd_link)
            return R_ACCEPTED, [mavlink.MAVLink_message_interval_message(mid, iv)]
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
        if not (_possible_controller(prim) and _possible_controller(sec)):
            # (0, 190) or (42, 0) names no component that could ever send: it would lock every real
            # sender out of control
            self.counters["denied_invalid"] += 1
            return R_DENIED, []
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
        return self._apply_request(req, now), []

    def _apply_request(self, req: _Request, now: float) -> int:
        """Turn a valid request into the setpoint, as asked (the shaper limits it); the MAV_RESULT.

        §14 E 34 for every source: an angle with a rate goes to the angle with the rate as speed limit,
        a rate without angle is continuous motion, NaN (None) is "not set"."""
        flags = req.flags
        if flags & GMF_RETRACT:
            if not self.has_retract:
                self.counters["denied_invalid"] += 1
                return R_DENIED
            self._set(GimbalSetpoint(mode=SetpointMode.RETRACT, t_s=now))
            return R_ACCEPTED
        if flags & GMF_NEUTRAL:
            self._set(GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0, yaw_rad=0.0,
                                     yaw_frame=YawFrame.VEHICLE, t_s=now))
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
        if req.pitch is None and req.yaw is None:
            self._set(GimbalSetpoint(mode=SetpointMode.RATE, pitch_rate_rad_s=req.pitch_rate or 0.0,
                                     yaw_rate_rad_s=req.yaw_rate or 0.0, yaw_frame=frame, t_s=now))
            return R_ACCEPTED
        self._set(GimbalSetpoint(mode=SetpointMode.ANGLE, pitch_rad=req.pitch, yaw_rad=req.yaw,
                                 pitch_rate_rad_s=req.pitch_rate, yaw_rate_rad_s=req.yaw_rate,
                                 yaw_frame=frame, t_s=now))
        return R_ACCEPTED

    def _set(self, sp: GimbalSetpoint, roi: bool = False) -> None:
        self.setpoint = sp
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
        pos = self.vehicle.position
        if pos is None or not self._heading_known or (relative and not math.isfinite(pos.relative_alt_m)):
            return R_TEMP_REJECTED, []
        if self._roi is None:
            self._manual_sp = self.setpoint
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
            self._set(self._manual_sp or GimbalSetpoint(mode=SetpointMode.NEUTRAL, pitch_rad=0.0,
                                                        yaw_rad=0.0, t_s=now))
        return R_ACCEPTED, []

    def roi_angles(self) -> tuple[float, float] | None:
        """(pitch, earth yaw) in rad towards the ROI from the vehicle's position (flat earth: the
        ROI is within camera range)."""
        pos = self.vehicle.position
        if self._roi is None or pos is None:
            return None
        lat, lon, alt, relative = self._roi
        if relative:
            if not math.isfinite(pos.relative_alt_m):
                return None
            target_amsl = alt + pos.alt_m - pos.relative_alt_m  # home = alt - relative_alt
        else:
            target_amsl = alt
        dn = (lat - pos.lat_deg) * DEG * EARTH_RADIUS_M
        de = (lon - pos.lon_deg) * DEG * EARTH_RADIUS_M * math.cos(pos.lat_deg * DEG)
        up = target_amsl - pos.alt_m
        return math.atan2(up, math.hypot(dn, de)), math.atan2(de, dn)

    def _update_roi(self, now: float) -> None:
        ang = self.roi_angles()
        if ang is None:
            return
        pitch, yaw = ang
        self.setpoint = GimbalSetpoint(mode=SetpointMode.ANGLE, pitch_rad=pitch, yaw_rad=yaw,
                                       yaw_frame=YawFrame.EARTH, t_s=now)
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
        if self._apply_request(req, now) != R_ACCEPTED:
            c["streamed_ignored"] += 1

    def _stream_request(self, msg: Any) -> _Request | None:
        flags = msg.flags
        frame = yaw_frame_from_flags(flags)
        mid = msg.get_msgId()
        if mid == ID_MANAGER_SET_ATTITUDE:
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
        elif mid == ID_MANAGER_SET_PITCHYAW:
            pitch, yaw, prate, yrate = msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate
            if (math.isfinite(pitch) and abs(pitch) > math.pi) or \
                    (math.isfinite(yaw) and not -math.pi <= yaw < TWO_PI):
                return None
        else:  # GIMBAL_MANAGER_SET_MANUAL_CONTROL, unitless -1..1 of the limits and fastest rates
            vals = (msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate)
            if any(math.isinf(v) or (math.isfinite(v) and abs(v) > 1.0) for v in vals):
                return None
            up, uy, upr, uyr = vals
            lim = self.limits
            pitch = None if math.isnan(up) else (up * lim.pitch_max_rad if up >= 0 else -up * lim.pitch_min_rad)
            yaw = None if math.isnan(uy) else (uy * lim.yaw_max_rad if uy >= 0 else -uy * lim.yaw_min_rad)
            prate = NAN if math.isnan(upr) else upr * lim.pitch_max_rate_rad_s
            yrate = NAN if math.isnan(uyr) else uyr * lim.yaw_max_rate_rad_s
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
        vehicle_sys = self.vehicle.system_id
        msys = self.cfg["manager_system_id"] or vehicle_sys or self.own_system
        if src[1] != self.cfg["manager_component_id"] or (msys and src[0] != msys):
            self.counters["device_setpoints_ignored"] += 1
            return []
        self._last_284_s = now
        flags = msg.flags
        if flags & GMF_RETRACT:
            mode = SetpointMode.RETRACT if self.has_retract else SetpointMode.NEUTRAL
            if self.setpoint.mode is not mode:
                self._set(GimbalSetpoint(mode=mode, pitch_rad=0.0, yaw_rad=0.0, t_s=now))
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
        req = _Request(flags & ~GMF_RETRACT, pitch, yaw, None if math.isnan(prate) else prate,
                       None if math.isnan(yrate) else yrate, yaw_frame_from_flags(flags))
        if req.pitch is None and req.pitch_rate is None and req.yaw_rate is None and \
                not flags & GMF_NEUTRAL:
            self.counters["device_setpoints_ignored"] += 1
            return []
        if flags & GMF_NEUTRAL and self.setpoint.mode is SetpointMode.NEUTRAL:
            return []
        if self._apply_request(req, now) != R_ACCEPTED:
            self.counters["device_setpoints_ignored"] += 1
        return []

    # ------------------------------------------------------------ periodic output

    def tick(self, now_s: float, state: GimbalState | None) -> list[Outgoing]:
        """The status streams due at `now_s` (each link on its own schedule, §14 C 17)."""
        if self._t_start is None:
            self._t_start = now_s
        out: list[Outgoing] = []
        if state is not None:
            self._last_state = state
            if not self._vehicle_set:  # no vehicle module: the stabilizer's view of the heading
                self._heading_known = state.vehicle_heading_rad is not None
        if self._roi is not None and now_s >= self._next_roi_update:
            self._update_roi(now_s)
        if now_s < self._quiet_until_s and state is not None and self.setpoint is self._streamed_sp:
            return out
        quiet = math.inf
        if self.is_manager:
            flags = self._manager_flags()
            changed = flags != self._last_281_flags
            quiet = self._stream(out, ID_MANAGER_STATUS, now_s, changed, lambda: self.manager_status(now_s))
        if state is not None:
            quiet = min(quiet, self._stream(out, ID_DEVICE_ATTITUDE_STATUS, now_s, False,
                                            lambda: self.attitude_status(state, now_s)))
        else:
            quiet = -math.inf  # the attitude stream starts with the first state
        self._quiet_until_s = quiet
        self._streamed_sp = self.setpoint
        return out

    def _stream(self, out: list[Outgoing], mid: int, now_s: float, force: bool,
                build: Callable[[], Any]) -> float:
        """Append stream `mid` for every schedule that is due: the common one (every link without its
        own interval) and each link's own. Returns the earliest time one of them is due next."""
        own = self._own_links.get(mid)
        if own is None:
            own = self._own_links[mid] = tuple(name for name, ivs in self._link_interval.items()
                                               if name is not None and mid in ivs)
        msg = None
        nxt = math.inf
        for name in (None, *own):
            iv = self._link_interval[name][mid]
            key = (name, mid)
            d = self._due.get(key)
            if iv > 0 and (d is None or now_s >= d or force):
                if msg is None:
                    msg = build()
                out.append(Outgoing(msg, name, frozenset(own)) if name is None else Outgoing(msg, name))
                d = self._due[key] = self._next_due(d, now_s, iv)
            if iv > 0 and d is not None and d < nxt:
                nxt = d
        return nxt

    @staticmethod
    def _next_due(d: float | None, now: float, iv_us: int) -> float:
        period = iv_us * 1e-6
        if d is None:
            return now + period
        nxt = d + period
        return nxt if nxt > now else now + period

    def _manager_flags(self) -> int:
        sp = self.setpoint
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
            0.0, 0.0, *self._limits_rad(), self.device_msg_id, self.device_caps)

    def manager_information(self, now: float) -> Any:
        return mavlink.MAVLink_gimbal_manager_information_message(
            self._ms(now), self.manager_caps, self.advertised_id, 0.0, 0.0, *self._limits_rad())

    def _limits_rad(self) -> tuple[float, float, float, float]:
        """pitch min/max, yaw min/max as advertised (a continuous yaw joint: the full circle)."""
        lim = self.limits
        if lim.yaw_continuous:
            return lim.pitch_min_rad, lim.pitch_max_rad, -math.pi, math.pi
        return lim.pitch_min_rad, lim.pitch_max_rad, lim.yaw_min_rad, lim.yaw_max_rad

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
        failure = int(state.failure_flags)  # AT_*_LIMIT included: the shaper's, via the stabilizer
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
