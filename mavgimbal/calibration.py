"""`mavgimbal calibrate`: gyro bias, accelerometer level, motor direction and pitch joint zero, in that order.

Each step runs inside the running app, in the stabilizer's place (`update`/`state`, as the tune's
experiment), so the same code calibrates the hardware and the simulated gimbal; the motors hold
between moves.

1. **Gyro bias** — the ADIS16350's precision autonull (data sheet, COMMAND bit 4: the part averages
   its gyro outputs for 30 s and loads the offsets that null them, then stores them in flash). The
   part keeps sampling meanwhile, so the samples are watched: if the gyro (50 ms low-pass) moves away
   from its running mean by more than `MOTION_DPS`, or the accelerometer by more than `MOTION_M_S2`,
   the carrier moved and the step is refused (the offsets from before are put back).
2. **Accelerometer level** — with the vehicle level and still, 2 s of accelerometer mean; the offsets
   that make it read (0, 0, −g) (a level FRD sensor's specific force) go to XACCL_OFF..ZACCL_OFF
   (data sheet: 2.522 mg per LSB, 12 bits).
3. **Motor direction** — each joint is driven at +`MOVE_DPS` for `MOVE_S` and back; the gyro about that
   axis (pitch frame y, z) must see the positive rate (FRD: pitch up, yaw right), and an encoder, where
   the backend has one, must count the same way. A wrong sign is a reversed motor (or encoder).
4. **Pitch joint zero** — with the vehicle level and the camera level (step 2 makes the accelerometer's
   horizon the camera's), the pitch joint angle the backend reports is the joint's zero offset
   (reported; backends without an encoder report commanded angles, whose zero is their PWM calibration).

Nothing is written unless every step passed: the accelerometer offsets are written (and flashed) only
at the end, and the gyro offsets the autonull stored are put back if a later step fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mavgimbal.motors import MotorCommand, MotorState
from mavgimbal.types import GRAVITY_M_S2, CarrierState, GimbalDeviceError, GimbalSetpoint, GimbalState, ImuSample

MOTION_DPS = 1.0
MOTION_M_S2 = 0.3
LEVEL_S = 2.0
MOVE_DPS = 20.0
MOVE_S = 0.25
MAX_LEVEL_OFFSET_M_S2 = 1.5  # beyond this the vehicle is not level (or the part is broken): refused
CMD_PRECISION_AUTONULL = 0x10
CMD_FLASH_UPDATE = 0x08


@dataclass
class StepResult:
    name: str
    passed: bool
    detail: str
    values: dict[str, Any] = field(default_factory=dict)


class _Phase:
    """A timed job fed the app's IMU samples in place of the stabilizer; the motors hold or move."""

    def __init__(self, stabilizer: Any, duration_s: float) -> None:
        self.stabilizer = stabilizer
        self.duration_s = duration_s
        self.t0: float | None = None
        self.t_s = 0.0
        self.done = False

    def update(self, sample: ImuSample, setpoint: GimbalSetpoint, carrier: CarrierState | None,
               joints_rad: tuple[float, float] | None) -> MotorCommand:
        if self.t0 is None:
            self.t0 = sample.t_s
        self.t_s = sample.t_s - self.t0
        if self.t_s >= self.duration_s:
            self.done = True
            return MotorCommand(MotorState.HOLD)
        return self.sample(sample, joints_rad)

    def sample(self, sample: ImuSample, joints_rad: tuple[float, float] | None) -> MotorCommand:
        return MotorCommand(MotorState.HOLD)

    def state(self, now_s: float, setpoint: GimbalSetpoint, carrier: CarrierState | None,
              joints_rad: tuple[float, float] | None, failure: GimbalDeviceError) -> GimbalState:
        return self.stabilizer.state(now_s, setpoint, carrier, joints_rad, failure)

    def hold_loops(self) -> None:
        """The motors do not follow yet (a driver starting up): nothing of ours winds up."""


class StillWatch(_Phase):
    """Averages gyro and accelerometer while watching for motion (module doc, step 1)."""

    def __init__(self, stabilizer: Any, duration_s: float, tau_s: float = 0.05, warmup_s: float = 0.3) -> None:
        super().__init__(stabilizer, duration_s)
        self.tau_s = tau_s
        self.warmup_s = warmup_s
        self.n = 0
        self.gyro_sum = [0.0, 0.0, 0.0]
        self.acc_sum = [0.0, 0.0, 0.0]
        self._lp: list[float] | None = None
        self.max_gyro_dev_dps = 0.0
        self.max_acc_dev_m_s2 = 0.0

    def sample(self, sample: ImuSample, joints_rad: tuple[float, float] | None) -> MotorCommand:
        x = (*sample.gyro_rad_s, *sample.accel_m_s2)
        if self._lp is None:
            self._lp = list(x)
        k = min(1.0, (1.0 / 819.2) / self.tau_s)
        lp = self._lp
        for i in range(6):
            lp[i] += (x[i] - lp[i]) * k
        self.n += 1
        for i in range(3):
            self.gyro_sum[i] += x[i]
            self.acc_sum[i] += x[3 + i]
        if self.t_s > self.warmup_s and self.n > 1:
            gm = [s / self.n for s in self.gyro_sum]
            am = [s / self.n for s in self.acc_sum]
            self.max_gyro_dev_dps = max(self.max_gyro_dev_dps,
                                        math.degrees(max(abs(lp[i] - gm[i]) for i in range(3))))
            self.max_acc_dev_m_s2 = max(self.max_acc_dev_m_s2, max(abs(lp[3 + i] - am[i]) for i in range(3)))
        return MotorCommand(MotorState.HOLD)

    @property
    def moved(self) -> bool:
        return self.max_gyro_dev_dps > MOTION_DPS or self.max_acc_dev_m_s2 > MOTION_M_S2

    def means(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        n = max(1, self.n)
        return tuple(s / n for s in self.gyro_sum), tuple(s / n for s in self.acc_sum)


class DirectionMove(_Phase):
    """+MOVE_DPS on one joint for MOVE_S, then back (module doc, step 3); integrates what is seen."""

    def __init__(self, stabilizer: Any, axis: str) -> None:
        super().__init__(stabilizer, 2 * MOVE_S + 0.3)
        self.k = 0 if axis == "pitch" else 1
        self.axis = axis
        self.gyro_deg = 0.0  # integrated gyro about the axis during the outward move
        self.joint0: float | None = None
        self.joint_out: float | None = None

    def sample(self, sample: ImuSample, joints_rad: tuple[float, float] | None) -> MotorCommand:
        rate = math.radians(MOVE_DPS)
        if joints_rad is not None and self.joint0 is None:
            self.joint0 = joints_rad[self.k]
        if self.t_s < MOVE_S:
            u = rate
            g = sample.gyro_rad_s[1] if self.k == 0 else sample.gyro_rad_s[2]
            self.gyro_deg += math.degrees(g) / 819.2
        elif self.t_s < 2 * MOVE_S:
            if joints_rad is not None and self.joint_out is None:
                self.joint_out = joints_rad[self.k]
            u = -rate
        else:
            return MotorCommand(MotorState.HOLD)
        return MotorCommand(MotorState.DRIVE, u if self.k == 0 else 0.0, u if self.k == 1 else 0.0)


class Runner:
    def run_until(self, done: Callable[[], bool], timeout_s: float) -> None: ...


@dataclass
class CalibrationReport:
    steps: list[StepResult] = field(default_factory=list)
    written: list[str] = field(default_factory=list)
    config_changes: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.steps) and all(s.passed for s in self.steps)

    def as_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "steps": [vars(s) for s in self.steps], "written": self.written,
                "config_changes": self.config_changes}


def _run_phase(app: Any, runner: Runner, phase: _Phase) -> None:
    stab = app.stabilizer
    app.stabilizer = phase
    try:
        runner.run_until(lambda: phase.done, phase.duration_s + 5.0)
    finally:
        app.stabilizer = stab
    if not phase.done:
        raise RuntimeError("the control loop stopped during calibration")


def calibrate(app: Any, runner: Runner, *, say: Callable[[str], None] = lambda s: None,
              progress: Callable[[str, float], None] | None = None, autonull_s: float = 30.0,
              motors_config: dict[str, Any] | None = None) -> CalibrationReport:
    """Run the steps (module doc); write the part's offsets only if all passed. `say` prints what to do,
    `progress(what, fraction)` draws a bar on the waits. Config changes (a reversed servo) are returned
    in `config_changes` for the caller to write."""
    rep = CalibrationReport()
    imu = app.imu
    old_gyro = imu.read_gyro_offsets_rad_s()
    old_acc = imu.read_accel_offsets_m_s2()

    def watch(phase: _Phase, what: str) -> None:
        if progress is None:
            _run_phase(app, runner, phase)
            return
        stab = app.stabilizer
        app.stabilizer = phase
        try:
            last = -1.0
            def tick() -> bool:
                nonlocal last
                frac = min(1.0, phase.t_s / phase.duration_s)
                if frac - last >= 0.02 or phase.done:
                    last = frac
                    progress(what, frac)
                return phase.done
            runner.run_until(tick, phase.duration_s + 5.0)
        finally:
            app.stabilizer = stab

    # 1. gyro bias: precision autonull, watched
    say(f"gyro bias: keep the gimbal and the vehicle still for {autonull_s:.0f} s (ADIS16350 precision autonull)")
    imu.read_register("STATUS")
    imu.command(CMD_PRECISION_AUTONULL)
    still = StillWatch(app.stabilizer, autonull_s + 0.2)
    watch(still, "gyro bias")
    imu.wait_ready("precision autonull", 0.15)
    new_gyro = imu.read_gyro_offsets_rad_s()
    gyro_mean, _ = still.means()
    dps = [math.degrees(x) for x in new_gyro]
    if still.moved:
        rep.steps.append(StepResult("gyro_bias", False, f"the carrier moved during the autonull (gyro "
                                    f"{still.max_gyro_dev_dps:.2f}°/s, accelerometer {still.max_acc_dev_m_s2:.2f} "
                                    "m/s² from rest): refused, keep the vehicle still and run again",
                                    {"max_gyro_dev_dps": still.max_gyro_dev_dps,
                                     "max_acc_dev_m_s2": still.max_acc_dev_m_s2}))
    else:
        rep.steps.append(StepResult("gyro_bias", True, "offsets " + ", ".join(f"{x:+.3f}" for x in dps) + " °/s",
                                    {"gyro_offsets_dps": dps, "max_gyro_dev_dps": still.max_gyro_dev_dps}))

    # 2. accelerometer level (average with the new gyro offsets in; offsets computed, written at the end)
    acc_offsets = None
    if rep.passed:
        say(f"accelerometer level: the vehicle level and still for {LEVEL_S:.0f} s")
        level = StillWatch(app.stabilizer, LEVEL_S)
        watch(level, "level")
        _, acc_mean = level.means()
        target = (0.0, 0.0, -GRAVITY_M_S2)
        delta = [target[i] - acc_mean[i] for i in range(3)]
        acc_offsets = [old_acc[i] + delta[i] for i in range(3)]
        worst = max(abs(d) for d in delta)
        ok = not level.moved and worst <= MAX_LEVEL_OFFSET_M_S2
        why = ("moved during the measurement" if level.moved else
               f"{worst:.2f} m/s² off level: is the vehicle level?" if not ok else
               "offsets " + ", ".join(f"{x:+.3f}" for x in acc_offsets) + " m/s²")
        rep.steps.append(StepResult("accel_level", ok, why, {"accel_mean_m_s2": list(acc_mean),
                                                             "accel_offsets_m_s2": acc_offsets}))

    # 3. motor direction, 4. pitch joint zero
    if rep.passed:
        say(f"motor direction: each axis turns +{MOVE_DPS * MOVE_S:.0f}° and back")
        for axis in ("pitch", "yaw"):
            mv = DirectionMove(app.stabilizer, axis)
            _run_phase(app, runner, mv)
            expect = MOVE_DPS * MOVE_S
            imu_ok = mv.gyro_deg > 0.4 * expect
            enc = None if mv.joint0 is None or mv.joint_out is None else math.degrees(mv.joint_out - mv.joint0)
            enc_ok = enc is None or enc > 0.4 * expect
            if imu_ok and enc_ok:
                detail = f"IMU saw {mv.gyro_deg:+.1f}° for +{expect:.0f}° commanded" + (
                    "" if enc is None else f", joint reading {enc:+.1f}°")
            elif mv.gyro_deg < -0.4 * expect and motors_config is not None and "servo" in motors_config:
                servo = motors_config["servo"][axis]
                rep.config_changes[f"motors.servo.{axis}.reversed"] = not servo["reversed"]
                imu_ok = True
                detail = (f"IMU saw {mv.gyro_deg:+.1f}° for +{expect:.0f}°: the servo turns the wrong way; "
                          f"motors.servo.{axis}.reversed becomes {not servo['reversed']}")
            else:
                detail = (f"IMU saw {mv.gyro_deg:+.1f}° for +{expect:.0f}° commanded"
                          + ("" if enc is None else f", joint reading {enc:+.1f}°")
                          + ": wrong direction or no motion (motor wiring, encoder direction)")
            rep.steps.append(StepResult(f"direction_{axis}", imu_ok and enc_ok, detail,
                                        {"imu_deg": mv.gyro_deg, "joint_deg": enc}))
        joints = app.motors.joint_angles_rad()
        if rep.passed and joints is not None:
            # the level step made the camera's horizon the accelerometer's: the pitch joint's reading now
            # (camera level, vehicle level) is its zero offset
            zero = math.degrees(joints[0])
            rep.steps.append(StepResult("pitch_joint_zero", abs(zero) < 10.0,
                                        f"pitch joint reads {zero:+.2f}° with the camera level: zero offset "
                                        f"{zero:+.2f}°" + ("" if abs(zero) < 10.0 else " (over 10°: check the "
                                                           "encoder's mounting)"), {"zero_offset_deg": zero}))

    # writes: all or nothing
    if rep.passed and acc_offsets is not None:
        imu.write_accel_offsets_m_s2(acc_offsets)
        imu.flash_update()
        rep.written.append("ADIS16350 XACCL_OFF..ZACCL_OFF (flash)")
        rep.written.append("ADIS16350 XGYRO_OFF..ZGYRO_OFF (flash, by the autonull)")
    else:
        imu.write_gyro_offsets_rad_s(old_gyro)
        imu.flash_update()
        rep.config_changes.clear()
    return rep
