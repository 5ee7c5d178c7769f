"""`mavgimbal calibrate` against the simulated gimbal: every step passes at rest and writes the part's
offsets; a moving carrier is refused during the autonull and nothing changes; config writes check."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from mavgimbal import calibration, config
from mavgimbal.cmd_calibrate import write_config_changes
from sitl.tuning_sim import LockstepRunner, simulated_gimbal
from tests.conftest import run_cli


@pytest.mark.parametrize("seed", [0, 5])
def test_calibration_at_rest_passes_and_nulls_the_gyro(seed: int) -> None:
    cfg = config.default_config()
    sim = simulated_gimbal(cfg, seed=seed)
    try:
        imu = sim.app.imu
        before = [math.degrees(x) for x in imu.read_gyro_offsets_rad_s()]
        rest = calibration.StillWatch(sim.app.stabilizer, 3.0)
        calibration._run_phase(sim.app, LockstepRunner(sim), rest)
        bias_before = max(abs(math.degrees(g)) for g in rest.means()[0])
        rep = calibration.calibrate(sim.app, LockstepRunner(sim), motors_config=cfg["motors"])
        assert rep.passed, [vars(s) for s in rep.steps]
        names = [s.name for s in rep.steps]
        assert names == ["gyro_bias", "accel_level", "direction_pitch", "direction_yaw", "pitch_joint_zero"]
        after = [math.degrees(x) for x in imu.read_gyro_offsets_rad_s()]
        assert after != before
        # the nulled gyro reads ~0 at rest now (the part's own bias is what the autonull removed)
        still = calibration.StillWatch(sim.app.stabilizer, 3.0)
        calibration._run_phase(sim.app, LockstepRunner(sim), still)
        gyro, acc = still.means()
        bias_after = max(abs(math.degrees(g)) for g in gyro)
        print(f"gyro bias at rest before {bias_before:.3f} °/s, after the autonull {bias_after:.3f} °/s")
        assert bias_after < 0.5 * bias_before or bias_after < 0.03, (bias_before, bias_after)
        assert abs(acc[0]) < 0.05 and abs(acc[1]) < 0.05 and abs(acc[2] + 9.80665) < 0.05
    finally:
        sim.close()


def test_a_moving_carrier_is_refused_and_nothing_changes() -> None:
    cfg = config.default_config()
    sim = simulated_gimbal(cfg, scenario="sway")
    try:
        imu = sim.app.imu
        gyro0, acc0 = imu.read_gyro_offsets_rad_s(), imu.read_accel_offsets_m_s2()
        rep = calibration.calibrate(sim.app, LockstepRunner(sim), motors_config=cfg["motors"])
        assert not rep.passed and rep.steps[0].name == "gyro_bias" and "moved" in rep.steps[0].detail
        assert len(rep.steps) == 1 and rep.written == []
        assert imu.read_gyro_offsets_rad_s() == gyro0 and imu.read_accel_offsets_m_s2() == acc0
    finally:
        sim.close()


def test_config_changes_are_written_atomically_and_check(tmp_path: Path) -> None:
    f = tmp_path / "g.yaml"
    f.write_text("motors:\n  servo:\n    pitch:\n      channel: 9\n")
    write_config_changes(f, {"motors.servo.pitch.reversed": True})
    assert yaml.safe_load(f.read_text())["motors"]["servo"]["pitch"] == {"channel": 9, "reversed": True}
    assert run_cli("config", "--check", str(f)).returncode == 0
    with pytest.raises(config.ConfigError):
        write_config_changes(f, {"motors.servo.pitch.channel": 99})
    assert yaml.safe_load(f.read_text())["motors"]["servo"]["pitch"]["channel"] == 9  # unchanged


@pytest.mark.slow
def test_calibrate_sim_cli_json() -> None:
    r = run_cli("calibrate", "--sim", "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["passed"] and len(out["written"]) == 2
    r = run_cli("calibrate", "--sim", "--json", "--scenario", "sway", timeout=300)
    assert r.returncode == 1 and json.loads(r.stdout)["written"] == []
