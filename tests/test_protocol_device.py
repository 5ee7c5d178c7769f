"""§14 F (device information and attitude status, all modes) and G (device setpoints, mode B),
statements 40-51, against the pure state machine.

Statement 52 (MAVSDK's C++ ``gimbal_device_tester``, which the mavsdk Python package does not ship)
is covered by tests/test_device_tester.py, which replays the tester's stages against the running app
in mode B.
"""

from __future__ import annotations

import math

import pytest

from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode
from mavgimbal.rotations import euler_to_quat, quat_to_euler
from mavgimbal.types import GimbalDeviceError, SetpointMode, YawFrame
from tests.mavpeer import NAN, Peer, gimbal_state, m, of_type, on_wire

MODES = [ProtocolMode.STANDALONE, ProtocolMode.DEVICE, ProtocolMode.MANAGER_WITH_PX4_CLIENT]
MANAGER_MODES = [ProtocolMode.STANDALONE, ProtocolMode.MANAGER_WITH_PX4_CLIENT]
D = math.pi / 180
GCS = Peer(255, 190)
AP = Peer(1, 1)


def proto(mode, **kw) -> GimbalProtocol:
    return GimbalProtocol(mode=mode, own_system=1, own_component=154, **kw)


def status_of(p, state, t=1.0):
    out = p.tick(t, state)
    st = of_type(out, "GIMBAL_DEVICE_ATTITUDE_STATUS")
    return on_wire(st[0]) if st else None


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("enc", ["own_compid", "small_id"])
def test_s40_device_information(mode, enc):
    p = proto(mode, device_id_encoding=enc, vendor_name="mavgimbal", model_name="X" * 40)
    out = p.handle(GCS.long(512, 283), 1.0, "gcs")
    info = on_wire(of_type(out, "GIMBAL_DEVICE_INFORMATION")[0], 1, 154)
    assert info.get_srcComponent() == 154
    assert info.vendor_name == "mavgimbal" and info.vendor_name.isascii()
    assert info.model_name == "X" * 31  # at most 31 characters + NUL
    assert info.cap_flags == info.cap_flags2 & 0xFFFF and info.cap_flags2 != 0
    from mavgimbal import __version__
    assert info.firmware_version & 0xFF == int(__version__.split(".")[0])
    assert (info.firmware_version >> 8) & 0xFF == int(__version__.split(".")[1])
    assert info.pitch_min == pytest.approx(-90 * D, abs=1e-6) and info.yaw_max == pytest.approx(160 * D,
                                                                                               abs=1e-6)
    expected = 1 if (enc == "small_id" and mode is not ProtocolMode.DEVICE) else 0
    assert info.gimbal_device_id == expected


@pytest.mark.parametrize("mode", MODES)
def test_s41_attitude_status_10hz_broadcast_monotonic(mode):
    p = proto(mode)
    times, stamps = [], []
    for i in range(5000):
        t = i * 0.001
        for o in p.tick(t, gimbal_state(t_s=t)):
            if o.msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                assert o.link_name is None
                w = on_wire(o.msg)
                assert (w.target_system, w.target_component) == (0, 0)
                times.append(t)
                stamps.append(w.time_boot_ms)
    per = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(per) >= 48 and max(per) < 0.5 and all(abs(x - 0.1) < 0.002 for x in per)
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("enc", ["own_compid", "small_id"])
def test_s42_status_device_id(mode, enc):
    st = status_of(proto(mode, device_id_encoding=enc), gimbal_state())
    expected = 1 if (enc == "small_id" and mode is not ProtocolMode.DEVICE) else 0
    assert st.gimbal_device_id == expected <= 6


@pytest.mark.parametrize("mode", MODES)
def test_s43_flags(mode):
    p = proto(mode)
    st = status_of(p, gimbal_state(heading_deg=30.0))
    assert bool(st.flags & 32) != bool(st.flags & 64)
    assert st.flags & 12 == 12 and not st.flags & 16 and st.flags & 128
    st = status_of(p, gimbal_state(heading_deg=None), 1.2)
    assert not st.flags & 128 and st.flags & 32
    st = status_of(p, gimbal_state(yaw_frame=YawFrame.EARTH, heading_deg=30.0), 1.4)
    assert st.flags & 16 and bool(st.flags & 32) != bool(st.flags & 64)
    if mode is ProtocolMode.DEVICE:
        assert st.flags & 32  # behind ArduPilot: vehicle frame
    else:
        assert st.flags & 64
    st = status_of(p, gimbal_state(mode=SetpointMode.NEUTRAL), 1.6)
    assert st.flags & 2
    st = status_of(p, gimbal_state(mode=SetpointMode.RETRACT), 1.8)
    assert st.flags & 1 and not st.flags & 12


@pytest.mark.parametrize("mode", MODES)
def test_s44_quaternion(mode):
    p = proto(mode)
    st = status_of(p, gimbal_state(pitch_deg=-30.0, yaw_vehicle_deg=40.0, heading_deg=100.0))
    assert math.sqrt(sum(x * x for x in st.q)) == pytest.approx(1.0, abs=1e-3)
    roll, pitch, yaw = quat_to_euler(st.q)
    assert roll == pytest.approx(0.0, abs=0.5 * D)
    assert pitch == pytest.approx(-30 * D, abs=1e-5)
    assert yaw == pytest.approx(40 * D, abs=1e-5)  # vehicle frame (flags 32)
    st = status_of(p, gimbal_state(pitch_deg=-30.0, yaw_vehicle_deg=40.0, heading_deg=100.0,
                                   yaw_frame=YawFrame.EARTH), 1.2)
    _, _, yaw = quat_to_euler(st.q)
    if st.flags & 64:
        assert yaw == pytest.approx(140 * D, abs=1e-5)
    else:
        assert mode is ProtocolMode.DEVICE and yaw == pytest.approx(40 * D, abs=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_s45_rates_in_the_frame_of_q(mode):
    p = proto(mode)
    # camera turning at 0.3 rad/s (earth z), vehicle at 0.1 rad/s, heading 90°
    st = status_of(p, gimbal_state(heading_deg=90.0, heading_rate=0.1, rate=(0.0, 0.2, 0.3)))
    assert st.flags & 32
    assert st.angular_velocity_z == pytest.approx(0.2, abs=1e-6)  # relative to the vehicle
    assert st.angular_velocity_x == pytest.approx(0.2, abs=1e-6)  # earth y (east) = vehicle x at 90°
    assert st.angular_velocity_y == pytest.approx(0.0, abs=1e-6)
    st = status_of(p, gimbal_state(heading_deg=None, rate=(0.0, 0.2, 0.3)), 1.2)
    assert math.isnan(st.angular_velocity_z)


@pytest.mark.parametrize("mode", MODES)
def test_s46_delta_yaw(mode):
    p = proto(mode)
    st = status_of(p, gimbal_state(heading_deg=123.0, heading_rate=0.05))
    assert st.delta_yaw == pytest.approx(123 * D - 2 * math.pi * (123 > 180), abs=1e-5)
    assert st.delta_yaw_velocity == pytest.approx(0.05, abs=1e-6)
    st = status_of(p, gimbal_state(heading_deg=None), 1.2)
    assert math.isnan(st.delta_yaw) and math.isnan(st.delta_yaw_velocity)  # never pymavlink's 0


@pytest.mark.parametrize("mode", MODES)
def test_s47_failure_flags(mode):
    p = proto(mode)
    p.handle(AP.wire(m.MAVLink_gimbal_device_set_attitude_message(1, 154, 12, [1, 0, 0, 0], NAN, NAN,
                                                                  NAN)), 0.0, "autopilot")
    assert status_of(p, gimbal_state(), 0.0).failure_flags == 0
    for f in (GimbalDeviceError.MOTOR_ERROR, GimbalDeviceError.ENCODER_ERROR,
              GimbalDeviceError.POWER_ERROR, GimbalDeviceError.SOFTWARE_ERROR,
              GimbalDeviceError.COMMS_ERROR):
        p2 = proto(mode)
        p2.handle(AP.wire(m.MAVLink_gimbal_device_set_attitude_message(1, 154, 12, [1, 0, 0, 0], NAN,
                                                                       NAN, NAN)), 0.0, "autopilot")
        assert status_of(p2, gimbal_state(failure=f), 0.1).failure_flags == int(f)
    # NO_MANAGER: only in mode B, only after 5 s without 284
    q = proto(mode)
    t = 0.0
    flags = []
    while t < 8.0:
        st = status_of(q, gimbal_state(t_s=t), t)
        if st:
            flags.append((t, st.failure_flags & 512))
        t += 0.05
    if mode is ProtocolMode.DEVICE:
        assert all(f == 0 for tt, f in flags if tt <= 5.0)
        assert all(f == 512 for tt, f in flags if tt > 5.1)
        q.handle(AP.wire(m.MAVLink_gimbal_device_set_attitude_message(1, 154, 12, [1, 0, 0, 0], NAN, NAN,
                                                                      NAN)), 8.0, "autopilot")
        assert status_of(q, gimbal_state(), 8.2).failure_flags & 512 == 0
    else:
        assert all(f == 0 for _, f in flags)
        st = status_of(proto(mode), gimbal_state(failure=GimbalDeviceError.NO_MANAGER), 0.0)
        assert st.failure_flags == 0


# ---------------------------------------------------------------- G: mode B device setpoints


def dev_sp(peer, flags, q, rates=(NAN, NAN, NAN), target=(1, 154)):
    return peer.wire(m.MAVLink_gimbal_device_set_attitude_message(target[0], target[1], flags, list(q),
                                                                  *rates))


def test_s48_only_from_the_configured_manager():
    p = proto(ProtocolMode.DEVICE)
    q = euler_to_quat(0, -30 * D, 20 * D)
    for other in (Peer(1, 190), Peer(2, 1), Peer(255, 190), Peer(1, 191)):
        p.handle(dev_sp(other, 12, q), 1.0, "autopilot")
        assert p.setpoint.mode is SetpointMode.NEUTRAL
    p.handle(dev_sp(AP, 12, q), 1.0, "autopilot")
    assert p.setpoint.pitch_rad == pytest.approx(-30 * D, abs=1e-6)
    custom = proto(ProtocolMode.DEVICE, manager_component_id=191)
    custom.handle(dev_sp(AP, 12, q), 1.0, "autopilot")
    assert custom.setpoint.mode is SetpointMode.NEUTRAL
    custom.handle(dev_sp(Peer(1, 191), 12, q), 1.0, "autopilot")
    assert custom.setpoint.mode is SetpointMode.ANGLE


@pytest.mark.parametrize("flags,frame", [(0, YawFrame.VEHICLE), (12, YawFrame.VEHICLE),
                                         (28, YawFrame.EARTH), (12 | 32, YawFrame.VEHICLE),
                                         (12 | 64, YawFrame.EARTH), (28 | 32, YawFrame.VEHICLE),
                                         (28 | 64, YawFrame.EARTH)])
def test_s49_legacy_and_new_flags(flags, frame):
    p = proto(ProtocolMode.DEVICE)
    p.tick(0.5, gimbal_state(heading_deg=10.0))
    p.handle(dev_sp(AP, flags, euler_to_quat(0, -25 * D, 35 * D)), 1.0, "autopilot")
    sp = p.setpoint
    assert sp.mode is SetpointMode.ANGLE and sp.yaw_frame is frame
    assert sp.pitch_rad == pytest.approx(-25 * D, abs=1e-6)  # horizon-stabilised even with flags 0
    assert sp.yaw_rad == pytest.approx(35 * D, abs=1e-6)


def test_s50_rates_and_retract():
    p = proto(ProtocolMode.DEVICE)
    p.handle(dev_sp(AP, 12, [NAN] * 4, (NAN, 0.2, -0.1)), 1.0, "autopilot")
    sp = p.setpoint
    assert sp.mode is SetpointMode.RATE
    assert (sp.pitch_rate_rad_s, sp.yaw_rate_rad_s) == pytest.approx((0.2, -0.1))
    p.handle(dev_sp(AP, 1, [NAN] * 4, (0, 0, 0)), 1.1, "autopilot")
    assert p.setpoint.mode is SetpointMode.NEUTRAL  # no retract hardware: neutral
    r = proto(ProtocolMode.DEVICE, has_retract=True)
    r.handle(dev_sp(AP, 1, [NAN] * 4, (0, 0, 0)), 1.1, "autopilot")
    assert r.setpoint.mode is SetpointMode.RETRACT


def test_s51_setpoint_held_when_284_stops():
    p = proto(ProtocolMode.DEVICE)
    q = euler_to_quat(0, -30 * D, 20 * D)
    t = 0.0
    while t < 1.0:  # PX4 on a normal link: 5 Hz
        p.handle(dev_sp(AP, 12, q), t, "autopilot")
        p.tick(t, gimbal_state(t_s=t))
        t += 0.2
    sp = p.setpoint
    for i in range(100):  # 10 s without any 284
        p.tick(1.0 + i * 0.1, gimbal_state(t_s=1.0 + i * 0.1))
        assert p.setpoint is sp
    assert sp.mode is SetpointMode.ANGLE and sp.pitch_rad == pytest.approx(-30 * D, abs=1e-6)


def test_s51_rate_setpoints_survive_quarter_second_gaps():
    p = proto(ProtocolMode.DEVICE)
    t = 0.0
    while t < 3.0:
        p.handle(dev_sp(AP, 12, [NAN] * 4, (NAN, 0.2, NAN)), t, "autopilot")
        for k in range(5):
            p.tick(t + k * 0.05, gimbal_state(t_s=t))
            assert p.setpoint.pitch_rate_rad_s == pytest.approx(0.2)
        t += 0.25


def test_mode_b_ignores_manager_commands_and_streams():
    p = proto(ProtocolMode.DEVICE)
    for cmd in (1000, 1001, 195, 197):
        out = p.handle(GCS.long(cmd, 0, 0, 0, 0, 0, 0, 0), 1.0, "gcs")
        assert [o.msg.result for o in out] == [m.MAV_RESULT_UNSUPPORTED]
        assert p.handle(GCS.long(cmd, 0, target_component=0), 1.0, "gcs") == []
    p.handle(GCS.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, -0.5, 0, NAN, NAN)),
             1.0, "gcs")
    assert p.setpoint.mode is SetpointMode.NEUTRAL


def test_mode_b_rate_with_attitude_is_the_speed_limit():
    """§14 E 34 in every mode: 284 with a quaternion and finite rates goes to the attitude at the rate
    (MAVSDK's tester: "tilt down with 10 deg/s until 20 deg" is half-way after 1 s)."""
    from mavgimbal.setpoints import SetpointShaper

    p = proto(ProtocolMode.DEVICE)
    q = euler_to_quat(0, -20 * D, 0)
    sh = SetpointShaper(p.limits)
    t, dt = 0.0, 0.005
    p.handle(dev_sp(AP, 12, q, (NAN, -10 * D, NAN)), t, "autopilot")
    assert p.setpoint.mode is SetpointMode.ANGLE and p.setpoint.pitch_rate_rad_s == pytest.approx(-10 * D)
    while t < 1.0 - 1e-9:
        t += dt
        p.handle(dev_sp(AP, 12, q, (NAN, -10 * D, NAN)), t, "autopilot")
        sh.update(p.setpoint, t, dt, camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0,
                  frame_yaw_rad=0.0, heading_rad=0.0)
    assert sh.pitch_rad == pytest.approx(-10 * D, abs=0.3 * D)  # not -20: the rate limits the speed
    while t < 2.5:
        t += dt
        p.handle(dev_sp(AP, 12, q, (NAN, -10 * D, NAN)), t, "autopilot")
        sh.update(p.setpoint, t, dt, camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0,
                  frame_yaw_rad=0.0, heading_rad=0.0)
    assert sh.pitch_rad == pytest.approx(-20 * D, abs=1e-6)


def test_mode_b_manager_is_the_vehicle_the_vehicle_module_reports():
    from mavgimbal.types import VehicleState

    p = proto(ProtocolMode.DEVICE)
    p.set_vehicle(VehicleState(0.5, system_id=7, component_id=1, link_name="autopilot"))
    q = euler_to_quat(0, -30 * D, 20 * D)
    p.handle(dev_sp(AP, 12, q), 1.0, "autopilot")  # 1/1 is not the autopilot
    assert p.setpoint.mode is SetpointMode.NEUTRAL and p.counters["device_setpoints_ignored"] == 1
    p.handle(dev_sp(Peer(7, 1), 12, q, target=(0, 154)), 1.0, "autopilot")
    assert p.setpoint.pitch_rad == pytest.approx(-30 * D, abs=1e-6)


def test_mode_b_parameters_belong_to_the_manager_while_it_drives_the_gimbal():
    """While the autopilot's gimbal manager sends 284 (within no_manager_timeout_s), a PARAM_SET from
    anyone else would fight it: only the manager may configure; once it has gone quiet, anyone may."""
    p = proto(ProtocolMode.DEVICE)
    assert p.may_configure((GCS.sysid, GCS.compid), 0.5)  # nobody drives the gimbal yet
    p.handle(dev_sp(AP, 12, euler_to_quat(0, -30 * D, 0)), 1.0, "autopilot")
    assert not p.may_configure((GCS.sysid, GCS.compid), 1.5)
    assert p.may_configure((AP.sysid, AP.compid), 1.5)
    assert not p.may_configure((GCS.sysid, GCS.compid), 5.9)  # 4.9 s after the last 284: the manager still drives
    assert p.may_configure((GCS.sysid, GCS.compid), 6.2)  # 5.2 s: past the 5 s timeout, the manager is gone


@pytest.mark.parametrize("mode", MODES)
def test_unknown_heading_rate_is_reported_as_nan_not_as_a_number(mode):
    """A vehicle heading with a non-finite heading rate (autopilot sent NaN): the status still goes out,
    with the heading as delta_yaw and NaN for what depends on the rate (NaN = unknown, message spec)."""
    p = proto(mode)
    state = gimbal_state(heading_deg=40.0, heading_rate=NAN, rate=(0.0, 0.1, 0.3))
    st = status_of(p, state)
    assert st.flags & 32  # vehicle frame: z rate relative to the vehicle needs the heading rate
    assert st.delta_yaw == pytest.approx(40 * D, abs=1e-5)
    assert math.isnan(st.delta_yaw_velocity)
    assert math.isnan(st.angular_velocity_z)
    assert math.isfinite(st.angular_velocity_x) and math.isfinite(st.angular_velocity_y)
