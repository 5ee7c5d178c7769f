"""How many times faster than real time the full closed loop runs in lockstep.

One 60 s scenario (default: the 5° / 0.5 Hz pitch sway) with everything in the loop: carrier motion,
plant, simulated ADIS16350 on its SPI bus, the driver, the simulated autopilot's MAVLink stream
through the link, the protocol, the stabilizer, and the motor backend over its simulated line (the
ODrive twin's ASCII protocol by default). Prints simulated seconds / wall seconds and simulated seconds /
process CPU seconds (the latter less sensitive to other load on the machine), measured in this one run
(target: >= 20x on a 2-core machine), and the time per control cycle. ``--motors ideal`` replaces the
backend and its line by the plant's ideal drivers (the loop as it was before the backends had twins);
``--motors both`` runs the two alternately, so their ratio is measured under the same load.

    python bench/bench_closed_loop.py [--scenario NAME] [--duration S] [--motors wire|ideal|both]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sway")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="runs (the machine is noisy: each is printed)")
    parser.add_argument("--motors", choices=("wire", "ideal", "both"), default="wire",
                        help="the configured backend over its simulated line, the plant's ideal drivers, or both")
    args = parser.parse_args()
    kinds = ("wire", "ideal") if args.motors == "both" else (args.motors,)
    speeds: dict[str, list[float]] = {k: [] for k in kinds}
    cpu_speeds: dict[str, list[float]] = {k: [] for k in kinds}
    last: dict[str, tuple[dict, float]] = {}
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


if __name__ == "__main__":
    main()
