"""`mavgimbal sim`: the whole system with no hardware (the embedded default of `mavgimbal`)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from typing import Any

from mavgimbal import service
from mavgimbal.commands import jsonout
from mavgimbal.commands.arguments import MAX_SEED, seed_problem
from mavgimbal.commands.config import report_config_error
from mavgimbal.schema import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    from sitl.scenarios import DEFAULT_SCENARIO, SCENARIOS

    p = subparsers.add_parser(
        "sim", help="run the simulated gimbal (default command)",
        description="Run mavgimbal against a simulated autopilot, ADIS16350 and gimbal plant. Lockstep by "
        "default (faster than real time, reproducible from --seed); --realtime runs in wall-clock time "
        "with the autopilot on loopback UDP and a ground-station endpoint open. --autopilot CONNECTION puts "
        "the simulated gimbal behind a real autopilot (SITL or a flight controller on the bench): the "
        "carrier moves as that autopilot reports, see docs/bench_bringup.md. --carrier FILE moves it as a recorded "
        "flight did, the simulated autopilot reporting that flight's logged attitude. In every mode the configured "
        "motors.backend runs on its simulated line (--motors).",
        epilog="scenarios: " + "; ".join(f"{n}: {s.description}" for n, s in SCENARIOS.items()))
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default 30; with --carrier the span's length)")
    p.add_argument("--scenario", default=None, choices=sorted(SCENARIOS), metavar="NAME",
                   help=f"carrier motion and command (default {DEFAULT_SCENARIO}; see below)")
    p.add_argument("--sway", action="append", default=[], metavar="AXIS:DEG:HZ",
                   help="sinusoidal carrier sway instead of the scenario's motion; AXIS roll, pitch or yaw; "
                   "repeatable")
    p.add_argument("--seed", type=int, default=0, help=f"seed of every random process, 0 .. {MAX_SEED} (default 0)")
    p.add_argument("--pitch", type=float, default=None, metavar="DEG", help="point the camera: pitch (up +)")
    p.add_argument("--yaw", type=float, default=None, metavar="DEG", help="point the camera: yaw (right +)")
    p.add_argument("--yaw-frame", choices=("vehicle", "earth"), default=None,
                   help="yaw relative to the vehicle (follow) or to North (lock)")
    p.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")
    p.add_argument("--realtime", action="store_true", help="run in wall-clock time over loopback UDP")
    p.add_argument("--gcs", default=None, metavar="CONNECTION",
                   help="ground-station endpoint in --realtime (pymavlink connection string; default "
                   "udpout:127.0.0.1:14550, where QGroundControl listens)")
    p.add_argument("--autopilot", metavar="CONNECTION", default=None,
                   help="a real autopilot instead of the simulated one (pymavlink connection string, e.g. "
                   "udpin:127.0.0.1:14560 or tcp:127.0.0.1:5763); implies real time, the carrier follows "
                   "the autopilot's attitude")
    p.add_argument("--mode", choices=("manager", "device"), default=None,
                   help="with --autopilot: device = behind the autopilot's gimbal manager (ArduPilot "
                   "MNT1_TYPE 6, PX4 MNT_MODE_OUT 2); manager = our own manager + device (default: the "
                   "config's protocol.mode)")
    p.add_argument("--autopilot-wait", type=float, default=None, metavar="S",
                   help="with --autopilot: give up (exit 1) when no autopilot has been heard after this long "
                   "(default 10 s)")
    p.add_argument("--motors", choices=("wire", "ideal"), default="wire",
                   help="wire (default): the configured motors.backend on its simulated line, as run drives "
                   "the hardware (the ODrive backend speaking ASCII to the simulated ODrive; the servo "
                   "backends through the simulated autopilot's servo outputs); ideal: the plant's ideal "
                   "velocity-loop drivers, no backend, to compare against")
    p.add_argument("--log", metavar="DIR", default=None,
                   help="write the onboard log (ULog .ulg, as the run command writes it, with the simulation's truth)"
                   " in DIR, created if missing (default: only when the config's log.sim is true, in log.folder)")
    p.add_argument("--carrier", metavar="FILE", default=None,
                   help="move the carrier as a recorded flight did: a PX4 ULog, an ArduPilot DataFlash .bin, a "
                   "MAVLink .tlog or a CSV (README: 'Flights as the carrier'); the simulated autopilot reports "
                   "that flight's logged attitude")
    p.add_argument("--carrier-start", type=float, default=0.0, metavar="S",
                   help="with --carrier: start of the span, seconds from the log's start (default 0)")
    p.add_argument("--carrier-end", type=float, default=None, metavar="S",
                   help="with --carrier: end of the span, seconds from the log's start (default: the log's end)")
    p.add_argument("--vibration", choices=("on", "off"), default=None,
                   help="the motors' vibration on the gimbal's mount through its damper (default: the config's "
                   "vibration.enabled, on; model and levels: docs/vibration.md)")
    p.add_argument("--config", metavar="FILE", help="YAML config (see: mavgimbal config --default)")
    p.set_defaults(func=run)


DEFAULT_GCS = "udpout:127.0.0.1:14550"
DEFAULT_AUTOPILOT_WAIT_S = 10.0
MAX_DURATION_S = 86400.0
DEFAULT_DURATION_S = 30.0


class _StatusLine:
    """The live status line, rewritten in place: only for a terminal (a log or a pipe gets no `\\r`); with
    the simulated time against the duration and the wall time still needed."""

    def __init__(self, duration_s: float) -> None:
        import time

        self.duration_s = duration_s
        self._clock = time.monotonic
        self._t0 = self._clock()

    def __call__(self, sim: Any, t_s: float) -> None:
        from mavgimbal.progress import format_duration, remaining_s

        pitch, yaw = sim.last_camera_deg
        err_p, err_h = sim.last_error_deg
        left = remaining_s(t_s, self.duration_s, self._clock() - self._t0)
        share = min(1.0, t_s / self.duration_s) if self.duration_s > 0 else 1.0
        sys.stderr.write(f"\rt {t_s:7.2f} s | camera pitch {pitch:+7.2f}° yaw {yaw:+7.2f}° | "
                         f"LOS error pitch {err_p:+6.3f}° heading {err_h:+6.3f}° | {100 * share:3.0f} % of "
                         f"{self.duration_s:g} s" + (f", {format_duration(left)} left" if left is not None else "")
                         + "   ")
        sys.stderr.flush()


def _fmt(value: float | None, spec: str, unit: str = "°") -> str:
    return "n/a" if value is None else f"{value:{spec}}{unit}"


def _split_line(axis: str, e: dict[str, Any]) -> str:
    """One axis's error split: offset, jitter (what the video shows; a gimbal's "angular vibration"
    figure), drift."""
    return (f"  {axis + ':':<8} offset {_fmt(e['offset'], '+.4f')}  jitter RMS {_fmt(e['jitter_rms'], '.4f')} "
            f"p-p {_fmt(e['jitter_pp'], '.4f')}  drift {_fmt(e['drift_deg_per_min'], '+.4f', '°/min')}")


def _isolation_line(summary: dict[str, Any]) -> str:
    iso = summary["isolation_db"]
    parts = [f"{axis} {iso[axis]:.1f} dB" if iso[axis] is not None else f"{axis} n/a (carrier still on that axis)"
             for axis in ("pitch", "heading")]
    return (f"jitter isolation (LOS jitter / carrier jitter, {summary['jitter_window_s']:g} s moving mean "
            "removed): " + ", ".join(parts))


def _vibration_line(v: dict[str, Any] | None) -> str:
    if v is None:
        return "mount vibration: off"
    rotor = (f"rotor {v['rotor_rpm']:g} rev/min" if v["rotor_rate"] == "configured"
             else f"rotor rate following the carrier (median over the run {v['rotor_rpm']:.0f} rev/min)")
    return (f"mount vibration: {rotor}, lines "
            + ", ".join(f"{f:g}" for f in v["lines_hz"]) + " Hz; after the damper "
            + "/".join(f"{a:.3f}" for a in v["mount_accel_rms_g"]) + " g, "
            + "/".join(f"{r:.2f}" for r in v["mount_rate_rms_dps"]) + " °/s RMS (x/y/z)")


def _readable(summary: dict[str, Any]) -> str:
    los = summary["los_error_deg"]
    cmd = summary["command"]
    source = ("--pitch/--yaw through the simulated ground station" if cmd["source"] == "options"
              else "the protocol's last command as the gimbal holds it, after its limits")
    motors = summary["motors"]
    rate = motors.get("command_rate_hz")
    lines = [
        f"scenario {summary['scenario']}  seed {summary['seed']}  "
        f"{'real time' if summary['realtime'] else 'lockstep'}",
        f"motors: {motors['backend']}" + (f" at {rate:g} Hz" if rate else "") + f"; line: {motors['sim_line']}"
        + (f" ({motors['phase']}: {motors['reason']})" if "phase" in motors else ""),
        _pace(summary),
        f"target: pitch {cmd['pitch_deg']:+.1f}°, yaw {cmd['yaw_deg']:+.1f}° ({cmd['yaw_frame']} frame; "
        f"{source})",
        *(f"the {axis} command {c['commanded_deg']:+.1f}° is beyond the gimbal's {axis} limit: it holds "
          f"{c['held_deg']:+.1f}° (stabilizer.{axis}_min_deg/{axis}_max_deg)"
          for axis, c in cmd.get("clamped", {}).items()),
        f"line-of-sight error after {summary['metrics_from_s']:.1f} s:  pitch RMS {los['pitch']['rms']:.3f}° "
        f"max {los['pitch']['max']:.3f}°   heading RMS {los['heading']['rms']:.3f}° max {los['heading']['max']:.3f}°",
        *(_split_line(axis, los[axis]) for axis in ("pitch", "heading")),
        "carrier motion RMS about its mean attitude: "
        + ", ".join(f"{k} {v:.2f}°" for k, v in summary["carrier_motion_rms_deg"].items()),
        _isolation_line(summary),
        _vibration_line(summary.get("vibration")),
    ]
    carrier = summary.get("carrier")
    if carrier:
        lat = carrier["reported"]["latency_ms"]
        truth, reported = carrier["truth"], carrier["reported"]
        lines.insert(1, f"carrier: {carrier['file']} ({carrier['format']}), {carrier['span_s'][0]:g} .. "
                     f"{carrier['span_s'][1]:g} s of {carrier['length_s']:g} s; attitude {truth['attitude']}, "
                     f"rates from {truth['rates_from']}, linear acceleration from {truth['linear_acceleration']}")
        lines.insert(2, f"autopilot reports: the log's {reported['source']} ({reported['reports']} "
                     f"estimates, latency mean {lat['mean']} ms, max {lat['max']} ms)"
                     + ("; " + "; ".join(carrier["notes"]) if carrier["notes"] else ""))
    if summary.get("stopped_by"):
        lines.insert(1, f"stopped by {summary['stopped_by']}: partial run")
    if summary.get("autopilot"):
        if summary.get("autopilot_heard"):
            lines.insert(1, f"behind the autopilot at {summary['autopilot']} ({summary['protocol_mode']} mode); "
                         "the carrier follows its reported attitude")
        else:
            lines.insert(1, f"NO AUTOPILOT heard at {summary['autopilot']}: the carrier stood still, nothing "
                         "was tested against an autopilot")
    if "loop_period_ms" in summary:
        lp = summary["loop_period_ms"]
        lines.append(f"control loop period: median {lp['median']:.4f} ms, p99 {lp['p99']:.4f} ms "
                     f"(nominal {lp['nominal']:.4f} ms)")
    if summary["imu_faults"]:
        lines.append("IMU faults: " + ", ".join(f"{k} {v}" for k, v in summary["imu_faults"].items()))
    if summary.get("realtime_setup"):
        lines.append("real-time set-up: " + summary["realtime_setup"])
    return "\n".join(lines)


# Real time: a run whose simulated time fell behind the wall clock by more than this share is "slower than
# real time"; within it, it ran in real time (the few stalls it had are named, not a verdict).
PACE_TOLERANCE = 0.005


def _pace(summary: dict[str, Any]) -> str:
    """One statement of how fast the run went: lockstep's speed-up, or in real time either "in real time"
    or "slower than real time", by the simulated time lost over stalls (never both)."""
    sim_s, wall_s = summary["simulated_s"], summary["wall_s"]
    head = f"simulated {sim_s:.2f} s in {wall_s:.2f} s wall"
    if not summary["realtime"]:
        return f"{head} ({summary['speedup']}x real time)"
    slips = summary.get("realtime_slips") or {"count": 0, "total_s": 0.0}
    stalls = (f"{slips['count']} stalls of the process longer than {slips['max_gap_s'] * 1e3:.1f} ms stopped "
              f"simulated time for {slips['total_s']:.3f} s (longest {slips['longest_s'] * 1e3:.1f} ms)"
              if slips["count"] else "")
    if slips["total_s"] > PACE_TOLERANCE * (sim_s + slips["total_s"]):
        return f"{head}: slower than real time ({sim_s / wall_s:.3f}x; {stalls})" if wall_s > 0 else head
    return f"{head}: in real time (within {PACE_TOLERANCE * 100:g} %" + (f"; {stalls})" if stalls else ")")


def _inapplicable_option(args: argparse.Namespace) -> str | None:
    """An option given that the rest of the command line cannot use, named with the one it needs."""
    if args.gcs is not None and not args.realtime and args.autopilot is None:
        return "--gcs is the ground-station endpoint of a real-time run: it needs --realtime (or --autopilot)"
    if args.autopilot_wait is not None and args.autopilot is None:
        return "--autopilot-wait is how long to wait for the autopilot of --autopilot: it needs --autopilot"
    return None


def _autopilot_option_problem(args: argparse.Namespace) -> str | None:
    if args.autopilot is None:
        return "--mode needs --autopilot (the simulated autopilot has no gimbal manager)" if args.mode else None
    if not args.autopilot.strip():
        return "--autopilot needs a connection string (e.g. udpin:127.0.0.1:14560)"
    if args.scenario is not None or args.sway:
        return "--scenario/--sway do not apply with --autopilot: the carrier moves as the autopilot reports"
    if args.mode == "device" and (args.pitch is not None or args.yaw is not None or args.yaw_frame is not None):
        return ("--pitch/--yaw/--yaw-frame do not apply with --mode device: the autopilot's gimbal manager "
                "points the camera")
    return None


def _carrier_option_problem(args: argparse.Namespace) -> str | None:
    if args.carrier is None:
        if args.carrier_start != 0.0 or args.carrier_end is not None:
            return "--carrier-start/--carrier-end need --carrier FILE"
        return None
    if args.autopilot is not None or args.scenario is not None or args.sway:
        return "--carrier does not go with --autopilot, --scenario or --sway: the flight moves the carrier"
    return None


def load_carrier(args: argparse.Namespace) -> Any:
    """The recorded flight's carrier for --carrier (None without it); a log or span that cannot be used
    raises `sitl.flight_log.FlightLogError` (one line naming the file), before any simulation work."""
    if args.carrier is None:
        return None
    from sitl.flight_carrier import FlightCarrier, span_problem
    from sitl.flight_log import FlightLogError, read_flight_log

    log = read_flight_log(args.carrier)
    problem = span_problem(log, args.carrier_start, args.carrier_end)
    if problem:
        raise FlightLogError(f"{args.carrier}: {problem}")
    carrier = FlightCarrier(log, args.carrier_start, args.carrier_end)
    if args.duration is not None and args.duration > carrier.duration_s + 1e-9:
        raise FlightLogError(f"{args.carrier}: --duration {args.duration:g} s is longer than the span "
                             f"({carrier.start_s:g} .. {carrier.end_s:g} s: {carrier.duration_s:.3f} s)")
    return carrier


def _sway_problem(sways: list[tuple[str, float, float]], gyro_range_dps: float) -> str | None:
    """A sway whose peak carrier rate (sum over the axis of 2π·f·A) the ADIS16350 cannot measure at its
    configured range (data sheet: ±75/±150/±300 °/s) cannot be stabilized: refused before the run."""
    peak: dict[str, float] = {}
    for axis, deg, hz in sways:
        peak[axis] = peak.get(axis, 0.0) + 2.0 * math.pi * hz * abs(deg)
    for axis, rate in peak.items():
        if rate > gyro_range_dps:
            return (f"--sway: peak {axis} rate {rate:.0f}°/s is beyond the gyro's ±{gyro_range_dps:g}°/s "
                    "(imu.gyro_range_dps); lower DEG or HZ (peak rate = 2π·HZ·DEG)")
    return None


def argument_problem(args: argparse.Namespace, cfg: dict[str, Any]) -> str | None:
    """The first option out of its range, named; None when every option is usable."""
    from mavgimbal.link import connection_problem
    from sitl.scenarios import SwaySpecError, parse_sway

    if args.duration is not None and not (math.isfinite(args.duration) and 0.0 < args.duration <= MAX_DURATION_S):
        return f"--duration {args.duration:g}: must be within 0 (exclusive) .. {MAX_DURATION_S:g} s"
    problem = seed_problem(args.seed)
    if problem:
        return problem
    problem = _inapplicable_option(args)
    if problem:
        return problem
    if args.autopilot_wait is not None and not (math.isfinite(args.autopilot_wait)
                                                and 0.0 < args.autopilot_wait <= 3600.0):
        return f"--autopilot-wait {args.autopilot_wait:g}: must be within 0 (exclusive) .. 3600 s"
    st = cfg["stabilizer"]
    if args.pitch is not None and not (math.isfinite(args.pitch)
                                       and st["pitch_min_deg"] <= args.pitch <= st["pitch_max_deg"]):
        return (f"--pitch {args.pitch:g}: must be within the gimbal's pitch range {st['pitch_min_deg']:g} .. "
                f"{st['pitch_max_deg']:g}° (stabilizer.pitch_min_deg/pitch_max_deg)")
    if args.yaw is not None:
        lo, hi = (-180.0, 180.0) if st["yaw_continuous"] else (st["yaw_min_deg"], st["yaw_max_deg"])
        if args.yaw_frame == "earth":
            lo, hi = -180.0, 180.0  # a heading: the joint limits apply to the vehicle-relative angle
        if not (math.isfinite(args.yaw) and lo <= args.yaw <= hi):
            return (f"--yaw {args.yaw:g}: must be within {lo:g} .. {hi:g}° "
                    + ("(a heading)" if args.yaw_frame == "earth" else "(stabilizer.yaw_min_deg/yaw_max_deg)"))
    try:
        sways = [parse_sway(s) for s in args.sway]
    except SwaySpecError as exc:
        return str(exc)
    problem = _sway_problem(sways, float(cfg["imu"]["gyro_range_dps"]))
    if problem:
        return problem
    for option, conn in (("--gcs", args.gcs), ("--autopilot", args.autopilot)):
        problem = connection_problem(conn) if conn else None
        if problem:
            return f"{option}: {problem}"
    problem = _autopilot_option_problem(args) or _carrier_option_problem(args)
    if problem:
        return problem
    if args.log is not None:
        from pathlib import Path

        from mavgimbal.onboard_log import folder_problem

        problem = folder_problem(Path(args.log)) if args.log.strip() else "a folder is needed"
        if problem:
            return f"--log: {problem}"
    from sitl.simulation import motors_problem

    return motors_problem(cfg, args.motors, args.autopilot)


def _status_progress(duration_s: float) -> Any:
    return _StatusLine(duration_s) if sys.stderr.isatty() else None


def run(args: argparse.Namespace) -> int:
    from mavgimbal import config
    from sitl.scenarios import DEFAULT_SCENARIO, parse_sway
    from sitl.simulation import SimOptions, Simulation

    try:
        cfg = config.load(args.config)
    except ConfigError as exc:
        return report_config_error(exc)
    problem = argument_problem(args, cfg)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from sitl.flight_log import FlightLogError

    try:
        carrier = load_carrier(args)
    except FlightLogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    duration = args.duration if args.duration is not None else (
        carrier.duration_s if carrier is not None else DEFAULT_DURATION_S)
    sways = [parse_sway(s) for s in args.sway]
    autopilot_wait_s = DEFAULT_AUTOPILOT_WAIT_S if args.autopilot_wait is None else args.autopilot_wait
    options = SimOptions(scenario=args.scenario or DEFAULT_SCENARIO, duration_s=duration, seed=args.seed,
                         carrier=carrier,
                         realtime=args.realtime or args.autopilot is not None, autopilot=args.autopilot,
                         protocol_mode=None if args.mode is None else ("standalone" if args.mode == "manager"
                                                                        else "device"),
                         gcs=args.gcs or DEFAULT_GCS, pitch_deg=args.pitch, yaw_deg=args.yaw,
                         yaw_earth=None if args.yaw_frame is None else args.yaw_frame == "earth",
                         sways=sways, config=cfg, autopilot_wait_s=autopilot_wait_s, motors=args.motors,
                         vibration=None if args.vibration is None else args.vibration == "on",
                         log_dir=args.log)
    realtime_setup = None
    if options.realtime:
        # the `service` section's scheduling before the world is built (a loaded machine would otherwise
        # stretch the start-up), gc.freeze() once it is
        realtime_setup = service.apply_realtime({**cfg["service"], "gc_freeze": False})
    try:
        sim = Simulation(options)
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    notifier = service.Notifier.from_env()
    if options.realtime:
        # as `run` does on the companion computer: after start-up, gc.freeze(), and systemd's
        # READY/WATCHDOG when started by a Type=notify unit
        if cfg["service"]["gc_freeze"]:
            realtime_setup = ", ".join(x for x in (realtime_setup, service.freeze_gc()) if x and x != "none")
        watchdog = service.Watchdog.from_env(notifier)
        if watchdog.enabled:
            sim.on_cycle = watchdog.tick
        notifier.ready("simulated gimbal running")
    # SIGTERM (systemd, kill) and SIGINT (Ctrl-C) end the run at a cycle boundary: the partial summary
    # is printed, the .tlog closed after a whole frame, the signing timestamp saved
    previous = {sig: signal.signal(sig, lambda signum, _frame: sim.request_stop(signal.Signals(signum).name))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        progress = None if args.json else _status_progress(args.duration)
        summary = sim.run(progress=progress)
    except BaseException as exc:  # the onboard log's last message says why it ended
        sim.request_stop(f"fault ({type(exc).__name__}: {exc})")
        raise
    finally:
        notifier.stopping()
        sim.close()
        notifier.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if realtime_setup is not None:
        summary["realtime_setup"] = realtime_setup
    if args.json:
        print(jsonout.dumps(summary, default=str))  # a non-finite figure as null
    else:
        if progress is not None:
            sys.stderr.write("\n")
        print(_readable(summary))
    sys.stdout.flush()
    if summary.get("autopilot") and not summary.get("autopilot_heard"):
        print(f"error: no autopilot heard at {summary['autopilot']} within {autopilot_wait_s:g} s "
              "(link 'autopilot'); check the connection string and the autopilot's MAVLink port",
              file=sys.stderr)
        return 1
    if summary.get("stopped_by") == "SIGINT":
        return 130
    return 0
