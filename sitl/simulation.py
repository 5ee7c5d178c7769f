"""The simulated world around the real app: carrier, plant, ADIS16350, autopilot, ground station.

Lockstep (default): one `SimClock`; each step advances it by one ADIS16350 sample period, moves the
carrier and the plant, refreshes the simulated sensor, lets the simulated autopilot send what is due,
then runs one app cycle. MAVLink bytes pass through in-memory pipes, so the link code is the one used
on hardware, and a run is reproducible from its seed.

Real time (`realtime=True`): the same loop paced by the wall clock; the simulated autopilot and the
app talk over UDP on loopback, and the app's ground-station endpoint is open. When the process is
stalled (a busy machine), simulated time stops rather than jumping (`sitl.realtime_clock`): the run
becomes slower than real time, and the summary's ``realtime_slips`` says by how much.

Behind a real autopilot (`autopilot=CONNECTION`, always real time): no simulated autopilot; the app's
autopilot link opens CONNECTION, and the carrier the plant and the simulated ADIS16350 sit on moves as
the autopilot reports (`sitl.autopilot_motion.AutopilotMotion`). The camera's target is then whatever
the app's protocol holds (set by the autopilot's gimbal manager in device mode).

Behind a recorded flight (`carrier=sitl.flight_carrier.FlightCarrier`, lockstep or real time): the
carrier moves as the flight did and the simulated autopilot reports that flight's logged estimates
(`sitl.flight_carrier.LoggedAttitude`) instead of its own from the truth.

The motors, in every mode, are the configured `motors.backend` on its simulated line: the ODrive
backend speaks its ASCII protocol to `sitl.odrive.SimulatedOdrive` (lockstep: an in-memory line on
which the board answers each write at once; real time: a pseudo-terminal the backend opens by path,
as on hardware, with the board serviced every loop cycle), which drives the plant's joints; the servo
backends send DO_SET_SERVO / DO_SET_ACTUATOR to the simulated autopilot, whose outputs move the hobby
servos of `sitl.servo` (refused behind a real autopilot: its outputs drive no simulated joint). The
ideal driver `sitl.plant.SimulatedMotors` (`motors="ideal"`) is only there to compare against.
"""

from __future__ import annotations

import contextlib
import io
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

import numpy as np

from mavgimbal import config as config_mod
from mavgimbal import ulog as U
from mavgimbal.app import build_app
from mavgimbal.clock import MonotonicClock, SimClock
from mavgimbal.error_split import JITTER_WINDOW_S, ErrorSplit, StreamingSplit, window_samples
from mavgimbal.gimbal_protocol import ProtocolMode
from mavgimbal.link import LinkError, Transport, load_signing_key, memory_pipe, open_transport
from mavgimbal.motors import MOTOR_TRANSPORT, ODRIVE, open_motor_transport
from mavgimbal.onboard_log import Recorder, RunInfo, open_recorder
from mavgimbal.rotations import wrap_pi
from mavgimbal.types import GimbalSetpoint, SetpointMode, YawFrame
from sitl.adis16350 import SimulatedAdis16350, SimulatedDataReadyLine
from sitl.autopilot import SimulatedAutopilot
from sitl.autopilot_motion import AutopilotMotion
from sitl.ground_station import SimulatedGroundStation
from sitl.motion import CarrierMotion, CarrierTruth
from sitl.odrive import SimulatedOdrive, odrive_on_pipe, odrive_on_pty
from sitl.plant import GimbalPlant, PlantParams, SimulatedMotors
from sitl.realtime_clock import SlippingClock
from sitl.scenarios import DEFAULT_SCENARIO, SCENARIOS, sway_motion
from sitl.servo import AutopilotServoOutputs, servo_rig
from sitl.vibration import MountVibration, RotorRate, VibrationSpec

SAMPLE_PERIOD_S = 1.0 / 819.2
_ONE_PERIOD_S = SAMPLE_PERIOD_S * (1.0 + 1e-6)  # a step no longer than this is integrated in one go
# Real time: the longest gap between two clock readings taken as the process running; beyond it the
# process was stalled and simulated time slips (sitl.realtime_clock). Two sample periods: well under
# the app's 20 ms "IMU silent" failure, and a control cycle that a stall stretches to at most this
# still leaves the rate loop through the motor backend's line (an ODrive at 409.6 Hz command rate,
# its own PI velocity loop) its phase margin; at four periods, stalls on a busy machine (one cycle in
# three) made it oscillate into the ADIS16350's gyro range where the ideal driver still held.
REALTIME_MAX_GAP_S = 2 * SAMPLE_PERIOD_S


WIRE_MOTORS, IDEAL_MOTORS = "wire", "ideal"


def motors_problem(cfg: dict[str, Any], motors: str | None, autopilot: str | None) -> str | None:
    """Why this motor path cannot be simulated (None: it can). A servo backend behind a real autopilot
    sends its DO_SET_SERVO / DO_SET_ACTUATOR to that autopilot, whose outputs drive no simulated joint:
    the run would stabilize nothing, so it is refused rather than run on a motor path it does not name."""
    if motors not in (None, WIRE_MOTORS, IDEAL_MOTORS):
        return f"motors {motors!r}: allowed {WIRE_MOTORS} (the configured backend on its line) or {IDEAL_MOTORS}"
    backend = cfg["motors"]["backend"]
    if autopilot is not None and motors != IDEAL_MOTORS and backend != ODRIVE:
        return (f"motors.backend {backend}: with --autopilot the servo commands go to that autopilot, whose "
                f"outputs move no simulated joint (allowed with --autopilot: motors.backend {ODRIVE}, the "
                "simulated ODrive; or run the servo path against the simulated autopilot, without "
                "--autopilot; or --motors ideal)")
    return None


def _rigid_mount(truth: CarrierTruth) -> CarrierTruth:
    """No vibration: the gimbal's mount moves exactly as the carrier."""
    return truth


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _open_autopilot(connection: str) -> Any:
    """The real autopilot's transport; any failure becomes one LinkError naming the connection."""
    quiet = io.StringIO()  # pymavlink prints its TCP retries on stdout, which carries our --json
    try:
        with contextlib.redirect_stdout(quiet):
            return open_transport(connection)
    except LinkError:
        raise
    except (OSError, ValueError, OverflowError) as exc:
        raise LinkError(f"cannot open autopilot connection '{connection}': {exc}") from exc


@dataclass
class SimOptions:
    scenario: str = DEFAULT_SCENARIO
    duration_s: float = 30.0
    seed: int = 0
    realtime: bool = False
    gcs: str | None = "udpout:127.0.0.1:14550"  # real-time only: the ground-station endpoint
    pitch_deg: float | None = None  # None: the scenario's command
    yaw_deg: float | None = None
    yaw_earth: bool | None = None
    sways: list[tuple[str, float, float]] = field(default_factory=list)
    config: dict[str, Any] | None = None
    settle_s: float | None = None  # LOS statistics start after start-up: 2 s, or a quarter of a short run
    autopilot: str | None = None  # a real autopilot's connection string: no simulated autopilot, real time
    protocol_mode: str | None = None  # a ProtocolMode value ("standalone", "device"): overrides protocol.mode
    # "wire" (None): the configured motors.backend over its simulated line, in every mode (the ODrive
    # backend speaking ASCII to the simulated ODrive, or the servo backends commanding the simulated
    # autopilot's servo outputs); "ideal": sitl.plant.SimulatedMotors, the ideal driver without a line,
    # for comparisons only
    motors: str | None = None
    autopilot_wait_s: float = 10.0  # behind a real autopilot: stop when nothing was heard from it this long
    plant: PlantParams | None = None  # the simulated gimbal's mechanics (None: sitl.plant's defaults)
    # a recorded flight as the carrier (sitl.flight_carrier.FlightCarrier): its motion replaces the
    # scenario's, its logged estimates are what the simulated autopilot reports
    carrier: Any = None
    # the motors' vibration on the gimbal's mount (sitl.vibration): None = the config's vibration.enabled
    vibration: bool | None = None
    # the rotors' rate over time for that vibration (a flight log's motor outputs): None = vibration.rpm
    rotor_rate: RotorRate | None = None
    # the onboard log's folder (`sim --log DIR`); None: the config's log.sim decides (in log.folder)
    log_dir: str | None = None


class _RmsMax:
    """RMS and maximum of |x| over the blocks added so far."""

    __slots__ = ("n", "sum_sq", "max_abs")

    def __init__(self) -> None:
        self.n = 0
        self.sum_sq = 0.0
        self.max_abs = 0.0

    def add(self, x: np.ndarray) -> None:
        if not len(x):
            return
        self.n += len(x)
        # summed in order, on from the running sum (``accumulate`` adds one term at a time): the figure
        # does not depend on how the run was cut into blocks
        self.sum_sq = float(np.add.accumulate(np.concatenate(((self.sum_sq,), x * x)))[-1])
        m = float(np.fmax.reduce(np.abs(x)))  # (fmax: a NaN sample does not hide the largest finite one)
        if m > self.max_abs:
            self.max_abs = m

    def rms(self) -> float:
        return math.sqrt(self.sum_sq / self.n) if self.n else 0.0


class _Spread:
    """Standard deviation about the mean over the blocks added so far (each block's mean and squared
    deviations, combined with the running ones by Chan, Golub and LeVeque's pairwise update)."""

    __slots__ = ("n", "mean", "m2")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0

    def add(self, x: np.ndarray) -> None:
        k = len(x)
        if not k:
            return
        mean_k = float(np.mean(x))
        d = x - mean_k
        m2_k = float(np.dot(d, d))
        n = self.n + k
        delta = mean_k - self.mean
        self.mean += delta * k / n
        self.m2 += m2_k + delta * delta * self.n * k / n
        self.n = n

    def std(self) -> float:
        """RMS about the mean: motion, without a constant offset such as a static tilt."""
        return math.sqrt(self.m2 / self.n) if self.n else 0.0


# a recorded sample: the camera's line of sight (NED unit vector), the carrier's roll, pitch, yaw, the
# sample's time (s, on the motion's clock) and, as the simulation records them, the target the gimbal
# held then (pitch; yaw in the statistics' frame)
Sample = tuple[float, ...]
_SAMPLE_FIELDS = 7  # the fields every sample has; the held target's two follow where recorded


class LosStatistics:
    """The line-of-sight error and the carrier's motion over a run's scored samples.

    The simulation appends each scored sample to `samples`; every `BLOCK` samples, and before the
    figures are read, `reduce` turns them into errors and folds them into the running figures with
    whole-array arithmetic: per sample that costs one append in the control loop's step instead of a
    dozen scalar operations and calls. One instance per target and carrier mean: the simulation starts a
    new one when either changes (`Simulation._restart_statistics`).

    Besides the RMS and maximum of each error, its split (`mavgimbal.error_split`): offset, jitter after
    removing a moving mean of `JITTER_WINDOW_S` (`window` samples at the nominal sample rate) and drift,
    and the carrier's own jitter, which the isolation figure compares the LOS jitter with (the same
    high-pass on both, so a sway below 1 Hz is not scored as better isolated than it is). Memory stays
    bounded: each split keeps one window of samples and a few sums.
    """

    BLOCK = 4096

    def __init__(self, target_pitch_rad: float, target_yaw_rad: float, yaw_earth: bool,
                 carrier_mean_rad: tuple[float, float, float], sample_rate_hz: float = 1.0 / SAMPLE_PERIOD_S) -> None:
        self.target_pitch_rad = target_pitch_rad
        self.target_yaw_rad = target_yaw_rad
        self.yaw_earth = yaw_earth
        self.carrier_mean_rad = carrier_mean_rad
        self.window = window_samples(sample_rate_hz)
        self.samples: list[Sample] = []
        self.pitch = _RmsMax()  # LOS error, pitch (rad)
        self.heading = _RmsMax()  # LOS error, heading (rad; vehicle or earth frame, as the target)
        self.carrier = {"roll": _Spread(), "pitch": _Spread(), "yaw": _Spread()}
        self.split = {"pitch": StreamingSplit(self.window), "heading": StreamingSplit(self.window)}
        self.carrier_split = {axis: StreamingSplit(self.window) for axis in ("roll", "pitch", "yaw")}

    def camera_and_errors(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Camera pitch and yaw (earth frame) and the LOS errors (pitch; heading, wrapped) of recorded
        samples (rows of `Sample`), rad: against each row's own target where the rows carry one (nine
        columns), else against the statistics' fixed target."""
        cam_pitch = np.arcsin(np.clip(-samples[:, 2], -1.0, 1.0))
        cam_yaw = np.arctan2(samples[:, 1], samples[:, 0])
        if samples.shape[1] >= _SAMPLE_FIELDS + 2:
            target_pitch, target_yaw = samples[:, _SAMPLE_FIELDS], samples[:, _SAMPLE_FIELDS + 1]
        else:
            target_pitch, target_yaw = self.target_pitch_rad, self.target_yaw_rad
        err_yaw = cam_yaw - target_yaw - (0.0 if self.yaw_earth else samples[:, 5])
        return cam_pitch, cam_yaw, cam_pitch - target_pitch, wrap_pi(err_yaw)

    def reduce(self) -> None:
        """Fold the recorded samples into the figures."""
        if not self.samples:
            return
        n = len(self.samples)
        w = len(self.samples[0])
        a = np.fromiter(chain.from_iterable(self.samples), float, w * n).reshape(n, w)
        self.samples.clear()
        _, _, err_pitch, err_heading = self.camera_and_errors(a)
        t = a[:, 6]
        self.pitch.add(err_pitch)
        self.heading.add(err_heading)
        self.split["pitch"].add(t, err_pitch)
        self.split["heading"].add(t, err_heading)
        m_roll, m_pitch, m_yaw = self.carrier_mean_rad
        for axis, x in (("roll", a[:, 3] - m_roll), ("pitch", a[:, 4] - m_pitch), ("yaw", wrap_pi(a[:, 5] - m_yaw))):
            self.carrier[axis].add(x)
            self.carrier_split[axis].add(t, x)

    def isolation_db(self, los_axis: str) -> float | None:
        """20·log10(LOS jitter RMS / carrier jitter RMS): pitch against the carrier's pitch, heading against
        its yaw. None without carrier motion on that axis to isolate (below 0.001°) or without jitter."""
        carrier_axis = "pitch" if los_axis == "pitch" else "yaw"
        los = self.split[los_axis].result().jitter_rms
        car = self.carrier_split[carrier_axis].result().jitter_rms
        if los is None or car is None or not car > math.radians(1e-3) or not los > 0.0:
            return None
        return 20.0 * math.log10(los / car)


_LOS_BLOCK = LosStatistics.BLOCK

# the simulation's own topic in the onboard log: the truth only a simulation knows (rad)
TRUTH_TOPIC = U.topic("sim_truth", [
    "float camera_pitch_rad", "float camera_yaw_earth_rad", "double los_error_pitch_rad",
    "double los_error_heading_rad", "float target_pitch_rad", "float target_yaw_rad", "bool target_yaw_earth",
    "uint8_t scored", "float carrier_roll_rad", "float carrier_pitch_rad", "float carrier_yaw_rad"])
# `scored`: 0 for a sample the summary does not count (settling), else which statistics it counts in (1, 2,
# ... modulo 255 + 1: a new target restarts them); the summary's figures are those of the last number


class HeldTarget:
    """What the gimbal holds after its limits, from the protocol's setpoints: the scoring's target.

    The gimbal protocol's semantics (docs/protocol.md, "Setpoints") with the configured limits
    (`stabilizer` section), worked out here from the setpoint values rather than read from the
    stabilizer it scores: an axis given an angle goes there, clamped to its limit (pitch over the
    horizon; yaw relative to the vehicle, in either frame); an axis given neither angle nor rate keeps
    its previous target; a rate moves the target by rate × elapsed time, stopping at a limit, at an
    explicit 0 or once the setpoint is older than `rate_timeout_s`; neutral is the neutral position.
    `clamped` names each axis whose commanded angle lies beyond a limit: (commanded, held), degrees.
    """

    def __init__(self, stabilizer_cfg: dict[str, Any], pitch_rad: float, yaw_rad: float, yaw_earth: bool) -> None:
        r = math.radians
        c = stabilizer_cfg
        self.pitch_min, self.pitch_max = r(c["pitch_min_deg"]), r(c["pitch_max_deg"])
        self.yaw_min, self.yaw_max = r(c["yaw_min_deg"]), r(c["yaw_max_deg"])
        self.continuous = bool(c["yaw_continuous"])
        self.rate_timeout_s = float(c["rate_timeout_s"])
        self.neutral = (r(c["neutral_pitch_deg"]), r(c["neutral_yaw_deg"]))
        self.pitch_rad, self.yaw_rad, self.yaw_earth = pitch_rad, yaw_rad, yaw_earth
        self.pitch_rate = self.yaw_rate = 0.0  # rad/s while a rate runs
        self._rate_t_s = 0.0  # when the running rate was given (it expires)
        self.clamped: dict[str, tuple[float, float]] = {}
        self._key: tuple[Any, ...] | None = None

    def _clamp_yaw_vehicle(self, yaw_vehicle_rad: float) -> float:
        y = wrap_pi(yaw_vehicle_rad)
        return y if self.continuous else min(max(y, self.yaw_min), self.yaw_max)

    def apply(self, sp: GimbalSetpoint, carrier_yaw_rad: float) -> bool:
        """A setpoint from the protocol; True when it changes what is held (the statistics restart)."""
        key = (sp.mode, sp.pitch_rad, sp.yaw_rad, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s, sp.yaw_frame)
        if key == self._key:  # the same command refreshed: a running rate keeps running
            self._rate_t_s = sp.t_s
            return False
        self._key = key
        self._rate_t_s = sp.t_s
        before = (self.pitch_rad, self.yaw_rad, self.yaw_earth, self.pitch_rate, self.yaw_rate)
        if sp.mode is SetpointMode.NEUTRAL:
            (self.pitch_rad, self.yaw_rad), self.yaw_earth = self.neutral, False
            self.pitch_rate = self.yaw_rate = 0.0
            self.clamped = {}
        elif sp.mode in (SetpointMode.ANGLE, SetpointMode.RATE):
            angle = sp.mode is SetpointMode.ANGLE
            earth = sp.yaw_frame is YawFrame.EARTH
            if earth != self.yaw_earth:  # the held yaw in the new frame (earth = vehicle + heading)
                self.yaw_rad = wrap_pi(self.yaw_rad + (carrier_yaw_rad if earth else -carrier_yaw_rad))
                self.yaw_earth = earth
            self.pitch_rate = self.yaw_rate = 0.0
            if angle and sp.pitch_rad is not None:
                held = min(max(sp.pitch_rad, self.pitch_min), self.pitch_max)
                self._note_clamp("pitch", sp.pitch_rad, held)
                self.pitch_rad = held
            elif sp.pitch_rate_rad_s is not None:
                self.pitch_rate = sp.pitch_rate_rad_s
            if angle and sp.yaw_rad is not None:
                goal = wrap_pi(sp.yaw_rad)
                offset = carrier_yaw_rad if earth else 0.0
                held = wrap_pi(self._clamp_yaw_vehicle(goal - offset) + offset)
                self._note_clamp("yaw", goal, held)
                self.yaw_rad = held
            elif sp.yaw_rate_rad_s is not None:
                self.yaw_rate = sp.yaw_rate_rad_s
        else:  # hold: both axes stay; retract: not stabilized, not scored as a pointing target
            self.pitch_rate = self.yaw_rate = 0.0
            return False
        return (self.pitch_rad, self.yaw_rad, self.yaw_earth, self.pitch_rate, self.yaw_rate) != before

    def _note_clamp(self, axis: str, commanded_rad: float, held_rad: float) -> None:
        if abs(wrap_pi(commanded_rad - held_rad)) > 1e-9:
            self.clamped[axis] = (math.degrees(commanded_rad), math.degrees(held_rad))
        else:
            self.clamped.pop(axis, None)

    def advance(self, now_s: float, dt_s: float, carrier_yaw_rad: float) -> None:
        """Move the target by the running rates over `dt_s` (none once they expired)."""
        if not (self.pitch_rate or self.yaw_rate):
            return
        if now_s - self._rate_t_s > self.rate_timeout_s:
            self.pitch_rate = self.yaw_rate = 0.0
            return
        if self.pitch_rate:
            self.pitch_rad = min(max(self.pitch_rad + self.pitch_rate * dt_s, self.pitch_min), self.pitch_max)
        if self.yaw_rate:
            offset = carrier_yaw_rad if self.yaw_earth else 0.0
            self.yaw_rad = wrap_pi(self._clamp_yaw_vehicle(self.yaw_rad - offset + self.yaw_rate * dt_s) + offset)

    def held(self, carrier_yaw_rad: float) -> tuple[float, float]:
        """(pitch, yaw) held now; an earth-frame yaw within the limits relative to the carrier's heading."""
        if self.yaw_earth and not self.continuous:
            return self.pitch_rad, wrap_pi(self._clamp_yaw_vehicle(self.yaw_rad - carrier_yaw_rad) + carrier_yaw_rad)
        return self.pitch_rad, self.yaw_rad


def _deg_or_none(x_rad: float | None) -> float | None:
    return None if x_rad is None else math.degrees(x_rad)


def _split_fields(split: ErrorSplit) -> dict[str, float | None]:
    """A LOS error's split in the summary's degrees: offset (the mean, °), jitter RMS and peak-to-peak
    (°) and drift (°/min)."""
    d = split.scaled(math.degrees(1.0))
    return {"offset": d.offset, "jitter_rms": d.jitter_rms, "jitter_pp": d.jitter_pp,
            "drift_deg_per_min": d.drift_per_min}


class PeriodHistogram:
    """Loop periods in 1 µs bins up to 50 ms (and the largest seen): fixed memory however long the run,
    quantiles to 1 µs."""

    BIN_S = 1e-6
    BINS = 50_000

    def __init__(self) -> None:
        self.counts = [0] * self.BINS
        self.n = 0
        self.max_s = 0.0

    def add(self, period_s: float) -> None:
        i = int(period_s * 1e6)
        self.counts[i if 0 <= i < self.BINS else (0 if i < 0 else self.BINS - 1)] += 1
        self.n += 1
        if period_s > self.max_s:
            self.max_s = period_s

    def quantile_s(self, q: float) -> float:
        """The q-quantile (0..1), as the centre of its bin (the maximum if it lies in the overflow bin)."""
        if self.n == 0:
            return 0.0
        rank = min(self.n - 1, int(q * self.n))
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen > rank:
                return self.max_s if i == self.BINS - 1 else (i + 0.5) * self.BIN_S
        return self.max_s


class Simulation:
    def __init__(self, options: SimOptions) -> None:
        if options.settle_s is None:
            options.settle_s = min(2.0, 0.25 * options.duration_s)
        self.options = options
        cfg = options.config if options.config is not None else config_mod.default_config()
        self.config = cfg
        if options.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {options.scenario!r} (allowed: {', '.join(SCENARIOS)})")
        scenario = SCENARIOS[options.scenario]
        self.scenario = scenario
        problem = motors_problem(cfg, options.motors, options.autopilot)
        if problem:
            raise ValueError(problem)
        if options.autopilot is not None:
            options.realtime = True
        if options.carrier is not None and (options.autopilot is not None or options.sways):
            raise ValueError("a recorded flight as the carrier excludes --autopilot and --sway")
        self.motion: CarrierMotion
        if options.autopilot is not None:
            # the carrier moves as the autopilot says; the app is created below, the source is read lazily
            self.motion = AutopilotMotion(self._reported_carrier)
        elif options.carrier is not None:
            self.motion = options.carrier
        else:
            self.motion = sway_motion(options.sways) if options.sways else scenario.motion()
        self.target_pitch_deg = scenario.pitch_deg if options.pitch_deg is None else options.pitch_deg
        self.target_yaw_deg = scenario.yaw_deg if options.yaw_deg is None else options.yaw_deg
        self.target_yaw_earth = scenario.yaw_earth if options.yaw_earth is None else options.yaw_earth

        # real time: a stall of the process (a busy machine) makes simulated time fall behind the wall
        # clock instead of moving the world by the whole stall with the controller frozen
        self.clock: SimClock | MonotonicClock = \
            SlippingClock(REALTIME_MAX_GAP_S) if options.realtime else SimClock()
        clock = self.clock
        self.plant = GimbalPlant(options.plant)
        self.sensor = SimulatedAdis16350(clock, seed=options.seed)
        # the gimbal hangs on its damper: the plant (and through it the IMU) moves with the mount, which
        # is the carrier plus the motors' vibration; the autopilot and the scoring see the carrier
        # (a scenario may say: `carried` is before take-off, no rotor turns; with its own motion only)
        own_motion = not options.sways and options.autopilot is None and options.carrier is None
        vibrating = options.vibration if options.vibration is not None else \
            scenario.vibration if scenario.vibration is not None and own_motion else cfg["vibration"]["enabled"]
        rotor_rate = options.rotor_rate
        if rotor_rate is None and options.carrier is not None:  # the flight's own rotor rate, where it has one
            rotor_rate = options.carrier.rotor_rate(float(cfg["vibration"]["rpm"]))
        self.vibration = (MountVibration(VibrationSpec.from_config(cfg["vibration"]), rotor_rate,
                                         seed=options.seed) if vibrating else None)
        self._mount: Callable[[CarrierTruth], CarrierTruth] = \
            self.vibration.shake if self.vibration is not None else _rigid_mount
        truth0 = self.motion.truth(0.0)
        plant_truth = self.plant.truth(self._mount(truth0))
        self.sensor.set_truth(plant_truth.imu_rate_rad_s, plant_truth.imu_specific_force_m_s2)

        self._closers: list[Callable[[], None]] = []
        self.autopilot: SimulatedAutopilot | None = None
        # with link.signing on, the simulated peers sign with the configured key, as the real ones
        # configured with it do (MAVProxy's `signing setup`, QGroundControl's signing key)
        signing = cfg["link"]["signing"]
        signing_key = load_signing_key(signing["key_file"]) if signing["enabled"] else None
        reports = options.carrier.reported if options.carrier is not None else None
        if options.autopilot is not None:
            app_end = _open_autopilot(options.autopilot)
            self._closers.append(app_end.close)
        elif options.realtime:
            port = free_udp_port()
            app_end = open_transport(f"udpin:127.0.0.1:{port}")
            ap_end = open_transport(f"udpout:127.0.0.1:{port}")
            self._closers += [app_end.close, ap_end.close]
            self.autopilot = SimulatedAutopilot(ap_end, boot_s=clock.now_s(), seed=options.seed, reports=reports,
                                                signing_key=signing_key)
        else:
            ap_end, app_end = memory_pipe()
            self.autopilot = SimulatedAutopilot(ap_end, boot_s=clock.now_s(), seed=options.seed, reports=reports,
                                                signing_key=signing_key)
        transports: dict[str, Transport] = {"autopilot": app_end}
        if options.realtime and options.gcs:
            gcs_end = open_transport(options.gcs)
            self._closers.append(gcs_end.close)
            transports["gcs"] = gcs_end

        self.ground_station: SimulatedGroundStation | None = None
        commanded = (self.target_pitch_deg, self.target_yaw_deg, self.target_yaw_earth) != (0.0, 0.0, False)
        if commanded:
            gs_end, app_gs_end = memory_pipe()
            self.ground_station = SimulatedGroundStation(gs_end, signing_key=signing_key)
            self.ground_station.plan_pitchyaw(0.5, self.target_pitch_deg, self.target_yaw_deg, self.target_yaw_earth)
            transports["sim-gcs"] = app_gs_end

        if options.protocol_mode is not None:
            cfg = {**cfg, "protocol": {**cfg["protocol"], "mode": ProtocolMode(options.protocol_mode).value}}
            self.config = cfg
        self.protocol_mode = ProtocolMode(cfg["protocol"]["mode"])
        # the product's own assembly: the simulated part's SPI bus, the simulated transports and the
        # configured motor backend on its simulated line, in place of spidev, serial/UDP connections and
        # the hardware
        self.motor_twin: SimulatedOdrive | None = None
        self.servo_outputs: AutopilotServoOutputs | None = None
        self.motor_line = "none, the plant's ideal drivers (a comparison: no backend runs)"
        motors: SimulatedMotors | None = None
        backend = cfg["motors"]["backend"]
        if options.motors == IDEAL_MOTORS:
            motors = SimulatedMotors(self.plant)
        elif backend != ODRIVE:
            # the servo backend's commands go to the simulated autopilot, whose outputs move two servos
            assert self.autopilot is not None  # (behind a real autopilot: refused by motors_problem)
            self.servo_outputs = servo_rig(cfg["motors"], self.plant)
            self.autopilot.servo_outputs = self.servo_outputs
            self.motor_line = "MAVLink commands to the simulated autopilot's servo outputs"
        else:
            od = cfg["motors"]["odrive"]
            if options.realtime:
                # the simulated ODrive on a pseudo-terminal, opened by its path as `run` opens the real
                # one (motors.open_motor_transport: pyserial, the same transport class), serviced every
                # cycle of the real-time loop: its watchdog and the backend's reply timeout run on
                # the loop's clock
                self.motor_twin, device_end = odrive_on_pty(seed=options.seed, clock=clock)
                self._closers.append(device_end.close)
                host_end = open_motor_transport({**cfg["motors"], "odrive": {**od, "port": device_end.path}})
                self._closers.insert(0, host_end.close)
                transports[MOTOR_TRANSPORT] = host_end
            else:
                # lockstep: an in-memory line on which the board answers each write at once
                self.motor_twin, transports[MOTOR_TRANSPORT] = odrive_on_pipe(seed=options.seed, clock=clock)
            self.motor_line = transports[MOTOR_TRANSPORT].description
            self.motor_twin.attach(self.plant, od["pitch"]["axis"], od["yaw"]["axis"])
        # the onboard log, as `run` writes it, with the simulation's truth as one more topic
        self.recorder: Recorder | None = None
        self._truth_topic: U.Topic | None = None
        self._los_epoch = 1  # the onboard log's number of the current LOS statistics (TRUTH_TOPIC)
        if options.log_dir is not None or cfg["log"]["sim"]:
            mode = "behind " + options.autopilot if options.autopilot else (
                "real time" if options.realtime else "lockstep")
            self.recorder = open_recorder(cfg, RunInfo("sim", f"scenario {options.scenario} seed {options.seed} "
                                                       f"{mode}", "simulated ADIS16350 gimbal"), options.log_dir)
            self._truth_topic = self.recorder.add_topic(TRUTH_TOPIC)
        self.app = build_app(cfg, clock, spi_bus=self.sensor.bus, transports=transports, motors=motors,
                             recorder=self.recorder)
        # as `run` ends: the motors first (an ODrive's axes to IDLE, through its line), then the links
        self._closers[:0] = [self.app.motors.close, lambda: self.app.close(
            f"stopped by {self._stop_reason}" if self._stop_reason else "end of run")]
        self.stabilizer = self.app.stabilizer

        # sway profiles are sines about the start attitude, so that is the mean the RMS is taken about
        self._carrier_mean = (0.0, 0.0, truth0.yaw_rad)
        self._settle_s = options.settle_s
        self._target_pitch_rad = math.radians(self.target_pitch_deg)
        self._target_yaw_rad = math.radians(self.target_yaw_deg)
        self.los = self._new_statistics()
        # called after each real-time cycle with the clock's time (the service watchdog, soak probes)
        self.on_cycle: Callable[[float], None] | None = None
        self.periods = PeriodHistogram()  # real time: the control loop's period, bounded memory
        self._stop_reason: str | None = None
        # lockstep: the carrier starts moving when the loop starts, after the IMU's start-up time
        self._motion_t0_s = clock.now_s() if isinstance(clock, SimClock) else 0.0
        self._last: Sample | None = None  # the last step's sample (`last_camera_rad`, `last_error_rad`)
        self._carrier_snaps = 0
        self._follows_autopilot = isinstance(self.motion, AutopilotMotion)
        self._followed_setpoint: GimbalSetpoint | None = None
        # what the gimbal holds after its limits, followed from the protocol's setpoints (no ground
        # station of the simulation's own)
        self.held = HeldTarget(cfg["stabilizer"], self._target_pitch_rad, self._target_yaw_rad,
                               self.target_yaw_earth)
        # the scenario's timed actions on this world (its own motion only: not with --sway, a recorded
        # flight or a real autopilot)
        self._t_motion_s = 0.0
        self._events = sorted(scenario.events(self), key=lambda e: e[0]) \
            if scenario.events is not None and own_motion else []

    # ------------------------------------------------------------------ one step

    def _reported_carrier(self) -> Any:
        app = getattr(self, "app", None)
        return app.carrier_state() if app is not None else None

    def _new_statistics(self) -> LosStatistics:
        return LosStatistics(self._target_pitch_rad, self._target_yaw_rad, self.target_yaw_earth, self._carrier_mean)

    def _restart_statistics(self, now_s: float) -> None:
        self._settle_s = now_s + (self.options.settle_s or 0.0)
        self.los = self._new_statistics()
        self._los_epoch = self._los_epoch % 255 + 1

    def retarget(self, pitch_deg: float, yaw_deg: float, yaw_earth: bool, settle_s: float) -> None:
        """A new target of the line-of-sight statistics (a scenario's later command); they restart,
        counting from `settle_s` after now."""
        self.target_pitch_deg, self.target_yaw_deg, self.target_yaw_earth = pitch_deg, yaw_deg, yaw_earth
        self._target_pitch_rad = math.radians(pitch_deg)
        self._target_yaw_rad = math.radians(yaw_deg)
        self.los = self._new_statistics()
        self._settle_s = self._t_motion_s + settle_s

    def _follow_protocol_target(self, now_s: float, dt_s: float, carrier_yaw_rad: float) -> None:
        """Without the simulation's own ground station (no --pitch/--yaw), the camera's target is what the
        protocol holds: set by an outside ground station (`mavgimbal point`) or, behind a real
        autopilot, by its gimbal manager, after the gimbal's limits (`HeldTarget`: single-axis
        commands, rates, clamped angles). The line-of-sight statistics restart `settle_s` after each
        change of command, so they score what the gimbal was actually asked to hold."""
        held = self.held
        sp = self.app.protocol.setpoint
        if sp is not self._followed_setpoint:  # a frozen value: the same one sets the same target
            self._followed_setpoint = sp
            if held.apply(sp, carrier_yaw_rad):
                self.target_yaw_earth = held.yaw_earth
                self._restart_statistics(now_s)
        held.advance(now_s, dt_s, carrier_yaw_rad)
        pitch, yaw = held.held(carrier_yaw_rad)
        self.target_pitch_deg, self.target_yaw_deg = math.degrees(pitch), math.degrees(yaw)
        self._target_pitch_rad, self._target_yaw_rad = pitch, yaw

    def step(self, now_s: float, dt_s: float) -> None:
        # the plant integrates in steps of at most one sample period: in real time a step late by tens
        # of milliseconds (a busy machine) is a stalled controller, not a reason for the motor
        # model's explicit integration to overshoot
        t_motion = now_s - self._motion_t0_s
        self._t_motion_s = t_motion
        events = self._events
        while events and events[0][0] <= t_motion:
            events.pop(0)[1]()
        h_s = dt_s
        if dt_s > _ONE_PERIOD_S:
            n = math.ceil(dt_s / SAMPLE_PERIOD_S - 1e-6)
            h_s = dt_s / n
            for k in range(n - 1, 0, -1):
                self.plant.step(h_s, self._mount(self.motion.truth(t_motion - k * h_s)))
        truth = self.motion.truth(t_motion)
        plant_truth = self.plant.step(h_s, self._mount(truth))
        if self._follows_autopilot and self.motion.snaps != self._carrier_snaps:  # type: ignore[attr-defined]
            # the carrier was just set to the autopilot's attitude (its first report): a start-up jump
            self._carrier_snaps = self.motion.snaps
            self._carrier_mean = (truth.roll_rad, truth.pitch_rad, truth.yaw_rad)
            self._restart_statistics(now_s)
        self.sensor.set_truth(plant_truth.imu_rate_rad_s, plant_truth.imu_specific_force_m_s2)
        if self.autopilot is not None:
            self.autopilot.step(now_s, truth)
        if self.ground_station is not None:
            self.ground_station.step(now_s)
        else:
            self._follow_protocol_target(now_s, dt_s, truth.yaw_rad)
        self.app.step()
        if self.motor_twin is not None:
            # the board's watchdogs; on a pseudo-terminal (real time) also its answers to what arrived (on
            # the in-memory line it answered the app's writes as they came)
            self.motor_twin.service()
        x_n, x_e, x_d = plant_truth.camera_x_ned
        self._last = sample = (x_n, x_e, x_d, truth.roll_rad, truth.pitch_rad, truth.yaw_rad, t_motion,
                               self._target_pitch_rad, self._target_yaw_rad)
        scored = t_motion >= self._settle_s
        if scored:
            samples = self.los.samples
            samples.append(sample)
            if len(samples) >= _LOS_BLOCK:
                self.los.reduce()
        if self._truth_topic is not None:
            self._log_truth(now_s, sample, scored)

    def _log_truth(self, now_s: float, sample: Sample, scored: bool) -> None:
        """The step's truth in the onboard log: the LOS error as `LosStatistics.camera_and_errors` has it
        (against the target the gimbal held at that step)."""
        x_n, x_e, x_d, roll, pitch, yaw, _, target_pitch, target_yaw = sample
        cam_pitch = math.asin(min(1.0, max(-1.0, -x_d)))
        cam_yaw = math.atan2(x_e, x_n)
        los = self.los
        err_yaw = wrap_pi(cam_yaw - target_yaw - (0.0 if los.yaw_earth else yaw))
        self.recorder.write(self._truth_topic, self.clock.now_s(), cam_pitch, cam_yaw,  # type: ignore[union-attr]
                            cam_pitch - target_pitch, err_yaw, target_pitch, target_yaw,
                            los.yaw_earth, self._los_epoch if scored else 0, roll, pitch, yaw)

    def _last_camera_and_error(self) -> tuple[float, float, float, float]:
        if self._last is None:
            return (0.0, 0.0, 0.0, 0.0)
        cam_pitch, cam_yaw, err_pitch, err_yaw = self.los.camera_and_errors(np.array((self._last,)))
        return (float(cam_pitch[0]), float(cam_yaw[0]), float(err_pitch[0]), float(err_yaw[0]))

    @property
    def last_camera_rad(self) -> tuple[float, float]:
        """The camera's pitch and earth yaw after the last step (rad)."""
        return self._last_camera_and_error()[:2]

    @property
    def last_error_rad(self) -> tuple[float, float]:
        """The LOS error (pitch, heading) after the last step (rad), against the target then."""
        return self._last_camera_and_error()[2:]

    @property
    def last_camera_deg(self) -> tuple[float, float]:
        return (math.degrees(self.last_camera_rad[0]), math.degrees(self.last_camera_rad[1]))

    @property
    def last_error_deg(self) -> tuple[float, float]:
        return (math.degrees(self.last_error_rad[0]), math.degrees(self.last_error_rad[1]))

    # ------------------------------------------------------------------ runs

    @property
    def autopilot_heard(self) -> bool:
        """A valid frame has arrived on the autopilot link."""
        return self.app.links["autopilot"].counters["received"] > 0

    def request_stop(self, reason: str) -> None:
        """Stop the run at the end of the current cycle (safe from a signal handler: only sets a flag)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def run(self, progress: Callable[[Simulation, float], None] | None = None,
            progress_period_s: float = 0.5) -> dict[str, Any]:
        """Run for `duration_s` or until `request_stop`; the summary covers what was run either way."""
        wall0 = time.perf_counter()
        next_progress = wall0 + progress_period_s
        duration = self.options.duration_s
        if isinstance(self.clock, SimClock):
            steps = int(round(duration / SAMPLE_PERIOD_S))
            clock = self.clock
            # The IMU's start-up (reset wait, self-test) has already taken simulated time: the loop
            # starts from there (the carrier's motion is timed from the loop's start, see step()).
            t0 = clock.now_s()
            done = 0
            for k in range(1, steps + 1):
                if self._stop_reason is not None:
                    break
                t = t0 + k * SAMPLE_PERIOD_S
                clock.advance_to(t)
                self.step(t, SAMPLE_PERIOD_S)
                done = k
                if progress is not None and (k & 0xFF) == 0:
                    wall = time.perf_counter()
                    if wall >= next_progress:
                        next_progress = wall + progress_period_s
                        progress(self, t)
            sim_s = done * SAMPLE_PERIOD_S
        else:
            clock = self.clock
            start = clock.now_s()
            slipping = isinstance(clock, SlippingClock)
            if slipping:
                clock.start_stats()  # the run's stalls, not the set-up's
                clock.start_cycle(start)  # type: ignore[attr-defined]
            if isinstance(self.motion, AutopilotMotion):
                self.motion.epoch_s = start
            last = start
            next_t = start
            periods = self.periods
            first = True
            wait_autopilot_s = self.options.autopilot_wait_s if self.options.autopilot is not None else None
            # with imu.data_ready_gpio the loop wakes on the simulated part's data-ready edge (DIO1, as
            # `run` wakes on the real one), else it sleeps to each sample's time
            line = SimulatedDataReadyLine(self.sensor) if self.config["imu"].get("data_ready_gpio") else None
            while self._stop_reason is None:
                next_t += SAMPLE_PERIOD_S
                if line is not None:
                    line.wait(2 * SAMPLE_PERIOD_S)
                else:
                    clock.sleep_until(next_t)
                now = clock.now_s()
                if slipping:
                    clock.start_cycle(now)  # type: ignore[attr-defined]
                if now - next_t > 10 * SAMPLE_PERIOD_S:
                    next_t = now  # fell far behind (machine busy): resynchronise rather than burst
                if not first:  # the first period includes the set-up before the loop
                    periods.add(now - last)
                first = False
                self.step(now - start, now - last)
                last = now
                if self.on_cycle is not None:
                    self.on_cycle(now)
                if wait_autopilot_s is not None and now - start >= wait_autopilot_s:
                    wait_autopilot_s = None
                    if not self.autopilot_heard:
                        self.request_stop("no autopilot")
                if progress is not None and time.perf_counter() >= next_progress:
                    next_progress = time.perf_counter() + progress_period_s
                    progress(self, now - start)
                if now - start >= duration:
                    break
            sim_s = last - start
            if slipping:
                clock.end_cycles()  # type: ignore[attr-defined]
        wall_s = time.perf_counter() - wall0
        if progress is not None:
            progress(self, sim_s)
        return self.summary(sim_s, wall_s)

    def summary(self, sim_s: float, wall_s: float) -> dict[str, Any]:
        deg = math.degrees
        joints = self.app.motors.joint_angles_rad() or (math.nan, math.nan)
        los = self.los
        los.reduce()
        out: dict[str, Any] = {
            "scenario": (self.motion.name if self.options.sways or self.options.autopilot or self.options.carrier
                         else self.options.scenario),
            "seed": self.options.seed,
            "realtime": self.options.realtime,
            "autopilot": self.options.autopilot,
            "protocol_mode": self.protocol_mode.value,
            "simulated_s": round(sim_s, 6),
            "wall_s": round(wall_s, 6),
            "speedup": round(sim_s / wall_s, 3) if wall_s > 0 else None,
            "stopped_by": self._stop_reason,  # None: ran the full duration
            "autopilot_heard": self.autopilot_heard,
            "command": {"pitch_deg": self.target_pitch_deg, "yaw_deg": self.target_yaw_deg,
                        "yaw_frame": "earth" if self.target_yaw_earth else "vehicle",
                        # axes whose commanded angle the gimbal's limits clamp: commanded and held, degrees
                        "clamped": {axis: {"commanded_deg": c, "held_deg": h}
                                    for axis, (c, h) in self.held.clamped.items()},
                        "source": "options" if self.ground_station is not None else "protocol"},
            "metrics_from_s": round(self._settle_s, 3),
            # RMS and maximum of the whole error, and its split (mavgimbal.error_split): offset = mean,
            # jitter = after removing a centred 1 s moving mean (RMS, peak-to-peak), drift = slope
            "los_error_deg": {
                "pitch": {"rms": deg(los.pitch.rms()), "max": deg(los.pitch.max_abs),
                          **_split_fields(los.split["pitch"].result())},
                "heading": {"rms": deg(los.heading.rms()), "max": deg(los.heading.max_abs),
                            **_split_fields(los.split["heading"].result())},
            },
            "jitter_window_s": JITTER_WINDOW_S,
            # about the carrier's mean attitude: a static tilt is not motion the gimbal isolates
            "carrier_motion_rms_deg": {axis: deg(s.std()) for axis, s in los.carrier.items()},
            # the carrier's motion through the jitter's high-pass: what the isolation compares against
            "carrier_jitter_rms_deg": {axis: _deg_or_none(s.result().jitter_rms)
                                       for axis, s in los.carrier_split.items()},
            # 20·log10(LOS jitter / carrier jitter): pitch against carrier pitch, heading against yaw;
            # None where the carrier did not move on that axis
            "isolation_db": {"pitch": los.isolation_db("pitch"), "heading": los.isolation_db("heading")},
            "final": {"camera_pitch_deg": self.last_camera_deg[0], "camera_yaw_deg": self.last_camera_deg[1],
                      "joint_pitch_deg": deg(joints[0]), "joint_yaw_deg": deg(joints[1]),
                      "los_error_pitch_deg": self.last_error_deg[0], "los_error_heading_deg": self.last_error_deg[1]},
            "cycles": self.app.cycles,
            "motors": self._motors_summary(),
            "vibration": self.vibration.describe(sim_s) if self.vibration is not None else None,
            "imu_faults": dict(self.app.imu_faults),
            "imu_retries": self.app.imu_retries,
            "links": {name: link.stats() for name, link in self.app.links.items()},
            "vehicle": self.app.vehicle.stats(),
        }
        if self.options.carrier is not None:
            out["carrier"] = self.options.carrier.describe()
        if self.recorder is not None:
            out["onboard_log"] = self.recorder.stats()
        if self.options.realtime:
            hist = self.periods
            out["loop_period_ms"] = {
                "nominal": SAMPLE_PERIOD_S * 1000.0,
                "median": hist.quantile_s(0.5) * 1000.0,
                "p99": hist.quantile_s(0.99) * 1000.0,
            }
            if isinstance(self.clock, SlippingClock):  # stalls over which simulated time stopped
                out["realtime_slips"] = self.clock.stats()
        return out

    def _motors_summary(self) -> dict[str, Any]:
        """The backend's own description (name, command rate, counters) and the simulated line it ran on."""
        out = {**self.app.motors.describe(), "sim_line": self.motor_line}
        if self.servo_outputs is not None:
            out["servo_outputs"] = {"commands": self.servo_outputs.commands, "refused": self.servo_outputs.refused}
        if self.motor_twin is not None:
            out["twin"] = dict(self.motor_twin.counters)
        return out

    def close(self) -> None:
        for close in self._closers:
            try:
                close()
            except OSError:
                pass
