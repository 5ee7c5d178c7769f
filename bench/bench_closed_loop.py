"""The full closed loop in lockstep: its speed, and its LOS error with every estimator.

Speed (default mode): one 60 s scenario (default: the 5° / 0.5 Hz pitch sway) with everything in the
loop: carrier motion, plant, simulated ADIS16350 on its SPI bus, the driver, the simulated autopilot's
MAVLink stream through the link, the protocol, the stabilizer, and the motor backend over its simulated
line (the ODrive twin's ASCII protocol by default). Prints simulated seconds / wall seconds and simulated
seconds / process CPU seconds (the latter less sensitive to other load on the machine), measured in this
one run (target: >= 20x on a 2-core machine), and the time per control cycle. ``--motors ideal``
replaces the backend and its line by the plant's ideal drivers (the loop as it was before the backends
had twins); ``--motors both`` runs the two alternately, so their ratio is measured under the same load.

Estimators (``--estimators``): every estimator of the registry (``--only`` to choose) in the closed loop
on the paper's experiments 1-4 and a pitch sway (``--sway pitch:5:1``: 5° at 1 Hz) over seeds 1-10:
mean and max over the seeds of the LOS pitch RMS and of its peak, and how many seeds each estimator
beats gyro-only on. Targets: experiments 3 and 4 with the default estimator, mean RMS <= 0.3°, max
RMS <= 1°, below gyro-only on every seed.

    python bench/bench_closed_loop.py [--scenario NAME] [--duration S] [--repeat N] [--motors wire|ideal|both]
    python bench/bench_closed_loop.py --estimators [--seeds 1 ... 10] [--only NAME ...] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavgimbal.config import default_config  # noqa: E402
from mavgimbal.estimation import DEFAULT, ESTIMATORS  # noqa: E402
from sitl.experiments import EXPERIMENTS  # noqa: E402
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation  # noqa: E402

SWAY = ("pitch", 5.0, 1.0)
SCENARIOS = (*EXPERIMENTS, "sway-pitch-5-1")


def speed(args: argparse.Namespace) -> None:
    kinds = ("wire", "ideal") if args.motors == "both" else (args.motors,)
    speeds: dict[str, list[float]] = {k: [] for k in kinds}
    cpu_speeds: dict[str, list[float]] = {k: [] for k in kinds}
    last: dict[str, tuple[dict[str, Any], float]] = {}
    for _ in range(args.repeat):
        for kind in kinds:
            cpu0 = time.process_time()
            summary = Simulation(SimOptions(scenario=args.scenario, duration_s=args.duration, seed=args.seed,
                                            motors=kind)).run()
            cpu_s = time.process_time() - cpu0
            cpu_speeds[kind].append(summary["simulated_s"] / cpu_s)
            speeds[kind].append(summary["speedup"])
            last[kind] = (summary, cpu_s)
    for kind in kinds:
        summary, cpu_s = last[kind]
        wall, cpu = speeds[kind], cpu_speeds[kind]
        print(f"motors {kind}:")
        print(f"  runs (wall): {', '.join(f'{s:.1f}x' for s in wall)}; best {max(wall):.1f}x, median "
              f"{sorted(wall)[len(wall) // 2]:.1f}x (the last run is detailed below)")
        print(f"  runs (process CPU time, less sensitive to other load): {', '.join(f'{s:.1f}x' for s in cpu)}; "
              f"best {max(cpu):.1f}x, median {sorted(cpu)[len(cpu) // 2]:.1f}x")
        cycles = summary["cycles"]
        us_wall = summary["wall_s"] / cycles * 1e6
        us_cpu = cpu_s / cycles * 1e6
        print(f"  scenario {summary['scenario']}: {summary['simulated_s']:.1f} simulated s in "
              f"{summary['wall_s']:.2f} wall s, {cpu_s:.2f} CPU s")
        print(f"  speed: {summary['speedup']:.1f}x real time wall, {summary['simulated_s'] / cpu_s:.1f}x CPU "
              "(target >= 20x)")
        print(f"  per control cycle (world + app): {us_wall:.1f} us wall, {us_cpu:.1f} us CPU = "
              f"{us_cpu / (SAMPLE_PERIOD_S * 1e6):.1%} of the {SAMPLE_PERIOD_S * 1e3:.4f} ms sample period, "
              f"{cycles} cycles")
        los = summary["los_error_deg"]
        print(f"  LOS error: pitch RMS {los['pitch']['rms']:.3f}° max {los['pitch']['max']:.3f}°, "
              f"heading RMS {los['heading']['rms']:.3f}° max {los['heading']['max']:.3f}°")
    if len(kinds) == 2:
        ratio = sorted(cpu_speeds["ideal"])[args.repeat // 2] / sorted(cpu_speeds["wire"])[args.repeat // 2]
        print(f"the motor line and its twin cost: ideal / wire CPU speed (medians) = {ratio:.2f}")


def closed_loop_job(job: tuple[str, str, int, float] | tuple[str, str, int, float, dict[str, Any]],
                    ) -> tuple[str, str, int, float, float, float]:
    """(estimator, scenario, seed, LOS pitch RMS, LOS pitch peak, speed-up) of one closed-loop run.

    An optional fifth element overrides keys of the estimator's config section.
    """
    est, scenario, seed, duration_s = job[:4]
    cfg = default_config()
    cfg["stabilizer"]["estimator"] = est
    if len(job) > 4:
        cfg["estimator"][est].update(job[4])  # type: ignore[misc]
    if scenario.startswith("sway-"):
        opts = SimOptions(scenario="sway", sways=[SWAY], duration_s=duration_s, seed=seed, config=cfg)
    else:
        opts = SimOptions(scenario=scenario, duration_s=duration_s, seed=seed, config=cfg)
    s = Simulation(opts).run()
    los = s["los_error_deg"]["pitch"]
    return est, scenario, seed, los["rms"], los["max"], s["speedup"]


def estimators(args: argparse.Namespace) -> int:
    names = args.only or list(ESTIMATORS)
    if "gyro" not in names:
        names = ["gyro", *names]
    jobs = [(n, sc, seed, args.duration) for n in names for sc in args.scenarios for seed in args.seeds]
    t0 = time.time()
    print(f"{len(names)} estimators x {len(args.scenarios)} scenarios x {len(args.seeds)} seeds, "
          f"{args.duration:.0f} s each ...", file=sys.stderr, flush=True)
    with Pool(args.jobs) as pool:
        res = pool.map(closed_loop_job, jobs, chunksize=1)
    print(f"done in {time.time() - t0:.0f} s", file=sys.stderr)
    rms = {(n, sc, seed): r for n, sc, seed, r, _, _ in res}
    peak = {(n, sc, seed): p for n, sc, seed, _, p, _ in res}
    table: dict[str, dict[str, dict[str, float]]] = {}
    for n in names:
        table[n] = {}
        for sc in args.scenarios:
            r = [rms[n, sc, s] for s in args.seeds]
            p = [peak[n, sc, s] for s in args.seeds]
            wins = sum(rms[n, sc, s] < rms["gyro", sc, s] for s in args.seeds)
            table[n][sc] = {"rms_mean": sum(r) / len(r), "rms_max": max(r), "peak_mean": sum(p) / len(p),
                            "peak_max": max(p), "below_gyro_seeds": wins}
    if args.json:
        print(json.dumps(table, indent=2))
        return 0
    print(f"LOS pitch error (deg) in the closed loop, seeds {' '.join(map(str, args.seeds))}; "
          f"rms = per-run RMS, peak = per-run max |error|; mean / max over the seeds; "
          f"<gyro = seeds with a lower RMS than gyro-only")
    w = 8
    head = f"{'estimator':<10}{'scenario':<16}" + "".join(
        f"{h:>{w}}" for h in ("rms mean", "rms max", "pk mean", "pk max", "<gyro"))
    print(head)
    for n in names:
        for sc in args.scenarios:
            t = table[n][sc]
            print(f"{n:<10}{sc:<16}{t['rms_mean']:>{w}.3f}{t['rms_max']:>{w}.3f}{t['peak_mean']:>{w}.3f}"
                  f"{t['peak_max']:>{w}.3f}{t['below_gyro_seeds']:>{w - 3}d}/{len(args.seeds)}")
    if DEFAULT in table:
        print(f"targets (default estimator {DEFAULT}):")
        for sc in ("experiment3", "experiment4"):
            if sc in table[DEFAULT]:
                t = table[DEFAULT][sc]
                ok = t["rms_mean"] <= 0.3 and t["rms_max"] <= 1.0 and t["below_gyro_seeds"] == len(args.seeds)
                print(f"  {sc}: mean RMS {t['rms_mean']:.3f} (<= 0.3), max RMS {t['rms_max']:.3f} (<= 1.0), "
                      f"below gyro-only on {t['below_gyro_seeds']}/{len(args.seeds)} seeds: "
                      f"{'met' if ok else 'NOT met'}")
    sp = [r[5] for r in res if r[5]]
    print(f"lockstep speed over these runs ({args.jobs} in parallel): median {sorted(sp)[len(sp) // 2]:.1f}x, "
          f"min {min(sp):.1f}x real time")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sway")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="runs (the machine is noisy: each is printed)")
    parser.add_argument("--motors", choices=("wire", "ideal", "both"), default="wire",
                        help="speed: the configured backend over its simulated line, the plant's ideal drivers, "
                             "or both alternately")
    parser.add_argument("--estimators", action="store_true", help="the estimator comparison instead of speed")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument("--only", nargs="+", choices=list(ESTIMATORS), help="estimators to compare")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.estimators:
        return estimators(args)
    speed(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
