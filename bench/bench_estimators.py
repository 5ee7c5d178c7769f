"""Benchmark: our estimators and the peers on the same data, judged on data they were not tuned on.

1. Simulation (the paper's four experiments, ``sitl.experiments``: ADIS16350 errors, 819.2 Hz): pitch
   RMSE against truth, mean over ``--seeds``. Rows: every estimator of the registry with its defaults
   (``paper`` with the values the paper implies, ``kalman`` with Q and R from the sensor's noise), the
   Kalman filter with the TKJ values, and ``paper-swept``: the paper's method with the best values of
   a sweep over its gain, T1, T2 and clamp, tuned on seeds 101-102 (not the scored ones).
2. BROAD (the 7 trials in ``--broad``): leave-one-trial-out. For each trial, every tuned estimator's
   few physically named parameters are chosen on the other 6 trials (lowest mean inclination RMSE over
   a small grid) and the 7th is scored with them; the score is the mean of the 7 held-out RMSEs. The
   same grid's best on all 7 (in-sample, flattering) is printed next to it for comparison. The peers
   (``ahrs-mahony``, ``ahrs-madgwick``, ``vqf``, ``imufusion``) run with their documented defaults,
   untuned, and are skipped when not installed.
3. Cost: CPU µs per sample of a single-process run over 20 s of experiment 4 (CPython, this machine), every
   estimator in the same run; ``--cost`` prints only this (target: the stabilizer's default <= 20).

    python bench/bench_estimators.py [--seeds 1 2 3] [--broad DIR] [--jobs 2] [--json]
    python bench/bench_estimators.py --cost
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavgimbal.estimation import DEFAULT, ESTIMATORS, PEERS, quats_to_pitch_roll  # noqa: E402
from mavgimbal.estimation.evaluate import available_peers, estimate, sensor_params  # noqa: E402
from mavgimbal.estimation.kalman import TKJ_PARAMS  # noqa: E402
from mavgimbal.replay_io import inclination_rmse_deg, load  # noqa: E402
from sitl.experiments import EXPERIMENTS, experiment, generate_imu  # noqa: E402

DEFAULT_BROAD = ROOT.parent / "shared" / "data" / "broad"  # the recordings beside the clone; else --broad

# The grids: few parameters, each with a physical meaning, the same values for every trial.
GRIDS: dict[str, dict[str, list[Any]]] = {
    "tilt": {"tau_acc_s": [2.0, 3.0, 4.5],  # time constant of the inertial-frame gravity low-pass
             "gate_angle_deg": [4.0, 8.0, 16.0],  # largest accelerometer-vs-gyro direction disagreement
             "gate_duty_max": [0.1, 0.3]},  # share of failing samples above which motion is averaged
    "paper": {"gain": [0.0005, 0.002, 0.008],  # scaling: fraction of the compensation angle per sample
              "t1_g": [0.1, 0.3],  # T1
              "t2_g": [0.05, 0.2],  # T2
              "clamp_deg": [1.0, 5.0]},  # restricting
    "kalman": {"r_measure": [0.03, 1.0, 4.6, 30.0],  # accelerometer-angle variance (deg^2)
               "q_bias": [2.25e-6, 1e-4, 3e-3]},  # bias random walk ((deg/s)^2/s)
    "mahony": {"kp_per_s": [0.3, 1.2, 3.0], "gate_angle_deg": [3.0, 10.0]},
}
SWEEP_SEEDS = (101, 102)  # the paper's sweep on the experiments is tuned on these, scored on --seeds


def grid_points(name: str) -> list[dict[str, Any]]:
    g = GRIDS[name]
    return [dict(zip(g, values, strict=True)) for values in itertools.product(*g.values())]


def _experiment_job(job: tuple[str, dict[str, Any] | None, str, int]) -> float:
    name, params, exp, seed = job
    b = generate_imu(experiment(exp, pulse_seed=seed), seed=seed)
    q, _ = estimate(name, b.gyr_rad_s, b.acc_m_s2, b.dt_s, params)
    pitch, _ = quats_to_pitch_roll(q)
    e = np.degrees(pitch - b.truth.pitch_rad)
    return float(np.sqrt(np.mean(e * e)))


def _broad_job(job: tuple[str, dict[str, Any] | None, str]) -> float:
    name, params, path = job
    rec = load(path)
    q, _ = estimate(name, rec.gyr_rad_s, rec.acc_m_s2, rec.dt_s, sensor_params(name, rec, params))
    return inclination_rmse_deg(q, rec)


def _cost(name: str, params: dict[str, Any] | None = None) -> float:
    b = generate_imu(experiment("experiment4", pulse_seed=1), seed=1, duration_s=20.0)
    t0 = time.process_time()  # CPU time: other load on the machine does not count
    estimate(name, b.gyr_rad_s, b.acc_m_s2, b.dt_s, params)
    return (time.process_time() - t0) / len(b.t_s) * 1e6


def cost_only() -> int:
    """µs per sample of every estimator of the registry, measured one after the other in this run."""
    cost = {n: _cost(n) for n in ESTIMATORS}
    print("cost per sample (µs), 20 s of experiment 4, one process, CPython:")
    for n, c in cost.items():
        print(f"  {n:<8}{c:6.1f}" + ("   <- the stabilizer's default" if n == DEFAULT else ""))
    print(f"target: the default ({DEFAULT}) <= 20 µs per sample: {'met' if cost[DEFAULT] <= 20 else 'NOT met'} "
          f"({cost[DEFAULT]:.1f}; {cost[DEFAULT] / cost['mahony']:.2f}x mahony's in this run)")
    return 0


def leave_one_out(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scores[p, t] (grid point p, trial t) -> held-out score per trial and the grid point chosen for it."""
    n = scores.shape[1]
    held = np.empty(n)
    chosen = np.empty(n, dtype=int)
    for t in range(n):
        others = np.delete(scores, t, axis=1).mean(axis=1)
        chosen[t] = int(np.argmin(others))
        held[t] = scores[chosen[t], t]
    return held, chosen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--broad", type=Path, default=DEFAULT_BROAD)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", action="store_true")
    p.add_argument("--cost", action="store_true", help="only the cost per sample of every estimator")
    args = p.parse_args(argv)
    if args.cost:
        return cost_only()

    ours = list(ESTIMATORS)
    peers = available_peers()
    missing = [n for n in PEERS if n not in peers]
    trials = sorted(str(f) for f in args.broad.glob("*.mat")) if args.broad.exists() else []
    short = [Path(t).stem.split("_")[0] for t in trials]
    t0 = time.time()
    print(f"{len(ours)} estimators + {len(peers)} peers; {len(EXPERIMENTS)} experiments x {len(args.seeds)} "
          f"seeds; {len(trials)} BROAD trials, leave-one-trial-out over "
          f"{sum(len(grid_points(n)) for n in GRIDS)} grid points ...", file=sys.stderr, flush=True)

    # ---- 1. experiments
    rows: dict[str, dict[str, Any] | None] = {n: None for n in ours}
    rows["kalman-tkj"] = TKJ_PARAMS
    sweep = grid_points("paper")
    with Pool(args.jobs) as pool:
        tune = pool.map(_experiment_job, [("paper", g, e, s) for g in sweep for e in EXPERIMENTS
                                          for s in SWEEP_SEEDS], chunksize=4)
        per_point = np.array(tune).reshape(len(sweep), -1).mean(axis=1)
        best_paper = sweep[int(np.argmin(per_point))]
        rows["paper-swept"] = best_paper
        row_names = [*ours, "kalman-tkj", "paper-swept", *peers]
        exp_jobs = [(n, rows.get(n), e, s) for n in row_names for e in EXPERIMENTS for s in args.seeds]
        exp_res = pool.map(_experiment_job, [(n.replace("-tkj", "").replace("-swept", ""), pr, e, s)
                                             for n, pr, e, s in exp_jobs], chunksize=2)
        # ---- 2. BROAD: every grid point of the tuned estimators, the defaults of all, on every trial
        broad_jobs = [(n, g, t) for n in GRIDS for g in grid_points(n) for t in trials]
        broad_jobs += [(n, None, t) for n in [*ours, *peers] for t in trials]
        broad_res = pool.map(_broad_job, broad_jobs, chunksize=2)
    cost = {n: _cost(n.replace("-tkj", "").replace("-swept", ""), rows.get(n)) for n in row_names}
    print(f"done in {time.time() - t0:.0f} s", file=sys.stderr)

    exp_table: dict[str, dict[str, float]] = {n: dict.fromkeys(EXPERIMENTS, 0.0) for n in row_names}
    for (n, _, e, _), r in zip(exp_jobs, exp_res, strict=True):
        exp_table[n][e] += r / len(args.seeds)
    broad_score = {(n, json.dumps(g), t): r for (n, g, t), r in zip(broad_jobs, broad_res, strict=True)}
    loto: dict[str, dict[str, Any]] = {}
    for n in GRIDS:
        pts = grid_points(n)
        scores = np.array([[broad_score[n, json.dumps(g), t] for t in trials] for g in pts])
        held, chosen = leave_one_out(scores)
        in_sample = int(np.argmin(scores.mean(axis=1)))
        loto[n] = {"held_out": dict(zip(short, held.tolist(), strict=True)), "mean": float(held.mean()),
                   "chosen": [pts[c] for c in chosen], "in_sample_mean": float(scores[in_sample].mean()),
                   "in_sample_params": pts[in_sample]}
    defaults = {n: {s: broad_score[n, "null", t] for s, t in zip(short, trials, strict=True)}
                for n in [*ours, *peers]}

    result = {"experiments": exp_table, "paper_swept_params": best_paper, "broad_loto": loto,
              "broad_defaults": defaults, "us_per_sample": cost}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    w = 9
    print(f"1. Simulation: pitch RMSE (deg), mean over seeds {' '.join(map(str, args.seeds))}; "
          f"paper-swept = {best_paper} (tuned on seeds {' '.join(map(str, SWEEP_SEEDS))})")
    print(f"{'estimator':<14}" + "".join(f"{e.replace('experiment', 'exp'):>{w}}" for e in EXPERIMENTS)
          + f"{'us/smp':>{w}}")
    for n in row_names:
        print(f"{n:<14}" + "".join(f"{exp_table[n][e]:>{w}.3f}" for e in EXPERIMENTS) + f"{cost[n]:>{w}.1f}")
    print(f"\n2. BROAD inclination RMSE (deg), trials {' '.join(short)}")
    print("   defaults (no tuning):")
    print(f"{'estimator':<14}" + "".join(f"{'B' + s:>{w}}" for s in short) + f"{'mean':>{w}}")
    for n in [*ours, *peers]:
        v = [defaults[n][s] for s in short]
        print(f"{n:<14}" + "".join(f"{x:>{w}.3f}" for x in v) + f"{float(np.mean(v)) if v else math.nan:>{w}.3f}")
    print("   leave-one-trial-out (each trial scored with the parameters tuned on the other 6):")
    for n, r in loto.items():
        v = [r["held_out"][s] for s in short]
        print(f"{n + ' (LOTO)':<14}" + "".join(f"{x:>{w}.3f}" for x in v) + f"{r['mean']:>{w}.3f}"
              f"   in-sample best {r['in_sample_mean']:.3f} with {r['in_sample_params']}")
    for n, r in loto.items():
        print(f"   {n} chosen per held-out trial: " + "; ".join(
            f"B{s}: " + ", ".join(f"{k}={v}" for k, v in c.items()) for s, c in zip(short, r["chosen"], strict=True)))
    print("\ntargets:")
    if "vqf" in defaults and trials:
        vqf = float(np.mean([defaults["vqf"][s] for s in short]))
        best = min(loto, key=lambda n: loto[n]["mean"])
        print(f"  LOTO mean below VQF's on the same trials: {'met' if loto[best]['mean'] < vqf else 'NOT met'} "
              f"({best} {loto[best]['mean']:.4f} vs vqf {vqf:.4f}; tilt {loto['tilt']['mean']:.4f})")
    print(f"  <= 20 us per sample: tilt {'met' if cost['tilt'] <= 20 else 'NOT met'} ({cost['tilt']:.1f}); "
          f"stabilizer default ({DEFAULT}) {'met' if cost[DEFAULT] <= 20 else 'NOT met'} ({cost[DEFAULT]:.1f})")
    if missing:
        print(f"  (skipped, not installed: {', '.join(missing)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
