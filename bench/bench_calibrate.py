"""Calibration accuracy: what `calibrate --accel-6` finds on simulated units against what it should find.

For each seed a unit is drawn (`sitl.calibration_sim.UnitErrors.draw`: accelerometer sensitivity
errors within ±2 % and offsets within ±40 mg per axis, encoder offsets within ±36° on both joints,
the camera left up to ±15° off in yaw) with, in addition, a reversed yaw encoder and the camera
tilted 6°; the simulated person turns it through the six positions and points the camera along the
nose. Printed per seed and as the worst over all: the scale error (%), the offset error (mm/s², and in
mg), the pitch and yaw joint-zero errors (°) against the unit's truth, the fit's residual, and whether
the reversed encoder was found. All numbers from this one run.

    python bench/bench_calibrate.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavgimbal import calibration, config  # noqa: E402
from mavgimbal.types import GRAVITY_M_S2  # noqa: E402
from sitl.calibration_sim import CalibrationWorld, UnitErrors  # noqa: E402


def one(seed: int) -> dict[str, float]:
    cfg = config.default_config()
    u = UnitErrors.draw(seed)
    unit = UnitErrors(u.accel_scale_error, u.accel_offset_mg, u.encoder_offset_turns, (1, -1), 6.0, u.yaw0_deg)
    world = CalibrationWorld(cfg, seed=seed, unit=unit)
    try:
        rep = calibration.calibrate(world.app, world.runner, motors_config=cfg["motors"], accel_six=True,
                                    operator=world.operator())
        truth = world.truth()
    finally:
        world.close()
    if not rep.passed:
        failed = next(s for s in rep.steps if not s.passed)
        raise SystemExit(f"seed {seed}: {failed.name} failed: {failed.detail}")
    v = next(s for s in rep.steps if s.name == "accel_6").values
    ch = rep.config_changes
    return {
        "scale_pct": 100.0 * max(abs(a - b) for a, b in zip(v["accel_scale"], truth["accel_scale"], strict=True)),
        "injected_scale_pct": 100.0 * max(abs(x) for x in unit.accel_scale_error),
        "offset_mm_s2": 1000.0 * max(abs(a - b) for a, b in zip(v["accel_offsets_m_s2"], truth["accel_offsets_m_s2"],
                                                                  strict=True)),
        "injected_offset_mm_s2": max(abs(x) for x in unit.accel_offset_mg) * GRAVITY_M_S2,
        "pitch_zero_deg": 360.0 * abs(ch["motors.odrive.pitch.zero_offset_turns"]
                                      - truth["motors.odrive.pitch.zero_offset_turns"]),
        "yaw_zero_deg": 360.0 * abs(ch["motors.odrive.yaw.zero_offset_turns"]
                                    - truth["motors.odrive.yaw.zero_offset_turns"]),
        "residual_mm_s2": 1000.0 * v["fit_residual_m_s2"],
        "yaw_direction_found": float(ch.get("motors.odrive.yaw.direction") == -1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    args = parser.parse_args()
    rows = []
    t0 = time.perf_counter()
    print(f"{'seed':>4} {'scale err %':>11} {'(injected)':>10} {'offset err mm/s²':>16} {'(injected)':>10} "
          f"{'pitch zero °':>12} {'yaw zero °':>10} {'residual mm/s²':>14} {'yaw dir':>7}")
    for seed in range(args.seeds):
        r = one(seed)
        rows.append(r)
        print(f"{seed:4d} {r['scale_pct']:11.3f} {r['injected_scale_pct']:10.2f} {r['offset_mm_s2']:16.1f} "
              f"{r['injected_offset_mm_s2']:10.0f} {r['pitch_zero_deg']:12.3f} {r['yaw_zero_deg']:10.3f} "
              f"{r['residual_mm_s2']:14.1f} {'found' if r['yaw_direction_found'] else 'MISSED':>7}", flush=True)
    worst = {k: max(r[k] for r in rows) for k in rows[0]}
    print(f"worst over {len(rows)} seeds: scale {worst['scale_pct']:.3f} %, offset {worst['offset_mm_s2']:.1f} mm/s² "
          f"({worst['offset_mm_s2'] / GRAVITY_M_S2:.2f} mg), pitch zero {worst['pitch_zero_deg']:.3f}°, yaw zero "
          f"{worst['yaw_zero_deg']:.3f}°, residual {worst['residual_mm_s2']:.1f} mm/s²; reversed yaw encoder found "
          f"in {sum(r['yaw_direction_found'] for r in rows):.0f}/{len(rows)} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
