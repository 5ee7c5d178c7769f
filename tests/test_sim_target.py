"""The simulation scores what the gimbal actually holds after its limits: a single-axis command keeps the
other axis' target, a rate moves the target by the rate over the time it runs (until it expires), an
angle beyond a limit is scored at the limit and the summary says it was clamped; and the real-time
summary states its pace once (in real time, or slower than real time), never both."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import pytest

from mavgimbal.commands.sim import _pace, _readable
from mavgimbal.mavlink_dialect import mavlink as m
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation
from tests.conftest import RECOMMENDED_SERVICE_YAML, cli_env, free_udp_port, run_cli, stop_process
from tests.mavpeer import Peer

NAN = float("nan")
VEHICLE = m.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | m.GIMBAL_MANAGER_FLAGS_PITCH_LOCK \
    | m.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME


def _run(commands: list[tuple[float, tuple[float, float, float, float]]], seconds: float) -> dict:
    """A lockstep run of the still scenario; at each (t, (pitch, yaw, pitch rate, yaw rate)) a ground
    station's DO_GIMBAL_MANAGER_PITCHYAW reaches the app (degrees; NaN: not set)."""
    sim = Simulation(SimOptions(scenario="still", duration_s=seconds, seed=4, settle_s=1.5))
    gcs = Peer(255, 190)
    try:
        clock = sim.clock
        t0 = clock.now_s()
        pending = sorted(commands)
        steps = int(round(seconds / SAMPLE_PERIOD_S))
        for k in range(1, steps + 1):
            t = t0 + k * SAMPLE_PERIOD_S
            while pending and k * SAMPLE_PERIOD_S >= pending[0][0]:
                _, (p, y, pr, yr) = pending.pop(0)
                sim.app.links["autopilot"].transport.inbox += gcs.encode(m.MAVLink_command_long_message(
                    1, 154, m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, p, y, pr, yr, VEHICLE, 0, 0))
            clock.advance_to(t)  # type: ignore[union-attr]
            sim.step(t, SAMPLE_PERIOD_S)
        return sim.summary(seconds, 1.0)
    finally:
        sim.close()


def test_a_pitch_only_command_keeps_the_yaw_target_and_is_scored_where_the_camera_is():
    summary = _run([(0.5, (-20.0, NAN, NAN, NAN))], 5.0)
    cmd = summary["command"]
    assert cmd["pitch_deg"] == pytest.approx(-20.0) and cmd["yaw_deg"] == pytest.approx(0.0)
    assert cmd["source"] == "protocol" and cmd["clamped"] == {}
    # the 20° slew included: measured 0.604° (seed 4, lockstep); against pitch 0 it would be about 20°
    assert summary["los_error_deg"]["pitch"]["rms"] < 1.2
    assert summary["final"]["camera_pitch_deg"] == pytest.approx(-20.0, abs=0.5)


def test_a_rate_command_moves_the_target_for_as_long_as_it_runs():
    # 10°/s, sent once: the gimbal turns for rate_timeout_s (1 s) and holds +10°
    summary = _run([(0.5, (NAN, NAN, 10.0, NAN))], 5.0)
    cmd = summary["command"]
    assert cmd["pitch_deg"] == pytest.approx(10.0, abs=0.05)
    assert summary["final"]["camera_pitch_deg"] == pytest.approx(10.0, abs=0.5)
    assert summary["los_error_deg"]["pitch"]["rms"] < 0.5


def test_an_angle_beyond_the_limit_is_scored_at_the_limit_and_reported_as_clamped():
    summary = _run([(0.5, (50.0, NAN, NAN, NAN))], 5.0)
    cmd = summary["command"]
    assert cmd["pitch_deg"] == pytest.approx(30.0)
    assert cmd["clamped"] == {"pitch": {"commanded_deg": pytest.approx(50.0), "held_deg": pytest.approx(30.0)}}
    assert summary["los_error_deg"]["pitch"]["rms"] < 0.5
    text = _readable(summary)
    assert "the pitch command +50.0° is beyond the gimbal's pitch limit: it holds +30.0°" in text


@pytest.mark.parametrize("sim_s, wall_s, slipped_s, words", [
    (10.0, 10.05, 0.001, "in real time"),
    (10.0, 9.95, 0.0, "in real time"),  # (the wall clock's start and end are not the loop's)
    (10.0, 10.6, 0.55, "slower than real time"),
])
def test_the_pace_is_one_statement(sim_s, wall_s, slipped_s, words):
    summary = {"simulated_s": sim_s, "wall_s": wall_s, "realtime": True, "speedup": round(sim_s / wall_s, 3),
               "realtime_slips": {"count": 3 if slipped_s else 0, "total_s": slipped_s, "longest_s": 0.2,
                                  "max_gap_s": 0.00244}}
    text = _pace(summary)
    assert words in text
    assert ("slower than real time" in text) != ("in real time" in text)
    assert "x real time" not in text


@pytest.mark.network
def test_point_beyond_the_limit_is_told_and_the_summary_scores_the_clamped_target(tmp_path):
    port = free_udp_port()
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(RECOMMENDED_SERVICE_YAML)
    sim = subprocess.Popen([sys.executable, "-m", "mavgimbal", "sim", "--realtime", "--json", "--duration", "8",
                            "--scenario", "still", "--config", str(cfg), "--gcs", f"udpout:127.0.0.1:{port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env())
    try:
        time.sleep(1.0)
        point = run_cli("point", "--connect", f"udpin:127.0.0.1:{port}", "--pitch", "50", "--timeout", "30",
                        timeout=120)
        out, err = sim.communicate(timeout=120)
    finally:
        stop_process(sim)
    assert point.returncode == 0, point.stdout + point.stderr
    assert "pitch +50°: accepted" in point.stdout
    assert "the gimbal clamps it to +30°" in point.stdout
    assert sim.returncode == 0, err
    summary = json.loads(out)
    assert summary["command"]["pitch_deg"] == pytest.approx(30.0)
    assert summary["command"]["clamped"]["pitch"]["commanded_deg"] == pytest.approx(50.0)
    assert math.isfinite(summary["los_error_deg"]["pitch"]["rms"])
    # scored against +30° (against the unreachable +50° it would be 20°; real-time tracking on a loaded
    # machine is not judged here)
    assert summary["los_error_deg"]["pitch"]["rms"] < 10.0


@pytest.mark.network
def test_point_watch_says_when_the_status_is_stale_and_exits_3_after_the_timeout(tmp_path):
    port = free_udp_port()
    cfg = tmp_path / "rt.yaml"
    cfg.write_text(RECOMMENDED_SERVICE_YAML)
    sim = subprocess.Popen([sys.executable, "-m", "mavgimbal", "-q", "sim", "--realtime", "--duration", "10",
                            "--scenario", "still", "--config", str(cfg), "--gcs", f"udpout:127.0.0.1:{port}"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=cli_env())
    try:
        # the watch starts once the gimbal sends (as a user watching a running gimbal): on a loaded machine
        # (load 6, four busy loops) the simulation took longer to start than the watch's 2 s discovery
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", port))
            probe.settimeout(30.0)
            probe.recvfrom(65535)
        watch = subprocess.Popen([sys.executable, "-m", "mavgimbal", "point", "--connect", f"udpin:127.0.0.1:{port}",
                                  "--watch", "--timeout", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, env=cli_env())
        try:
            out, err = watch.communicate(timeout=120)  # the sim stops after 10 s; the watch 2 s later
        finally:
            stop_process(watch)
    finally:
        stop_process(sim)
    assert watch.returncode == 3, out + err
    lines = out.splitlines()
    shown = [i for i, line in enumerate(lines) if " s | pitch" in line]
    stale = [i for i, line in enumerate(lines) if "status stale" in line]
    assert shown and stale and stale[0] > shown[-1], out  # no attitude line once it went stale
    assert "stale for" in err and "--timeout 2" in err
