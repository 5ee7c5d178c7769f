"""`mavgimbal calibrate --sim`: the simulated gimbal as a unit fresh from assembly, and a person to handle it.

The world is the project's own `Simulation` (so `build_app`, the configured motor backend and its
twin, the simulated ADIS16350 and autopilot), lockstep, with

* a unit's own errors (`UnitErrors`): the accelerometer's sensitivity error and offset per axis (in
  the simulated part, so the driver reads them through its registers), the encoders' offset and
  direction against the joints (in the ODrive twin), and where the joints were left;
* a simulated person (`SimulatedOperator`) who does what the calibration asks: turns the vehicle
  into each of the six positions (the carrier the plant and the IMU sit on really rotates, along a
  smooth path), and, with the motors off, turns the camera by hand to look along the nose.

`truth()` says what a perfect calibration would find, for the checks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavgimbal.motors import ODRIVE
from mavgimbal.types import GRAVITY_M_S2
from sitl.motion import HandledMotion, _quintic
from sitl.simulation import SimOptions, Simulation
from sitl.tuning_sim import LockstepRunner

# the six positions as carrier attitudes (roll, pitch, yaw), degrees: Z-Y-X Euler angles, FRD
POSITION_ATTITUDES_DEG: dict[str, tuple[float, float, float]] = {
    "level": (0.0, 0.0, 0.0),
    "left": (-90.0, 0.0, 0.0),
    "right": (90.0, 0.0, 0.0),
    "nose_down": (0.0, -90.0, 0.0),
    "nose_up": (0.0, 90.0, 0.0),
    "back": (180.0, 0.0, 0.0),
    "level_again": (0.0, 0.0, 0.0),
}
TURN_S = 2.5  # how long the person takes to turn the vehicle into a position
LET_GO_S = 0.3  # ... and from there to confirming
HAND_TURN_S = 1.5  # turning the camera by hand


@dataclass(frozen=True)
class UnitErrors:
    """One unit's errors. Accelerometer: relative sensitivity error and offset per axis (data sheet §5:
    sensitivity 2.471 .. 2.572 mg/LSB, about ±2 %); encoders: pos_estimate (turns) at joint 0 and the
    sign of the count per axis (pitch, yaw); the joints' true angles at the start."""

    accel_scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_offset_mg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    encoder_offset_turns: tuple[float, float] = (0.0, 0.0)
    encoder_direction: tuple[int, int] = (1, 1)
    pitch0_deg: float = 0.0
    yaw0_deg: float = 0.0

    @staticmethod
    def draw(seed: int) -> UnitErrors:
        """A unit as it might come: scale within the data sheet's tolerance, offsets of tens of mg, the
        encoder magnets glued at any angle within ±36°, the camera left turned up to ±15° in yaw."""
        rng = np.random.default_rng([seed, 0xCA1])
        s = rng.uniform(-0.02, 0.02, 3)
        o = rng.uniform(-40.0, 40.0, 3)
        e = rng.uniform(-0.1, 0.1, 2)
        return UnitErrors((float(s[0]), float(s[1]), float(s[2])), (float(o[0]), float(o[1]), float(o[2])),
                          (float(e[0]), float(e[1])), (1, 1), 0.0, float(rng.uniform(-15.0, 15.0)))


class Hand:
    """A person's hand on a joint (the plant's `JointDriver` around the motor's): while it holds the joint,
    the joint follows the hand (the motor must be off); otherwise the motor's driver alone."""

    def __init__(self, driver: Any, clock: Any) -> None:
        self.driver = driver
        self.clock = clock
        self.active = False
        self._from = self._to = 0.0
        self._t0 = 0.0
        self._d = 1.0
        self._release_s = math.inf

    def turn(self, from_rad: float, to_rad: float, duration_s: float, hold_s: float) -> float:
        """Take the joint from where it is to `to_rad`, hold it `hold_s` more; returns when it is there."""
        self.active = True
        self._from, self._to, self._t0, self._d = from_rad, to_rad, self.clock.now_s(), duration_s
        self._release_s = self._t0 + duration_s + hold_s
        return self._t0 + duration_s

    def joint_rate(self, rate_rad_s: float, angle_rad: float, inertia_kg_m2: float, other_accel_rad_s2: float,
                   dt_s: float) -> float:
        now = self.clock.now_s()
        if self.active and now > self._release_s:
            self.active = False
        if not self.active:
            return self.driver.joint_rate(rate_rad_s, angle_rad, inertia_kg_m2, other_accel_rad_s2, dt_s)
        h, dh, _ = _quintic((now + dt_s - self._t0) / self._d)
        target = self._from + (self._to - self._from) * h
        want = (self._to - self._from) * dh / self._d + 20.0 * (target - angle_rad)
        # the idle motor's driver integrates what it is given: the hand's push makes the rate `want`
        return self.driver.joint_rate(rate_rad_s, angle_rad, inertia_kg_m2, (want - rate_rad_s) / dt_s, dt_s)


class CalibrationWorld:
    """The simulated gimbal with a unit's errors (module doc); `operator` is the person handling it."""

    def __init__(self, cfg: dict[str, Any], seed: int = 0, unit: UnitErrors | None = None,
                 scenario: str = "still") -> None:
        self.cfg = cfg
        self.unit = unit or UnitErrors()
        self.sim = Simulation(SimOptions(scenario=scenario, duration_s=1.0, seed=seed, config=cfg))
        sim, u = self.sim, self.unit
        self.app = sim.app
        self.runner = LockstepRunner(sim)
        self.motion: HandledMotion | None = None
        if scenario == "still":
            self.motion = HandledMotion()
            sim.motion = self.motion
        sim.sensor.replace_errors(accel_scale_error=tuple(u.accel_scale_error),
                                  accel_offset_mg=tuple(u.accel_offset_mg))
        sim.plant.pitch_rad = math.radians(u.pitch0_deg)
        sim.plant.yaw_rad = math.radians(u.yaw0_deg)
        self.hand: Hand | None = None
        if sim.motor_twin is not None:
            od = cfg["motors"]["odrive"]
            for k, axis in enumerate(("pitch", "yaw")):
                twin_axis = sim.motor_twin.axes[od[axis]["axis"]]
                twin_axis.c = dataclasses.replace(twin_axis.c, encoder_offset_turns=u.encoder_offset_turns[k],
                                                  encoder_direction=u.encoder_direction[k])
                angle = sim.plant.pitch_rad if k == 0 else sim.plant.yaw_rad
                twin_axis.pos_estimate = u.encoder_offset_turns[k] + u.encoder_direction[k] * angle / (2 * math.pi)
            drivers = sim.plant.drivers
            assert drivers is not None
            self.hand = Hand(drivers[1], sim.clock)
            sim.plant.drivers = (drivers[0], self.hand)

    def operator(self, fidget: str | None = None, attended: bool = True) -> SimulatedOperator:
        return SimulatedOperator(self, fidget, attended)

    def truth(self) -> dict[str, Any]:
        """What a perfect calibration finds: the accelerometer scale that undoes the unit's sensitivity, the
        offset registers that cancel its bias (m/s²), the ODrive keys that match the encoders."""
        gain, bias_g = self.sim.sensor.accel_errors()
        out: dict[str, Any] = {"accel_scale": [1.0 / g for g in gain],
                               "accel_offsets_m_s2": [-b * GRAVITY_M_S2 for b in bias_g]}
        if self.cfg["motors"]["backend"] == ODRIVE:
            for k, axis in enumerate(("pitch", "yaw")):
                out[f"motors.odrive.{axis}.zero_offset_turns"] = self.unit.encoder_offset_turns[k]
                out[f"motors.odrive.{axis}.direction"] = self.unit.encoder_direction[k]
        return out

    def close(self) -> None:
        self.sim.close()


class SimulatedOperator:
    """The person: does what is asked (turns the vehicle, points the camera), then confirms. `fidget`
    names a position in which the person bumps the vehicle during the measurement. Not `attended`
    (`--yes`): the person still turns the vehicle, but nobody confirms, so each position is taken as
    soon as the IMU shows it, and the steps that need a confirmation are skipped."""

    def __init__(self, world: CalibrationWorld, fidget: str | None = None, attended: bool = True) -> None:
        self.world = world
        self.fidget = fidget
        self.attended = attended
        self.ready_s = math.inf
        self.log: list[str] = []
        self.say: Callable[[str], None] = self.log.append

    def _now(self) -> float:
        return self.world.sim.clock.now_s()

    def ask(self, task: str, text: str) -> None:
        self.say(f"  {text} (the simulated person does it)")
        w = self.world
        now = self._now()
        if task.startswith("accel6:") and w.motion is not None:
            name = task.split(":", 1)[1]
            r, p, y = (math.radians(a) for a in POSITION_ATTITUDES_DEG[name])
            self.ready_s = now + w.motion.move_to(r, p, y, TURN_S) + LET_GO_S
            if name == self.fidget:
                self.fidget = None
                # a bump 1.2 s after letting go: inside the 2 s measurement that starts once it is still
                w.motion.move_to(r + math.radians(8.0), p, y, 0.6, delay_s=TURN_S + LET_GO_S + 1.2)
                w.motion.move_to(r, p, y, 0.6)
        elif task == "yaw_forward" and w.hand is not None:
            there = w.hand.turn(w.sim.plant.yaw_rad, 0.0, HAND_TURN_S, hold_s=LET_GO_S + 1.5)
            self.ready_s = there + LET_GO_S
        else:
            self.ready_s = now

    def confirmed(self) -> bool:
        return not self.attended or self._now() >= self.ready_s
