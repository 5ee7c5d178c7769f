"""Benchmark: every estimator, ours and the peers, on the same data, in one table.

Data: the four simulated experiments (``sitl.experiments``, ADIS16350 errors, 819.2 Hz) over several
seeds — pitch RMSE against truth, mean over the seeds — and the BROAD trials in
``../shared/data/broad`` (or ``--broad DIR``) — BROAD's inclination RMSE. Cost: µs per sample of a
single-process run over one experiment (CPython, this machine). Ratios are to ``tilt``, measured in the
same run. Peers (mahony, madgwick from ``ahrs``; vqf; fusion from ``imufusion``) use their documented
defaults (Fusion: the example's rejection settings) and are skipped when not installed.

    python bench/bench_estimators.py [--seeds 1 2 3] [--broad DIR] [--jobs 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavgimbal.estimation import ESTIMATORS, PEERS, quats_to_pitch_roll  # noqa: E402
from mavgimbal.estimation.evaluate import available_peers, estimate  # noqa: E402
from mavgimbal.estimation.evaluate import sensor_params as replay_params  # noqa: E402
from mavgimbal.replay_io import inclination_rmse_deg, load  # noqa: E402
from sitl.experiments import EXPERIMENTS, experiment, generate_imu  # noqa: E402

DEFAULT_BROAD = ROOT.parent / "shared" / "data" / "broad"
if not DEFAULT_BROAD.exists():
    DEFAULT_BROAD = Path("/work/shared/data/broad")


def _experiment_job(job: tuple[str, str, int]) -> tuple[str, str, int, float]:
    name, exp, seed = job
    b = generate_imu(experiment(exp, pulse_seed=seed), seed=seed)
    q, _ = estimate(name, b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    pitch, _ = quats_to_pitch_roll(q)
    e = np.degrees(pitch - b.truth.pitch_rad)
    return name, exp, seed, float(np.sqrt(np.mean(e * e)))


def _broad_job(job: tuple[str, str]) -> tuple[str, str, float]:
    name, path = job
    rec = load(path)
    q, _ = estimate(name, rec.gyr_rad_s, rec.acc_m_s2, rec.dt_s, replay_params(name, rec))
    return name, Path(path).stem, inclination_rmse_deg(q, rec)


def _cost(name: str) -> float:
    b = generate_imu(experiment("experiment4", pulse_seed=1), seed=1, duration_s=20.0)
    t0 = time.perf_counter()
    estimate(name, b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    return (time.perf_counter() - t0) / len(b.t_s) * 1e6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--broad", type=Path, default=DEFAULT_BROAD)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    names = list(ESTIMATORS) + available_peers()
    missing = [n for n in PEERS if n not in names]
    trials = sorted(str(f) for f in args.broad.glob("*.mat")) if args.broad.exists() else []
    exp_jobs = [(n, e, s) for n in names for e in EXPERIMENTS for s in args.seeds]
    broad_jobs = [(n, t) for n in names for t in trials]
    t0 = time.time()
    print(f"{len(names)} estimators, {len(EXPERIMENTS)} experiments x {len(args.seeds)} seeds, "
          f"{len(trials)} BROAD trials ...", file=sys.stderr, flush=True)
    with Pool(args.jobs) as pool:
        exp_res = pool.map(_experiment_job, exp_jobs)
        broad_res = pool.map(_broad_job, broad_jobs)
    cost = {n: _cost(n) for n in names}
    print(f"done in {time.time() - t0:.0f} s", file=sys.stderr)

    table: dict[str, dict[str, float]] = {n: {} for n in names}
    for n, e, _, r in exp_res:
        table[n].setdefault(e, 0.0)
        table[n][e] += r / len(args.seeds)
    short = {t: Path(t).stem.split("_")[0] for t in trials}
    for n, t, r in broad_res:
        table[n]["broad_" + t.split("_")[0]] = r
    for n in names:
        vals = [table[n]["broad_" + short[t]] for t in trials]
        table[n]["broad_mean"] = float(np.mean(vals)) if vals else math.nan
        table[n]["us_per_sample"] = cost[n]
    cols = list(EXPERIMENTS) + ["broad_" + short[t] for t in trials] + ["broad_mean", "us_per_sample"]
    if args.json:
        print(json.dumps(table, indent=2))
        return 0
    heads = [c.replace("experiment", "exp").replace("broad_", "B") for c in cols]
    heads[-2], heads[-1] = "BROADmean", "us/smp"
    w = 9
    print("RMSE in degrees: exp1-4 = pitch RMSE, mean over seeds " + " ".join(map(str, args.seeds))
          + "; Bnn = BROAD trial nn inclination RMSE; us/smp = cost per sample")
    print(f"{'estimator':<10}" + "".join(f"{h:>{w}}" for h in heads))
    for n in names:
        print(f"{n:<10}" + "".join(f"{table[n][c]:>{w}.1f}" if c == "us_per_sample"
                                   else f"{table[n][c]:>{w}.3f}" for c in cols))
    print("ratio to tilt (lower than 1: better than tilt)")
    for n in names:
        print(f"{n:<10}" + "".join(f"{table[n][c] / table['tilt'][c]:>{w}.2f}" for c in cols))
    # the targets of issue 4
    tilt = table["tilt"]
    others = [n for n in names if n != "tilt"]
    best = all(tilt[e] < min(table[n][e] for n in others) for e in EXPERIMENTS)
    print("targets:")
    print(f"  tilt lowest RMSE in all four experiments: {'met' if best else 'NOT met'}"
          + "".join(f"; {e}: tilt {tilt[e]:.3f} vs best other "
                    f"{min(others, key=lambda n: table[n][e])} {min(table[n][e] for n in others):.3f}"
                    for e in EXPERIMENTS))
    if "vqf" in table:
        ok = tilt["broad_mean"] < table["vqf"]["broad_mean"]
        print(f"  BROAD mean below VQF's: {'met' if ok else 'NOT met'} "
              f"({tilt['broad_mean']:.4f} vs {table['vqf']['broad_mean']:.4f})")
    print(f"  BROAD mean below 2.71 deg: {'met' if tilt['broad_mean'] < 2.71 else 'NOT met'} "
          f"({tilt['broad_mean']:.3f})")
    print(f"  <= 50 us per sample: {'met' if tilt['us_per_sample'] <= 50 else 'NOT met'} "
          f"({tilt['us_per_sample']:.1f})")
    if missing:
        print(f"  (skipped, not installed: {', '.join(missing)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
