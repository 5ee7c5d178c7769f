"""`mavgimbal calibrate`: gyro bias, accelerometer level, motor direction, joint zero (core: calibration.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from mavgimbal import config
from mavgimbal.cmd_config import report_config_error
from mavgimbal.schema import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate", help="calibrate the IMU (gyro bias, level) and check the motors' directions",
        description="Gyro bias by the ADIS16350's 30 s precision autonull (refused if the carrier moves), "
        "accelerometer level offsets, a small move per axis that the IMU must see with the right sign, and "
        "the pitch joint's zero. The part's offsets (and, with --config, a reversed servo) are written only "
        "if every step passed.")
    p.add_argument("--config", metavar="FILE", help="YAML config; config changes are written to it")
    p.add_argument("--sim", action="store_true", help="calibrate the simulated gimbal (same code, lockstep)")
    p.add_argument("--seed", type=int, default=0, help="--sim: seed of the simulation (default 0)")
    p.add_argument("--scenario", default="still", metavar="NAME",
                   help="--sim: carrier motion (default still; a moving one shows the refusal)")
    p.add_argument("--json", action="store_true", help="print one JSON report on stdout")
    p.set_defaults(func=run)


def _bar(what: str, fraction: float) -> None:
    n = int(round(30 * fraction))
    sys.stderr.write(f"\r  {what:12s} [{'#' * n}{'.' * (30 - n)}] {100 * fraction:3.0f} %")
    if fraction >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()


def write_config_changes(path: str | Path, changes: dict[str, Any]) -> None:
    """Set dotted keys in the config file (atomic write); the result must load."""
    import yaml

    from mavgimbal.params import write_atomic

    p = Path(path)
    data = yaml.safe_load(p.read_text(encoding="utf-8")) if p.exists() else None
    data = data if isinstance(data, dict) else {}
    for dotted, value in changes.items():
        node = data
        *parents, key = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[key] = value
    text = yaml.safe_dump(data, default_flow_style=False, sort_keys=False)
    config.validate(config.SCHEMA, yaml.safe_load(text), validators=config.VALIDATORS)  # ConfigError
    write_atomic(p, text)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config.load(args.config)
    except ConfigError as exc:
        return report_config_error(exc)
    from mavgimbal import calibration

    closers = []
    if args.sim:
        from sitl.scenarios import SCENARIOS
        from sitl.tuning_sim import LockstepRunner, simulated_gimbal

        if args.scenario not in SCENARIOS:
            print(f"error: unknown scenario {args.scenario!r} (allowed: {', '.join(SCENARIOS)})", file=sys.stderr)
            return 2
        sim = simulated_gimbal(cfg, seed=args.seed, scenario=args.scenario)
        closers.append(sim.close)
        app, runner = sim.app, LockstepRunner(sim)
    else:
        from mavgimbal.hardware import HardwareMissing
        from mavgimbal.tuning import HardwareRunner

        try:
            app, runner = HardwareRunner.open(cfg)
        except HardwareMissing as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        closers.append(app.close)
    tty = sys.stderr.isatty() and not args.json

    def say(text: str) -> None:
        if not args.json:
            print(text, file=sys.stderr)

    try:
        report = calibration.calibrate(app, runner, say=say, progress=_bar if tty else None,
                                       motors_config=cfg["motors"])
    except (RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        for close in closers:
            close()
    if report.passed and report.config_changes:
        if not args.config:
            print("error: the config must change (" + ", ".join(f"{k} = {v}" for k, v in report.config_changes.items())
                  + ") but no --config FILE was given", file=sys.stderr)
            return 1
        try:
            write_config_changes(args.config, report.config_changes)
        except (OSError, ConfigError) as exc:
            print(f"error: config not written: {exc}", file=sys.stderr)
            return 1
        report.written.append(str(args.config))
    if args.json:
        print(json.dumps(report.as_dict(), allow_nan=False, default=str))
    else:
        for s in report.steps:
            print(f"{'ok  ' if s.passed else 'FAIL'} {s.name}: {s.detail}")
        print(("written: " + "; ".join(report.written)) if report.written else
              "nothing written (every step must pass)")
    return 0 if report.passed else 1
