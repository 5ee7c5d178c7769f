"""§14.52 by emulation: the stages of MAVSDK's C++ ``gimbal_device_tester`` (cpp/examples/
gimbal_device_tester, reference §9.1) replayed with a pymavlink peer against `mavgimbal sim
--realtime` in mode B (`protocol.mode: device`).

The tester itself is a C++ example that the `mavsdk` Python package does not ship, so the stages are
re-implemented here as the reference describes them: request GIMBAL_DEVICE_INFORMATION (2 s timeout);
check sysid/compid/HEARTBEAT type and the 285 targets; then, acting as the autopilot's gimbal manager
(sysid 1, compid 1), stream GIMBAL_DEVICE_SET_ATTITUDE at 20 Hz with the *legacy* flags
(ROLL_LOCK|PITCH_LOCK, + YAW_LOCK for lock) through pitch, yaw-follow, yaw-lock, pitch-rate, yaw-rate
and angle+rate stages, each checked within ±5°. The tester is the autopilot the simulation is run
behind (``sim --autopilot``): it alone may send the device setpoints, and, as MAVSDK's tester does, it
sends HEARTBEAT and AUTOPILOT_STATE_FOR_GIMBAL_DEVICE with ``time_boot_us = 0`` (a vehicle pointing
north).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest

from mavgimbal.link import euler_to_quat, quat_to_euler
from tests.conftest import stop_process
from tests.mavpeer import NAN, UdpPeer, m

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
D = math.pi / 180


def test_s52_mode_b_passes_the_gimbal_device_tester_stages(tmp_path):
    cfg = tmp_path / "device.yaml"
    cfg.write_text("protocol:\n  mode: device\n")
    tester = UdpPeer(1, 1)  # acts as autopilot + gimbal manager of system 1
    env = dict(os.environ, PYTHONPATH=ROOT)
    log = open(tmp_path / "sim.log", "w")  # noqa: SIM115 - closed in finally
    proc = subprocess.Popen([sys.executable, "-m", "mavgimbal", "-v", "sim", "--realtime", "--duration", "60",
                             "--json", "--config", str(cfg), "--autopilot", f"udpout:127.0.0.1:{tester.port}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=log, text=True)
    try:
        _stages(tester)
    except BaseException as exc:
        proc.terminate()
        proc.wait(timeout=10)
        log.close()
        raise AssertionError(f"{exc!r}; simulation log:\n{(tmp_path / 'sim.log').read_text()[-4000:]}") from exc
    finally:
        if not log.closed:
            log.close()
        stop_process(proc, 5)
        tester.close()


def _stages(tester: UdpPeer) -> None:
    got = tester.recv(8.0, "HEARTBEAT")
    hb = [x for x in got if x.get_type() == "HEARTBEAT"][-1]
    # stage: identity
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (1, 154, m.MAV_TYPE_GIMBAL)
    # the gimbal found us (udpout): we are the autopilot of system 1
    tester.send(m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, 4, 3))
    # stage: device information within 2 s
    tester.send(m.MAVLink_command_long_message(1, 154, 512, 0, 283, 0, 0, 0, 0, 0, 0))
    got = tester.recv(2.0, "GIMBAL_DEVICE_INFORMATION")
    info = [x for x in got if x.get_type() == "GIMBAL_DEVICE_INFORMATION"]
    assert info and info[0].get_srcComponent() == 154 and info[0].gimbal_device_id == 0
    st = [x for x in tester.recv(0.5) if x.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    assert st and all((x.target_system, x.target_component) == (0, 0) for x in st)
    assert all(x.gimbal_device_id == 0 for x in st)
    # mode B: never a manager
    tester.send(m.MAVLink_command_long_message(1, 154, 512, 0, 280, 0, 0, 0, 0, 0, 0))
    acks = [x for x in tester.recv(1.0, "COMMAND_ACK") if x.get_type() == "COMMAND_ACK"]
    assert acks and acks[-1].result == m.MAV_RESULT_UNSUPPORTED

    next_hb = [0.0]

    def stream(seconds: float, flags: int, q, rates=(NAN, NAN, NAN)) -> list:
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() >= next_hb[0]:
                next_hb[0] = time.monotonic() + 1.0
                tester.send(m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, 4, 3))
            tester.send(m.MAVLink_autopilot_state_for_gimbal_device_message(
                0, 0, 0, [1.0, 0.0, 0.0, 0.0], 0, NAN, NAN, NAN, 0, NAN, 0, 0, 0.0))
            tester.send(m.MAVLink_gimbal_device_set_attitude_message(1, 154, flags, list(q), *rates))
            out += [x for x in tester.recv(0.05) if x.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        return out

    def last_angles(statuses) -> tuple[float, float, int]:
        s = statuses[-1]
        _, p, y = quat_to_euler(s.q)
        return math.degrees(p), math.degrees(y), s.flags

    legacy, lock = 4 | 8, 4 | 8 | 16
    # stage: pitch
    for pitch in (-45.0, 15.0):
        p, y, flags = last_angles(stream(2.0, legacy, euler_to_quat(0, pitch * D, 0)))
        assert abs(p - pitch) < 5 and abs(y) < 5, (pitch, p, y)
        assert flags & 32  # reported in the vehicle frame (what ArduPilot needs)
    # stage: yaw follow
    for yaw in (-60.0, 45.0):
        p, y, _ = last_angles(stream(2.5, legacy, euler_to_quat(0, 0, yaw * D)))
        assert abs(y - yaw) < 5 and abs(p) < 5, (yaw, p, y)
    # stage: yaw lock (earth frame; the simulated vehicle points north, so the numbers agree)
    statuses = stream(2.5, lock, euler_to_quat(0, -10 * D, 30 * D))
    p, y, flags = last_angles(statuses)
    s = statuses[-1]
    earth = math.degrees(math.remainder(math.radians(y) + s.delta_yaw, 2 * math.pi))
    assert abs(p + 10) < 5 and abs(earth - 30) < 5 and flags & 16, (p, y, earth)
    # stage: pitch rate, yaw rate (q NaN, rates)
    stream(1.5, legacy, euler_to_quat(0, 0, 0))
    p0, y0, _ = last_angles(stream(0.3, legacy, [NAN] * 4, (NAN, 10 * D, NAN)))
    p1, _, _ = last_angles(stream(1.5, legacy, [NAN] * 4, (NAN, 10 * D, NAN)))
    assert 8 < p1 - p0 < 22, (p0, p1)
    _, y0, _ = last_angles(stream(0.3, legacy, [NAN] * 4, (NAN, NAN, -15 * D)))
    _, y1, _ = last_angles(stream(1.5, legacy, [NAN] * 4, (NAN, NAN, -15 * D)))
    assert -30 < y1 - y0 < -12, (y0, y1)
    # stage: angle and rate together, then the setpoint stream stops: attitude held, no jump
    p, y, _ = last_angles(stream(2.5, legacy, euler_to_quat(0, -20 * D, 10 * D), (NAN, NAN, NAN)))
    assert abs(p + 20) < 5 and abs(y - 10) < 5
    held = [x for x in tester.recv(1.0) if x.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    for s in held:
        _, hp, hy = quat_to_euler(s.q)
        assert abs(math.degrees(hp) + 20) < 5 and abs(math.degrees(hy) - 10) < 5
