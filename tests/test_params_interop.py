"""The parameter protocol against `mavgimbal sim --realtime` on loopback, as ground stations use it.

* pymavlink, the way MAVProxy fetches and sets (`param_fetch_all`, `MAVParmDict.mavset` with the
  parameter's type): every parameter with the right count and indices, a gain set and echoed, an
  out-of-range set refused with the value unchanged, MAV_CMD_PREFLIGHT_STORAGE, and after a restart of
  the simulation the stored value is back;
* MAVSDK's `param` plugin (the C++ MavlinkParameterClient) on the gimbal component: all parameters,
  float and int get/set, a refused set.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavgimbal.mavlink_dialect import mavlink as m
from mavgimbal.mavlink_dialect import mavutil
from mavgimbal.params import PARAMETER_KEYS
from tests.conftest import cli_env, free_udp_port, stop_process

pytestmark = [pytest.mark.network, pytest.mark.slow]
N = len(PARAMETER_KEYS)


def start_sim(port: int, cfg_file: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mavgimbal", "-q", "sim", "--realtime", "--duration", "120",
                             "--scenario", "still", "--config", str(cfg_file), "--gcs", f"udpout:127.0.0.1:{port}"],
                            env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def connect(port: int) -> mavutil.mavfile:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
    assert hb is not None and hb.get_srcComponent() == 154, "no heartbeat from the gimbal"
    conn.target_system, conn.target_component = hb.get_srcSystem(), 154
    return conn


def fetch_all(conn: mavutil.mavfile, timeout_s: float = 15.0) -> dict[str, object]:
    """param_fetch_all, then re-request missing indices by index (as MAVProxy's param module does)."""
    conn.param_fetch_start = 0  # pymavlink refuses a second fetch within 2 s
    conn.param_fetch_all()
    got: dict[int, object] = {}
    count = None
    end = time.monotonic() + timeout_s
    last_rx = time.monotonic()
    while time.monotonic() < end and (count is None or len(got) < count):
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if msg is None:
            if count is not None and time.monotonic() - last_rx > 1.0:
                for i in range(count):
                    if i not in got:
                        conn.mav.param_request_read_send(conn.target_system, 154, b"", i)
                last_rx = time.monotonic()
            continue
        last_rx = time.monotonic()
        count = msg.param_count
        got[msg.param_index] = msg
    assert count is not None and len(got) == count, (count, sorted(got))
    return {v.param_id: v for v in got.values()}


def wait_value(conn: mavutil.mavfile, name: str, timeout_s: float = 5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if msg is not None and msg.param_id == name:
            return msg
    raise AssertionError(f"no PARAM_VALUE for {name}")


def read(conn: mavutil.mavfile, name: str):
    for _ in range(3):
        conn.param_fetch_one(name)
        try:
            return wait_value(conn, name, 2.0)
        except AssertionError:
            continue
    raise AssertionError(f"{name} not read")


def test_fetch_set_refuse_store_restart_with_pymavlink(tmp_path: Path) -> None:
    from pymavlink.mavparm import MAVParmDict

    cfg_file = tmp_path / "gimbal.yaml"
    cfg_file.write_text("params:\n  file: gimbal.params.yaml\n")
    port = free_udp_port()
    proc = start_sim(port, cfg_file)
    conn = None
    try:
        conn = connect(port)
        params = fetch_all(conn)
        assert len(params) == N and set(params) == {k[0] for k in PARAMETER_KEYS}
        assert sorted(v.param_index for v in params.values()) == list(range(N))
        assert all(v.param_count == N for v in params.values())
        assert params["GMB_PITCH_RATE_P"].param_value == pytest.approx(0.8)

        conn.param_set_send("GMB_PITCH_RATE_P", 1.25)  # REAL32, as `param set` sends a float parameter
        assert wait_value(conn, "GMB_PITCH_RATE_P").param_value == pytest.approx(1.25)
        conn.param_set_send("GMB_PITCH_RATE_P", 50.0)  # above the maximum 20: refused, the old value echoed
        assert wait_value(conn, "GMB_PITCH_RATE_P").param_value == pytest.approx(1.25)
        assert read(conn, "GMB_PITCH_RATE_P").param_value == pytest.approx(1.25)
        # an INT32 the way MAVProxy sets it (mavset with the fetched type: bytewise)
        assert MAVParmDict().mavset(conn, "GMB_CTRL_DIV", 2, parm_type=m.MAV_PARAM_TYPE_INT32)
        v = read(conn, "GMB_CTRL_DIV")
        assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 2

        conn.mav.command_long_send(conn.target_system, 154, m.MAV_CMD_PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == m.MAV_CMD_PREFLIGHT_STORAGE
        assert ack.result == m.MAV_RESULT_ACCEPTED
        assert (tmp_path / "gimbal.params.yaml").exists()
    finally:
        if conn is not None:
            conn.close()
        stop_process(proc)

    # restart: the stored values are back
    proc = start_sim(port, cfg_file)
    conn = None
    try:
        conn = connect(port)
        assert read(conn, "GMB_PITCH_RATE_P").param_value == pytest.approx(1.25)
        v = read(conn, "GMB_CTRL_DIV")
        assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 2
    finally:
        if conn is not None:
            conn.close()
        stop_process(proc)


def test_mavsdk_param_plugin(tmp_path: Path) -> None:
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param, ParamError, ProtocolVersion

    cfg_file = tmp_path / "gimbal.yaml"
    cfg_file.write_text("{}\n")
    port = free_udp_port()
    proc = start_sim(port, cfg_file)
    sdk = param = None
    try:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = None
        end = time.monotonic() + 20
        while time.monotonic() < end and system is None:
            systems = sdk.get_systems()
            system = systems[0] if systems else None
            time.sleep(0.05)
        assert system is not None, "MAVSDK saw no system"
        param = Param(system)
        try:
            param.select_component(154, ProtocolVersion.V1)
        except ParamError as exc:
            # mavsdk 4.1's C binding reports UNKNOWN although the component is selected (the reads
            # below come from component 154: the system has no other)
            assert "UNKNOWN" in str(exc)
        all_params = param.get_all_params()
        names = [p.name for p in all_params.float_params] + [p.name for p in all_params.int_params]
        assert sorted(names) == sorted(k[0] for k in PARAMETER_KEYS)
        ints = {p.name: p.value for p in all_params.int_params}
        assert ints["GMB_CTRL_DIV"] == 1 and ints["GMB_FF_EN"] == 1
        assert param.get_param_float("GMB_PITCH_RATE_I") == pytest.approx(200.0)
        param.set_param_float("GMB_PITCH_RATE_I", 150.0)
        assert param.get_param_float("GMB_PITCH_RATE_I") == pytest.approx(150.0)
        param.set_param_int("GMB_CTRL_DIV", 3)
        assert param.get_param_int("GMB_CTRL_DIV") == 3
        with pytest.raises(ParamError):
            param.set_param_float("GMB_PITCH_RATE_I", 5000.0)  # above the maximum 2000: refused
        assert param.get_param_float("GMB_PITCH_RATE_I") == pytest.approx(150.0)
    finally:
        try:
            if param is not None:
                param.destroy()
            if sdk is not None:
                sdk.destroy()
        finally:
            stop_process(proc)
    assert mavsdk is not None
