"""Interoperability with MAVSDK (the `mavsdk` 4.x package: Python over MAVSDK's C++ core) against
`mavgimbal sim --realtime` on loopback — §14 statements 57 and 58 (mode A).

MAVSDK listens (``udpin://127.0.0.1:PORT``) where the simulation's ground-station link sends. The
gimbal must be listed (manager compid 154, device id 154, vendor/model from 283), and take_control,
set_angles (Once and Stream), set_angular_rates (Once and Stream), set_roi_location and
release_control must return SUCCESS and move the simulated gimbal; the attitude MAVSDK reports must
match the commanded angles within 2°.

Not applicable (documented, not testable here): §14.56 (QGroundControl's GUI), §14.59/60/61/63 (PX4 or
ArduPilot SITL and their consoles; our side of each is tested in test_protocol_*.py: mode B device
behaviour, PX4's MNT_MODE_OUT=3 client messages, and the -2 "release").
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import tempfile
import time

import pytest

from tests.conftest import RECOMMENDED_SERVICE_YAML, stop_process

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.gimbal import ControlMode, Gimbal, GimbalMode, SendMode  # noqa: E402

from tests.mavpeer import free_udp_port  # noqa: E402

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Session:
    def __init__(self) -> None:
        self.port = free_udp_port()
        env = dict(os.environ, PYTHONPATH=ROOT)
        # the README's service settings, which keep the real-time loop on time on a loaded machine
        fd, self.cfg = tempfile.mkstemp(suffix=".yaml")
        with os.fdopen(fd, "w") as f:
            f.write(RECOMMENDED_SERVICE_YAML)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mavgimbal", "-q", "sim", "--realtime", "--duration", "120",
             "--config", self.cfg, "--gcs", f"udpout:127.0.0.1:{self.port}"], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        # connect once the gimbal is up and sending (as a user starting MAVSDK next to a running gimbal)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", self.port))
            probe.settimeout(15.0)
            probe.recvfrom(65535)
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.t_connect = time.monotonic()
        self.sdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        self.system = None
        end = time.monotonic() + 15
        while time.monotonic() < end:
            systems = self.sdk.get_systems()
            if systems:
                self.system = systems[0]
                break
            time.sleep(0.05)
        assert self.system is not None, "MAVSDK saw no system"
        self.gimbal = Gimbal(self.system)
        self.listed_after_s: float | None = None
        self.items = []
        end = time.monotonic() + 10
        while time.monotonic() < end:
            self.items = self.gimbal.gimbal_list().gimbals
            if self.items:
                self.listed_after_s = time.monotonic() - self.t_connect
                break
            time.sleep(0.05)

    def close(self) -> None:
        try:
            self.gimbal.destroy()
            self.sdk.destroy()
        finally:
            stop_process(self.proc, 5)
            os.unlink(self.cfg)


@pytest.fixture(scope="module")
def s():
    session = Session()
    try:
        yield session
    finally:
        session.close()


def gid(s: Session) -> int:
    return s.items[0].gimbal_id


def attitude(s: Session):
    return s.gimbal.get_attitude(gid(s))


def settle_to(s: Session, pitch: float, yaw: float, north: bool = False, timeout: float = 4.0,
              tol: float = 2.0):
    """Wait until MAVSDK's reported attitude is within `tol` of (pitch, yaw); return the last one."""
    end = time.monotonic() + timeout
    e = None
    while time.monotonic() < end:
        a = attitude(s)
        e = a.euler_angle_north if north else a.euler_angle_forward
        if abs(e.pitch_deg - pitch) < tol and abs(math.remainder(e.yaw_deg - yaw, 360.0)) < tol:
            return e
        time.sleep(0.05)
    return e


def test_s57_gimbal_listed_with_manager_and_device_info(s):
    assert len(s.items) == 1, [str(i) for i in s.items]
    item = s.items[0]
    assert item.gimbal_manager_component_id == 154 and item.gimbal_device_id == 154
    assert item.vendor_name == "mavgimbal" and item.model_name == "2-axis IMU gimbal"
    assert s.listed_after_s is not None
    print(f"MAVSDK listed the gimbal {s.listed_after_s:.3f} s after connecting")
    # our HEARTBEAT comes every 0.2 s until MAVSDK speaks (link.discovery_heartbeat_hz), and MAVSDK
    # asks for the two information messages on it; the margin is for a loaded machine
    assert s.listed_after_s < 0.8
    assert s.system.has_gimbal() and 154 in s.system.component_ids()


def test_s58_take_control_and_set_angles_once(s):
    assert s.gimbal.take_control(gid(s), ControlMode.PRIMARY) == mavsdk.plugins.gimbal.GimbalResult.SUCCESS
    st = s.gimbal.get_control_status(gid(s))
    end = time.monotonic() + 2.0
    while time.monotonic() < end and st.sysid_primary_control != 245:
        time.sleep(0.1)
        st = s.gimbal.get_control_status(gid(s))
    assert (st.sysid_primary_control, st.compid_primary_control) == (245, 190)
    assert (st.sysid_secondary_control, st.compid_secondary_control) == (245, 190)
    s.gimbal.set_angles(gid(s), 0.0, -30.0, 25.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
    e = settle_to(s, -30.0, 25.0)
    assert abs(e.pitch_deg + 30.0) < 2.0 and abs(e.yaw_deg - 25.0) < 2.0, e
    assert abs(e.roll_deg) < 0.5


def test_s58_set_angles_stream(s):
    for i in range(25):  # 10 Hz for 2.5 s, a moving target
        s.gimbal.set_angles(gid(s), 0.0, -10.0 - i, -20.0 + i, GimbalMode.YAW_FOLLOW, SendMode.STREAM)
        time.sleep(0.1)
    e = settle_to(s, -34.0, 4.0)
    assert abs(e.pitch_deg + 34.0) < 2.0 and abs(e.yaw_deg - 4.0) < 2.0, e


def test_s58_set_angles_yaw_lock_reports_north(s):
    s.gimbal.set_angles(gid(s), 0.0, -15.0, 60.0, GimbalMode.YAW_LOCK, SendMode.ONCE)
    e = settle_to(s, -15.0, 60.0, north=True)  # the simulated vehicle points north: heading 0
    assert abs(e.pitch_deg + 15.0) < 2.0 and abs(math.remainder(e.yaw_deg - 60.0, 360)) < 2.0, e


def test_s58_set_angular_rates_once_and_stream(s):
    s.gimbal.set_angles(gid(s), 0.0, -20.0, 0.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
    settle_to(s, -20.0, 0.0)
    s.gimbal.set_angular_rates(gid(s), 0.0, 0.0, 15.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
    y0 = attitude(s).euler_angle_forward.yaw_deg
    time.sleep(1.0)
    y1 = attitude(s).euler_angle_forward.yaw_deg
    assert 8.0 < y1 - y0 < 22.0, (y0, y1)  # ~15°/s
    s.gimbal.set_angular_rates(gid(s), 0.0, 0.0, 0.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)
    time.sleep(0.3)
    p0 = attitude(s).euler_angle_forward.pitch_deg
    for _ in range(10):  # streamed: 10 Hz for 1 s
        s.gimbal.set_angular_rates(gid(s), 0.0, -10.0, 0.0, GimbalMode.YAW_FOLLOW, SendMode.STREAM)
        time.sleep(0.1)
    p1 = attitude(s).euler_angle_forward.pitch_deg
    assert -16.0 < p1 - p0 < -5.0, (p0, p1)
    time.sleep(1.6)  # not refreshed: the streamed rate stops after 1 s
    held = []
    for _ in range(6):  # 0.6 s: still turning at 10°/s would be 6°
        held.append(attitude(s).euler_angle_forward.pitch_deg)
        time.sleep(0.1)
    assert max(held) - min(held) < 2.5, held


def test_s58_set_roi_location(s):
    # the simulated vehicle hovers 20 m above home at 47.397742 N 8.545594 E: 100 m north at home height
    s.gimbal.set_roi_location(gid(s), 47.3986413, 8.545594, 0.0)
    e = settle_to(s, -11.3, 0.0, north=True)
    assert abs(e.pitch_deg + 11.3) < 2.0 and abs(math.remainder(e.yaw_deg, 360.0)) < 2.0, e


def test_s58_release_control(s):
    s.gimbal.release_control(gid(s))
    end = time.monotonic() + 2.0
    st = s.gimbal.get_control_status(gid(s))
    while time.monotonic() < end and st.sysid_primary_control != 0:
        time.sleep(0.1)
        st = s.gimbal.get_control_status(gid(s))
    assert (st.sysid_primary_control, st.compid_primary_control, st.sysid_secondary_control,
            st.compid_secondary_control) == (0, 0, 0, 0)
