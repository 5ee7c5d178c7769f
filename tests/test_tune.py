"""Autotune: the identification recovers a known plant, the design keeps its margins, and `tune --sim`
tunes the simulated gimbal (heavier too) to stable gains whose isolation matches the hand-tuned ones."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from mavgimbal import config, tuning
from mavgimbal.types import ImuSample
from sitl.tuning_sim import LockstepRunner, measured_isolation_db, scaled_plant, simulated_gimbal
from tests.conftest import run_cli

DT = 1.0 / 819.2


class _DefaultStab:
    def state(self, *args):  # the experiment reports the stabilizer's status meanwhile
        return None


def _identify(model: tuning.PlantModel, axis: str, noise_dps: float, seed: int) -> tuning.AxisResponse:
    """Run the experiment against a discrete first-order + delay plant with gyro noise."""
    rng = np.random.default_rng(seed)
    exp = tuning.FrequencyResponseExperiment(axis, _DefaultStab())
    delay = [0.0] * int(round(model.delay_s / DT))
    rate = 0.0
    t = 0.0
    cmd_prev = 0.0
    while not exp.done:
        delay.append(cmd_prev)
        u = delay.pop(0)
        rate += (model.gain * u - rate) * (1 - math.exp(-DT / model.time_constant_s))
        n = math.radians(noise_dps) * rng.standard_normal(3)
        g = (n[0], rate + n[1], n[2]) if axis == "pitch" else (n[0], n[1], rate + n[2])
        cmd = exp.update(ImuSample(t, g, (0.0, 0.0, -9.81)), None, None, None)  # type: ignore[arg-type]
        cmd_prev = cmd.pitch_joint_rate_rad_s if axis == "pitch" else cmd.yaw_joint_rate_rad_s
        t += DT
    return exp.result()


@pytest.mark.parametrize("seed", [0, 3])
def test_identification_recovers_gain_time_constant_and_delay(seed: int) -> None:
    true = tuning.PlantModel(0.9, 0.012, 0.004)
    for axis in ("pitch", "yaw"):
        fit = tuning.fit_plant(_identify(true, axis, noise_dps=0.5, seed=seed))
        assert fit.gain == pytest.approx(0.9, rel=0.05)
        assert fit.time_constant_s == pytest.approx(0.012, rel=0.15)
        assert fit.delay_s == pytest.approx(0.004 + DT, abs=0.0015)  # + the one-sample command latency


def test_a_response_the_model_does_not_fit_is_refused() -> None:
    # a resonant path (second order, ζ = 0.05 at 10 Hz) is not a lag + delay: no gains from it
    f = np.array(tuning.EXPERIMENT_FREQS_HZ)
    wn, s = 2 * np.pi * 10.0, 2j * np.pi * f
    h = wn**2 / (s**2 + 2 * 0.05 * wn * s + wn**2)
    fit = tuning.fit_plant(tuning.AxisResponse("pitch", tuple(f), tuple(h), 0.0))
    with pytest.raises(RuntimeError, match="does not fit"):
        tuning.check_model("pitch", fit)
    good = tuning.fit_plant(_identify(tuning.PlantModel(0.9, 0.012, 0.004), "pitch", 0.5, 0))
    assert tuning.check_model("pitch", good) is good


def test_margins_of_a_known_loop_and_design_keeps_them() -> None:
    # with no delay and no lag the loop is G = K: margins are large; a long delay must lower the design
    fast = tuning.PlantModel(1.0, 0.002, 0.001)
    slow = tuning.PlantModel(1.0, 0.02, 0.006)
    d_fast = tuning.design_gains({"pitch": fast})
    d_slow = tuning.design_gains({"pitch": slow, "yaw": fast})
    for d in (d_fast, d_slow):
        for m in d.per_axis.values():
            assert m.phase_margin_deg >= 45.0 and m.gain_margin_db >= 6.0 and m.stable
    assert d_slow.per_axis["pitch"].crossover_hz < d_fast.per_axis["pitch"].crossover_hz
    # the default gains on the slow plant have lost their margin: that is what the tune is for
    defaults = tuning.Gains.from_config(config.default_config()["stabilizer"], "pitch")
    assert tuning.margins(slow, defaults).phase_margin_deg < 45.0
    # the margin computation sees the delay's phase (no wrap): a far too high gain is unstable
    assert not tuning.margins(slow, tuning.Gains(80.0, 20.0, 2000.0)).stable


def test_predicted_step_settles_on_target() -> None:
    m = tuning.PlantModel(0.95, 0.005, 0.005)
    g = tuning.design_gains({"pitch": m}).gains["pitch"]
    t, y = tuning.predicted_step(m, g, 3.0)
    s = tuning.step_metrics(t, y, 0.0, 3.0)
    assert abs(s.final_error_deg) < 0.05 and s.overshoot_pct < 25.0 and s.rise_time_s < 0.2


@pytest.mark.slow
def test_tune_on_the_heavy_simulated_gimbal_keeps_isolation_where_defaults_lose_margin() -> None:
    cfg = config.default_config()
    plant = scaled_plant(inertia=3.0)
    sim = simulated_gimbal(cfg, plant)
    try:
        report = tuning.tune(sim.app, LockstepRunner(sim), measure=False)
    finally:
        sim.close()
    assert report.design is not None
    for axis, m in report.design.per_axis.items():
        assert m.phase_margin_deg >= 45.0 and m.gain_margin_db >= 6.0, (axis, m)
        assert report.current_margins[axis].phase_margin_deg < 45.0  # the defaults lost their margin
    tuned = {**cfg, "stabilizer": {**cfg["stabilizer"], **tuning.gains_config(report.design.gains)}}
    iso = measured_isolation_db(tuned, plant, "pitch")
    hand = measured_isolation_db(cfg, plant, "pitch")
    assert iso <= -25.0, iso
    assert iso <= hand + 3.0, (iso, hand)


@pytest.mark.slow
def test_tune_sim_cli_writes_a_config_that_checks(tmp_path: Path) -> None:
    f = tmp_path / "gimbal.yaml"
    f.write_text("stabilizer:\n  max_rate_dps: 110.0\n")
    r = run_cli("tune", "--sim", "--config", str(f), "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    assert yaml.safe_load(f.read_text()) == {"stabilizer": {"max_rate_dps": 110.0}}  # no --yes: unchanged
    r = run_cli("tune", "--sim", "--config", str(f), "--json", "--yes", "--no-step", timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    written = yaml.safe_load(f.read_text())["stabilizer"]
    assert written == {"max_rate_dps": 110.0, **out["tuned"]}
    assert all(m["phase_margin_deg"] >= 45.0 and m["stable"] for m in out["tuned_margins"].values())
    assert set(out["plant"]) == {"pitch", "yaw"} and out["written"] == [str(f)]
    check = run_cli("config", "--check", str(f))
    assert check.returncode == 0, check.stderr
    assert run_cli("tune", "--inertia", "3").returncode == 2  # scaling needs --sim


def test_gains_are_per_axis_and_the_shared_keys_of_older_files_set_both(tmp_path: Path) -> None:
    cfg = config.default_config()["stabilizer"]
    assert tuning.gains_from_config(cfg) == {"pitch": tuning.Gains(10.0, 0.8, 200.0),
                                             "yaw": tuning.Gains(10.0, 0.8, 200.0)}
    f = tmp_path / "old.yaml"
    f.write_text("stabilizer:\n  rate_p_gain: 0.5\n  yaw_angle_gain_per_s: 7.0\n")
    stab = config.load(f)["stabilizer"]
    assert stab["pitch_rate_p_gain"] == stab["yaw_rate_p_gain"] == 0.5
    assert stab["yaw_angle_gain_per_s"] == 7.0 and stab["pitch_angle_gain_per_s"] == 10.0
    assert "rate_p_gain" not in stab
    f.write_text("stabilizer:\n  rate_p_gain: 0.5\n  yaw_rate_p_gain: 0.4\n")  # which one is meant?
    with pytest.raises(config.ConfigError, match="stabilizer.rate_p_gain: the shared .* stabilizer.yaw_rate_p_gain"):
        config.load(f)
    # tune writes the per-axis keys and drops the shared ones, so the file loads
    from mavgimbal.cmd_tune import write_gains

    f.write_text("stabilizer:\n  rate_p_gain: 0.5\n  max_rate_dps: 100.0\n")
    gains = {"pitch": tuning.Gains(8.0, 0.7, 150.0), "yaw": tuning.Gains(6.0, 0.9, 120.0)}
    write_gains(f, config.load(f), tuning.gains_config(gains))
    written = yaml.safe_load(f.read_text())["stabilizer"]
    assert written == {"max_rate_dps": 100.0, **tuning.gains_config(gains)}
    assert tuning.gains_from_config(config.load(f)["stabilizer"]) == gains


def test_each_axis_is_designed_on_its_own_plant() -> None:
    light = tuning.PlantModel(0.95, 0.003, 0.003)
    heavy = tuning.PlantModel(0.9, 0.03, 0.003)  # ten times the inertia behind the velocity loop
    d = tuning.design_gains({"pitch": light, "yaw": heavy})
    assert d.gains["pitch"] != d.gains["yaw"]
    for axis, model in (("pitch", light), ("yaw", heavy)):
        m = tuning.margins(model, d.gains[axis])
        assert m == d.per_axis[axis] and m.phase_margin_deg >= 45.0 and m.gain_margin_db >= 6.0
    # the light axis' own gains isolate it better than what the heavy one needs
    assert d.per_axis["pitch"].isolation_db < tuning.margins(light, d.gains["yaw"]).isolation_db
