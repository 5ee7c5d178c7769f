"""Recorded flights as the carrier: every shared flight runs, the carrier's motion is the log's and is
self-consistent, the simulated autopilot reports the log's estimates, and unusable logs are refused
with one line naming the file, before any work."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from mavgimbal.commands import sim as sim_command
from mavgimbal.commands.cli import main
from mavgimbal.rotations import quat_integrate, quat_to_euler
from sitl.flight_carrier import SAMPLE_PERIOD_S, FlightCarrier, interpolation_error_rad
from sitl.flight_log import FlightLogError, read_flight_log
from sitl.simulation import SimOptions, Simulation
from tests.conftest import REPO, run_cli

SHARED = REPO.parent / "shared" / "data"
FLIGHTS = sorted(p for p in (SHARED / "flights").glob("*") if p.suffix.lower() in (".ulg", ".bin"))
TLOGS = [SHARED / "ardupilot" / "autopilot_to_gimbal.tlog", SHARED / "px4" / "autopilot_to_gimbal.tlog"]
SPAN_S = 1.5

pytestmark = pytest.mark.skipif(not FLIGHTS, reason=f"no shared flights at {SHARED / 'flights'}")


def _span(path: Path) -> tuple[float, float]:
    """A short span in the middle of the flight (moving, not the ground before take-off)."""
    length = read_flight_log(path).length_s
    start = round(0.45 * length, 2)
    return start, round(start + SPAN_S, 2)


def _deg_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.remainder(a - b + math.pi, 2 * math.pi) - math.pi)


# ---------------------------------------------------------------------------------------------- every flight

@pytest.mark.parametrize("path", FLIGHTS + [p for p in TLOGS if p.exists()], ids=lambda p: p.name)
def test_every_shared_flight_runs_with_a_readable_and_a_json_summary(path: Path, capsys) -> None:
    start, end = _span(path)
    args = ["sim", "--carrier", str(path), "--carrier-start", str(start), "--carrier-end", str(end)]
    assert main([*args, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    readable = sim_command._readable(summary)  # what the command prints without --json (run in the CSV test)
    assert f"carrier: {path.name}" in readable and "line-of-sight error" in readable
    assert "autopilot reports: the log's" in readable
    assert summary["simulated_s"] == pytest.approx(end - start, abs=2 * SAMPLE_PERIOD_S)  # the span's length
    assert summary["carrier"]["span_s"] == [start, end]
    assert summary["scenario"] == f"flight {path.name}"
    assert summary["imu_faults"] == {}
    for axis in ("pitch", "heading"):
        assert math.isfinite(summary["los_error_deg"][axis]["rms"])
        assert summary["los_error_deg"][axis]["max"] < 10.0  # stabilized, not thrown about
    assert summary["carrier"]["reported"]["reports"] > 0


ARDUPILOT_FLIGHT = SHARED / "flights" / "ardupilot_sitl_copter_vibration.BIN"
FLIGHT_SEED = int(os.environ.get("MAVGIMBAL_TEST_SEED", "0"))


@pytest.mark.slow
@pytest.mark.skipif(not ARDUPILOT_FLIGHT.exists(), reason="the shared ArduPilot flight is absent")
def test_a_flights_manoeuvres_do_not_tilt_the_camera_with_the_apparent_vertical() -> None:
    """The ArduPilot flight, whole (take-off, manoeuvres pitching the vehicle 10° RMS, landing), with the
    default configuration: a multirotor tilts to accelerate, so its accelerometer's apparent vertical
    tilts with it while its magnitude hardly changes. An estimator that fused it held the camera square
    to the apparent vertical: 3.96° RMS, 10.9° at worst on seed 0. Withheld where the autopilot's
    vertical disagrees, measured over seeds 1-10: LOS pitch RMS 0.43-0.70°, max at most 2.70°."""
    summary = Simulation(SimOptions(scenario="sway", duration_s=read_flight_log(ARDUPILOT_FLIGHT).length_s,
                                    seed=FLIGHT_SEED, carrier=FlightCarrier(read_flight_log(ARDUPILOT_FLIGHT))))
    try:
        s = summary.run()
    finally:
        summary.close()
    pitch = s["los_error_deg"]["pitch"]
    assert pitch["rms"] < 1.4, pitch  # 2x the worst over seeds 1-10
    assert pitch["max"] < 5.4, pitch


# ---------------------------------------------------------------------------------------------- the motion

@pytest.mark.parametrize("path", FLIGHTS, ids=lambda p: p.name)
def test_the_carriers_attitude_is_the_logs_within_its_interpolation_error(path: Path) -> None:
    log = read_flight_log(path)
    start, end = _span(path)
    carrier = FlightCarrier(log, start, end)
    att = log.attitude
    inside = (att.t_s >= start) & (att.t_s <= end)
    truth = np.array([[(tr := carrier.truth(t - start)).roll_rad, tr.pitch_rad, tr.yaw_rad] for t in att.t_s[inside]])
    err = np.abs(_deg_diff(truth, att.values[inside]))
    interp = np.degrees(interpolation_error_rad(att)[inside])
    for axis in range(3):
        # the carrier passes between the samples: no further from each than linear interpolation misses
        # by (the sample's distance from its neighbours' chord), plus the gyro's share above the
        # attitude's rate and the rigid-body smoothing
        assert np.sqrt(np.mean(err[:, axis] ** 2)) <= np.sqrt(np.mean(interp[:, axis] ** 2)) + 0.01
        assert err[:, axis].max() <= 2.0 * interp[:, axis].max() + 0.02


@pytest.mark.parametrize("path", FLIGHTS[:2], ids=lambda p: p.name)
def test_the_body_rates_are_the_attitudes_derivative(path: Path) -> None:
    """Integrating the carrier's body rates over the span (the strapdown step) lands on its attitude."""
    log = read_flight_log(path)
    start, end = _span(path)
    carrier = FlightCarrier(log, start, end)
    tr = carrier.truth(0.0)
    from mavgimbal.rotations import euler_to_quat

    q = euler_to_quat(tr.roll_rad, tr.pitch_rad, tr.yaw_rad)
    n = int((end - start) / SAMPLE_PERIOD_S)
    for k in range(n):
        a, b = carrier.truth(k * SAMPLE_PERIOD_S), carrier.truth((k + 1) * SAMPLE_PERIOD_S)
        w = [0.5 * (x + y) for x, y in zip(a.rate_body_rad_s, b.rate_body_rad_s, strict=True)]
        q = quat_integrate(q, *w, SAMPLE_PERIOD_S)
    last = carrier.truth(n * SAMPLE_PERIOD_S)
    integrated = np.array(quat_to_euler(q))
    assert np.abs(_deg_diff(integrated, np.array([last.roll_rad, last.pitch_rad, last.yaw_rad]))).max() < 0.02
    # ... and the angular acceleration is the rates' derivative: over every tenth of a second of the
    # span, its integral is the change of the rates
    steps = int(0.1 / SAMPLE_PERIOD_S)
    truths = [carrier.truth(k * SAMPLE_PERIOD_S) for k in range(n + 1)]
    rates = np.array([t.rate_body_rad_s for t in truths])
    rate_dot = np.array([t.rate_dot_body_rad_s2 for t in truths])
    for k0 in range(0, n - steps, steps):
        integral = np.sum(0.5 * (rate_dot[k0:k0 + steps] + rate_dot[k0 + 1:k0 + steps + 1]), axis=0) * SAMPLE_PERIOD_S
        change = rates[k0 + steps] - rates[k0]
        np.testing.assert_allclose(integral, change, atol=5e-3 + 0.02 * np.abs(change).max())


def test_the_linear_acceleration_integrates_to_the_logged_velocity_change() -> None:
    path = next(p for p in FLIGHTS if p.suffix.lower() == ".bin")
    log = read_flight_log(path)
    assert log.velocity is not None
    start, end = 60.0, 66.0  # the leg north: braking, then on
    carrier = FlightCarrier(log, start, end)
    n = int((end - start) / SAMPLE_PERIOD_S)
    dv = np.sum([carrier.truth(k * SAMPLE_PERIOD_S).accel_earth_m_s2 for k in range(n)], axis=0) * SAMPLE_PERIOD_S
    v = log.velocity
    logged = np.array([np.interp(end, v.t_s, v.values[:, j]) - np.interp(start, v.t_s, v.values[:, j])
                       for j in range(3)])
    assert np.abs(logged).max() > 1.0  # (a span in which the vehicle changes speed)
    np.testing.assert_allclose(dv, logged, atol=0.1)


# ---------------------------------------------------------------------------------------------- the reports

@pytest.mark.parametrize("path", [FLIGHTS[0], *[p for p in TLOGS[1:] if p.exists()]], ids=lambda p: p.name)
def test_the_autopilot_reports_the_logs_estimates_as_logged(path: Path) -> None:
    """What the app receives as the carrier's attitude is the log's estimate (not the truth), each one
    with the time it was valid, at the log's rate (50 Hz streams at most)."""
    log = read_flight_log(path)
    start, end = _span(path)
    carrier = FlightCarrier(log, start, end)
    sim = Simulation(SimOptions(duration_s=end - start, carrier=carrier, motors="ideal"))
    try:
        clock, t0 = sim.clock, sim.clock.now_s()
        seen = {}
        for k in range(1, int((end - start) / SAMPLE_PERIOD_S) + 1):
            t = t0 + k * SAMPLE_PERIOD_S
            clock.advance_to(t)
            sim.step(t, SAMPLE_PERIOD_S)
            state = sim.app.carrier_state()
            if state is not None:
                seen[id(state)] = state
    finally:
        sim.close()
    att = log.attitude
    inside = (att.t_s >= start) & (att.t_s <= end)
    t_log = att.t_s[inside] - start
    e_log = att.values[inside]
    assert seen
    worst = 0.0
    tolerance_s = 0.003 + float(np.max(carrier.reported.latencies_s()))
    for state in seen.values():
        # the logged estimate it is, among those valid near its time stamp: within the ms resolution on
        # the wire and what the app's clock alignment makes of the logged latencies (it aligns on the
        # quickest arrivals it has seen); a 400 Hz log has several estimates there
        t_carrier = state.t_s - sim._motion_t0_s
        near = np.flatnonzero(np.abs(t_log - t_carrier) < tolerance_s)
        assert len(near), f"no logged estimate valid near {t_carrier:.4f} s"
        reported = np.array(quat_to_euler(state.q_earth_body))
        worst = max(worst, min(float(np.abs(_deg_diff(reported, e_log[i])).max()) for i in near))
    assert worst < 1e-4  # float32 on the wire
    expected = min(len(t_log), (end - start) * 50.0)
    assert len(seen) >= 0.8 * expected


# ---------------------------------------------------------------------------------------------- CSV

def test_a_csv_flight_moves_the_carrier(tmp_path: Path, capsys) -> None:
    path = tmp_path / "sway.csv"
    rows = ["# a roll sway at 1 Hz, 20 Hz rows", "t_s,roll_deg,pitch_deg,yaw_deg,vn_m_s,ve_m_s,vd_m_s"]
    for k in range(61):
        t = k / 20.0
        rows.append(f"{t:.3f},{10 * math.sin(2 * math.pi * t):.6f},2.0,45.0,{t:.3f},0,0")
    path.write_text("\n".join(rows) + "\n")
    log = read_flight_log(path)
    assert log.format == "csv" and log.length_s == pytest.approx(3.0)
    carrier = FlightCarrier(log)
    tr = carrier.truth(1.25)
    assert math.degrees(tr.roll_rad) == pytest.approx(10.0, abs=0.3)  # the crest of the sine
    assert math.degrees(tr.yaw_rad) == pytest.approx(45.0, abs=1e-6)
    assert tr.accel_earth_m_s2[0] == pytest.approx(1.0, abs=0.02)  # velocity north rising 1 m/s per s
    assert main(["sim", "--carrier", str(path)]) == 0
    readable = capsys.readouterr().out
    assert "carrier: sway.csv (csv), 0 .. 3 s of 3 s" in readable and "line-of-sight error" in readable
    assert main(["sim", "--carrier", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["simulated_s"] == pytest.approx(3.0, abs=2 * SAMPLE_PERIOD_S)
    assert summary["carrier_motion_rms_deg"]["roll"] == pytest.approx(10.0 / math.sqrt(2), rel=0.05)


# ---------------------------------------------------------------------------------------------- refusals

def _refused(*args: str, subprocess: bool = False) -> str:
    """Runs sim with ARGS (in this process, or as a user would in a subprocess): exit 2, nothing on
    stdout, one line on stderr (returned)."""
    if subprocess:
        result = run_cli("sim", *args)
        rc, out, err = result.returncode, result.stdout, result.stderr
    else:
        out_buf, err_buf = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out_buf), contextlib.redirect_stderr(err_buf):
            rc = main(["sim", *args])
        out, err = out_buf.getvalue(), err_buf.getvalue()
    assert rc == 2, err
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _ulog() -> Path:
    return next(p for p in FLIGHTS if p.suffix == ".ulg")


def _bin() -> Path:
    return next(p for p in FLIGHTS if p.suffix.lower() == ".bin")


def test_a_truncated_ulog_is_refused(tmp_path: Path) -> None:
    data = _ulog().read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2 + 1])
    try:
        read_flight_log(cut)
        pytest.fail("a ULog cut in the middle of a message was read")
    except FlightLogError as exc:
        assert str(cut) in str(exc) and "truncated" in str(exc)


def test_a_truncated_or_corrupt_log_is_refused_by_the_command(tmp_path: Path) -> None:
    data = _ulog().read_bytes()
    bad = bytearray(data)
    for i in range(5000, len(bad), 997):  # bytes overwritten all through the data
        bad[i] ^= 0x5A
    corrupt = tmp_path / "corrupt.ulg"
    corrupt.write_bytes(bytes(bad))
    line = _refused("--carrier", str(corrupt), subprocess=True)
    assert str(corrupt) in line and "corrupt" in line

    head = _bin().open("rb").read(3_000_001)
    cut = tmp_path / "cut.bin"
    cut.write_bytes(head)
    line = _refused("--carrier", str(cut))
    assert str(cut) in line and ("truncated" in line or "corrupt" in line)


def test_a_corrupt_dataflash_log_is_refused(tmp_path: Path) -> None:
    bad = bytearray(_bin().open("rb").read(2_000_000))
    for i in range(500_000, 600_000, 4001):
        bad[i : i + 8] = b"\x00" * 8
    path = tmp_path / "corrupt.bin"
    path.write_bytes(bytes(bad))
    with pytest.raises(FlightLogError, match="corrupt|truncated") as info:
        read_flight_log(path)
    assert str(path) in str(info.value)


def test_a_log_without_attitude_an_unknown_format_and_a_span_outside_are_refused(tmp_path: Path) -> None:
    no_attitude = tmp_path / "no_attitude.csv"
    no_attitude.write_text("t_s,altitude_m\n0,1\n1,2\n")
    line = _refused("--carrier", str(no_attitude))
    assert str(no_attitude) in line and "no attitude" in line

    unknown = tmp_path / "flight.ulg"  # named like a ULog, but is not one
    unknown.write_bytes(bytes(range(256)) * 8)
    line = _refused("--carrier", str(unknown))
    assert str(unknown) in line and "unknown format" in line

    path = _ulog()
    length = read_flight_log(path).length_s
    line = _refused("--carrier", str(path), "--carrier-start", str(length + 5))
    assert str(path) in line and "outside the log" in line
    line = _refused("--carrier", str(path), "--carrier-start", "1", "--carrier-end", "2", "--duration", "3")
    assert str(path) in line and "longer than the span" in line


def test_a_tlog_with_no_attitude_from_any_sender_is_refused(tmp_path: Path) -> None:
    gimbal_side = SHARED / "ardupilot" / "gimbal_to_autopilot.tlog"
    if not gimbal_side.exists():
        pytest.skip(f"no {gimbal_side}")
    path = tmp_path / "gimbal.tlog"
    shutil.copy(gimbal_side, path)
    with pytest.raises(FlightLogError, match="no attitude") as info:
        read_flight_log(path)
    assert str(path) in str(info.value)


def test_a_tlog_record_stream_is_recognised_by_its_content(tmp_path: Path) -> None:
    """Format detection reads the bytes, not the name: a tlog renamed .csv is still a tlog."""
    src = TLOGS[1] if TLOGS[1].exists() else TLOGS[0]
    path = tmp_path / "renamed.csv"
    path.write_bytes(src.read_bytes()[:200_000])
    assert read_flight_log(path).format == "tlog"
    assert struct.unpack(">Q", path.read_bytes()[:8])[0] > 0


# ---------------------------------------------------------------------------------------------- synthetic logs

def _synthetic(attitude_hz: float, gyro_hz: float | None, gyro_bias_rad_s: float = 0.0,
               gap: tuple[float, float] | None = None, length_s: float = 4.0):
    """A FlightLog of a known motion: roll 6° at 3 Hz, pitch 4° at 1.3 Hz, yaw turning 20°/s; the attitude
    sampled at `attitude_hz`, the gyro (exact body rates + a bias) at `gyro_hz`, none during `gap`."""
    from sitl.flight_log import FlightLog, series
    from sitl.motion import euler_truth

    def motion(t: float):
        w1, w2 = 2 * math.pi * 3.0, 2 * math.pi * 1.3
        a1, a2 = math.radians(6.0), math.radians(4.0)
        return euler_truth(t, (a1 * math.sin(w1 * t), a1 * w1 * math.cos(w1 * t), 0.0),
                           (a2 * math.sin(w2 * t), a2 * w2 * math.cos(w2 * t), 0.0),
                           (math.radians(20.0) * t, math.radians(20.0), 0.0))

    def times(hz: float) -> np.ndarray:
        t = np.arange(0.0, length_s + 1e-9, 1.0 / hz)
        return t if gap is None else t[(t < gap[0]) | (t > gap[1])]

    ta = times(attitude_hz)
    att = series("synthetic", ta, [[(m := motion(t)).roll_rad, m.pitch_rad, math.remainder(m.yaw_rad, math.tau)]
                                   for t in ta])
    gyro = None
    if gyro_hz is not None:
        tg = times(gyro_hz)
        gyro = series("synthetic.gyro", tg, [[x + gyro_bias_rad_s for x in motion(t).rate_body_rad_s] for t in tg])
    return FlightLog("synthetic", "csv", att, att.t_s.copy(), gyro=gyro), motion


def _max_error_deg(carrier: FlightCarrier, motion, t0: float = 0.3, t1: float = 3.7) -> float:
    worst = 0.0
    for t in np.arange(round(t0 / SAMPLE_PERIOD_S), round(t1 / SAMPLE_PERIOD_S), 3) * SAMPLE_PERIOD_S:  # grid times
        a, b = carrier.truth(t), motion(t)
        d = _deg_diff(np.array([a.roll_rad, a.pitch_rad, a.yaw_rad]), np.array([b.roll_rad, b.pitch_rad, b.yaw_rad]))
        worst = max(worst, float(np.abs(d).max()))
    return worst


def test_the_logs_gyro_supplies_what_a_slow_attitude_stream_misses() -> None:
    """A 3 Hz roll sway logged at 10 Hz: between the samples the attitude alone misses it by a good
    fraction of a degree; with a 250 Hz gyro (biased by 0.5°/s) the carrier follows the true motion."""
    alone, motion = _synthetic(10.0, None)
    fused, _ = _synthetic(10.0, 250.0, gyro_bias_rad_s=math.radians(0.5))
    err_alone = _max_error_deg(FlightCarrier(alone), motion)
    err_fused = _max_error_deg(FlightCarrier(fused), motion)
    assert err_alone > 0.2
    assert err_fused < 0.05 < err_alone / 4


def test_a_gap_in_the_log_is_bridged_and_the_reports_stop_in_it() -> None:
    """Half a second without attitude or gyro: the carrier goes on smoothly through it (rates finite,
    the attitude between the samples on each side), and the autopilot publishes nothing in it."""
    log, motion = _synthetic(50.0, 200.0, gap=(1.5, 2.0))
    carrier = FlightCarrier(log)
    rates = np.array([carrier.truth(t).rate_body_rad_s for t in np.arange(1.4, 2.1, SAMPLE_PERIOD_S)])
    assert np.all(np.isfinite(rates)) and np.abs(rates).max() < 3.0  # no jump the gyro would not survive
    published = [carrier.reported.report(i).t_valid_s for i in range(len(carrier.reported))]
    assert not any(1.5 < t < 2.0 for t in published)
    assert _max_error_deg(carrier, motion, 0.3, 1.45) < 0.05  # and the motion is the log's outside the gap


def test_a_changed_logging_rate_keeps_the_carrier_on_the_log() -> None:
    """20 Hz for two seconds, then 100 Hz (a logger switching profiles): both halves pass through the log's
    samples."""
    from sitl.flight_log import FlightLog, Series

    slow, motion = _synthetic(20.0, 250.0)
    fast, _ = _synthetic(100.0, 250.0)
    keep_slow = slow.attitude.t_s < 2.0
    keep_fast = fast.attitude.t_s >= 2.0
    t = np.concatenate((slow.attitude.t_s[keep_slow], fast.attitude.t_s[keep_fast]))
    v = np.concatenate((slow.attitude.values[keep_slow], fast.attitude.values[keep_fast]))
    log = FlightLog("synthetic", "csv", Series("synthetic", t, v), t.copy(), gyro=slow.gyro)
    assert _max_error_deg(FlightCarrier(log), motion) < 0.05


def test_the_carrier_built_in_stretches_equals_the_whole() -> None:
    """The grid is built a stretch at a time (bounded memory for long logs): across a stretch's edge the
    motion is the one built in one go."""
    log, _ = _synthetic(10.0, 250.0, gyro_bias_rad_s=0.01, length_s=6.0)
    whole = FlightCarrier(log)
    pieces = FlightCarrier(log)
    pieces.CHUNK = 4096  # a stretch of 5 s; blocks are 4096 samples
    for k in range(0, whole._n, 7):
        a, b = whole.truth(k * SAMPLE_PERIOD_S), pieces.truth(k * SAMPLE_PERIOD_S)
        np.testing.assert_allclose(a[1:4], b[1:4], atol=1e-9)
        np.testing.assert_allclose(a.rate_body_rad_s, b.rate_body_rad_s, atol=1e-6)
        np.testing.assert_allclose(a.accel_earth_m_s2, b.accel_earth_m_s2, atol=1e-9)


def test_the_dataflash_columns_are_what_dfreader_parses() -> None:
    """The whole-array decode of DataFlash messages (DFReader's offsets and FMT) gives DFReader's own
    per-message values."""
    from pymavlink import DFReader

    from sitl.flight_log import _df_table

    path = str(_bin())
    with contextlib.redirect_stderr(io.StringIO()):
        reader = DFReader.DFReader_binary(path, zero_time_base=False)
    for name in ("ANG", "IMU", "XKF1", "RCOU", "ESC"):
        table = _df_table(reader, name)
        assert table is not None, name
        reader.rewind()
        for k in range(20):
            m = reader.recv_match(type=name)
            for col, values in table.items():
                assert values[k] == pytest.approx(getattr(m, col), rel=1e-6, abs=1e-9), (name, col, k)


def test_an_estimator_reset_steps_the_reports_not_the_carrier() -> None:
    """A 25° yaw re-alignment of the estimator at 2 s (the airframe did not turn; the gyro says so): the
    carrier's yaw rate stays the flight's, its yaw is the last alignment's all through, and the
    autopilot's reports keep the step."""
    from sitl.flight_log import FlightLog, Series

    log, motion = _synthetic(100.0, 250.0)
    v = log.attitude.values.copy()
    after = log.attitude.t_s >= 2.0
    v[after, 2] = np.remainder(v[after, 2] + math.radians(25.0) + math.pi, 2 * math.pi) - math.pi
    stepped = FlightLog("synthetic", "csv", Series("synthetic", log.attitude.t_s, v), log.attitude_sent_s,
                        gyro=log.gyro)
    carrier = FlightCarrier(stepped)
    assert carrier.resets == 1 and carrier.describe()["truth"]["estimator_resets_removed"] == 1
    yaw_rates = [carrier.truth(k * SAMPLE_PERIOD_S).rate_body_rad_s[2] for k in range(int(3.5 / SAMPLE_PERIOD_S))]
    assert max(abs(r) for r in yaw_rates) < math.radians(25.0)  # the flight's 20°/s, no spike

    def realigned(t: float):
        m = motion(t)
        return m._replace(yaw_rad=m.yaw_rad + math.radians(25.0))

    assert _max_error_deg(carrier, realigned) < 0.05
    reported = [carrier.reported.report(i) for i in range(len(carrier.reported))]
    before = next(r for r in reported if r.t_valid_s >= 1.99)
    later = next(r for r in reported if r.t_valid_s >= 2.0)
    assert math.degrees(later.yaw_rad - before.yaw_rad) == pytest.approx(25.0 + 0.2, abs=0.1)
