"""Behaviour of the three estimators: bias, gate, recovery, degenerate inputs, the paper's relations."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from mavgimbal.estimation import (
    CONFIG,
    ESTIMATORS,
    KalmanEstimator,
    MahonyEstimator,
    PaperEstimator,
    TiltEstimator,
    make_estimator,
    quat_to_pitch_roll,
    run_batch,
)
from mavgimbal.schema import ConfigError, Key, defaults, validate
from sitl.experiments import EXPERIMENTS, GRAVITY_M_S2, experiment, generate_imu
from tests.conftest import shared_data

DEG = math.pi / 180.0
# every assertion must hold on any seed: MAVGIMBAL_TEST_SEED=1 .. 10 runs them on others
SEED = int(os.environ.get("MAVGIMBAL_TEST_SEED", "3"))
DUR_S = 30.0


@pytest.fixture(scope="module")
def batches():
    return {name: generate_imu(experiment(name, pulse_seed=SEED), seed=SEED, duration_s=DUR_S)
            for name in EXPERIMENTS}


def _rmse_deg(est_rad: np.ndarray, truth_rad: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean((est_rad - truth_rad) ** 2))))


# ---------------------------------------------------------------- API and config


def test_config_section_documents_every_key():
    # one section per estimator; which one the stabilizer uses is stabilizer.estimator
    assert set(CONFIG) == set(ESTIMATORS)
    for kind in ESTIMATORS:
        for name, key in CONFIG[kind].items():
            assert isinstance(key, Key) and key.doc, f"{kind}.{name}"
            if key.value_kind() in (int, float):
                assert key.min is not None and key.max is not None, f"{kind}.{name} needs min/max"
                assert key.min <= key.default <= key.max
    validate(CONFIG, defaults(CONFIG))


def test_make_estimator_validates_params():
    assert isinstance(make_estimator("tilt"), TiltEstimator)
    assert isinstance(make_estimator("paper", {"t1_g": 0.2}), PaperEstimator)
    assert isinstance(make_estimator("kalman", None), KalmanEstimator)
    with pytest.raises(ConfigError) as exc:
        make_estimator("tilt", {"gate_angle_deg": -1.0})
    assert "estimator.tilt.gate_angle_deg" in str(exc.value)
    with pytest.raises(ConfigError):
        make_estimator("paper", {"no_such_key": 1})
    with pytest.raises(ValueError):
        make_estimator("nope")


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_contract_outputs(kind, batches):
    b = batches["experiment2"]
    est = make_estimator(kind)
    n = 2000
    q = est.update_batch(b.gyr_rad_s[:n], b.acc_m_s2[:n], b.dt_s)
    assert q.shape == (n, 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    assert len(est.rate_rad_s) == 3 and len(est.bias_rad_s) == 3
    pitch, roll = quat_to_pitch_roll(*est.quaternion)
    assert math.isclose(pitch, est.pitch_rad, abs_tol=1e-9)
    assert math.isclose(roll, est.roll_rad, abs_tol=1e-9)
    diag = est.diagnostics()
    assert {"accepted", "reason", "bias_rad_s"} <= set(diag)


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_batch_equals_update_loop(kind, batches):
    b = batches["experiment4"]
    n = 3000
    dts = np.full(n, b.dt_s)
    dts[::7] *= 1.3  # jitter, so the per-sample period path is exercised
    q_batch = make_estimator(kind).update_batch(b.gyr_rad_s[:n], b.acc_m_s2[:n], dts)
    est = make_estimator(kind)
    q_loop = []
    for i in range(n):
        est.update(b.gyr_rad_s[i].tolist(), b.acc_m_s2[i].tolist(), float(dts[i]))
        q_loop.append(est.quaternion)
    assert np.array_equal(q_batch, np.array(q_loop))


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_split_and_resume_equals_one_run(kind, batches):
    b = batches["experiment4"]
    n, cut = 6000, 3500  # the cut falls after the start-up stages, inside the motion
    one = make_estimator(kind)
    q_one = one.update_batch(b.gyr_rad_s[:n], b.acc_m_s2[:n], b.dt_s)
    first = make_estimator(kind)
    first.update_batch(b.gyr_rad_s[:cut], b.acc_m_s2[:cut], b.dt_s)
    saved = first.state
    first.update_batch(b.gyr_rad_s[cut:cut + 500], b.acc_m_s2[cut:cut + 500], b.dt_s)  # moves on
    resumed = make_estimator(kind)  # a fresh one, given the saved state
    resumed.state = saved
    q_rest = resumed.update_batch(b.gyr_rad_s[cut:n], b.acc_m_s2[cut:n], b.dt_s)
    assert np.array_equal(q_rest, q_one[cut:])
    assert resumed.bias_rad_s == one.bias_rad_s
    # the saved state was a copy: running on did not change it, so it resumes again the same way
    again = make_estimator(kind)
    again.state = saved
    assert np.array_equal(again.update_batch(b.gyr_rad_s[cut:n], b.acc_m_s2[cut:n], b.dt_s), q_one[cut:])


def test_state_of_another_kind_is_refused():
    with pytest.raises(ValueError, match="tilt"):
        make_estimator("paper").state = make_estimator("tilt").state


# ---------------------------------------------------------------- bias


def test_bias_converges_on_a_still_sensor(batches):
    b = batches["experiment1"]
    r = run_batch(make_estimator("tilt"), b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    true_bias = b.gyro_bias_rad_s
    t10 = int(10.0 / b.dt_s)  # within 10 s of rest (Table B #2)
    err_dps = np.degrees(r.bias_rad_s[t10:] - true_bias[t10:])
    rms_dps = np.sqrt(np.mean(err_dps ** 2, axis=0))
    turn_on_dps = np.degrees(np.abs(true_bias[0]))
    assert (rms_dps < 0.05).all(), rms_dps
    assert (np.abs(err_dps[-1]) < 0.05).all(), err_dps[-1]
    assert (rms_dps < 0.2 * turn_on_dps + 0.02).all()  # most of the turn-on bias is learnt
    est = make_estimator("tilt")
    est.update_batch(b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    assert est.diagnostics()["rest"] is True


def test_paper_and_kalman_learn_the_pitch_bias(batches):
    b = batches["experiment1"]
    # after 30 s at rest. Measured over seeds 1-10 (true pitch bias 0.09 .. 1.28 °/s): worst errors 0.091 °/s
    # (paper, 7 % of seed 3's 1.28 °/s) and 0.043 °/s (kalman, seed 6's 0.89 °/s); an estimator that
    # learns nothing is off by the whole bias, so it fails wherever the bias is above ~0.05 °/s
    for kind, share, floor_dps in (("paper", 0.1, 0.04), ("kalman", 0.05, 0.05)):
        est = make_estimator(kind)
        est.update_batch(b.gyr_rad_s, b.acc_m_s2, b.dt_s)
        true = b.gyro_bias_rad_s[-1, 1]
        err = abs(est.bias_rad_s[1] - true)
        assert err < share * abs(true) + floor_dps * DEG, (kind, np.degrees(err), np.degrees(true))


# ---------------------------------------------------------------- gate


def test_gate_rejects_the_pulses_of_experiment3(batches):
    b = batches["experiment3"]
    motion = experiment("experiment3", pulse_seed=SEED)
    r = run_batch(make_estimator("tilt"), b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    t = b.t_s
    core = np.zeros(len(t), bool)
    for p in motion.pulses:
        if p.peak_m_s2 >= 0.2 * GRAVITY_M_S2 and p.duration_s >= 0.5 and p.start_s + p.duration_s < DUR_S:
            core |= (t > p.start_s + 0.3 * p.duration_s) & (t < p.start_s + 0.7 * p.duration_s)
    assert core.any()
    quiet = (np.linalg.norm(b.truth.accel_earth_m_s2, axis=1) == 0.0) & (t > 5.0)
    rej_core = 1.0 - r.accepted[core].mean()
    rej_quiet = 1.0 - r.accepted[quiet].mean()
    assert rej_core > 0.5
    assert rej_core > 10.0 * rej_quiet
    # and the estimate stays far closer to the truth than the accelerometer's own angle does
    acc_pitch = np.arcsin(np.clip(b.acc_m_s2[:, 0] / np.linalg.norm(b.acc_m_s2, axis=1), -1, 1))
    err_acc = np.abs(acc_pitch - b.truth.pitch_rad)[core].max()
    err_tilt = np.abs(r.pitch_rad - b.truth.pitch_rad)[core].max()
    assert err_tilt < 0.2 * err_acc


def test_gate_accepts_during_pure_rotation():
    # IMU at the rotation centre: the accelerometer sees gravity only, however the carrier sways
    b = generate_imu(experiment("experiment2"), seed=SEED, duration_s=DUR_S, lever_arm_m=(0.0, 0.0, 0.0))
    r = run_batch(make_estimator("tilt"), b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    moving = b.t_s > 5.0
    assert r.accepted[moving].mean() > 0.95


def test_an_uncompensated_accelerometer_ends_the_short_start_up_time_constant():
    # (rest detection off: a still sensor would be at rest, whose second levelling holds the start-up)
    est = make_estimator("gimbal", {"rest_detection": False})
    assert est.diagnostics()["tau_acc_s"] < est.params["tau_acc_s"]  # also before the first sample
    level, still = (0.0, 0.0, -GRAVITY_M_S2), (0.0, 0.0, 0.0)
    for _ in range(int(2.0 / DT)):
        est.update(still, level, DT)
    tau_full = est.params["tau_acc_s"]
    assert est.diagnostics()["tau_acc_s"] < 0.5 * tau_full  # the ramp has just begun
    est.motion_uncompensated()  # the caller could not remove the lever arm's acceleration
    est.update(still, level, DT)
    assert est.diagnostics()["tau_acc_s"] == tau_full
    for _ in range(100):  # it stays over, also once the accelerometer is compensated again
        est.update(still, level, DT)
    assert est.diagnostics()["tau_acc_s"] == tau_full
    est.update(still, level, 1.0)  # a gap: a new start-up stage, whose ramp runs again
    for _ in range(int(2.0 / DT)):
        est.update(still, level, DT)
    assert est.diagnostics()["tau_acc_s"] < 0.5 * tau_full


def test_recovery_after_a_pulse(batches):
    # Table B #10 for the estimator made for the carrier's pulses, gimbal (tilt, tuned for hand-held
    # motion, averages such pulses and takes longer on some seeds)
    b = batches["experiment3"]
    motion = experiment("experiment3", pulse_seed=SEED)
    est = make_estimator("gimbal")
    r = run_batch(est, b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    # a pair followed by at least 3 quiet seconds
    pulses = motion.pulses
    i = max(k for k in range(1, len(pulses), 2)
            if pulses[k].start_s + pulses[k].duration_s + 3.0
            < min(pulses[k + 1].start_s if k + 1 < len(pulses) else DUR_S, DUR_S))
    end = pulses[i].start_s + pulses[i].duration_s
    quiet_end = min(pulses[i + 1].start_s if i + 1 < len(pulses) else DUR_S, DUR_S)
    after = (b.t_s > end + 1.0) & (b.t_s < end + 2.0)
    assert r.accepted[after].mean() > 0.9  # the gate opens again within a second
    err = np.degrees(np.abs(r.pitch_rad - b.truth.pitch_rad))
    during = err[(b.t_s > pulses[i - 1].start_s) & (b.t_s < end)].max()
    settled = err[(b.t_s > end + 2.0) & (b.t_s < quiet_end)].max()
    assert settled < 0.5  # back within 0.5° in 2 s (Table B #10)
    assert during < 1.0  # and the pulses themselves tilted the estimate by less than a degree


# ---------------------------------------------------------------- any period, any frame


def test_any_sample_period_and_missing_samples():
    motion = experiment("experiment2")
    ref = generate_imu(motion, seed=SEED, duration_s=DUR_S)
    base = _rmse_deg(run_batch(make_estimator("tilt"), ref.gyr_rad_s, ref.acc_m_s2, ref.dt_s).pitch_rad,
                     ref.truth.pitch_rad)
    slow = generate_imu(motion, seed=SEED, duration_s=DUR_S, rate_hz=200.0)
    r_slow = run_batch(make_estimator("tilt"), slow.gyr_rad_s, slow.acc_m_s2, slow.dt_s)
    assert _rmse_deg(r_slow.pitch_rad, slow.truth.pitch_rad) < 2.0 * base + 0.1
    # drop 20 % of the samples at random: each survivor carries the real elapsed time
    rng = np.random.default_rng(SEED)
    keep = np.sort(rng.choice(len(ref.t_s), int(0.8 * len(ref.t_s)), replace=False))
    keep[0] = 0
    t = ref.t_s[keep]
    dts = np.diff(t, prepend=t[0] - ref.dt_s)
    r_gap = run_batch(make_estimator("tilt"), ref.gyr_rad_s[keep], ref.acc_m_s2[keep], dts)
    assert _rmse_deg(r_gap.pitch_rad, ref.truth.pitch_rad[keep]) < 2.0 * base + 0.1


def test_tilt_works_in_any_imu_frame():
    b = generate_imu(experiment("experiment2"), seed=SEED, duration_s=DUR_S)
    # mount the IMU rotated: 120° about (1, 1, 1) maps x->y->z->x (the sensor's axes permuted)
    perm = [2, 0, 1]
    gyr, acc = b.gyr_rad_s[:, perm], b.acc_m_s2[:, perm]
    q_plain = run_batch(make_estimator("tilt"), b.gyr_rad_s, b.acc_m_s2, b.dt_s).quaternion
    q_perm = run_batch(make_estimator("tilt"), gyr, acc, b.dt_s).quaternion

    def up_in_imu(q, idx):
        w, x, y, z = q.T
        v = np.stack([-2 * (x * z - w * y), -2 * (y * z + w * x), -(1 - 2 * (x * x + y * y))], 1)
        return v[:, idx] if idx is not None else v

    # the estimated up direction, expressed in the original IMU axes, is the same
    inv = np.argsort(perm)
    diff = np.degrees(np.arccos(np.clip((up_in_imu(q_plain, None) * up_in_imu(q_perm, inv)).sum(1), -1, 1)))
    assert np.median(diff) < 0.05


# ---------------------------------------------------------------- degenerate inputs


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_degenerate_inputs_never_make_nan(kind):
    est = make_estimator(kind)
    g = (0.0, 0.0, -GRAVITY_M_S2)
    nan, inf = float("nan"), float("inf")
    samples = [
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1 / 819.2),  # free fall before any attitude
        ((0.01, 0.0, 0.0), g, 1 / 819.2),
        ((nan, 0.0, 0.0), g, 1 / 819.2),
        ((0.0, 0.0, 0.0), (nan, nan, nan), 1 / 819.2),
        ((inf, -inf, 0.0), (inf, 0.0, 0.0), 1 / 819.2),
        ((0.0, 0.0, 0.0), g, 0.0),
        ((0.0, 0.0, 0.0), g, -1.0),
        ((0.0, 0.0, 0.0), g, nan),
        ((0.0, 0.0, 0.0), g, 1e9),
        ((0.0, 0.0, 0.0), g, None),
        ((10.47, 10.47, -10.47), (196.0, -196.0, 196.0), 1 / 819.2),  # saturated gyro and accelerometer
        ((0.0, 0.0), g, 1 / 819.2),  # wrong length
        ("x", g, 1 / 819.2),
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1 / 819.2),  # free fall
    ]
    for _ in range(3):
        for gyr, acc, dt in samples:
            est.update(gyr, acc, dt)  # type: ignore[arg-type]
            vals = list(est.quaternion) + [est.pitch_rad, est.roll_rad] + list(est.rate_rad_s) \
                + list(est.bias_rad_s)
            assert all(math.isfinite(v) for v in vals), (gyr, acc, dt, vals)
            assert abs(math.hypot(*est.quaternion) - 1.0) < 1e-6
    est.diagnostics()
    if kind == "gyro":
        return  # gyro integration has nothing to come back level with
    # a second of free fall, then rest: the estimator comes back level
    for _ in range(819):
        est.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1 / 819.2)
    for _ in range(int(819.2 * 12)):
        est.update((0.0, 0.0, 0.0), g, 1 / 819.2)
    assert abs(est.pitch_rad) < 1.0 * DEG and abs(est.roll_rad) < 1.0 * DEG


def test_tilt_diagnostics_report_gate_and_bias():
    est = TiltEstimator()
    g = (0.0, 0.0, -GRAVITY_M_S2)
    for _ in range(2000):
        est.update((0.0, 0.0, 0.0), g, 1 / 819.2)
    d = est.diagnostics()
    assert d["accepted"] is True and d["reason"] in ("rest", "accepted")
    # a sustained horizontal push of 0.3 g: the direction test rejects it
    push = (0.3 * GRAVITY_M_S2, 0.0, -GRAVITY_M_S2)
    for _ in range(819):
        est.update((0.0, 0.0, 0.0), push, 1 / 819.2)
    d = est.diagnostics()
    assert d["accepted"] is False and d["reason"] == "direction"
    assert d["gate_angle_deg"] > 8.0 and d["rejected_samples"] > 0
    assert abs(est.pitch_rad) < 0.5 * DEG  # the push did not tilt the estimate


@pytest.mark.parametrize("kind", ["tilt", "gimbal"])
def test_tilt_update_steps_equal_the_rotation_helpers(kind):
    """The strapdown step and the pitch/roll written out in the filter are exactly (bit for bit)
    `rotations.quat_integrate` and `quat_to_pitch_roll`, for rates from none to fast."""
    from mavgimbal.rotations import quat_integrate

    rng = np.random.default_rng(SEED)
    est = make_estimator(kind)
    dt = 1 / 819.2
    for i in range(3000):
        scale = (0.0, 1e-13, 0.01, 1.0, 4.0)[i % 5]  # 1e-13 rad/s: below the step's 1e-12 threshold
        gyr = tuple(float(x) for x in scale * rng.standard_normal(3))
        acc = tuple(float(x) for x in (0.0, 0.0, -GRAVITY_M_S2) + 0.5 * rng.standard_normal(3))
        q0, b = est.qg, est.bias_rad_s
        est.update(gyr, acc, dt)
        if i:  # (the first sample initialises the attitude)
            assert est.qg == quat_integrate(q0, gyr[0] - b[0], gyr[1] - b[1], gyr[2] - b[2], dt)
            assert est.rate_rad_s == (gyr[0] - b[0], gyr[1] - b[1], gyr[2] - b[2])
        assert (est.pitch_rad, est.roll_rad) == quat_to_pitch_roll(*est.quaternion)
    # the pitch and roll attributes follow every change of the attitude: samples without a usable
    # accelerometer (the strapdown step alone), without a period, a reset, a restored state
    saved = est.state
    for i in range(200):
        acc = (math.nan, 0.0, -GRAVITY_M_S2) if i % 3 == 0 else (0.0, 0.0, -GRAVITY_M_S2)
        est.update((0.5, -0.3, 0.2), acc, 0.0 if i % 7 == 0 else dt)
        assert (est.pitch_rad, est.roll_rad) == quat_to_pitch_roll(*est.quaternion)
    moved = (est.pitch_rad, est.roll_rad)
    est.state = saved
    assert (est.pitch_rad, est.roll_rad) == quat_to_pitch_roll(*est.quaternion) != moved
    est.reset()
    assert (est.pitch_rad, est.roll_rad) == (0.0, 0.0)
    est.update((0.0, 0.0, 0.0), (3.0, 0.0, -GRAVITY_M_S2), dt)  # initialised tilted
    assert est.pitch_rad != 0.0 and (est.pitch_rad, est.roll_rad) == quat_to_pitch_roll(*est.quaternion)


def test_gimbal_ramp_written_out_equals_tau_of_and_butter():
    """While the staged start-up's time constant ramps, the filter's own computation of it and of the
    Butterworth coefficients is `_tau_of` and `_butter`, bit for bit (the memo forgotten first)."""
    rng = np.random.default_rng(SEED)
    est = make_estimator("gimbal", {"rest_detection": False})  # (a quiet sensor: no second levelling)
    dt = 1 / 819.2
    ramped = 0
    for _ in range(int(3.0 / dt)):
        gyr = tuple(float(x) for x in 0.01 * rng.standard_normal(3))
        acc = tuple(float(x) for x in (0.0, 0.0, -GRAVITY_M_S2) + 0.05 * rng.standard_normal(3))
        est.update(gyr, acc, dt)
        if est._t_run > est._startup:
            est._tau_cache = (math.nan, False, 0.0)
            tau = est._tau_of(est._t_run)
            assert est._tau_start < tau < est._tau_acc
            assert est._bw_tau == tau and est._bw_coef == TiltEstimator._butter(tau, dt)
            ramped += 1
    assert ramped > 1000


# ---------------------------------------------------------------- the paper's relations


@pytest.fixture(scope="module")
def rmse(batches):
    from mavgimbal.estimation.evaluate import method_pitch

    out = {}
    for name, b in batches.items():
        out[name] = {m: _rmse_deg(method_pitch(m, b.gyr_rad_s, b.acc_m_s2, b.dt_s), b.truth.pitch_rad)
                     for m in ("gyro", "paper", "kalman", "tilt")}
    return out


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_compensated_beats_gyro_only(rmse, name):
    # ours, over 30 s (the paper's method is held to this over the full 60 s runs below: on a seed with
    # a small turn-on bias its leak of the pulses outweighs 30 s of drift)
    assert rmse[name]["tilt"] < rmse[name]["gyro"]


@pytest.mark.parametrize("name", ["experiment3", "experiment4"])
def test_tilt_beats_kalman_under_acceleration(rmse, name):
    assert rmse[name]["tilt"] < rmse[name]["kalman"]
    assert rmse[name]["tilt"] < rmse[name]["paper"]


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_random_garbage_never_makes_nan(kind):
    rng = np.random.default_rng(SEED)
    est = make_estimator(kind)
    choices = np.array([0.0, 1e-30, -1e-30, 1e30, -1e30, np.nan, np.inf, -np.inf, GRAVITY_M_S2, 1.0])
    for _ in range(4000):
        pick = rng.random(7) < 0.3
        gyr = np.where(pick[:3], rng.choice(choices, 3), rng.normal(0.0, 3.0, 3))
        acc = np.where(pick[3:6], rng.choice(choices, 3), rng.normal(0.0, 15.0, 3))
        dt = float(rng.choice(choices)) if pick[6] else float(rng.uniform(0.0, 0.01))
        est.update(gyr.tolist(), acc.tolist(), dt)
        vals = list(est.quaternion) + [est.pitch_rad, est.roll_rad] + list(est.bias_rad_s) \
            + list(est.rate_rad_s)
        assert all(math.isfinite(v) for v in vals), (gyr, acc, dt)

# ---------------------------------------------------------------- mahony and gyro

DT = 1.0 / 819.2
D = math.radians
LEVEL = (0.0, 0.0, -GRAVITY_M_S2)


def tilted_accel(roll: float, pitch: float) -> tuple[float, float, float]:
    g = GRAVITY_M_S2
    return (g * math.sin(pitch), -g * math.sin(roll) * math.cos(pitch), -g * math.cos(roll) * math.cos(pitch))


def test_mahony_finds_tilt_and_gyro_bias():
    rng = np.random.default_rng(4)
    bias = (D(0.3), D(-0.4), D(0.1))
    est = MahonyEstimator({"startup_s": 5.0})
    n_steps = int(40.0 / DT)
    raw_y, out_y = [], []
    for k in range(n_steps):
        gyr = tuple(b + D(1.0) * n for b, n in zip(bias, rng.standard_normal(3), strict=True))
        acc = tuple(a + 0.36 * n for a, n in zip(tilted_accel(D(5.0), D(-12.0)), rng.standard_normal(3), strict=True))
        est.update(gyr, acc, DT)
        if k >= n_steps - int(10.0 / DT):
            raw_y.append(gyr[1])
            out_y.append(est.rate_rad_s[1])
    assert est.roll_rad == pytest.approx(D(5.0), abs=D(0.15))
    assert est.pitch_rad == pytest.approx(D(-12.0), abs=D(0.15))
    # bias is observable about the two horizontal axes only (mostly x and y of a near-level sensor)
    assert est.bias_rad_s[0] == pytest.approx(bias[0], abs=D(0.05))
    assert est.bias_rad_s[1] == pytest.approx(bias[1], abs=D(0.05))
    # the output rate is the bias-corrected gyro: over the last 10 s the still sensor's rate averages 0
    # (raw: the −0.4 °/s bias; 1 °/s white noise averages to 0.004 °/s over 8192 samples), and each
    # output is its sample minus the bias learnt at that step (to within the bias's change in one step)
    assert np.mean(raw_y) == pytest.approx(bias[1], abs=D(0.02))
    assert np.mean(out_y) == pytest.approx(0.0, abs=D(0.05))
    assert est.rate_rad_s[1] == pytest.approx(raw_y[-1] - est.bias_rad_s[1], abs=D(0.01))
    assert set(est.diagnostics()) >= {"gyro_bias_rad_s", "accel_rejected"}


def test_gyro_only_estimator_drifts_by_the_bias():
    est = make_estimator("gyro")
    for _ in range(int(10.0 / DT)):
        est.update((0.0, D(0.5), 0.0), LEVEL, DT)
    assert est.pitch_rad == pytest.approx(D(5.0), rel=1e-3)  # 0.5°/s for 10 s, nothing pulls it back
    assert est.bias_rad_s == (0.0, 0.0, 0.0)


def test_mahony_ignores_the_accelerometer_while_the_carrier_accelerates():
    est = MahonyEstimator({"startup_s": 0.0})
    for _ in range(200):
        est.update((0.0, 0.0, 0.0), LEVEL, DT)
    # a 1.5 s push (3 m/s² forward and down): the accelerometer points ~15° off vertical. (Pushes longer
    # than ~1.8 s count as continuous motion and are averaged instead: see the class doc.)
    accel = (-3.0 * 1.0, 0.0, -GRAVITY_M_S2 - 3.0)
    for _ in range(int(1.5 / DT)):
        est.update((0.0, 0.0, 0.0), accel, DT)
    assert abs(est.pitch_rad) < D(0.5)  # what passes before the low-passed gate closes
    assert est.rejected > 0
    ungated = MahonyEstimator({"gate_m_s2": 20.0, "startup_s": 0.0, "gate_angle_deg": 180.0})
    for _ in range(200):
        ungated.update((0.0, 0.0, 0.0), LEVEL, DT)
    for _ in range(int(1.5 / DT)):
        ungated.update((0.0, 0.0, 0.0), accel, DT)
    assert abs(ungated.pitch_rad) > D(5.0)


def test_mahony_catches_a_horizontal_push_by_the_direction_test():
    # 0.3 g sideways: |a| changes by 4 % only (inside the magnitude gate), the direction by 17°
    est = MahonyEstimator({"startup_s": 0.0})
    for _ in range(200):
        est.update((0.0, 0.0, 0.0), LEVEL, DT)
    push = (0.0, -0.3 * GRAVITY_M_S2, -GRAVITY_M_S2)
    for _ in range(int(1.0 / DT)):
        est.update((0.0, 0.0, 0.0), push, DT)
    assert abs(est.roll_rad) < D(0.5)
    no_direction_test = MahonyEstimator({"startup_s": 0.0, "gate_angle_deg": 180.0})
    for _ in range(200):
        no_direction_test.update((0.0, 0.0, 0.0), LEVEL, DT)
    for _ in range(int(1.0 / DT)):
        no_direction_test.update((0.0, 0.0, 0.0), push, DT)
    assert abs(no_direction_test.roll_rad) > D(3.0)


# ---------------------------------------------------------------- the paper's claims, any seed


@pytest.fixture(scope="module")
def table1():
    """Pitch RMSE of Table 1's methods over the full 60 s experiments (seed SEED)."""
    from mavgimbal.estimation.evaluate import method_pitch

    out = {}
    for name in EXPERIMENTS:
        b = generate_imu(experiment(name, pulse_seed=SEED), seed=SEED)
        out[name] = {m: _rmse_deg(method_pitch(m, b.gyr_rad_s, b.acc_m_s2, b.dt_s), b.truth.pitch_rad)
                     for m in ("gyro", "accel", "paper", "kalman")}
    return out


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_paper_compensation_beats_gyro_only_and_the_accelerometer(table1, name):
    # the paper's §4 conclusion, in every experiment: compensated output below the gyro's and the
    # accelerometer's own
    r = table1[name]
    assert r["paper"] < r["gyro"]
    assert r["paper"] < r["accel"]


def test_paper_compensation_is_comparable_with_the_honest_kalman_at_rest(table1):
    # Figure 8d: with no motion the compensation "can achieve a similar effect" as the Kalman filter;
    # both remove the drift and end below the accelerometer's own error
    r = table1["experiment1"]
    # (how similar: within the accelerometer's own error of each other; the honest Kalman is the better
    # of the two at rest, by up to 5x on some seeds)
    assert abs(r["paper"] - r["kalman"]) < r["accel"]
    assert max(r["paper"], r["kalman"]) < r["accel"]


def _settled_paper(params=None, n=200):
    est = PaperEstimator(params)
    for _ in range(n):
        est.update((0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_M_S2), 1 / 819.2)
    return est


def test_paper_t1_gate_rejects_a_single_sample_beyond_t1():
    est = _settled_paper()
    assert est.accepted and est.reason == "accepted"
    before = est.pitch_rad
    # one sample at 1.2 g, tilted 10° (T1 = 0.1 g): the compensation does not run on it
    g = 1.2 * GRAVITY_M_S2
    est.update((0.0, 0.0, 0.0), (g * math.sin(10 * DEG), 0.0, -g * math.cos(10 * DEG)), 1 / 819.2)
    assert not est.accepted and est.reason == "t1" and est.a1_g == pytest.approx(0.2, abs=1e-9)
    assert est.pitch_rad == before
    # just inside T1 it does (the mean over N samples is still below T2)
    g = 1.09 * GRAVITY_M_S2
    est.update((0.0, 0.0, 0.0), (g * math.sin(10 * DEG), 0.0, -g * math.cos(10 * DEG)), 1 / 819.2)
    assert est.accepted and est.pitch_rad > before


def test_paper_t2_gate_needs_n_samples_whose_mean_is_below_t2():
    n = 82
    est = PaperEstimator()
    est.update((0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_M_S2), 1 / 819.2)  # initialises
    for i in range(n - 1):  # fewer than N samples seen: T2 cannot pass yet
        est.update((0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_M_S2), 1 / 819.2)
        assert est.reason == "t2", i
    est.update((0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_M_S2), 1 / 819.2)
    assert est.reason == "accepted"
    # every sample 0.08 g off (inside T1 = 0.1) but the N-sample mean climbs past T2 = 0.05: rejected
    g = 1.08 * GRAVITY_M_S2
    reasons = []
    for _ in range(n):
        est.update((0.0, 0.0, 0.0), (0.0, 0.0, -g), 1 / 819.2)
        reasons.append(est.reason)
    k = reasons.index("t2")
    assert 0.05 * n / 0.08 - 2 <= k <= 0.05 * n / 0.08 + 2  # when the mean crosses T2
    assert set(reasons[k:]) == {"t2"} and est.a2_g == pytest.approx(0.08, abs=1e-9)


def test_paper_clamp_restricts_the_compensation_angle():
    # the gyro says level, the accelerometer 20° nose-up: each sample moves the angle by gain·clamp,
    # not gain·20°, until the difference is inside the clamp
    est = _settled_paper({"filter_tau_s": 0.0, "bias_gain": 0.0})
    acc = (GRAVITY_M_S2 * math.sin(20 * DEG), 0.0, -GRAVITY_M_S2 * math.cos(20 * DEG))
    p0 = est.pitch_rad
    est.update((0.0, 0.0, 0.0), acc, 1 / 819.2)
    assert est.pitch_rad - p0 == pytest.approx(0.002 * 5.0 * DEG, rel=1e-9)
    unclamped = _settled_paper({"filter_tau_s": 0.0, "bias_gain": 0.0, "clamp_deg": 90.0})
    unclamped.update((0.0, 0.0, 0.0), acc, 1 / 819.2)
    assert unclamped.pitch_rad - p0 == pytest.approx(0.002 * 20.0 * DEG, rel=1e-6)


def test_kalman_is_equations_23_to_27_in_matrix_form():
    from mavgimbal.estimation.kalman import _Kalman2

    rng = np.random.default_rng(SEED)
    q_angle, q_bias, r = 0.00125, 2.25e-6, 4.6
    k2 = _Kalman2(q_angle, q_bias, r)
    k2.p00, k2.p11 = r, 0.25
    x = np.array([0.0, 0.0])
    P = np.diag([r, 0.25])
    H = np.array([[1.0, 0.0]])
    for _ in range(500):
        dt = float(rng.uniform(0.5, 2.0)) / 819.2
        u = float(rng.normal(0.3, 1.0))
        y = float(rng.normal(2.0, 2.0))
        A = np.array([[1.0, -dt], [0.0, 1.0]])
        B = np.array([dt, 0.0])
        Q = np.diag([q_angle, q_bias]) * dt
        x = A @ x + B * u  # eq. 23
        P = A @ P @ A.T + Q  # eq. 24
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r)  # eq. 25
        x = x + (K * (y - H @ x)).ravel()  # eq. 26
        P = (np.eye(2) - K @ H) @ P  # eq. 27
        k2.predict(u, dt)
        k2.correct(y)
        assert np.allclose([k2.angle, k2.bias], x, rtol=1e-9, atol=1e-12)
        assert np.allclose([[k2.p00, k2.p01], [k2.p10, k2.p11]], P, rtol=1e-9, atol=1e-15)


def test_kalman_noise_defaults_are_the_sensors():
    p = make_estimator("kalman").params
    assert p["r_measure"] == pytest.approx(4.60, abs=0.01)  # (asin(1.85 mg * sqrt(409.6)) in deg)^2
    assert p["q_angle"] == pytest.approx(0.05 ** 2 / 2)
    assert p["q_bias"] == pytest.approx(0.015 ** 2 / 100)
    # and the simulated sensor's accelerometer angle really has that variance at rest
    b = generate_imu(experiment("experiment1"), seed=SEED, duration_s=20.0)
    acc_pitch = np.degrees(np.arcsin(b.acc_m_s2[:, 0] / np.linalg.norm(b.acc_m_s2, axis=1)))
    assert np.var(acc_pitch - np.degrees(b.truth.pitch_rad)) == pytest.approx(p["r_measure"], rel=0.1)


# ---------------------------------------------------------------- the default (gimbal): every state


_LEVEL = (0.0, 0.0, -GRAVITY_M_S2)
_STILL = (0.0, 0.0, 0.0)
_DT = 1.0 / 819.2


def _run(est, seconds, acc=lambda t: _LEVEL, gyr=lambda t: _STILL, t0=0.0):
    """Feed ``seconds`` of samples; returns the reasons seen and the largest inclination (deg) after 1 s."""
    reasons, worst = set(), 0.0
    n = int(round(seconds / _DT))
    for i in range(n):
        t = t0 + i * _DT
        est.update(gyr(t), acc(t), _DT)
        reasons.add(est.reason)
        if t - t0 > 1.0:
            worst = max(worst, math.degrees(math.hypot(est.pitch_rad, est.roll_rad)))
    return reasons, worst


def _horizontal(acc_m_s2_of_t):
    """A level sensor accelerated forward by a(t) (m/s²): its specific force, FRD axes."""
    return lambda t: (acc_m_s2_of_t(t), 0.0, -GRAVITY_M_S2)


def test_gimbal_held_state_rejects_a_carrier_acceleration_outright():
    est = make_estimator("gimbal")
    _run(est, 5.0)  # start-up and rest
    # one acceleration pulse of the carrier (0.3 g for 1.5 s, sin²) and its braking 1 s later: episodes
    def a(t):
        for start, sign in ((0.0, 1.0), (2.5, -1.0)):
            if start <= t < start + 1.5:
                return sign * 0.3 * GRAVITY_M_S2 * math.sin(math.pi * (t - start) / 1.5) ** 2
        return 0.0
    reasons, worst = _run(est, 10.0, _horizontal(a), t0=0.0)
    assert "direction" in reasons and "averaging" not in reasons
    # let through (no gate), the pulses tilt the estimate by 14.2°; rejected but for their leading edges: 0.51°
    assert worst < 1.0


def test_gimbal_averages_continuous_motion_and_leaves_that_state_when_it_ends():
    est = make_estimator("gimbal")
    _run(est, 5.0)
    # hand-held-like: a 1 Hz back-and-forth of ±0.3 g that never stops (displacement ±7 cm)
    shake = _horizontal(lambda t: 0.3 * GRAVITY_M_S2 * math.sin(2.0 * math.pi * t))
    reasons, worst = _run(est, 30.0, shake)
    assert "averaging" in reasons and est.reason == "averaging"
    assert est.diagnostics()["tau_acc_s"] == est.params["tau_acc_averaging_s"]
    assert worst < 1.0  # measured 0.16°
    bias = est.bias_rad_s
    reasons, _ = _run(est, 15.0)  # the motion ends: back to the held state's gate, then rest
    assert est.reason in ("accepted", "rest") and est.diagnostics()["tau_acc_s"] == est.params["tau_acc_s"]
    assert bias == pytest.approx(est.bias_rad_s, abs=0.02 * DEG)  # averaging learnt no bias from the motion


def test_gimbal_rest_learns_the_bias_and_a_wrong_estimate_recovers():
    est = make_estimator("gimbal")
    b = (0.3 * DEG, -0.2 * DEG, 0.1 * DEG)  # turn-on bias, within the data sheet's spread
    reasons, _ = _run(est, 8.0, gyr=lambda t: b)
    assert "startup" in reasons and "rest" in reasons
    assert est.bias_rad_s == pytest.approx(b, abs=0.01 * DEG)
    # the estimate knocked 10° off by a gyro glitch (200 °/s for 50 ms, within the range): every sample
    # now fails the gate; the estimate must come back rather than be protected by its own gate
    _run(est, 0.05, gyr=lambda t: (200.0 * DEG, 0.0, 0.0))
    assert math.degrees(math.hypot(est.pitch_rad, est.roll_rad)) > 9.0
    _run(est, 20.0, gyr=lambda t: b)
    assert math.degrees(math.hypot(est.pitch_rad, est.roll_rad)) < 0.5


def test_gimbal_timeout_takes_the_reference_not_raw_samples():
    # never averaging: only the timeout can end a rejection; it takes the ungated reference low-pass
    est = make_estimator("gimbal", {"gate_duty_max": 1.0})
    _run(est, 5.0)
    shake = _horizontal(lambda t: 0.5 * GRAVITY_M_S2 * math.sin(2.0 * math.pi * 0.7 * t))
    reasons, worst = _run(est, 20.0, shake)
    assert "timeout" in reasons and "startup" not in reasons
    assert worst < 2.0  # re-levelling from 1 s of raw samples in this motion: up to 15°


@pytest.mark.parametrize(("trial", "bound_deg"), [
    # bounds about twice the measurement (docs/experiments.md); the former default measured 1.75, 5.98,
    # 27.1 and 42.6 on these
    ("01_undisturbed_slow_rotation_A", 1.35),  # measured 0.674 (online VQF 0.599)
    ("10_undisturbed_slow_translation_A", 0.5),  # measured 0.249 (VQF 0.299)
    ("15_undisturbed_fast_translation_A", 1.0),  # measured 0.504 (VQF 0.470)
    ("29_disturbed_stationary_magnet_B", 2.2),  # measured 1.105 (VQF 1.063)
])
def test_gimbal_on_real_broad_trials(trial, bound_deg):
    pytest.importorskip("scipy")
    from mavgimbal.estimation.evaluate import estimate, sensor_params
    from mavgimbal.replay_io import inclination_rmse_deg, load

    rec = load(shared_data(f"data/broad/{trial}.mat"))
    q, _ = estimate("gimbal", rec.gyr_rad_s, rec.acc_m_s2, rec.dt_s, sensor_params("gimbal", rec))
    assert inclination_rmse_deg(q, rec) < bound_deg


def test_vqf_estimator_is_the_real_vqf():
    pytest.importorskip("vqf")
    from vqf import VQF

    from mavgimbal.estimation import evaluate as ev

    b = generate_imu(experiment("experiment4", pulse_seed=SEED), seed=SEED, duration_s=10.0)
    est = make_estimator("vqf")
    q = est.update_batch(b.gyr_rad_s, b.acc_m_s2, b.dt_s)
    s = np.array(est.s)
    ref = VQF(float(b.dt_s), **est._vqf_params).updateBatch(
        np.ascontiguousarray(ev._rotate_rows(s, b.gyr_rad_s)), np.ascontiguousarray(ev._rotate_rows(s, b.acc_m_s2)))
    r = np.asarray(ref["quat6D"])
    w, x, y, z = (r[:, 0] * s[0] - r[:, 1] * s[1] - r[:, 2] * s[2] - r[:, 3] * s[3],
                  r[:, 0] * s[1] + r[:, 1] * s[0] + r[:, 2] * s[3] - r[:, 3] * s[2],
                  r[:, 0] * s[2] - r[:, 1] * s[3] + r[:, 2] * s[0] + r[:, 3] * s[1],
                  r[:, 0] * s[3] + r[:, 1] * s[2] - r[:, 2] * s[1] + r[:, 3] * s[0])
    assert np.abs(np.stack([-x, w, -z, y], 1) - q).max() < 1e-9  # the package's own batch, bit for bit nearly


def test_vqf_estimator_without_the_package_is_a_config_error(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_vqf(name, *args, **kwargs):
        if name == "vqf" or name.startswith("vqf."):
            raise ImportError("no vqf")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_vqf)
    with pytest.raises(ConfigError, match=r"pip install 'mavgimbal\[vqf\]'"):
        make_estimator("vqf")


@pytest.mark.parametrize("kind", sorted(ESTIMATORS))
def test_without_an_accelerometer_reading_every_estimator_integrates_the_gyro(kind):
    """`NO_ACCELEROMETER` (the stabilizer's "the carrier accelerates: do not fuse this reading"): the
    gyro alone carries the attitude. Levelled at rest for 2 s, then turned at 10 °/s in pitch for 2 s with
    no accelerometer reading: 20° of pitch, the accelerometer's unchanged level notwithstanding."""
    if kind == "vqf":
        pytest.importorskip("vqf")
    from mavgimbal.estimation import NO_ACCELEROMETER

    est = make_estimator(kind)
    dt = 1.0 / 819.2
    level = (0.0, 0.0, -GRAVITY_M_S2)
    for _ in range(int(2.0 / dt)):
        est.update((0.0, 0.0, 0.0), level, dt)
    assert abs(math.degrees(est.pitch_rad)) < 0.1
    rate = math.radians(10.0)
    for _ in range(int(2.0 / dt)):
        est.update((0.0, rate, 0.0), NO_ACCELEROMETER, dt)
    assert math.degrees(est.pitch_rad) == pytest.approx(20.0, abs=0.2)


# ---------------------------------------------------------------- the tilt filter's stages and limits


G = GRAVITY_M_S2
DT = 1.0 / 819.2


def _feed(est, seconds, gyr=(0.0, 0.0, 0.0), acc=(0.0, 0.0, -G)):
    for _ in range(int(round(seconds / DT))):
        est.update(gyr, acc, DT)


def test_the_first_sample_levels_the_estimate_and_is_used():
    """A sensor pitched up 20°: the first sample sets the attitude and starts the start-up stage; it is
    not an invalid sample (diagnostics count those for the operator)."""
    for est in (TiltEstimator(), PaperEstimator(), KalmanEstimator()):
        pitch = 20 * DEG
        est.update((0.0, 0.0, 0.0), (G * math.sin(pitch), 0.0, -G * math.cos(pitch)), DT)
        d = est.diagnostics()
        assert est.pitch_rad == pytest.approx(pitch, abs=1e-6), est.KIND
        assert d["samples"] == 1 and d["invalid_samples"] == 0, est.KIND
    tilt = TiltEstimator()
    tilt.update((0.0, 0.0, 0.0), (0.0, 0.0, -G), DT)
    assert tilt.accepted and tilt.reason == "startup"


def test_startup_is_reported_for_its_duration():
    est = TiltEstimator({"startup_s": 1.0, "rest_detection": False})
    _feed(est, 0.5)
    assert est.diagnostics()["startup"] is True
    _feed(est, 0.6)
    assert est.diagnostics()["startup"] is False


def test_an_accelerometer_sample_at_its_range_is_not_used():
    """ADIS16350: ±10 g (data sheet Table 1); an axis at the range has clipped, so the vector's direction
    is wrong: the sample is not used (`acc_range_m_s2`, 98 m/s²), one just inside it is."""
    est = TiltEstimator()
    _feed(est, 0.2)
    est.update((0.0, 0.0, 0.0), (98.0, 0.0, -G), DT)
    assert est.reason == "invalid_acc" and est.invalid_samples == 1
    est.update((0.0, 0.0, 0.0), (97.0, 0.0, -G), DT)
    assert est.reason == "startup" and est.invalid_samples == 1


def test_a_push_right_after_the_first_rest_is_not_taken_for_gravity():
    """Held still at power-up (the first rest levels once more, now with the gyro bias learnt), then
    carried off with 3 m/s² horizontal for 0.6 s: the levelling ends with the rest, the gate rejects the
    push. Level throughout; measured 0.78° at worst (a levelling that ran on over the push: 11.5°)."""
    est = TiltEstimator()
    bias = (0.5 * DEG, -0.3 * DEG, 0.2 * DEG)
    t, worst = 0.0, 0.0
    while t < 4.0:
        t += DT
        push = 3.0 if 1.3 <= t < 1.9 else 0.0
        est.update(bias, (push, 0.0, -G), DT)
        if t > 1.0:
            worst = max(worst, abs(est.pitch_rad), abs(est.roll_rad))
    assert worst < 1.5 * DEG, math.degrees(worst)


def test_the_staged_start_up_runs_again_after_the_gyro_saturated():
    """With a staged start-up (0.3 s growing to 3 s over 1.5 s): after each start-up stage, including the
    one that a saturated gyro sample starts (the integral is wrong then), the gravity low-pass's time
    constant starts short and grows linearly: 0.2 s into the ramp it is 0.3 + 2.7 · 0.2 / 1.5 s."""
    est = TiltEstimator({"tau_acc_start_s": 0.3, "tau_acc_ramp_s": 1.5, "startup_s": 1.0,
                         "rest_detection": False})
    expected = 0.3 + 2.7 * 0.2 / 1.5
    _feed(est, 1.2)
    assert est.diagnostics()["tau_acc_s"] == pytest.approx(expected, abs=0.01)
    _feed(est, 2.5)
    assert est.diagnostics()["tau_acc_s"] == 3.0
    est.update((0.0, 0.0, 6.0), (0.0, 0.0, -G), DT)  # 344°/s: beyond the ±300°/s range
    est.update((0.0, 0.0, -6.0), (0.0, 0.0, -G), DT)
    assert est.gyro_saturated_samples == 2
    _feed(est, 1.2)
    assert est.diagnostics()["tau_acc_s"] == pytest.approx(expected, abs=0.01)
