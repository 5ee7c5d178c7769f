"""Mount vibration (sitl.vibration): the damper's transmissibility against the analytic formula, the
lines at the rotor rate and its blade-pass harmonics, a rate that follows a schedule, the carrier's
truth with the mount's motion added, the ADIS16350 twin sensing it through its own sampling and FIR
(the aliased line where 819.2 SPS folds it), and the `vibration:` config section's validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mavgimbal import config
from mavgimbal.imu_adis import decode_word
from mavgimbal.schema import ConfigError
from mavgimbal.types import GRAVITY_M_S2
from sitl.motion import euler_truth
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation
from sitl.vibration import (
    ConstantRotorRate,
    Isolator,
    MountVibration,
    RotorRateSchedule,
    VibrationSpec,
    rpm_from_throttle,
)
from tests.conftest import run_cli

# ---------------------------------------------------------------- the damper


@pytest.mark.parametrize("zeta", [0.02, 0.1, 0.3, 1.0])
def test_transmissibility_is_the_base_excitation_formula(zeta):
    iso = Isolator(15.0, zeta)
    for r in (0.0, 0.3, 0.9, 1.0, 1.2, math.sqrt(2.0), 3.0, 10.0, 40.0):
        h = iso.transmissibility(r * 15.0)
        expected = math.sqrt((1 + (2 * zeta * r) ** 2) / ((1 - r * r) ** 2 + (2 * zeta * r) ** 2))
        assert abs(h) == pytest.approx(expected, rel=1e-12), r
        # the phase: the mount lags the frame, 0 at r = 0, between 0 and -180°
        assert -math.pi <= math.atan2(h.imag, h.real) <= 1e-12
    assert abs(iso.transmissibility(0.0)) == 1.0
    assert abs(iso.transmissibility(math.sqrt(2.0) * 15.0)) == pytest.approx(1.0, rel=1e-12)  # the cross-over


def test_a_lightly_damped_isolator_peaks_at_its_natural_frequency_and_isolates_above():
    iso = Isolator(20.0, 0.05)
    f = np.linspace(1.0, 400.0, 4000)
    mag = np.array([abs(iso.transmissibility(x)) for x in f])
    assert f[np.argmax(mag)] == pytest.approx(20.0, abs=0.3)
    assert mag.max() == pytest.approx(1 / (2 * 0.05), rel=0.02)  # Q = 1/(2ζ) for small ζ
    assert abs(iso.transmissibility(200.0)) < 0.02


# ---------------------------------------------------------------- the lines


def _spectrum(x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (peak units) with a Hann window."""
    w = np.hanning(len(x))
    amp = np.abs(np.fft.rfft((x - x.mean()) * w)) * 2.0 / w.sum()
    return np.fft.rfftfreq(len(x), 1.0 / rate_hz), amp


def test_lines_are_the_rotor_rate_and_blade_pass_harmonics():
    assert VibrationSpec.default(rpm=4800.0, blades=2, blade_harmonics=2).line_frequencies_hz() == (80.0, 160.0, 320.0)
    spec3 = VibrationSpec.default(rpm=3000.0, blades=3, blade_harmonics=3, line_weights=(1.0, 0.5, 0.2, 0.1))
    assert spec3.orders() == (1, 3, 6, 9)
    assert spec3.line_frequencies_hz() == (50.0, 150.0, 300.0, 450.0)


def test_the_mount_vibrates_at_the_lines_with_the_damped_amplitudes():
    spec = VibrationSpec.default()
    vib = MountVibration(spec, seed=3)
    rate_hz = 8192.0
    t = np.arange(8192) / rate_hz
    rows = np.array([vib.at(float(x)) for x in t])
    frame_a, frame_r = spec.frame_amplitudes()
    for axis in range(3):
        f, amp = _spectrum(rows[:, axis], rate_hz)
        _, amp_rate = _spectrum(rows[:, 6 + axis], rate_hz)
        for i, line in enumerate(spec.line_frequencies_hz()):
            k = int(np.argmin(np.abs(f - line)))
            assert amp[k] == pytest.approx(frame_a[i, axis] * abs(spec.linear.transmissibility(line)), rel=0.01)
            assert amp_rate[k] == pytest.approx(frame_r[i, axis] * abs(spec.angular.transmissibility(line)),
                                                rel=0.01)
        # nothing between the lines
        quiet = np.all([np.abs(f - line) > 5.0 for line in spec.line_frequencies_hz()], axis=0)
        assert amp[quiet].max() < 1e-3 * amp.max()
    # the RMS the summary states is the one the mount makes
    a_rms, r_rms = spec.mount_rms()
    assert np.sqrt(np.mean(rows[:, 0:3] ** 2, axis=0)) / GRAVITY_M_S2 == pytest.approx(a_rms, rel=1e-3)
    assert np.degrees(np.sqrt(np.mean(rows[:, 6:9] ** 2, axis=0))) == pytest.approx(r_rms, rel=1e-3)


def test_the_frame_level_is_the_configured_rms_and_the_rotation_rate_and_acceleration_agree():
    spec = VibrationSpec.default(linear=Isolator(1e6, 0.1), angular=Isolator(1e6, 0.1))  # no isolation
    vib = MountVibration(spec, seed=1)
    t = np.arange(16384) / 16384.0
    rows = np.array([vib.at(float(x)) for x in t])
    assert np.sqrt(np.mean(rows[:, 0:3] ** 2, axis=0)) / GRAVITY_M_S2 == pytest.approx(spec.accel_rms_g, rel=1e-3)
    assert np.degrees(np.sqrt(np.mean(rows[:, 6:9] ** 2, axis=0))) == pytest.approx(spec.rate_rms_dps, rel=1e-3)
    # ω = dδ/dt and α = dω/dt (central differences at 16 kHz)
    dt = t[1] - t[0]
    d_rot = (rows[2:, 3:6] - rows[:-2, 3:6]) / (2 * dt)
    d_rate = (rows[2:, 6:9] - rows[:-2, 6:9]) / (2 * dt)
    assert np.max(np.abs(d_rot - rows[1:-1, 6:9])) < 2e-3 * np.max(np.abs(rows[:, 6:9]))
    assert np.max(np.abs(d_rate - rows[1:-1, 9:12])) < 2e-3 * np.max(np.abs(rows[:, 9:12]))


def test_a_rotor_rate_schedule_sweeps_the_lines_and_scales_the_level():
    spec = VibrationSpec.default()
    steady = MountVibration(spec, ConstantRotorRate(4800.0), seed=2)
    same = MountVibration(spec, RotorRateSchedule([0.0, 10.0], [4800.0, 4800.0]), seed=2)
    for t in np.arange(0.0, 0.5, 1 / 819.2):
        assert same.at(float(t)) == pytest.approx(steady.at(float(t)), rel=1e-6, abs=1e-9)
    # a ramp 3000 -> 6000 rev/min over 10 s: the rotor's angle is the integral of the rate
    ramp = MountVibration(spec, RotorRateSchedule([0.0, 10.0], [3000.0, 6000.0]), seed=2)
    for t in np.arange(0.0, 10.0, 1 / 819.2):
        theta, rpm = ramp._rotor_angle(float(t))
    f0, f1 = 50.0, 100.0
    assert theta == pytest.approx(2 * math.pi * (f0 * t + (f1 - f0) / 10.0 * t * t / 2), rel=1e-6)
    assert rpm == pytest.approx(3000.0 + 300.0 * t)
    # twice the configured rate: four times the level (an imbalance force grows with ω²), damped at the new lines
    fast = VibrationSpec.default(rpm=4800.0)
    a2, _ = fast.mount_rms(9600.0)
    frame_a, _ = fast.frame_amplitudes()
    h = np.array([abs(fast.linear.transmissibility(f)) for f in fast.line_frequencies_hz(9600.0)])
    assert a2 == pytest.approx(np.sqrt(np.sum((frame_a * h[:, None] * 4.0) ** 2, axis=0) / 2) / GRAVITY_M_S2)


def test_a_schedule_reads_as_np_interp_whatever_the_order_of_the_queries():
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0.0, 50.0, 300))
    t[40] = t[41]  # a repeated time stamp, as logs have
    schedule = RotorRateSchedule(t, rng.uniform(0.0, 9000.0, 300))
    forward = np.concatenate([np.arange(-1.0, 52.0, 1 / 819.2), rng.uniform(-1.0, 52.0, 2000), t])
    got = np.array([schedule.rpm_at(float(x)) for x in forward])
    assert np.array_equal(got, np.interp(forward, schedule.t_s, schedule.rpm))


def test_a_varying_rate_reads_the_line_matrix_off_its_grid_within_the_documented_error():
    spec = VibrationSpec.default()
    vib = MountVibration(spec, RotorRateSchedule([0.0, 1.0], [3000.0, 6000.0]), seed=4)
    for lo, hi, bound in ((2000.0, 9600.0, 1.3e-4), (300.0, 2000.0, 3.4e-3)):
        worst = 0.0
        for rpm in np.geomspace(lo, hi, 3001).tolist() + [spec.rpm]:
            exact = vib._exact_line_matrix(rpm)
            err = np.abs(vib._line_matrix(rpm) - exact) / np.max(np.abs(exact), axis=1, keepdims=True)
            worst = max(worst, float(np.max(err)))
        assert 0.0 < worst <= bound
    # at a node the grid is the exact matrix; a rate at the configured one is a node
    assert np.array_equal(vib._line_matrix(spec.rpm), vib._exact_line_matrix(spec.rpm))
    # continuous across a node: no step in the vibration as the rate sweeps through it
    node = vib._grid_node_rpm(5)
    assert np.allclose(vib._line_matrix(node * (1 - 1e-12)), vib._line_matrix(node), rtol=1e-9, atol=1e-12)


def test_schedules_and_throttle_are_checked():
    with pytest.raises(ValueError):
        RotorRateSchedule([0.0, 1.0], [100.0])
    with pytest.raises(ValueError):
        RotorRateSchedule([1.0, 0.0], [100.0, 100.0])
    with pytest.raises(ValueError):
        RotorRateSchedule([0.0, 1.0], [100.0, -1.0])
    assert rpm_from_throttle(np.array([0.0, 0.25, 0.5, -0.1]), 0.5, 4800.0).tolist() == [0.0, 2400.0, 4800.0, 0.0]
    with pytest.raises(ValueError):
        rpm_from_throttle(0.5, 0.0, 4800.0)


def test_shake_adds_the_mount_motion_to_the_carrier_truth():
    vib = MountVibration(VibrationSpec.default(), seed=0)
    truth = euler_truth(0.0123, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw0_rad=math.pi / 2)
    ax, ay, az, dx, dy, dz, wx, wy, wz, qx, qy, qz = vib.at(0.0123)
    s = vib.shake(truth)
    assert (s.roll_rad, s.pitch_rad, s.yaw_rad) == pytest.approx((dx, dy, math.pi / 2 + dz))
    assert s.rate_body_rad_s == pytest.approx((wx, wy, wz)) and s.rate_dot_body_rad_s2 == pytest.approx((qx, qy, qz))
    # heading East: the body's x (forward) is East, its y South... (NED: body x -> E, body y -> -N)
    assert s.accel_earth_m_s2 == pytest.approx((-ay, ax, az), abs=1e-12)


# ---------------------------------------------------------------- the twin senses it


def _aliasing_config(tmp_path: Path, enabled: bool = True) -> dict:
    """One line only, at 500 Hz (rotor 15000 rev/min, 2 blades, its blade pass), 2 g RMS along z, on a
    stiff mount: above the ADIS16350's 409.6 Hz Nyquist rate at 819.2 SPS."""
    f = tmp_path / "vib.yaml"
    f.write_text("vibration:\n"
                 f"  enabled: {'true' if enabled else 'false'}\n"
                 "  rpm: 15000\n  blades: 2\n  blade_harmonics: 1\n  line_weights: [0.0, 1.0]\n"
                 "  accel_rms_g: [0.0, 0.0, 2.0]\n  rate_rms_dps: [0.0, 0.0, 0.0]\n"
                 "  damper:\n    linear_natural_hz: 200\n    linear_damping_ratio: 0.5\n")
    return config.load(f)


def _zaccl_record(cfg: dict, n: int = 8192) -> np.ndarray:
    sim = Simulation(SimOptions(scenario="still", duration_s=n * SAMPLE_PERIOD_S, seed=4, config=cfg,
                                motors="ideal"))
    clock = sim.clock
    t0 = clock.now_s()
    out = []
    for k in range(1, n + 1):
        t = t0 + k * SAMPLE_PERIOD_S
        clock.advance_to(t)
        sim.step(t, SAMPLE_PERIOD_S)
        out.append(decode_word("ZACCL_OUT", sim.sensor.register("ZACCL_OUT")).raw * 2.522e-3)  # g
    sim.close()
    return np.array(out)


def test_the_twin_sees_a_line_above_nyquist_at_its_alias_through_its_fir(tmp_path):
    cfg = _aliasing_config(tmp_path)
    spec = VibrationSpec.from_config(cfg["vibration"])
    (line,) = [f for f, w in zip(spec.line_frequencies_hz(), spec.line_weights, strict=True) if w > 0]
    assert line == 500.0
    fs = 819.2
    alias = fs - line  # 319.2 Hz: where sampling at the data sheet's 819.2 SPS folds 500 Hz
    f, amp = _spectrum(_zaccl_record(cfg), fs)
    k = int(np.argmax(amp[f > 5.0])) + int(np.sum(f <= 5.0))
    assert f[k] == pytest.approx(alias, abs=2 * fs / 8192)
    # its size: the mount's amplitude (2 g RMS through the damper) times the FIR's H_A² at the alias
    taps = cfg["imu"]["filter_taps"]
    h_a = math.sin(math.pi * taps * alias / fs) / (taps * math.sin(math.pi * alias / fs))
    mount_peak = 2.0 * math.sqrt(2) * abs(spec.linear.transmissibility(line))
    band = slice(k - 3, k + 4)
    measured = math.sqrt(np.sum(amp[band] ** 2) / 1.5)  # the Hann window's energy spread over the bins
    assert measured == pytest.approx(mount_peak * h_a * h_a, rel=0.15)
    # without the vibration the twin's output has no such line (its noise only)
    f0, amp0 = _spectrum(_zaccl_record(_aliasing_config(tmp_path, enabled=False)), fs)
    assert amp0[band].max() < 0.1 * amp[k]


def test_at_a_slower_smpl_prd_the_twin_folds_at_its_own_rate(tmp_path):
    """imu.sample_rate_hz 204.8 (SMPL_PRD = 0x07): the twin refreshes every 4th step and takes the mount's
    motion then, so a 160 Hz blade-pass line shows at 204.8 − 160 = 44.8 Hz, as the part's sampling
    would put it."""
    f = tmp_path / "slow.yaml"
    f.write_text("imu:\n  sample_rate_hz: 204.8\n"
                 "vibration:\n  rpm: 4800\n  blades: 2\n  blade_harmonics: 1\n  line_weights: [0.0, 1.0]\n"
                 "  accel_rms_g: [0.0, 0.0, 2.0]\n  rate_rms_dps: [0.0, 0.0, 0.0]\n"
                 "  damper:\n    linear_natural_hz: 500\n")
    record = _zaccl_record(config.load(f), n=4 * 2048)
    fs = 204.8
    x = record[3::4]  # one value per refresh of the output registers
    assert np.count_nonzero(np.diff(record[:400])) <= 400 / 4 + 1  # it did refresh at a quarter of the steps
    freqs, amp = _spectrum(x, fs)
    k = int(np.argmax(amp[freqs > 5.0])) + int(np.sum(freqs <= 5.0))
    assert freqs[k] == pytest.approx(fs - 160.0, abs=2 * fs / len(x))


def test_vibration_is_on_by_default_and_off_on_request():
    on = Simulation(SimOptions(scenario="still", duration_s=0.5, motors="ideal"))
    off = Simulation(SimOptions(scenario="still", duration_s=0.5, motors="ideal", vibration=False))
    s_on, s_off = on.run(), off.run()
    on.close()
    off.close()
    assert s_on["vibration"]["lines_hz"] == [80.0, 160.0, 320.0] and s_off["vibration"] is None
    expected = VibrationSpec.default().mount_rms()[0].tolist()
    assert s_on["vibration"]["mount_accel_rms_g"] == pytest.approx(expected, rel=1e-5)


def test_sim_option_switches_it(tmp_path):
    on = run_cli("sim", "--duration", "0.5", "--json", "--vibration", "on")
    off = run_cli("sim", "--duration", "0.5", "--json", "--vibration", "off")
    assert on.returncode == 0 and off.returncode == 0
    assert '"vibration": null' in off.stdout and '"lines_hz": [80.0, 160.0, 320.0]' in on.stdout
    bad = run_cli("sim", "--vibration", "maybe")
    assert bad.returncode == 2 and "--vibration" in bad.stderr


# ---------------------------------------------------------------- config


@pytest.mark.parametrize("text, message", [
    ("vibration:\n  rpm: 10\n", "vibration.rpm: 10.0 is below the minimum (allowed: float 60 .. 60000)"),
    ("vibration:\n  blades: 0\n", "vibration.blades: 0 is below the minimum (allowed: int 1 .. 8)"),
    ("vibration:\n  line_weights: [1.0, 0.5]\n",
     "vibration.line_weights: 2 numbers for 3 lines (allowed: 1 + vibration.blade_harmonics = 3 numbers"),
    ("vibration:\n  line_weights: [1.0, 2.0, 0.1]\n", "vibration.line_weights: [1.0, 2.0, 0.1] (allowed: 3 numbers, "
     "each 0 .. 1, not all 0)"),
    ("vibration:\n  line_weights: [0, 0, 0]\n", "vibration.line_weights: [0.0, 0.0, 0.0] (allowed: 3 numbers"),
    ("vibration:\n  accel_rms_g: [1, 1, 20]\n", "vibration.accel_rms_g: [1.0, 1.0, 20.0] (allowed: 3 numbers, "
     "each 0 .. 16 g)"),
    ("vibration:\n  rate_rms_dps: [1, 1]\n", "vibration.rate_rms_dps: expected 3 elements, got 2"),
    ("vibration:\n  damper:\n    linear_damping_ratio: 0\n",
     "vibration.damper.linear_damping_ratio: 0.0 is below the minimum (allowed: float 0.005 .. 2)"),
    ("vibration:\n  damper:\n    spring: 3\n", "vibration.damper.spring: unknown key (allowed: linear_natural_hz"),
    ("vibration:\n  enabled: yes please\n", "vibration.enabled: expected true or false"),
])
def test_bad_vibration_keys_name_key_and_allowed(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        config.load(f)
    assert any(p.startswith(message) for p in err.value.problems), err.value.problems


def test_config_check_and_sim_refuse_a_bad_vibration_section(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("vibration:\n  damper:\n    angular_natural_hz: 0.5\n")
    for args in (("config", "--check", str(f)), ("sim", "--config", str(f))):
        result = run_cli(*args)
        assert result.returncode == 2 and "Traceback" not in result.stderr
        assert result.stderr.strip() == ("config error: vibration.damper.angular_natural_hz: 0.5 is below the "
                                         "minimum (allowed: float 1 .. 500)")


def test_the_documented_default_levels_are_the_defaults():
    """docs/vibration.md and README state the lines and the mount's levels after the default damper."""
    spec = VibrationSpec.default()
    a, r = spec.mount_rms()
    assert spec.line_frequencies_hz() == (80.0, 160.0, 320.0)
    assert np.round(a, 3).tolist() == [0.022, 0.022, 0.044] and np.round(r, 2).tolist() == [0.21, 0.21, 0.10]
    assert spec.accel_rms_g == (0.5, 0.5, 1.0) and spec.rate_rms_dps == (3.0, 3.0, 1.5)
    assert (spec.linear, spec.angular) == (Isolator(15.0, 0.1), Isolator(20.0, 0.1))


def test_a_simulation_takes_the_rotor_rate_a_carrier_log_gives():
    """What a flight-log carrier hands over (its motor outputs as rev/min over time) sets the lines."""
    schedule = RotorRateSchedule([0.0, 1.0], [3000.0, 6000.0])
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, motors="ideal", rotor_rate=schedule))
    summary = sim.run()
    sim.close()
    v = summary["vibration"]
    # described at the rotor rate's median over the run: 4500 rev/min, lines from 75 Hz
    assert v["rotor_rate"] == "follows the carrier" and v["rotor_rpm"] == pytest.approx(4500.0, abs=30.0)
    assert v["lines_hz"][0] == pytest.approx(75.0, abs=0.5)
    assert sim.vibration is not None and sim.vibration._rotor_angle(1.0)[1] == pytest.approx(6000.0)
