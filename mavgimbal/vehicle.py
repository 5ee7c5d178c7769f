"""The autopilot side of the gimbal: who the vehicle is, whom to believe, and what it last said.

`Identity` is the one place our MAVLink system id lives: the links, the protocol and the motor backends
hold a reference to it and read `system_id` / `component_id` when they need them.

`Vehicle` owns everything the gimbal knows of its autopilot and publishes it as one frozen
`types.VehicleState` per control cycle:

* **which autopilot**: the first HEARTBEAT of an autopilot component on the autopilot link
  (``autopilot != MAV_AUTOPILOT_INVALID``, a vehicle type, not a GCS/gimbal/camera/... component, from
  ``link.autopilot_component_id``) pins its (sysid, compid); we join its system (MAVLink's rule that a
  component carries its vehicle's system id). Another autopilot is accepted only after the pinned one
  has been silent for ``link.autopilot_lost_s``.
* **the trust filter** (`admit`): HEARTBEATs of autopilots, ATTITUDE, ATTITUDE_QUATERNION,
  AUTOPILOT_STATE_FOR_GIMBAL_DEVICE, GLOBAL_POSITION_INT and GIMBAL_DEVICE_SET_ATTITUDE are believed
  only from the pinned autopilot on the autopilot link, and only signed when MAVLink 2 signing is on;
  everything else of those types is refused, counted by type and logged once. A GCS that spoofs the
  autopilot's ids on its own link therefore cannot re-target the gimbal or move its carrier or ROI.
* **attitude, rates, heading, position**, with their times: AUTOPILOT_STATE_FOR_GIMBAL_DEVICE (gimbal
  protocol v2, preferred), ATTITUDE_QUATERNION / ATTITUDE as fallback; quaternions normalised, refused
  when their norm is off by more than 10 %. The sender's boot time is mapped onto our clock by a
  `ClockAligner`; the one staleness rule is arrival-based: data that arrived more than
  ``link.carrier_timeout_s`` ago is not published (``attitude`` / ``position`` None).
* **asking for what does not arrive**: MAV_CMD_SET_MESSAGE_INTERVAL for 286 and ATTITUDE, 2 s after the
  autopilot's HEARTBEAT and every 5 s while absent (``link.request_*``), sent on the autopilot link.
"""

from __future__ import annotations

import bisect
import collections
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.rotations import euler_to_quat, quat_to_euler
from mavgimbal.schema import Key, Section, defaults
from mavgimbal.types import CarrierState, VehiclePosition, VehicleState

log = logging.getLogger("mavgimbal.vehicle")

MAV_COMP_ID_GIMBAL = mavlink.MAV_COMP_ID_GIMBAL

# the vehicle's keys, part of the config's `link` section (the autopilot is reached over that link)
CONFIG: Section = {
    "autopilot_component_id": Key(1, "component id of the autopilot", min=1, max=255),
    "carrier_timeout_s": Key(0.5, "the autopilot's attitude that arrived longer ago than this is stale (no "
                             "feedforward, no earth-frame yaw; protocol §14 H 55)", min=0.05, max=10.0),
    "position_timeout_s": Key(2.0, "the autopilot's GLOBAL_POSITION_INT that arrived longer ago than this is "
                              "unknown (no ROI pointing)", min=0.1, max=60.0),
    "autopilot_lost_s": Key(5.0, "an autopilot silent (no HEARTBEAT) this long is forgotten; then another "
                            "autopilot's HEARTBEAT on the autopilot link may take its place", min=1.0, max=600.0),
    "request_autopilot_state_after_s": Key(2.0, "ask for AUTOPILOT_STATE_FOR_GIMBAL_DEVICE when it has "
                                           "not arrived this long after the autopilot's HEARTBEAT",
                                           min=0.1, max=60.0),
    "request_repeat_s": Key(5.0, "repeat that request this often while the message is absent",
                            min=0.5, max=600.0),
    "autopilot_state_interval_us": Key(20000, "interval asked for AUTOPILOT_STATE_FOR_GIMBAL_DEVICE",
                                       min=1000, max=1_000_000),
}
NAN = float("nan")

# HEARTBEAT types of components that are not a vehicle's flight controller (MAV_TYPE)
NOT_AUTOPILOT_TYPES = frozenset({
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_ANTENNA_TRACKER, mavlink.MAV_TYPE_BATTERY,
    mavlink.MAV_TYPE_CHARGING_STATION, mavlink.MAV_TYPE_FLARM, mavlink.MAV_TYPE_GPS, mavlink.MAV_TYPE_GRIPPER,
    mavlink.MAV_TYPE_ILLUMINATOR, mavlink.MAV_TYPE_IMU, mavlink.MAV_TYPE_LOG, mavlink.MAV_TYPE_ODID,
    mavlink.MAV_TYPE_OSD, mavlink.MAV_TYPE_PARACHUTE, mavlink.MAV_TYPE_SERVO, mavlink.MAV_TYPE_WINCH,
})

MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_AUTOPILOT_STATE = mavlink.MAVLINK_MSG_ID_AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
MSG_DEVICE_SET_ATTITUDE = mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_SET_ATTITUDE
MSG_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
# what only the autopilot may tell us (the trust filter's message types)
AUTOPILOT_ONLY_IDS = frozenset({MSG_HEARTBEAT, MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_GLOBAL_POSITION_INT,
                                MSG_AUTOPILOT_STATE, MSG_DEVICE_SET_ATTITUDE})

QUAT_NORM_TOLERANCE = 0.1  # a quaternion whose norm is further than this from 1 is refused
ATTITUDE_RATES_FRESH_S = 0.1  # body rates of ATTITUDE are combined with a 286 at most this old
BOTH_ATTITUDES_S = 0.2  # ATTITUDE and ATTITUDE_QUATERNION both arriving: the quaternion is the attitude
ANNOUNCED_ID_GRACE_S = 5.0  # after our system id changes, requests to the old one are still ours


# ---------------------------------------------------------------- identity


class Identity:
    """Our system id, shared by every link of the component; learned from the autopilot's HEARTBEAT
    unless configured (a component carries the system id of the vehicle it belongs to)."""

    def __init__(self, system_id: int = 0, component_id: int = MAV_COMP_ID_GIMBAL) -> None:
        if not 0 <= system_id <= 255:
            raise ValueError(f"system id {system_id} out of range 0-255")
        if not 7 <= component_id <= 255:
            raise ValueError(f"component id {component_id} not allowed (7-255; 154 = MAV_COMP_ID_GIMBAL)")
        self.configured = system_id != 0
        self.system_id = system_id  # 0 until known
        self.component_id = component_id
        self.fallback = False  # sysid 1 used because no autopilot spoke within sysid_wait_s
        # the id we announced before the last change, and until when requests to it are still ours: a
        # peer that found us under the fallback id keeps addressing it for a moment after we switch
        self._previous: tuple[int, float] | None = None

    @property
    def known(self) -> bool:
        return self.system_id != 0

    @property
    def effective_system_id(self) -> int:
        return self.system_id or 1

    def learn(self, sysid: int, now_s: float | None = None) -> bool:
        """Join the autopilot's system; True if our id changed."""
        if self.configured or (self.system_id == sysid and not self.fallback):
            return False
        old = self.system_id
        changed = old != sysid
        self.system_id = sysid
        self.fallback = False
        if changed:
            if old and now_s is not None:
                self._previous = (old, now_s + ANNOUNCED_ID_GRACE_S)
            log.info("system id %d learned from the autopilot's HEARTBEAT", sysid)
        return changed

    def fall_back(self) -> None:
        """No autopilot within the wait: speak as system 1 until one shows up."""
        self.system_id = 1
        self.fallback = True

    def addresses_us(self, target_system: int, now_s: float) -> bool:
        """Whether a message with this ``target_system`` is for our system (0 = broadcast; anything
        while our id is unknown; the id we announced before a change, for a grace period)."""
        if target_system == 0 or self.system_id == 0 or target_system == self.system_id:
            return True
        prev = self._previous
        return prev is not None and target_system == prev[0] and now_s <= prev[1]


# ---------------------------------------------------------------- clock alignment


class ClockAligner:
    """Maps a sender's boot time onto our clock: ``t_ours = t_sender + offset(t_sender)``.

    The offset is the arrival time minus the sender's stamp, i.e. the clock difference plus the
    transport delay (always >= 0). Its lower envelope is what the clocks differ by; it moves linearly
    when the sender's clock runs at another rate (SITL lockstep falling behind or `--speedup`, crystal
    error). Each `BIN_S` of sender time keeps its smallest offset (the least-delayed message); a robust
    line through the last `WINDOW_BINS` minima gives skew and offset: its slope is the Theil-Sen
    estimate (median of pairwise slopes, so a few late bursts cannot tilt it), its intercept the lower
    envelope (the least-delayed bin). Until two bins are complete, the open bin's smallest offset is
    used. A sender stamp that jumps back more than `JUMP_S` (a reboot), or a message that disagrees
    with the line by more than `JUMP_S`, resets it.

    Alignment can never make fresh data stale: the result is clamped into
    ``[arrival - MAX_DELAY_S, arrival]``, so the age of a sample is bounded by when it arrived.
    `align` returns None for a stamp that carries no time (zero, or not after the previous one).
    """

    BIN_S = 0.5
    WINDOW_BINS = 60
    JUMP_S = 1.0
    MAX_DELAY_S = 0.2

    def __init__(self) -> None:
        self.resets = 0
        self._reset()

    def _reset(self) -> None:
        self._bins: collections.deque[tuple[float, float]] = collections.deque(maxlen=self.WINDOW_BINS)
        self._slopes: list[float] = []  # every pair's slope in the window, sorted (`_add_bin`)
        self._bin_start: float | None = None
        self._bin_min: tuple[float, float] = (0.0, math.inf)  # (sender_s, offset_s) of the open bin
        self._intercept: float | None = None  # offset = intercept + skew * sender_s
        self.skew = 0.0
        self._last_sender: float | None = None

    def _add_bin(self, pt: tuple[float, float]) -> None:
        """A completed bin's minimum joins the window (the oldest leaves a full one), and the line is
        fitted again.

        The pairwise slopes are kept sorted as the window moves: a new bin adds its slopes to the
        bins before it, the bin that leaves takes its slopes to the bins after it, and the rest stay
        what they were. The median is then read off the sorted list — the same value as the median of
        all pairs computed afresh, at O(n) per bin instead of O(n² log n) (1770 pairs in a full window).
        """
        bins, slopes = self._bins, self._slopes
        if len(bins) == self.WINDOW_BINS:
            o = bins.popleft()
            for b in bins:
                if b[0] - o[0] > 1e-6:
                    del slopes[bisect.bisect_left(slopes, (b[1] - o[1]) / (b[0] - o[0]))]
        for a in bins:
            if pt[0] - a[0] > 1e-6:
                bisect.insort(slopes, (pt[1] - a[1]) / (pt[0] - a[0]))
        bins.append(pt)
        if len(bins) >= 2:
            n = len(slopes)
            if n == 0:
                self.skew = 0.0
            elif n % 2:
                self.skew = slopes[n // 2]
            else:  # (as statistics.median: the mean of the middle two)
                self.skew = (slopes[n // 2 - 1] + slopes[n // 2]) / 2
        # the lower envelope: the least-delayed bin sets the line, so the aligned times of consecutive
        # messages are spaced as their stamps (their differences feed the stabilizer's rate derivatives)
        skew = self.skew
        self._intercept = min(y - skew * x for x, y in bins)

    def predicted_offset_s(self, sender_s: float) -> float:
        """The clock offset at `sender_s`: from the line once two bins are complete, until then the
        smallest offset of the open bin."""
        if self._intercept is None or len(self._bins) < 2:
            return self._bin_min[1]
        return self._intercept + self.skew * sender_s

    def align(self, sender_s: float, now_s: float) -> float | None:
        if not (sender_s > 0.0 and math.isfinite(sender_s)):
            return None
        last = self._last_sender
        if last is not None and sender_s <= last:
            if sender_s >= last - self.JUMP_S:
                return None  # repeated or out-of-order stamp: it says nothing about the time
            self.resets += 1  # the sender rebooted
            self._reset()
        offset = now_s - sender_s
        if self._last_sender is not None and abs(offset - self.predicted_offset_s(sender_s)) > self.JUMP_S:
            self.resets += 1  # one of the clocks jumped
            self._reset()
        self._last_sender = sender_s
        if self._bin_start is None:
            self._bin_start, self._bin_min = sender_s, (sender_s, offset)
        elif sender_s - self._bin_start >= self.BIN_S:
            self._add_bin(self._bin_min)
            self._bin_start, self._bin_min = sender_s, (sender_s, offset)
        elif offset < self._bin_min[1]:
            self._bin_min = (sender_s, offset)
        t = sender_s + self.predicted_offset_s(sender_s)
        if t > now_s:
            return now_s
        low = now_s - self.MAX_DELAY_S
        return low if t < low else t


# ---------------------------------------------------------------- the vehicle


@dataclass(frozen=True, slots=True)
class _Attitude:
    t_s: float
    received_s: float
    q: tuple[float, float, float, float]
    rates: tuple[float, float, float]
    heading_rate: float
    source: str


def is_autopilot_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT of a flight controller (not a GCS, gimbal, camera, companion, ... component)."""
    return msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in NOT_AUTOPILOT_TYPES


def normalised(q: tuple[float, float, float, float]) -> tuple[float, float, float, float] | None:
    """`q` scaled to unit norm, or None when it is not finite or its norm is off by more than 10 %."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not math.isfinite(n) or abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        return None
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


class Vehicle:
    """The autopilot as the gimbal knows it (see the module docstring). No I/O; time comes in."""

    def __init__(self, link_cfg: Mapping[str, Any], identity: Identity, autopilot_link: str = "autopilot",
                 *, signing: bool | None = None) -> None:
        cfg = defaults(CONFIG)
        cfg.update({k: v for k, v in link_cfg.items() if k in cfg})
        self.cfg = cfg
        self.identity = identity
        self.autopilot_link = autopilot_link
        self.autopilot_compid = int(cfg["autopilot_component_id"])
        self.require_signed = bool((link_cfg.get("signing") or {}).get("enabled")) if signing is None else signing
        self.carrier_timeout_s = float(cfg["carrier_timeout_s"])
        self.position_timeout_s = float(cfg["position_timeout_s"])
        self.lost_after_s = float(cfg["autopilot_lost_s"])
        self.autopilot: tuple[int, int] | None = None  # the pinned (sysid, compid)
        self._last_hb_s = -math.inf
        self._hb_since_s: float | None = None
        self._next_request_s: float | None = None
        self.autopilot_state_ack: int | None = None  # MAV_RESULT of our last SET_MESSAGE_INTERVAL
        self._att286: _Attitude | None = None
        self._att_fallback: _Attitude | None = None
        self._att_rates: tuple[float, tuple[float, float, float]] | None = None
        self._position: VehiclePosition | None = None
        self._aligner286 = ClockAligner()
        self._aligner30 = ClockAligner()
        self.counters: collections.Counter[str] = collections.Counter()
        self.refused: collections.Counter[str] = collections.Counter()  # by message type
        self._unknown_time_logged: set[str] = set()
        self._state = VehicleState(t_s=0.0)
        self._state_key: tuple[Any, ...] = ()
        # `state` is read every control cycle but changes only when a message is taken in or a source
        # goes stale: between those times the last value stands without being re-derived
        self._state_from_s = math.inf
        self._state_until_s = -math.inf

    def apply_config(self, link_cfg: Mapping[str, Any]) -> None:
        """New values of the ``link`` section (a MAVLink PARAM_SET): the timeouts apply at once."""
        self.cfg.update({k: v for k, v in link_cfg.items() if k in self.cfg})
        self.carrier_timeout_s = float(self.cfg["carrier_timeout_s"])
        self.position_timeout_s = float(self.cfg["position_timeout_s"])
        self.lost_after_s = float(self.cfg["autopilot_lost_s"])
        self._state_until_s = -math.inf

    # ------------------------------------------------------------ the trust filter

    def _expected(self) -> tuple[int, int] | None:
        if self.autopilot is not None:
            return self.autopilot
        if self.identity.configured:
            return (self.identity.system_id, self.autopilot_compid)
        return None

    def admit(self, msg: Any, link_name: str, now_s: float) -> bool:
        """Take in one received message; False if the trust filter refused it (counted, logged once).

        Messages of other types, and HEARTBEATs of components that are not autopilots, pass untouched."""
        mid = msg.get_msgId()
        if mid not in AUTOPILOT_ONLY_IDS:
            if mid == MSG_COMMAND_ACK and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and \
                    link_name == self.autopilot_link:
                self.autopilot_state_ack = msg.result
            return True
        if mid == MSG_HEARTBEAT and not is_autopilot_heartbeat(msg):
            return True
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        trusted = link_name == self.autopilot_link and (not self.require_signed or getattr(msg, "_signed", False))
        if trusted and mid == MSG_HEARTBEAT:
            trusted = self._on_heartbeat(src, now_s)
        elif trusted:
            trusted = src == self._expected()
        if not trusted:
            self._refuse(msg, link_name, src)
            return False
        self._state_until_s = -math.inf  # what `state` publishes may change
        if mid == MSG_AUTOPILOT_STATE:
            self._on_286(msg, now_s)
        elif mid == MSG_ATTITUDE or mid == MSG_ATTITUDE_QUATERNION:
            self._on_attitude(msg, mid, now_s)
        elif mid == MSG_GLOBAL_POSITION_INT:
            self._position = VehiclePosition(now_s, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                             msg.relative_alt * 1e-3)
        return True

    def _refuse(self, msg: Any, link_name: str, src: tuple[int, int]) -> None:
        kind = msg.get_type()
        self.refused[kind] += 1
        self.counters["refused"] += 1
        if self.refused[kind] > 1:
            return
        expected = self._expected()
        if link_name != self.autopilot_link:
            why = f"only the {self.autopilot_link} link speaks for the autopilot"
        elif self.require_signed and not getattr(msg, "_signed", False):
            why = "not signed"
        elif expected is None:
            why = "no autopilot HEARTBEAT heard yet"
        else:
            why = f"not from the autopilot {expected[0]}/{expected[1]}"
        log.warning("%s: %s from %d/%d refused: %s (further ones are counted)", link_name, kind, src[0], src[1], why)

    def _on_heartbeat(self, src: tuple[int, int], now_s: float) -> bool:
        if src[1] != self.autopilot_compid:
            return False
        ident = self.identity
        if ident.configured and src[0] != ident.system_id:
            return False
        pinned = self.autopilot
        if pinned is not None and src != pinned:
            if now_s - self._last_hb_s <= self.lost_after_s:
                return False
            log.warning("autopilot %d/%d silent for %.1f s: now following %d/%d", pinned[0], pinned[1],
                        now_s - self._last_hb_s, src[0], src[1])
            self._forget()
        if self.autopilot is None:
            self.autopilot = src
            self._hb_since_s = now_s
            self._next_request_s = now_s + float(self.cfg["request_autopilot_state_after_s"])
            self.counters["autopilots_pinned"] += 1
        ident.learn(src[0], now_s)
        self._last_hb_s = now_s
        return True

    def _forget(self) -> None:
        self.autopilot = None
        self._state_until_s = -math.inf
        self._hb_since_s = None
        self._next_request_s = None
        self._att286 = self._att_fallback = None
        self._att_rates = None
        self._position = None
        self._aligner286 = ClockAligner()
        self._aligner30 = ClockAligner()

    # ------------------------------------------------------------ decoding

    def _time(self, aligner: ClockAligner, sender_s: float, now_s: float, source: str) -> float:
        t = aligner.align(sender_s, now_s)
        if t is None:
            self.counters["unknown_time"] += 1
            if source not in self._unknown_time_logged:
                self._unknown_time_logged.add(source)
                log.info("%s carries no usable boot time (%.6f s): its arrival time is used", source, sender_s)
            return now_s
        return t

    def _on_286(self, msg: Any, now_s: float) -> None:
        q = normalised(tuple(msg.q))  # type: ignore[arg-type]
        if q is None:
            self.counters["bad_quaternion"] += 1
            return
        delay_s = msg.q_estimated_delay_us * 1e-6
        t = self._time(self._aligner286, msg.time_boot_us * 1e-6, now_s, "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE")
        if 0.0 < delay_s < ClockAligner.MAX_DELAY_S:
            t -= delay_s
        wz = msg.angular_velocity_z
        rates: tuple[float, float, float] = (NAN, NAN, NAN)
        if self._att_rates is not None and now_s - self._att_rates[0] < ATTITUDE_RATES_FRESH_S:
            rates = self._att_rates[1]
        self._att286 = _Attitude(t, now_s, q, rates, wz if (wz != 0.0 and math.isfinite(wz)) else NAN,
                                 "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE")

    def _on_attitude(self, msg: Any, mid: int, now_s: float) -> None:
        if mid == MSG_ATTITUDE_QUATERNION:
            q = normalised((msg.q1, msg.q2, msg.q3, msg.q4))
            if q is None:
                self.counters["bad_quaternion"] += 1
                return
            roll, pitch, _ = quat_to_euler(q)
            source = "ATTITUDE_QUATERNION"
        else:
            roll, pitch, yaw = msg.roll, msg.pitch, msg.yaw
            if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
                return
            q = euler_to_quat(roll, pitch, yaw)
            source = "ATTITUDE"
            fb = self._att_fallback
            if fb is not None and fb.source == "ATTITUDE_QUATERNION" and now_s - fb.received_s < BOTH_ATTITUDES_S:
                # both arrive: keep the quaternion as attitude, take the body rates from here
                self._att_rates = (now_s, (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
                return
        p, qr, r = msg.rollspeed, msg.pitchspeed, msg.yawspeed
        self._att_rates = (now_s, (p, qr, r))
        cp = math.cos(pitch)
        heading_rate = (qr * math.sin(roll) + r * math.cos(roll)) / cp if abs(cp) > 1e-3 else NAN
        t = self._time(self._aligner30, msg.time_boot_ms * 1e-3, now_s, source)
        self._att_fallback = _Attitude(t, now_s, q, (p, qr, r), heading_rate, source)

    # ------------------------------------------------------------ periodic duties

    def tick(self, now_s: float) -> list[Any]:
        """What to send the autopilot now (requests for absent streams); forgets a silent autopilot."""
        if self.autopilot is not None and now_s - self._last_hb_s > self.lost_after_s:
            log.warning("autopilot %d/%d lost (no HEARTBEAT for %.1f s)", self.autopilot[0], self.autopilot[1],
                        now_s - self._last_hb_s)
            self._forget()
            return []
        if self._next_request_s is None or now_s < self._next_request_s or self.autopilot is None:
            return []
        return self._requests(now_s)

    def _requests(self, now_s: float) -> list[Any]:
        """Ask for what does not arrive: 286 for the attitude, and ATTITUDE for the body rates the
        feedforward needs (286 carries only the z rate; ArduPilot sends no ATTITUDE on a new port)."""
        assert self.autopilot is not None
        sysid, compid = self.autopilot
        interval = float(self.cfg["autopilot_state_interval_us"])
        out = []
        s = self._att286
        if s is None or now_s - s.received_s >= 1.0:
            self.counters["autopilot_state_requests"] += 1
            out.append(mavlink.MAVLink_command_long_message(
                sysid, compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_AUTOPILOT_STATE, interval, 0, 0, 0, 0, 0))
        rates = self._att_rates
        if rates is None or now_s - rates[0] >= 1.0:
            self.counters["attitude_requests"] += 1
            out.append(mavlink.MAVLink_command_long_message(
                sysid, compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ATTITUDE, interval, 0, 0, 0, 0, 0))
        self._next_request_s = now_s + float(self.cfg["request_repeat_s"])
        return out

    # ------------------------------------------------------------ publishing

    def _attitude(self, now_s: float) -> _Attitude | None:
        timeout = self.carrier_timeout_s
        s = self._att286
        if s is None or now_s - s.received_s > timeout:
            s = self._att_fallback
            if s is None or now_s - s.received_s > timeout:
                return None
        return s

    def state(self, now_s: float) -> VehicleState:
        """The vehicle now: attitude and position None when unknown or stale (arrived too long ago)."""
        if self._state_from_s <= now_s <= self._state_until_s:
            return self._state  # no message taken in and nothing gone stale since it was derived
        att = self._attitude(now_s)
        pos = self._position
        if pos is not None and now_s - pos.t_s > self.position_timeout_s:
            pos = None
        # the value holds until the first source that is fresh now goes stale
        until = math.inf
        timeout = self.carrier_timeout_s
        for s in (self._att286, self._att_fallback):
            if s is not None and now_s - s.received_s <= timeout:
                until = min(until, s.received_s + timeout)
        if pos is not None:
            until = min(until, pos.t_s + self.position_timeout_s)
        self._state_from_s, self._state_until_s = now_s, until
        key = (att, pos, self.autopilot)
        if key == self._state_key:  # one value per change
            return self._state
        self._state_key = key
        carrier = None
        if att is not None:
            carrier = CarrierState(t_s=att.t_s, received_s=att.received_s, q_earth_body=att.q,
                                   rate_body_rad_s=att.rates, heading_rad=quat_to_euler(att.q)[2],
                                   heading_rate_rad_s=att.heading_rate, source=att.source)
        sysid, compid = self.autopilot if self.autopilot is not None else (0, 0)
        self._state = VehicleState(t_s=now_s, system_id=sysid, component_id=compid,
                                   link_name=self.autopilot_link if self.autopilot is not None else None,
                                   attitude=carrier, position=pos)
        return self._state

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out["autopilot"] = list(self.autopilot) if self.autopilot is not None else None
        out["refused_by_type"] = dict(self.refused)
        att = self._att286 or self._att_fallback
        out["autopilot_state_source"] = att.source if att is not None else None
        out["clock_skew"] = {"286": self._aligner286.skew, "attitude": self._aligner30.skew}
        return out
