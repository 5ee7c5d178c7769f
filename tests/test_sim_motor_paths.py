"""Every simulation mode runs the configured motor backend on its simulated line, as `run` does.

Lockstep, `--realtime` and `--autopilot`: the ODrive backend speaks ASCII to the simulated ODrive
(in real time over a pseudo-terminal it opens by path, as it opens the real device); the servo
backends command the simulated autopilot's servo outputs; behind an outside autopilot a servo
backend is refused (its outputs move no simulated joint). The ideal drivers only on request.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from mavgimbal import config
from sitl.odrive import odrive_on_pty
from sitl.pty_line import PtyDeviceEnd
from sitl.scenarios import parse_sway
from sitl.simulation import SimOptions, Simulation
from tests.conftest import REPO, cli_env, free_udp_port, run_cli, stop_process


def _servo_config(tmp_path, backend: str = "ardupilot-servo") -> dict:
    f = tmp_path / "servo.yaml"
    f.write_text(f"motors:\n  backend: {backend}\n")
    return config.load(f)


def _held(summary: dict, share: float) -> None:
    """The line of sight held against the carrier's sway: LOS pitch RMS below `share` of the carrier's,
    and the gyro never over its range (a loop that oscillates drives it there)."""
    carrier = summary["carrier_motion_rms_deg"]["pitch"]
    assert carrier > 2.0, summary["carrier_motion_rms_deg"]  # the sway was there
    assert summary["los_error_deg"]["pitch"]["rms"] < share * carrier, (summary["los_error_deg"],
                                                                       summary.get("realtime_slips"))
    assert "over_range" not in summary["imu_faults"], summary["imu_faults"]


def test_the_pty_line_carries_bytes_both_ways_unchanged() -> None:
    from mavgimbal.link import open_transport

    end = PtyDeviceEnd()
    host = open_transport(f"{end.path},921600")  # as `run` opens motors.odrive.port
    try:
        raw = b"v 0 0.10000*61\r\nf 0!\x00\xff\n"
        host.write(raw)
        got = b""
        deadline = time.monotonic() + 5.0
        while len(got) < len(raw) and time.monotonic() < deadline:
            got += end.read()
        assert got == raw  # raw line: no echo, no CR/LF translation
        end.write(b"0.000000 0.000000*48\r\n")
        back = b""
        while not back.endswith(b"\r\n") and time.monotonic() < deadline:
            back += host.read()
        assert back == b"0.000000 0.000000*48\r\n"
        assert end.read() == b""  # nothing echoed back to the device
    finally:
        host.close()
        end.close()
    with pytest.raises(OSError):
        end.write(b"x")


@pytest.mark.network
def test_realtime_sim_runs_the_odrive_backend_on_a_serial_line_and_holds_the_line_of_sight() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "sim", "--realtime", "--duration", "6", "--json",
                             "--gcs", f"udpout:127.0.0.1:{free_udp_port()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env(), cwd=REPO)
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err
    summary = json.loads(out)
    motors = summary["motors"]
    assert motors["backend"] == "odrive" and motors["command_rate_hz"] == 409.6
    assert motors["phase"] == "running" and motors["firmware"] == "0.5.6", motors
    # the transport `run` uses (pyserial on a tty), not an in-memory pipe
    assert motors["sim_line"].startswith("serial /dev/"), motors["sim_line"]
    # batches went at the command rate of the simulated time (slips on a busy machine stop both)
    assert motors["counters"]["batches"] > 0.6 * 409.6 * (summary["simulated_s"] - 1.5), motors["counters"]
    assert motors["counters"]["restarts"] == 0 and motors["twin"]["bad_checksum"] == 0
    # the loop ran at its nominal period most of the time (the median cycle), and where the machine
    # stalled it, simulated time stopped instead of the loop running on with a frozen command
    lp = summary["loop_period_ms"]
    assert 0.4 * lp["nominal"] < lp["median"] < 2.5 * lp["nominal"], lp
    assert summary["realtime_slips"]["max_gap_s"] <= 2.5e-3
    _held(summary, 0.25)


def test_realtime_servo_path_runs_through_the_simulated_autopilots_outputs(tmp_path) -> None:
    cfg = _servo_config(tmp_path)
    sim = Simulation(SimOptions(realtime=True, gcs=None, duration_s=6.0, config=cfg,
                                sways=[parse_sway("pitch:5:0.5")]))
    try:
        summary = sim.run()
    finally:
        sim.close()
    motors = summary["motors"]
    assert motors["backend"] == "ardupilot-servo" and motors["command_rate_hz"] == 25.0
    assert "servo outputs" in motors["sim_line"]
    # DO_SET_SERVO over the loopback UDP link, applied by the simulated autopilot (at most 25 Hz per axis)
    outputs = motors["servo_outputs"]
    assert outputs["refused"] == 0 and outputs["commands"] > 40, outputs
    assert summary["links"]["autopilot"]["sent"] > outputs["commands"]
    _held(summary, 0.5)


def test_lockstep_runs_the_backend_on_its_line_and_ideal_only_on_request() -> None:
    wire = Simulation(SimOptions(duration_s=1.0))
    ideal = Simulation(SimOptions(duration_s=1.0, motors="ideal"))
    try:
        assert wire.motor_twin is not None and wire.plant.drivers is not None
        assert wire.run()["motors"]["backend"] == "odrive"
        assert ideal.motor_twin is None and ideal.plant.drivers is None
        assert ideal.run()["motors"]["backend"] == "ideal"
    finally:
        wire.close()
        ideal.close()
    with pytest.raises(ValueError, match="allowed wire"):
        Simulation(SimOptions(duration_s=1.0, motors="fast"))


def test_a_servo_backend_behind_an_outside_autopilot_is_refused_naming_the_key(tmp_path) -> None:
    f = tmp_path / "servo.yaml"
    f.write_text("motors:\n  backend: px4-actuator\n  servo:\n    pitch:\n      channel: 1\n"
                 "    yaw:\n      channel: 2\n")
    port = free_udp_port()
    result = run_cli("sim", "--autopilot", f"udpin:127.0.0.1:{port}", "--config", str(f), "--duration", "2",
                     timeout=60)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("error: motors.backend px4-actuator: with --autopilot")
    assert "allowed with --autopilot: motors.backend odrive" in result.stderr and "Traceback" not in result.stderr
    # the same refusal from the library, before any socket or line is opened
    with pytest.raises(ValueError, match="motors.backend px4-actuator"):
        Simulation(SimOptions(autopilot=f"udpin:127.0.0.1:{port}", config=config.load(f)))
    # the ideal drivers, asked for, are allowed there (a comparison; no backend runs)
    sim = Simulation(SimOptions(autopilot=f"udpin:127.0.0.1:{port}", config=config.load(f), motors="ideal", gcs=None))
    sim.close()


def test_the_twin_on_a_pty_answers_what_the_host_wrote_when_serviced() -> None:
    from mavgimbal.clock import MonotonicClock
    from mavgimbal.link import open_transport
    from mavgimbal.motors.odrive import decode_reply, encode_line

    board, end = odrive_on_pty(clock=MonotonicClock())
    host = open_transport(f"{end.path},921600")
    try:
        host.write(encode_line("r fw_version_minor", True) + encode_line("f 0", True))
        replies: list[bytes] = []
        deadline = time.monotonic() + 5.0
        buf = b""
        while len(replies) < 2 and time.monotonic() < deadline:
            board.service()
            buf += host.read()
            *lines, buf = buf.split(b"\n")
            replies += [x.rstrip(b"\r") for x in lines]
        assert [decode_reply(x, True) for x in replies] == ["5", "0.000000 0.000000"]
    finally:
        host.close()
        end.close()
