"""A simulated ODrive (v3.6 board, firmware 0.5.6) on the wire: its ASCII protocol, byte for byte.

What it implements, after the 0.5.x firmware's `ascii_protocol.cpp` and `odrive-interface.yaml`:

* the line parser: end of line at ``\\r``, ``\\n`` or ``!``; lines longer than 256 bytes are dropped;
  ``;`` starts a comment; an optional ``*NN`` checksum (XOR of the bytes before ``*``, decimal): a
  line with a wrong one is dropped silently, replies to a checksummed line carry one; replies end
  ``\\r\\n``;
* commands ``v`` (velocity; feeds the watchdog), ``c`` (torque), ``f`` (feedback ``%f %f``), ``u``
  (watchdog feed), ``r`` / ``w`` on a property tree, ``sc`` (clear errors), ``ss`` / ``se`` / ``sr``
  (accepted, nothing to save), and the error replies ``invalid command format``, ``invalid motor N``,
  ``invalid property``, ``not implemented``, ``unknown command``;
* per axis the state machine the backend uses (IDLE ↔ CLOSED_LOOP_CONTROL, refused with
  INVALID_STATE when not calibrated, not while an error is set), the watchdog (counts in every state
  once enabled, AXIS_ERROR_WATCHDOG_TIMER_EXPIRED and IDLE when it runs out), the velocity loop of
  0.5.x's `Controller` (``torque = vel_gain · (input_vel − vel) + integrator``, clamped to the
  motor's torque limit, `current_lim` · `torque_constant`; the integrator stops at the limit), the
  velocity limit, an AS5048A-class absolute encoder (cpr 16384) whose `pos_estimate` is quantised
  to counts, with its own direction and offset against the joint.

The velocity loop closes on the joint's true rate: the real drive runs it at 8 kHz on an encoder
PLL far faster than the gimbal, so at the simulation's 819.2 Hz step a loop on a discretised
estimate would model the simulation, not the drive.

Faults to inject (tests and `--fault` style experiments): `inject_encoder_error`,
`inject_overcurrent`, `inject_overspeed`, `silent` (the line carries nothing either way), `garble` (a share of the
lines is corrupted, each way), `disconnect` / `reconnect` (the USB device goes away and comes back;
the board keeps running, so its watchdog trips meanwhile).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import Any

from mavgimbal.link import MemoryTransport
from sitl.pty_line import PtyDeviceEnd

TWO_PI = 2.0 * math.pi

# The board's numbers, from the 0.5.x firmware's own files (the twin's copy; the backend keeps its own, so
# a misreading in either shows as a disagreement on the line). odrive-interface.yaml numbers an enum's
# values and a flag set's bits in the order listed, from 0, unless an entry gives `value:` or `bit:`.
# Axis.AxisState: Undefined, Idle, StartupSequence, FullCalibrationSequence, MotorCalibration,
# SensorlessControl, EncoderIndexSearch, EncoderOffsetCalibration, ClosedLoopControl
IDLE, CLOSED_LOOP = 1, 8
MOTOR_TYPE_GIMBAL = 2  # Motor.MotorType: HighCurrent, (LowCurrent not implemented), Gimbal {value: 2}
CONTROL_MODE_TORQUE, CONTROL_MODE_VELOCITY, CONTROL_MODE_POSITION = 1, 2, 3  # Controller.ControlMode
INPUT_MODE_PASSTHROUGH = 1  # Controller.InputMode: Inactive, Passthrough, ...
# Axis.error flags: InvalidState (bit 0), DcBusUnderVoltage, DcBusOverVoltage, CurrentMeasurementTimeout,
# BrakeResistorDisarmed, MotorDisarmed, MotorFailed (bit 6), SensorlessEstimatorFailed, EncoderFailed
# (bit 8), ControllerFailed, PosCtrlDuringSensorless, WatchdogTimerExpired (bit 11)
AXIS_ERROR_INVALID_STATE = 1 << 0
AXIS_ERROR_MOTOR_FAILED = 1 << 6
AXIS_ERROR_ENCODER_FAILED = 1 << 8
AXIS_ERROR_CONTROLLER_FAILED = 1 << 9
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 1 << 11
# Controller.error: Overspeed (bit 0), InvalidInputMode, UnstableGain, InvalidMirrorAxis, InvalidLoadEncoder,
# InvalidEstimate
CONTROLLER_ERROR_OVERSPEED = 1 << 0
MOTOR_ERROR_CURRENT_LIMIT_VIOLATION = 1 << 12  # Motor.error: CurrentLimitViolation {bit: 12}
# Encoder.error: UnstableGain, CprPolepairsMismatch, NoResponse, UnsupportedEncoderMode, IllegalHallState,
# IndexNotFoundYet, AbsSpiTimeout, AbsSpiComFail (bit 7)
ENCODER_ERROR_ABS_SPI_COM_FAIL = 1 << 7
MAX_LINE_LENGTH = 256  # ascii_protocol.cpp: `#define MAX_LINE_LENGTH 256`
PROPERTY_REPLY_BYTES = 10  # ascii_protocol.cpp, `r`: `char response[10]` for the property's text
_CR, _BANG = ord("\r"), ord("!")
# a checksum (0..255) as the decimal text that follows ``*``, and as a reply's ``*NN\r\n`` end: looked up,
# not formatted, for the lines of every batch. A request's ``*NN`` equal to the text is a good checksum;
# one that is not (a wrong sum, or a right one written with a leading zero) goes to the general parser.
_DECIMAL = tuple(b"%d" % n for n in range(256))
_VELOCITY_LINES_KEPT = 16384  # distinct velocity command lines remembered (`_velocity_line`): ~1 MB
_REPLY_END = tuple(b"*%d\r\n" % n for n in range(256))
FIRMWARE = (0, 5, 6)


def _checksum(body: bytes) -> int:
    """XOR of the bytes before the ``*`` (the firmware's GCode-style line checksum). The board's own:
    a twin that borrowed the backend's would no longer show a bug in it as a mismatch."""
    return reduce(xor, body, 0)


# the XOR of a 16-bit word's two bytes (see `_fold_checksum`)
_XOR16 = bytes((w >> 8) ^ (w & 0xFF) for w in range(65536))


def _fold_checksum(body: bytes) -> int:
    """`_checksum` of a reply (the feedback replies of every batch). XOR is associative:
    the line's bytes read as one integer, folded onto themselves (halves, quarters,
    ... down to 16 bits, a table for the last two bytes) give the byte-by-byte XOR in a few integer steps
    instead of a function call per byte."""
    if len(body) > 32:
        return reduce(xor, body, 0)
    x = int.from_bytes(body, "little")
    x ^= x >> 128
    x ^= x >> 64
    x ^= x >> 32
    x ^= x >> 16
    return _XOR16[x & 0xFFFF]


@dataclass
class TwinAxisConfig:
    """One axis as set up for a gimbal motor (README "Motors": the parameters to set)."""

    vel_gain: float = 0.6  # Nm/(turn/s): ~60 Hz velocity bandwidth on the pitch frame's 2.5e-4 kg m²
    vel_integrator_gain: float = 38.0  # Nm/turn: integrator corner ~10 Hz
    vel_limit: float = 1.2  # turn/s (432 °/s)
    current_lim: float = 2.0  # A (for MOTOR_TYPE_GIMBAL the firmware treats it as volts; same role)
    torque_constant: float = 0.05  # Nm/A -> 0.1 Nm, a 2204-class gimbal motor
    cpr: int = 16384
    encoder_direction: int = 1  # +1: encoder counts up as the joint turns positive
    encoder_offset_turns: float = 0.0  # pos_estimate with the joint at 0
    motor_type: int = MOTOR_TYPE_GIMBAL
    is_calibrated: bool = True
    _loop = None  # (not a field) the velocity loop's constants of this configuration, see `loop_constants`

    def __setattr__(self, name: str, value: Any) -> None:
        # any write (the property tree's ``w``, a test) invalidates the velocity loop's derived constants
        object.__setattr__(self, name, value)
        object.__setattr__(self, "_loop", None)

    def loop_constants(self) -> tuple[int, float, float, float, float, float, float, float, float, int]:
        """(encoder direction, direction · 2π, ± the torque limit Nm, ± vel_limit, vel_gain and
        vel_integrator_gain per rad, encoder offset, cpr): what `TwinAxis.joint_rate` reads every sample,
        derived once per configuration (each in the very operation the loop's equations use, so the results
        are the same)."""
        k = self._loop
        if k is None:
            d = self.encoder_direction
            t_max = self.current_lim * self.torque_constant
            lim = self.vel_limit
            k = (d, d * TWO_PI, t_max, -t_max, lim, -lim, self.vel_gain / TWO_PI, self.vel_integrator_gain / TWO_PI,
                 self.encoder_offset_turns, self.cpr)
            object.__setattr__(self, "_loop", k)
        return k


class TwinAxis:
    """One axis: properties, state, watchdog, velocity loop (the plant's `JointDriver`)."""

    def __init__(self, cfg: TwinAxisConfig) -> None:
        self.c = cfg
        self.error = 0
        self.motor_error = 0
        self.encoder_error = 0
        self.controller_error = 0
        self.current_state = IDLE
        self.requested_state = 0
        self.control_mode = CONTROL_MODE_POSITION  # the firmware's default
        self.input_mode = INPUT_MODE_PASSTHROUGH
        self.input_vel = 0.0
        self.input_torque = 0.0
        # told when the watchdog is switched or its timeout changes (the board's next check is due then)
        self.on_watchdog_config: Callable[[], None] | None = None
        self._enable_watchdog = False
        self._watchdog_timeout = 0.0
        self.last_feed_s = 0.0
        self.integrator_nm = 0.0
        self.torque_nm = 0.0
        self.pos_estimate = cfg.encoder_offset_turns
        self.vel_estimate = 0.0
        self.encoder_ready = True

    @property
    def enable_watchdog(self) -> bool:
        return self._enable_watchdog

    @enable_watchdog.setter
    def enable_watchdog(self, on: bool) -> None:
        self._enable_watchdog = on
        if self.on_watchdog_config is not None:
            self.on_watchdog_config()

    @property
    def watchdog_timeout(self) -> float:
        return self._watchdog_timeout

    @watchdog_timeout.setter
    def watchdog_timeout(self, timeout_s: float) -> None:
        self._watchdog_timeout = timeout_s
        if self.on_watchdog_config is not None:
            self.on_watchdog_config()

    # state machine
    def request(self, state: int) -> None:
        self.requested_state = state
        if state == IDLE:
            self.current_state = IDLE
        elif state == CLOSED_LOOP:
            if not (self.c.is_calibrated and self.encoder_ready) or self.error:
                self.error |= AXIS_ERROR_INVALID_STATE if not self.error else 0
                self.current_state = IDLE
            else:
                self.integrator_nm = 0.0
                self.current_state = CLOSED_LOOP

    def fail(self, axis_bit: int) -> None:
        self.error |= axis_bit
        self.current_state = IDLE

    def check_watchdog(self, now_s: float) -> None:
        if self.enable_watchdog and self.watchdog_timeout > 0.0 and now_s - self.last_feed_s > self.watchdog_timeout:
            if not self.error & AXIS_ERROR_WATCHDOG_TIMER_EXPIRED:
                self.fail(AXIS_ERROR_WATCHDOG_TIMER_EXPIRED)

    # JointDriver
    def joint_rate(self, rate_rad_s: float, angle_rad: float, inertia_kg_m2: float, other_accel_rad_s2: float,
                   dt_s: float) -> float:
        """The velocity loop over one plant step (runs per axis every sample: the configuration's constants
        come derived, `TwinAxisConfig.loop_constants`)."""
        c = self.c
        d, d_two_pi, t_max, neg_t_max, lim, neg_lim, kp, ki, offset_turns, cpr = c._loop or c.loop_constants()
        if self.current_state != CLOSED_LOOP:
            self.torque_nm = 0.0
            new = rate_rad_s + dt_s * other_accel_rad_s2
        elif self.control_mode == CONTROL_MODE_TORQUE:
            self.torque_nm = max(neg_t_max, min(t_max, self.input_torque))
            new = rate_rad_s + dt_s * (d * self.torque_nm / inertia_kg_m2 + other_accel_rad_s2)
        else:
            vel = self.input_vel
            target = d_two_pi * (lim if vel > lim else neg_lim if vel < neg_lim else vel)
            k = kp / inertia_kg_m2  # kp: Nm per rad/s
            integ = self.integrator_nm
            new = (rate_rad_s + dt_s * (k * target + integ / inertia_kg_m2 + other_accel_rad_s2)) / (1.0 + dt_s * k)
            error = target - new
            torque = kp * error + integ
            if torque > t_max or torque < neg_t_max:
                torque = math.copysign(t_max, torque)
                new = rate_rad_s + dt_s * (torque / inertia_kg_m2 + other_accel_rad_s2)
                self.integrator_nm = integ * 0.99  # 0.5.x: the integrator decays while the torque saturates
            else:
                self.integrator_nm = integ + ki * error * dt_s
            self.torque_nm = torque
        # the encoder sees the joint where this step leaves it (the plant integrates the angle with `new`)
        self.pos_estimate = round((offset_turns + d * (angle_rad + dt_s * new) / TWO_PI) * cpr) / cpr
        self.vel_estimate = d * new / TWO_PI
        return new


def _fmt_float(x: float) -> str:
    return f"{x:f}"[:PROPERTY_REPLY_BYTES - 1]  # the text and its terminating NUL fill the buffer


class SimulatedOdrive:
    """The board: two axes, the ASCII protocol on `transport` (its end of the byte pipe).

    `service(now_s)` reads what arrived, answers it, runs the watchdogs; the plant's `drivers` are
    `axes[pitch_axis]`, `axes[yaw_axis]` (see `attach`)."""

    def __init__(self, transport: MemoryTransport, axes: tuple[TwinAxisConfig, TwinAxisConfig] | None = None,
                 seed: int = 0, firmware: tuple[int, int, int] = FIRMWARE, clock: Any = None) -> None:
        self.transport = transport
        self.clock = clock
        cfgs = axes or (TwinAxisConfig(), TwinAxisConfig(vel_gain=1.45, vel_integrator_gain=91.0))
        self.axes = [TwinAxis(c) for c in cfgs]
        self.firmware = firmware
        self._rx = bytearray()
        self._reading = True
        self.silent = False
        self.garble_share = 0.0
        self._rng = random.Random(seed)
        self.counters = {"lines": 0, "bad_checksum": 0, "unknown": 0, "replies": 0}
        self.vbus_voltage = 12.0
        self._props = self._property_tree()
        self._now_s = -math.inf
        # exact request lines whose handling does not depend on their bytes beyond what was parsed once
        # (``f 0*NN``, ``u 1``, ``r axis0.error*NN``): the line's handler, which executes it against the
        # board's state as it is then (for ``f <axis>*NN``, the axis whose feedback `_parse` formats)
        self._cache: dict[bytes, Callable[[], None] | TwinAxis] = {}
        self._velocities: dict[bytes, tuple[int, float]] = {}  # see `_velocity_line`
        self._out: list[bytes] = []  # replies of this service call, written at once
        # ``v <axis> `` as it starts a velocity line (see `_parse`)
        self._v_prefix = {b"v %d " % n: n for n in range(len(self.axes))}
        # no watchdog can run out before this (a lower bound: feeds only move it later)
        self._watchdog_due_s = -math.inf
        for a in self.axes:
            a.on_watchdog_config = self._watchdog_changed

    # ------------------------------------------------------------ wiring

    def attach(self, plant: Any, pitch_axis: int = 0, yaw_axis: int = 1) -> None:
        plant.drivers = (self.axes[pitch_axis], self.axes[yaw_axis])

    # ------------------------------------------------------------ faults

    def inject_encoder_error(self, axis: int) -> None:
        a = self.axes[axis]
        a.encoder_error |= ENCODER_ERROR_ABS_SPI_COM_FAIL
        a.encoder_ready = False
        a.fail(AXIS_ERROR_ENCODER_FAILED)

    def inject_overcurrent(self, axis: int) -> None:
        a = self.axes[axis]
        a.motor_error |= MOTOR_ERROR_CURRENT_LIMIT_VIOLATION
        a.fail(AXIS_ERROR_MOTOR_FAILED)

    def inject_overspeed(self, axis: int) -> None:
        """controller.cpp (0.5.x): |vel_estimate| beyond vel_limit × vel_limit_tolerance sets
        ERROR_OVERSPEED; the axis then fails with ERROR_CONTROLLER_FAILED and idles."""
        a = self.axes[axis]
        a.controller_error |= CONTROLLER_ERROR_OVERSPEED
        a.fail(AXIS_ERROR_CONTROLLER_FAILED)

    def disconnect(self) -> None:
        self.transport.close()
        if self.transport.peer is not None:
            self.transport.peer.close()

    def reconnect(self) -> None:
        self.transport.reopen()
        self.transport.inbox.clear()  # what was in flight when the device went away is gone
        self._rx.clear()
        if self.transport.peer is not None:
            self.transport.peer.inbox.clear()
            self.transport.peer.reopen()

    def _garble(self, data: bytes) -> bytes:
        if not data:
            return data
        b = bytearray(data)
        i = self._rng.randrange(len(b))
        b[i] = (b[i] ^ (1 << self._rng.randrange(7))) or 0x3F
        return bytes(b)

    # ------------------------------------------------------------ the loop

    def service(self, now_s: float | None = None) -> None:
        """Take what arrived and answer it, then run the watchdogs (`now_s` None: the board's clock)."""
        if now_s is None:
            now_s = self.clock.now_s()
        if now_s < self._now_s:  # a clock set back: the feeds' times no longer bound the expiry
            self._watchdog_due_s = -math.inf
        self._now_s = now_s
        t = self.transport
        if not t.closed:
            data = t.inbox
            if data:
                chunk = bytes(data)
                data.clear()
                if not self.silent:
                    self._parse(chunk)
                    out = self._out
                    if out:
                        self.counters["replies"] += len(out)
                        try:
                            t.write(b"".join(out))
                        except OSError:
                            pass
                        out.clear()
        if now_s > self._watchdog_due_s:
            self._run_watchdogs(now_s)

    def take(self, data: bytes, host_inbox: bytearray) -> None:
        """What the host just wrote, handled as it arrives (the in-memory USB line, `_UsbHostEnd`): as
        `service` with `data` in the inbox, the replies appended to `host_inbox`."""
        now_s = self.clock.now_s()
        if now_s < self._now_s:
            self._watchdog_due_s = -math.inf
        self._now_s = now_s
        if not self.silent:
            self._parse(data)
            out = self._out
            if out:
                self.counters["replies"] += len(out)
                host_inbox += out[0] if len(out) == 1 else b"".join(out)
                out.clear()
        if now_s > self._watchdog_due_s:
            self._run_watchdogs(now_s)

    def _watchdog_changed(self) -> None:
        self._watchdog_due_s = -math.inf

    def _run_watchdogs(self, now_s: float) -> None:
        """Each enabled axis not fed within its timeout fails with WATCHDOG_TIMER_EXPIRED; the next check
        is due when the earliest of them could run out (an axis that has, at every call)."""
        due = math.inf
        for a in self.axes:
            if a.enable_watchdog:
                if now_s - a.last_feed_s > a.watchdog_timeout:
                    a.check_watchdog(now_s)
                # a microsecond early: the test above, not this sum, decides
                axis_due = a.last_feed_s + a.watchdog_timeout - 1e-6
                if axis_due < due:
                    due = axis_due
        self._watchdog_due_s = due

    def _parse(self, data: bytes) -> None:
        # any of \r \n ! ends a line; an over-long line is dropped up to its end
        if _CR in data:  # (bytes looked for by value: ``b"\r" in data`` would raise and clear a TypeError)
            data = data.replace(b"\r", b"\n")
        if _BANG in data:
            data = data.replace(b"!", b"\n")
        pieces = data.split(b"\n")
        tail = pieces.pop()
        if (tail or self._rx or not self._reading or self.garble_share or len(data) >= MAX_LINE_LENGTH
                or b"" in pieces):
            pieces.append(tail)
            self._parse_general(pieces)
            return
        # whole lines only, none empty or over-long: the request lines the backend sends each batch take
        # the short ways (a line seen before, a checksummed velocity command), anything else the general
        # parser
        cached = self._cache.get
        velocities = self._velocities.get
        v_prefix = self._v_prefix.get
        now_s = self._now_s
        general = 0
        out = self._out
        reply_end = _REPLY_END
        fold_checksum = _fold_checksum
        for line in pieces:
            action = cached(line)
            if action is not None:  # a request seen before (f, u, r lines repeat every batch)
                if action.__class__ is TwinAxis:  # ``f <axis>*NN``: the feedback, answered here
                    body = b"%f %f" % (action.pos_estimate, action.vel_estimate)
                    out.append(body + reply_end[fold_checksum(body)])
                else:
                    action()
                continue
            velocity = velocities(line)  # a velocity command seen before: its axis and value
            if velocity is None and v_prefix(line[:4]) is not None:
                velocity = self._velocity_line(line)
            if velocity is not None:
                axis = self.axes[velocity[0]]
                axis.control_mode = CONTROL_MODE_VELOCITY
                axis.input_vel = velocity[1]
                axis.last_feed_s = now_s
                continue
            general += 1
            self._process_line(line)  # (which counts its line)
        self.counters["lines"] += len(pieces) - general

    def _velocity_line(self, line: bytes) -> tuple[int, float] | None:
        """(axis, value) of ``v <axis> <vel>*NN`` with its checksum good, kept for the next time the same
        line comes (the host's values, at 10 µturn/s, repeat: 80 % of them in a 60 s sway); None
        for anything else (a torque feed-forward, no checksum, odd spacing, a comment), which goes the
        general way, with the same result or the error."""
        n = self._v_prefix[line[:4]]
        head, star, ck_text = line.partition(b"*")  # (the first '*': "v N " holds none)
        if ck_text != _DECIMAL[_checksum(head)]:  # (no '*': b"")
            return None
        try:
            value = float(head[4:])  # fails on a second number or a ';' comment
        except ValueError:
            return None
        if len(self._velocities) >= _VELOCITY_LINES_KEPT:
            self._velocities.clear()
        self._velocities[line] = velocity = (n, value)
        return velocity

    def _parse_general(self, pieces: list[bytes]) -> None:
        """Line by line, with a partial line pending, a dropped over-long one, or garbling."""
        rx = self._rx
        garble = self.garble_share
        for piece in pieces[:-1]:
            if rx:
                rx += piece
                line = bytes(rx)
                rx.clear()
            else:
                line = piece
            if self._reading and len(line) < MAX_LINE_LENGTH:
                if garble and self._rng.random() < garble:
                    line = self._garble(line)
                if line:
                    self._process_line(line)
            self._reading = True
        rx += pieces[-1]
        if len(rx) >= MAX_LINE_LENGTH:
            rx.clear()
            self._reading = False

    def _cached_motion(self, op: str, axis: TwinAxis, use_ck: bool) -> Callable[[], None] | TwinAxis:
        if op == "f":
            if use_ck:
                return axis  # (`_parse` formats a checksummed feedback reply itself: two of them a batch)
            out = self._out

            def feedback() -> None:
                out.append(b"%f %f\r\n" % (axis.pos_estimate, axis.vel_estimate))
            return feedback

        def feed() -> None:
            axis.last_feed_s = self._now_s
        return feed

    def _respond(self, text: str, with_checksum: bool) -> None:
        self._respond_bytes(text.encode("ascii"), with_checksum)

    def _respond_bytes(self, body: bytes, with_checksum: bool) -> None:
        out = body + (b"*%d\r\n" % _checksum(body) if with_checksum else b"\r\n")
        if self.garble_share and self._rng.random() < self.garble_share:
            out = self._garble(out[:-2]) + b"\r\n"
        self._out.append(out)  # (counted as the replies are written)

    def _process_line(self, line: bytes) -> None:
        self.counters["lines"] += 1
        raw = line
        semi = line.find(b";")
        if semi >= 0:
            line = line[:semi]
        star = line.find(b"*")
        use_ck = star >= 0
        if use_ck:
            tail = line[star + 1:].strip()
            if not tail.isdigit() or int(tail) != _checksum(line[:star]):
                self.counters["bad_checksum"] += 1
                return
            line = line[:star]
        try:
            cmd = line.decode("ascii")
        except UnicodeDecodeError:
            cmd = "\x00"
        if not cmd:
            return
        op = cmd[0]
        parts = cmd.split()
        if op in "vcfu" and (len(parts[0]) == 1):
            self._motion_command(op, parts, use_ck)
            if op in "fu" and len(parts) == 2 and parts[1] in ("0", "1") and len(self._cache) < 256:
                self._cache[raw] = self._cached_motion(op, self.axes[int(parts[1])], use_ck)
        elif op == "r" and parts[0] == "r":
            self._read(parts, use_ck)
            if len(parts) == 2 and parts[1] in self._props and len(self._cache) < 256:
                self._cache[raw] = self._cached_read(self._props[parts[1]][0], use_ck)
        elif op == "w" and parts[0] == "w":
            self._write(parts, use_ck)
        elif op == "s":
            if cmd[1:2] == "c":
                for a in self.axes:
                    a.error = a.motor_error = a.encoder_error = a.controller_error = 0
                    if a.encoder_ready is False:
                        a.encoder_ready = True
            # ss / se / sr: no configuration to save or erase; a reboot changes nothing here
        elif op == "i":
            self._respond("Hardware version: 3.6-24V", use_ck)
            self._respond("Firmware version: {}.{}.{}".format(*self.firmware), use_ck)
        else:
            self.counters["unknown"] += 1
            self._respond("unknown command", use_ck)

    def _axis_of(self, parts: list[str], use_ck: bool) -> TwinAxis | None:
        try:
            n = int(parts[1])
            if n < 0:
                raise ValueError
        except (IndexError, ValueError):
            self._respond("invalid command format", use_ck)
            return None
        if n >= len(self.axes):
            self._respond(f"invalid motor {n}", use_ck)
            return None
        return self.axes[n]

    def _motion_command(self, op: str, parts: list[str], use_ck: bool) -> None:
        axis = self._axis_of(parts, use_ck)
        if axis is None:
            return
        if op == "f":
            self._respond(f"{axis.pos_estimate:f} {axis.vel_estimate:f}", use_ck)
            return
        if op == "u":
            axis.last_feed_s = self._now_s
            return
        try:
            value = float(parts[2])
            ff = float(parts[3]) if len(parts) > 3 else None
        except (IndexError, ValueError):
            self._respond("invalid command format", use_ck)
            return
        if op == "v":
            axis.control_mode = CONTROL_MODE_VELOCITY
            axis.input_vel = value
            if ff is not None:
                axis.input_torque = ff
        else:  # c
            axis.control_mode = CONTROL_MODE_TORQUE
            axis.input_torque = value
        axis.last_feed_s = self._now_s

    # ------------------------------------------------------------ properties

    def _property_tree(self) -> dict[str, tuple[Callable[[], Any], Callable[[str], bool] | None]]:
        tree: dict[str, tuple[Callable[[], Any], Callable[[str], bool] | None]] = {
            "fw_version_major": (lambda: self.firmware[0], None),
            "fw_version_minor": (lambda: self.firmware[1], None),
            "fw_version_revision": (lambda: self.firmware[2], None),
            "hw_version_major": (lambda: 3, None),
            "hw_version_minor": (lambda: 6, None),
            "vbus_voltage": (lambda: self.vbus_voltage, None),
        }
        for i, a in enumerate(self.axes):
            def attr(obj: Any, name: str, kind: type, writable: bool = True) -> tuple[Any, Any]:
                def get() -> Any:
                    return getattr(obj, name)
                get.attribute = (obj, name)  # type: ignore[attr-defined]

                def put(text: str) -> bool:
                    try:
                        v = kind(float(text)) if kind is not bool else bool(int(float(text)))
                    except ValueError:
                        return False
                    setattr(obj, name, v)
                    return True
                return (get, put if writable else None)

            def requested(text: str, a: TwinAxis = a) -> bool:
                try:
                    a.request(int(text))
                except ValueError:
                    return False
                return True

            p = f"axis{i}."
            tree.update({
                p + "error": attr(a, "error", int),
                p + "current_state": (lambda a=a: a.current_state, None),
                p + "requested_state": (lambda a=a: a.requested_state, requested),
                p + "motor.error": attr(a, "motor_error", int),
                p + "motor.is_calibrated": (lambda a=a: a.c.is_calibrated, None),
                p + "motor.config.motor_type": attr(a.c, "motor_type", int),
                p + "motor.config.current_lim": attr(a.c, "current_lim", float),
                p + "motor.config.torque_constant": attr(a.c, "torque_constant", float),
                p + "encoder.error": attr(a, "encoder_error", int),
                p + "encoder.is_ready": (lambda a=a: a.encoder_ready, None),
                p + "encoder.config.cpr": attr(a.c, "cpr", int),
                p + "encoder.pos_estimate": (lambda a=a: a.pos_estimate, None),
                p + "encoder.vel_estimate": (lambda a=a: a.vel_estimate, None),
                p + "controller.error": attr(a, "controller_error", int),
                p + "controller.input_vel": attr(a, "input_vel", float),
                p + "controller.config.control_mode": attr(a, "control_mode", int),
                p + "controller.config.input_mode": attr(a, "input_mode", int),
                p + "controller.config.vel_limit": attr(a.c, "vel_limit", float),
                p + "controller.config.vel_gain": attr(a.c, "vel_gain", float),
                p + "controller.config.vel_integrator_gain": attr(a.c, "vel_integrator_gain", float),
                p + "config.enable_watchdog": attr(a, "enable_watchdog", bool),
                p + "config.watchdog_timeout": attr(a, "watchdog_timeout", float),
            })
        return tree

    @staticmethod
    def _value_text(value: Any) -> bytes:
        if isinstance(value, bool):
            return b"1" if value else b"0"
        if isinstance(value, float):
            return _fmt_float(value).encode("ascii")
        return str(value).encode("ascii")

    def _cached_read(self, getter: Callable[[], Any], use_ck: bool) -> Callable[[], None]:
        out, text = self._out, self._value_text
        attribute = getattr(getter, "attribute", None)
        if attribute is not None and use_ck:  # (the error poll's ``r axisN.error``: an int, read directly)
            obj, name = attribute
            replies: dict[int, bytes] = {}  # the reply to each integer value read so far (errors: a few)

            def read_attribute() -> None:
                value = getattr(obj, name)
                if type(value) is int:  # (not a bool, whose reply differs from its equal int's)
                    reply = replies.get(value)
                    if reply is None:
                        body = b"%d" % value  # (= `_value_text` for an int)
                        reply = body + _REPLY_END[_checksum(body)]
                        if len(replies) < 64:
                            replies[value] = reply
                    out.append(reply)
                    return
                body = text(value)
                out.append(body + _REPLY_END[_checksum(body)])
            return read_attribute

        def read() -> None:
            body = text(getter())
            out.append(body + (_REPLY_END[_checksum(body)] if use_ck else b"\r\n"))
        return read

    def _property(self, parts: list[str], use_ck: bool) -> Any:
        """The (getter, setter) of the property an `r` / `w` line names, or None after the error reply."""
        if len(parts) < 2:
            self._respond("invalid command format", use_ck)
            return None
        entry = self._props.get(parts[1])
        if entry is None:
            self._respond("invalid property", use_ck)
        return entry

    def _read(self, parts: list[str], use_ck: bool) -> None:
        entry = self._property(parts, use_ck)
        if entry is not None:
            self._respond_bytes(self._value_text(entry[0]()), use_ck)

    def _write(self, parts: list[str], use_ck: bool) -> None:
        entry = self._property(parts, use_ck)
        if entry is None:
            return
        setter = entry[1]
        if setter is None or len(parts) < 3 or not setter(parts[2]):
            self._respond("not implemented", use_ck)


class _UsbHostEnd(MemoryTransport):
    """The host's end of the USB line: the board handles each write at once (a USB CDC exchange takes
    well under a control cycle), so a reply is there for the host's next read."""

    board: SimulatedOdrive | None = None

    def write(self, data: bytes) -> None:
        peer, board = self.peer, self.board
        if self.closed or board is None or peer is None or peer.closed or peer.inbox:
            # the pipe's own way (a closed end, bytes put in the board's inbox some other way)
            super().write(data)
            if board is not None:
                board.service()
            return
        board.take(data, self.inbox)  # the same, without the bytes' stop in the board's inbox


def odrive_on_pipe(seed: int = 0, clock: Any = None, **kwargs: Any) -> tuple[SimulatedOdrive, MemoryTransport]:
    """A simulated ODrive on one end of an in-memory byte pipe, and the host's end. With a `clock` the
    board answers each write at once (USB CDC); without, only when `service` is called."""
    board_end = MemoryTransport()
    host_end = _UsbHostEnd() if clock is not None else MemoryTransport()
    board_end.peer, host_end.peer = host_end, board_end
    board_end.description, host_end.description = "simulated ODrive (board end)", "simulated ODrive (USB CDC)"
    board = SimulatedOdrive(board_end, seed=seed, clock=clock, **kwargs)
    if isinstance(host_end, _UsbHostEnd):
        host_end.board = board
    return board, host_end


def odrive_on_pty(seed: int = 0, clock: Any = None, **kwargs: Any) -> tuple[SimulatedOdrive, PtyDeviceEnd]:
    """A simulated ODrive on the device side of a pseudo-terminal (`sitl.pty_line`): the host opens
    ``end.path`` as its serial device, as it opens ``/dev/ttyACM0`` on hardware. The board answers what
    has arrived whenever `service` is called (the real-time simulation: every loop cycle, on `clock`)."""
    end = PtyDeviceEnd()
    return SimulatedOdrive(end, seed=seed, clock=clock, **kwargs), end  # type: ignore[arg-type]
