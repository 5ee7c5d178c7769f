"""Servo motor backend: the joints are hobby servos driven by the autopilot's outputs.

Many gimbals in use are two servos on autopilot outputs. The stabilizer commands joint *rates*
(`motors.MotorCommand`); this backend integrates them into joint angles, maps each angle to a pulse
width through the per-axis calibration in the config, and asks the autopilot to output it:

* ArduPilot: ``MAV_CMD_DO_SET_SERVO`` (183) in a COMMAND_LONG, param1 = servo output number
  (SERVOn), param2 = pulse width in µs; one command per axis. Since ArduPilot 4.0 it works on any
  output whatever its ``SERVOn_FUNCTION`` (best set to 0 "disabled" so nothing else drives it).
* PX4: ``MAV_CMD_DO_SET_ACTUATOR`` (187) in a COMMAND_LONG, param1..6 = the outputs assigned
  "Peripheral via Actuator Set 1..6", each normalised to −1..1 (NaN: leave unchanged), param7 = the
  actuator-set index. PX4 maps −1..1 onto that output's own PWM min/max, so `pwm_min_us`/`pwm_max_us`
  here must equal the output's configured range for the calibration to hold.

Calibration per axis: the joint is at `angle_min_deg` when the servo gets `pwm_min_us` and at
`angle_max_deg` at `pwm_max_us` (swapped with `reversed`), linear in between — a two-point calibration
that covers the servo's offset, scale and direction. Angles outside the range are clamped (the range is
the servo's travel, so it also acts as the mechanical limit of a servo gimbal).

Traffic: a batch goes out at most `send_rate_hz` times a second, and holds only axes whose pulse width
(whole µs) changed since it was last sent, so a still gimbal sends nothing (optionally a refresh every
`refresh_s` guards against a command lost on a lossy link).

States (`motors.MotorState`): DRIVE integrates the joint rates; HOLD keeps the joint angles (nothing
new to send); NEUTRAL slews both joints to 0° at `neutral_rate_dps` (no step); OFF stops commanding:
ArduPilot gets pulse width 0 on both outputs, which ArduPilot outputs as "no pulses" so an analog servo
goes limp; PX4's command has no such value (NaN means "unchanged"), so there the outputs keep their last
value and the backend just stops sending.

The joint angles this backend reports are the commanded ones: a hobby servo has no encoder feedback on
the bus; its real position lags by the servo's own slew time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mavgimbal.clock import Clock
from mavgimbal.mavlink_dialect import mavlink
from mavgimbal.motors.base import MotorCommand, MotorState
from mavgimbal.schema import ConfigError, Key, Section
from mavgimbal.types import GimbalDeviceError

if TYPE_CHECKING:
    from mavgimbal.vehicle import Identity

# the values of the config's motors.backend
ARDUPILOT = "ardupilot-servo"
PX4 = "px4-actuator"


def _axis_config(channel: int, angle_min_deg: float, angle_max_deg: float) -> Section:
    return {
        "channel": Key(channel, "ArduPilot: servo output number (SERVOn); PX4: actuator 1..6 of the set",
                       int, min=1, max=32),
        "pwm_min_us": Key(1000, "shortest pulse the servo takes", int, min=500, max=2500),
        "pwm_max_us": Key(2000, "longest pulse the servo takes", int, min=500, max=2500),
        "angle_min_deg": Key(angle_min_deg, "joint angle at pwm_min_us (at pwm_max_us if reversed)",
                             float, min=-180.0, max=180.0),
        "angle_max_deg": Key(angle_max_deg, "joint angle at pwm_max_us (at pwm_min_us if reversed)",
                             float, min=-180.0, max=180.0),
        "reversed": Key(False, "a longer pulse turns the joint the negative way (down / left)"),
    }


# the config's motors.servo section (motors.backend picks ArduPilot's or PX4's command)
CONFIG: Section = {
    "target_component": Key(1, "component id of the autopilot", int, min=1, max=255),
    "actuator_set": Key(0, "PX4 only: actuator-set index (param7; 1 means actuators 7..12)", int, min=0, max=10),
    "send_rate_hz": Key(25.0, "most command batches per second", float, min=1.0, max=100.0),
    "refresh_s": Key(0.0, "resend unchanged values after this long (0: only on change)", float, min=0.0,
                     max=60.0),
    "neutral_rate_dps": Key(60.0, "speed of the slew to neutral", float, min=1.0, max=1000.0),
    "pitch": _axis_config(9, -90.0, 30.0),
    # the default yaw travel covers the default ±160° yaw limits (a multi-turn, sail-winch class servo);
    # a 180° servo takes ±90 here and stabilizer.yaw_min_deg / yaw_max_deg ±90
    "yaw": _axis_config(10, -160.0, 160.0),
}


@dataclass(frozen=True, slots=True)
class ServoAxis:
    """One axis' calibration (SI angles)."""

    channel: int = 9
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000
    angle_min_rad: float = math.radians(-90.0)
    angle_max_rad: float = math.radians(30.0)
    reversed: bool = False

    def clamp(self, angle_rad: float) -> float:
        lo, hi = self.angle_min_rad, self.angle_max_rad
        return lo if angle_rad < lo else hi if angle_rad > hi else angle_rad

    def fraction(self, angle_rad: float) -> float:
        """0 at pwm_min_us, 1 at pwm_max_us, after clamping the angle to the calibrated range."""
        f = (self.clamp(angle_rad) - self.angle_min_rad) / (self.angle_max_rad - self.angle_min_rad)
        return 1.0 - f if self.reversed else f

    def pwm_us(self, angle_rad: float) -> int:
        return int(round(self.pwm_min_us + self.fraction(angle_rad) * (self.pwm_max_us - self.pwm_min_us)))

    def normalised(self, angle_rad: float) -> float:
        """PX4's −1..1 for the same pulse width as `pwm_us` (quantised to whole µs like it)."""
        return 2.0 * (self.pwm_us(angle_rad) - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us) - 1.0

    def angle_rad(self, pwm_us: float) -> float:
        """Inverse of `pwm_us` (for tests and diagnostics)."""
        f = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        if self.reversed:
            f = 1.0 - f
        return self.angle_min_rad + f * (self.angle_max_rad - self.angle_min_rad)


@dataclass(frozen=True, slots=True)
class ServoParams:
    autopilot: str = ARDUPILOT
    target_component: int = 1
    actuator_set: int = 0
    send_rate_hz: float = 25.0
    refresh_s: float = 0.0
    neutral_rate_rad_s: float = math.radians(60.0)
    pitch: ServoAxis = ServoAxis()
    yaw: ServoAxis = ServoAxis(10, 1000, 2000, math.radians(-160.0), math.radians(160.0))

    @classmethod
    def from_config(cls, cfg: dict[str, Any], autopilot: str = ARDUPILOT, path: str = "motors.servo") -> ServoParams:
        """From a validated CONFIG section; checks what the per-key ranges cannot."""
        if autopilot not in (ARDUPILOT, PX4):
            raise ConfigError([f"motors.backend: {autopilot!r} is not a servo backend (allowed: {ARDUPILOT}, {PX4})"])
        problems: list[str] = []
        axes = {}
        for name in ("pitch", "yaw"):
            a = cfg[name]
            if a["pwm_min_us"] >= a["pwm_max_us"]:
                problems.append(f"{path}.{name}.pwm_min_us: must be below pwm_max_us "
                                f"(allowed: an integer < {a['pwm_max_us']})")
            if a["angle_min_deg"] >= a["angle_max_deg"]:
                problems.append(f"{path}.{name}.angle_min_deg: must be below angle_max_deg "
                                f"(allowed: a number < {a['angle_max_deg']}; use reversed for direction)")
            if not a["angle_min_deg"] <= 0.0 <= a["angle_max_deg"]:
                problems.append(f"{path}.{name}.angle_min_deg: the range must contain 0° (neutral) "
                                f"(allowed: angle_min_deg <= 0 <= angle_max_deg)")
            if autopilot == PX4 and a["channel"] > 6:
                problems.append(f"{path}.{name}.channel: PX4 sets actuators 1..6 of a set "
                                f"(allowed: integer 1 .. 6)")
            axes[name] = ServoAxis(a["channel"], a["pwm_min_us"], a["pwm_max_us"], math.radians(a["angle_min_deg"]),
                                   math.radians(a["angle_max_deg"]), bool(a["reversed"]))
        if cfg["pitch"]["channel"] == cfg["yaw"]["channel"]:
            problems.append(f"{path}.yaw.channel: pitch and yaw need different outputs "
                            f"(allowed: any integer but {cfg['pitch']['channel']})")
        if problems:
            raise ConfigError(problems)
        return cls(autopilot, cfg["target_component"], cfg["actuator_set"], float(cfg["send_rate_hz"]),
                   float(cfg["refresh_s"]), math.radians(cfg["neutral_rate_dps"]), axes["pitch"], axes["yaw"])


def set_servo_message(target_system: int, target_component: int, channel: int, pwm_us: int) -> Any:
    """COMMAND_LONG MAV_CMD_DO_SET_SERVO (ArduPilot)."""
    return mavlink.MAVLink_command_long_message(target_system, target_component, mavlink.MAV_CMD_DO_SET_SERVO, 0,
                                                float(channel), float(pwm_us), 0.0, 0.0, 0.0, 0.0, 0.0)


def set_actuator_message(target_system: int, target_component: int, values: dict[int, float],
                         actuator_set: int = 0) -> Any:
    """COMMAND_LONG MAV_CMD_DO_SET_ACTUATOR (PX4): {actuator 1..6: value −1..1}, the others NaN."""
    params = [math.nan] * 6
    for actuator, value in values.items():
        params[actuator - 1] = value
    return mavlink.MAVLink_command_long_message(target_system, target_component, mavlink.MAV_CMD_DO_SET_ACTUATOR, 0,
                                                *params, float(actuator_set))


class ServoOutput:
    """`motors.MotorOutput` over the autopilot's servo outputs.

    `send` takes each pymavlink message (the app passes its autopilot link's `send`);
    the commands are addressed to the autopilot: our own system (`identity`, shared with the links, read
    at each send), or the fixed `target_system` when no identity is given.
    """

    def __init__(self, params: ServoParams, clock: Clock, send: Callable[[Any], None], target_system: int = 1,
                 initial_angles_rad: tuple[float, float] = (0.0, 0.0), *,
                 identity: Identity | None = None) -> None:
        self.p = params
        self.clock = clock
        self.send = send
        self._target_system = target_system
        self.identity = identity
        self.state = MotorState.OFF
        self.pitch_rad = params.pitch.clamp(initial_angles_rad[0])
        self.yaw_rad = params.yaw.clamp(initial_angles_rad[1])
        self.pitch_rate_rad_s = 0.0
        self.yaw_rate_rad_s = 0.0
        self._last_t: float | None = None
        self._next_send_s = -math.inf
        self._sent: dict[str, int | None] = {"pitch": None, "yaw": None}  # pulse widths last sent, 0 = off
        self._sent_at_s: dict[str, float] = {"pitch": -math.inf, "yaw": -math.inf}
        self.messages_sent = 0

    @property
    def target_system(self) -> int:
        return self.identity.effective_system_id if self.identity is not None else self._target_system

    @target_system.setter
    def target_system(self, system_id: int) -> None:
        self._target_system = system_id

    # ------------------------------------------------------------ MotorOutput

    def command(self, cmd: MotorCommand) -> None:
        now = self.clock.now_s()
        dt = 0.0 if self._last_t is None else max(0.0, min(now - self._last_t, 0.1))
        self._last_t = now
        self.state = cmd.state
        if cmd.state is MotorState.DRIVE:
            self.pitch_rad, self.pitch_rate_rad_s = self._move(self.p.pitch, self.pitch_rad,
                                                               cmd.pitch_joint_rate_rad_s, dt)
            self.yaw_rad, self.yaw_rate_rad_s = self._move(self.p.yaw, self.yaw_rad, cmd.yaw_joint_rate_rad_s, dt)
        elif cmd.state is MotorState.NEUTRAL:
            self.pitch_rad, self.pitch_rate_rad_s = self._to_neutral(self.p.pitch, self.pitch_rad, dt)
            self.yaw_rad, self.yaw_rate_rad_s = self._to_neutral(self.p.yaw, self.yaw_rad, dt)
        else:  # HOLD, OFF
            self.pitch_rate_rad_s = self.yaw_rate_rad_s = 0.0
        self._maybe_send(now)

    def joint_angles_rad(self) -> tuple[float, float] | None:
        return (self.pitch_rad, self.yaw_rad)

    def joint_rates_rad_s(self) -> tuple[float, float] | None:
        return (self.pitch_rate_rad_s, self.yaw_rate_rad_s)

    def driving(self) -> bool:
        return True  # nothing to know: the autopilot does not confirm the outputs

    def failure_flags(self) -> GimbalDeviceError:
        return GimbalDeviceError.NONE  # the autopilot reports no servo faults over MAVLink

    def close(self) -> None:
        """Nothing to release: the outputs keep their last pulse width (the servos hold)."""

    def describe(self) -> dict[str, object]:
        return {"backend": self.p.autopilot, "command_rate_hz": self.p.send_rate_hz}

    # ------------------------------------------------------------ internals

    @staticmethod
    def _move(axis: ServoAxis, angle: float, rate: float, dt: float) -> tuple[float, float]:
        new = axis.clamp(angle + rate * dt)
        return new, ((new - angle) / dt if dt > 0.0 else 0.0)

    def _to_neutral(self, axis: ServoAxis, angle: float, dt: float) -> tuple[float, float]:
        step = self.p.neutral_rate_rad_s * dt
        new = 0.0 if abs(angle) <= step else angle - math.copysign(step, angle)
        return axis.clamp(new), ((new - angle) / dt if dt > 0.0 else 0.0)

    def wanted_pwm_us(self) -> dict[str, int]:
        """The pulse widths the current state asks for (0 = off, ArduPilot)."""
        if self.state is MotorState.OFF:
            return {"pitch": 0, "yaw": 0}
        return {"pitch": self.p.pitch.pwm_us(self.pitch_rad), "yaw": self.p.yaw.pwm_us(self.yaw_rad)}

    def _maybe_send(self, now_s: float) -> None:
        if now_s < self._next_send_s:
            return
        p = self.p
        wanted = self.wanted_pwm_us()
        due = []
        for name in ("pitch", "yaw"):
            changed = wanted[name] != self._sent[name]
            stale = p.refresh_s > 0.0 and now_s - self._sent_at_s[name] >= p.refresh_s
            if changed or stale:
                due.append(name)
        if self.state is MotorState.OFF and p.autopilot == PX4:
            due = []  # no "off" value in DO_SET_ACTUATOR: stop sending (module doc)
        if not due:
            return
        self._next_send_s = now_s + 1.0 / p.send_rate_hz
        axes = {"pitch": p.pitch, "yaw": p.yaw}
        angles = {"pitch": self.pitch_rad, "yaw": self.yaw_rad}
        if p.autopilot == ARDUPILOT:
            for name in due:
                self.send(set_servo_message(self.target_system, p.target_component, axes[name].channel, wanted[name]))
                self.messages_sent += 1
        else:
            values = {axes[name].channel: axes[name].normalised(angles[name]) for name in due}
            self.send(set_actuator_message(self.target_system, p.target_component, values, p.actuator_set))
            self.messages_sent += 1
        for name in due:
            self._sent[name] = wanted[name]
            self._sent_at_s[name] = now_s
