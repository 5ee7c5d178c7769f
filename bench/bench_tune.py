"""Autotune across plants and motor paths: margins and 1 Hz isolation of the tuned gains against the hand-tuned
defaults.

For each motor path (`odrive`: the simulated ODrive on its ASCII wire; `ardupilot-servo`: hobby servos
behind the simulated autopilot, `sitl.servo`) and each simulated plant (inertia ×0.5, ×1, ×3 and
friction ×0.5, ×2 of `sitl.plant.PlantParams`), `tuning.tune` identifies both axes through the
product's own app, starting from that backend's default gains; printed per plant and axis: the
phase/gain margins of the default and of the tuned gains on the identified model and on the measured
frequency response (`tuning.measured_margins`; "-" where the crossover is outside the band), and the measured
isolation at 1 Hz (line-of-sight error over a 10° carrier sway about that axis, the whole product in
the loop) with each, and their difference (target: margins >= 45° / 6 dB, tuned isolation within
3 dB of the defaults or better). All numbers from this one run.

    python bench/bench_tune.py [--seed N] [--backend odrive --backend ardupilot-servo]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavgimbal import config, motors, tuning  # noqa: E402
from sitl.tuning_sim import LockstepRunner, measured_isolation_db, scaled_plant, simulated_gimbal  # noqa: E402

PLANTS = [(0.5, 1.0), (1.0, 1.0), (3.0, 1.0), (1.0, 0.5), (1.0, 2.0), (3.0, 2.0)]
BACKENDS = ("odrive", "ardupilot-servo")


def backend_config(backend: str) -> dict:
    """The default config with `backend` and that backend's default gains (as `config.load` gives them)."""
    return config.check(motors.with_backend_gains({"motors": {"backend": backend}}))


def _pm_gm(m: tuning.Margins) -> str:
    def v(x: float, unit: str) -> str:
        return f"{x:5.1f}{unit}" if math.isfinite(x) else f"{'-':>5s}{unit}"
    return f"{v(m.phase_margin_deg, '°')} {v(m.gain_margin_db, ' dB')}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", action="append", choices=motors.BACKENDS,
                        help="motor path (repeatable; default: " + ", ".join(BACKENDS) + ")")
    args = parser.parse_args()
    worst: list[tuple[str, float, float, str, float, float, float]] = []
    for backend in args.backend or BACKENDS:
        cfg = backend_config(backend)
        print(f"\nmotor path: {backend} (simulated); default gains: " + "; ".join(
            f"{a} {g.describe()}" for a, g in tuning.gains_from_config(cfg["stabilizer"]).items()))
        print("inertia friction | axis  | default PM/GM model, measured      | tuned PM/GM model, measured    | "
              "isolation 1 Hz default  tuned  diff")
        for inertia, friction in PLANTS:
            plant = scaled_plant(inertia, friction)
            sim = simulated_gimbal(cfg, plant, seed=args.seed)
            try:
                report = tuning.tune(sim.app, LockstepRunner(sim), measure=False)
            finally:
                sim.close()
            assert report.design is not None
            tuned = {**cfg, "stabilizer": {**cfg["stabilizer"], **tuning.gains_config(report.design.gains)}}
            for axis in ("pitch", "yaw"):
                d, t = report.current_margins[axis], report.design.per_axis[axis]
                dm, tm = report.current_measured_margins[axis], report.tuned_measured_margins[axis]
                iso_d = measured_isolation_db(cfg, plant, axis, seed=args.seed)
                iso_t = measured_isolation_db(tuned, plant, axis, seed=args.seed)
                worst.append((backend, inertia, friction, axis, min(t.phase_margin_deg, tm.phase_margin_deg),
                              min(t.gain_margin_db, tm.gain_margin_db), iso_t - iso_d))
                print(f"  x{inertia:<4g}  x{friction:<4g}  | {axis:5s} | {_pm_gm(d)}, {_pm_gm(dm)} | "
                      f"{_pm_gm(t)}, {_pm_gm(tm)} | {iso_d:7.1f} dB {iso_t:7.1f} dB {iso_t - iso_d:+5.1f} dB")
            for axis, g in report.design.gains.items():
                print(f"                   tuned {axis:5s} gains: {g.describe()}")
    pm = min(w[4] for w in worst)
    gm = min(w[5] for w in worst)
    diff = max(w[6] for w in worst)
    print(f"\nover all {len(worst)} axis runs: smallest tuned phase margin {pm:.1f}°, gain margin {gm:.1f} dB "
          "(model or measured response); "
          f"tuned isolation at most {diff:+.1f} dB from the defaults' (target +3 dB)")


if __name__ == "__main__":
    main()
