"""What a new user meets first, as a subprocess: every config the app would refuse is refused by
`config --check`, `sim` and `run` alike (exit 2, the key path, the same message); every command-line
option out of range is named (exit 2) before any work; a mistyped command lists the real ones."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavgimbal.commands.cli import COMMAND_MODULES
from tests.conftest import run_cli


def _bad_configs(tmp: Path) -> list[tuple[str, str]]:
    key = tmp / "passphrase.key"
    key.write_text("correct horse battery staple\n")
    return [
        ("imu:\n  sample_rate_hz: 500\n",
         "imu.sample_rate_hz: sample rate 500 Hz is not one the ADIS16350 can run at (nearest: 409.6, 546.133 Hz)"),
        ("stabilizer:\n  pitch_min_deg: 0\n  pitch_max_deg: 0\n",
         "stabilizer.pitch_min_deg: must be below pitch_max_deg"),
        ("stabilizer:\n  yaw_min_deg: 0\n  yaw_max_deg: 0\n", "stabilizer.yaw_min_deg: must be below yaw_max_deg"),
        ("stabilizer:\n  imu_lever_arm_m: [0.04, \"x\", 0.0]\n",
         "stabilizer.imu_lever_arm_m[1]: expected a number, got 'x' (allowed: a list of 3 numbers)"),
        ("stabilizer:\n  imu_lever_arm_m: [0.04, 0.0]\n",
         "stabilizer.imu_lever_arm_m: expected 3 elements, got 2"),
        ("stabilizer:\n  neutral_pitch_deg: 45\n", "stabilizer.neutral_pitch_deg: 45 is outside the pitch limits"),
        (f"link:\n  tlog_dir: {tmp}/no/such/folder\n",
         f"link.tlog_dir: {tmp}/no/such/folder: no such directory (allowed: an existing, writable directory"),
        ("link:\n  signing:\n    enabled: true\n", "link.signing.key_file: signing is enabled but no key file"),
        (f"link:\n  signing:\n    enabled: true\n    key_file: {tmp}/missing.key\n",
         f"link.signing.key_file: {tmp}/missing.key: no such file"),
        (f"link:\n  signing:\n    enabled: true\n    key_file: {key}\n    timestamp_file: {tmp}/nope/ts\n",
         f"link.signing.timestamp_file: {tmp}/nope/ts: its folder {tmp}/nope is missing"),
        ("link:\n  autopilot: udpin:127.0.0.1\n", "link.autopilot: udpin:127.0.0.1: expected HOST:PORT"),
        ("motors:\n  servo:\n    pitch:\n      pwm_min_us: 2000\n      pwm_max_us: 1000\n",
         "motors.servo.pitch.pwm_min_us: must be below pwm_max_us"),
        ("motors:\n  servo:\n    yaw:\n      angle_min_deg: 40\n      angle_max_deg: -40\n",
         "motors.servo.yaw.angle_min_deg: must be below angle_max_deg"),
        ("motors:\n  backend: px4-actuator\n  servo:\n    pitch:\n      channel: 9\n",
         "motors.servo.pitch.channel: PX4 sets actuators 1..6"),
    ]


def test_every_command_refuses_what_the_app_would_refuse(tmp_path: Path) -> None:
    for i, (text, message) in enumerate(_bad_configs(tmp_path)):
        f = tmp_path / f"bad{i}.yaml"
        f.write_text(text)
        for command in (["config", "--check"], ["sim", "--duration", "1", "--config"], ["run", "--config"]):
            result = run_cli(*command, str(f), timeout=60)
            assert result.returncode == 2, (command, text, result.stdout, result.stderr)
            assert f"config error: {message}" in result.stderr, (command, text, result.stderr)
            assert "Traceback" not in result.stderr


def test_a_good_file_with_existing_paths_checks_ok(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_text("a passphrase\n")
    f = tmp_path / "good.yaml"
    f.write_text(f"link:\n  tlog_dir: {tmp_path}\n  signing:\n    enabled: true\n    key_file: {key}\n")
    result = run_cli("config", "--check", str(f))
    lines = result.stdout.splitlines()
    assert result.returncode == 0 and lines[0] == f"{f}: ok", result.stderr
    assert lines[1].startswith("motors: ODrive USB CDC: 409.6 Hz")  # the motor line's byte budget


@pytest.mark.parametrize("args, message", [
    (["sim", "--yaw", "400"], "--yaw 400: must be within -160 .. 160°"),
    (["sim", "--pitch", "-200"], "--pitch -200: must be within the gimbal's pitch range -90 .. 30°"),
    (["sim", "--pitch", "31"], "--pitch 31: must be within the gimbal's pitch range -90 .. 30°"),
    (["sim", "--yaw", "190", "--yaw-frame", "earth"], "--yaw 190: must be within -180 .. 180° (a heading)"),
    (["sim", "--sway", "pitch:45:5"], "--sway: peak pitch rate 1414°/s is beyond the gyro's ±300°/s"),
    (["sim", "--sway", "yaw:30:1", "--sway", "yaw:30:1"], "--sway: peak yaw rate 377°/s is beyond"),
    (["sim", "--seed", "-1"], "--seed -1: must be within 0 .. 4294967295"),
    (["sim", "--seed", str(2**32)], "--seed 4294967296: must be within 0 .. 4294967295"),
    (["sim", "--duration", "0"], "--duration 0: must be within 0 (exclusive) .. 86400 s"),
    (["sim", "--duration", "inf"], "--duration inf: must be within"),
    (["sim", "--duration", "100000"], "--duration 100000: must be within"),
    (["sim", "--autopilot", "udpin:127.0.0.1:14560", "--autopilot-wait", "-1"], "--autopilot-wait -1: must be"),
    (["sim", "--realtime", "--gcs", "udpout:127.0.0.1"], "--gcs: udpout:127.0.0.1: expected HOST:PORT"),
    (["sim", "--autopilot", "tcp:localhost:99999"], "--autopilot: tcp:localhost:99999: port 99999 out of range"),
])
def test_out_of_range_options_are_named_before_any_work(args: list[str], message: str) -> None:
    result = run_cli(*args, timeout=60)
    assert result.returncode == 2, result.stderr
    assert f"error: {message}" in result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""


def test_sway_within_the_gyro_range_is_accepted() -> None:
    result = run_cli("sim", "--duration", "0.5", "--sway", "pitch:45:1", "--json", timeout=60)
    assert result.returncode == 0, result.stderr


def test_mistyped_command_lists_the_commands() -> None:
    result = run_cli("simm")
    assert result.returncode == 2
    assert "invalid choice: 'simm'" in result.stderr
    for name in ("sim", "run", "config", "experiments", "replay", "point"):
        assert f"'{name}'" in result.stderr


def test_global_flags_before_sim_options_still_run_the_default_command() -> None:
    result = run_cli("-q", "--duration", "0.5", "--json", timeout=60)
    assert result.returncode == 0, result.stderr
    assert '"scenario": "sway"' in result.stdout


@pytest.mark.network
def test_autopilot_that_never_speaks_is_not_a_success() -> None:
    from tests.conftest import free_udp_port

    port = free_udp_port()
    result = run_cli("sim", "--autopilot", f"udpin:127.0.0.1:{port}", "--autopilot-wait", "1.5",
                     "--duration", "30", "--gcs", f"udpout:127.0.0.1:{free_udp_port()}", timeout=60)
    assert result.returncode == 1
    assert f"no autopilot heard at udpin:127.0.0.1:{port} within 1.5 s (link 'autopilot')" in result.stderr
    assert "NO AUTOPILOT heard" in result.stdout
    assert "the carrier follows its reported attitude" not in result.stdout
    assert "gcs:" not in result.stderr  # the warning names the autopilot link only


@pytest.mark.network
@pytest.mark.slow
def test_realtime_summary_scores_the_target_a_ground_station_commanded(tmp_path) -> None:
    import json
    import subprocess
    import sys
    import time

    from tests.conftest import RECOMMENDED_SERVICE_YAML, cli_env, free_udp_port, stop_process

    port = free_udp_port()
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(RECOMMENDED_SERVICE_YAML)  # (the README's service settings: on time on a loaded machine)
    sim = subprocess.Popen([sys.executable, "-m", "mavgimbal", "sim", "--realtime", "--json", "--duration", "12",
                            "--config", str(cfg), "--scenario", "still", "--gcs", f"udpout:127.0.0.1:{port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env())
    try:
        time.sleep(1.0)
        point = run_cli("point", "--connect", f"udpin:127.0.0.1:{port}", "--pitch", "-30", "--yaw", "20",
                        "--timeout", "8", timeout=60)
        assert point.returncode == 0, point.stdout + point.stderr
        t_point = time.monotonic()
        out, err = sim.communicate(timeout=60)
    finally:
        stop_process(sim)
    assert sim.returncode == 0, err
    summary = json.loads(out)
    assert summary["command"] == {"pitch_deg": pytest.approx(-30.0), "yaw_deg": pytest.approx(20.0),
                                  "yaw_frame": "vehicle", "clamped": {}, "source": "protocol"}
    # scored against it from 2 s after the command on, on the plant's truth: the camera is there (a still
    # carrier at heading 0, so the vehicle-frame yaw is the earth yaw) and the error says so
    assert summary["metrics_from_s"] > 2.0
    final = summary["final"]
    # measured: final errors 0.015° / 0.029° (load 7); the mean error over the scored part (the offset,
    # the mount's vibration and the real-time loop's hiccups being the jitter around it) −0.054° / −0.096°
    # at load 15. They depend on the default estimator's drift, so the bounds leave it room; a camera
    # that did not arrive is off by degrees.
    assert final["camera_pitch_deg"] == pytest.approx(-30.0, abs=0.25)
    assert final["camera_yaw_deg"] == pytest.approx(20.0, abs=0.25)
    assert abs(final["los_error_pitch_deg"]) < 0.25 and abs(final["los_error_heading_deg"]) < 0.25
    los = summary["los_error_deg"]
    assert abs(los["pitch"]["offset"]) < 0.25 and abs(los["heading"]["offset"]) < 0.25, los
    assert time.monotonic() - t_point < 60


@pytest.mark.parametrize("command", [m.rsplit(".", 1)[1] for m in COMMAND_MODULES])
def test_help_is_plain_text(command: str) -> None:
    result = run_cli(command, "--help")
    assert result.returncode == 0
    assert "`" not in result.stdout and "``" not in result.stdout and ":func:" not in result.stdout


def test_a_static_tilt_is_not_carrier_motion() -> None:
    import json

    # experiment 1: a still carrier at roll -1.5°, pitch 2°, heading 30°
    result = run_cli("sim", "--scenario", "experiment1", "--duration", "4", "--json", timeout=120)
    assert result.returncode == 0, result.stderr
    motion = json.loads(result.stdout)["carrier_motion_rms_deg"]
    assert all(v < 0.05 for v in motion.values()), motion
