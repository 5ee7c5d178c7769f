"""§14 C, D and E (manager information/status, control arbitration, setpoint semantics),
statements 19-39, against the pure state machine in modes A and C (mode B has no manager: statement
15 in test_protocol_commands.py checks that it never emits or answers manager messages).

Both device-id encodings are covered: E1 (advertise our compid 154) and E2 (advertise a small id).
"""

from __future__ import annotations

import math

import pytest

from mavgimbal.gimbal_protocol import GimbalProtocol, ProtocolMode, yaw_frame_from_flags
from mavgimbal.rotations import euler_to_quat
from mavgimbal.setpoints import SetpointShaper
from mavgimbal.types import (
    CarrierState,
    GimbalDeviceError,
    SetpointMode,
    VehiclePosition,
    VehicleState,
    YawFrame,
)
from tests.mavpeer import NAN, Peer, acks, gimbal_state, m, of_type, on_wire

MANAGER_MODES = [ProtocolMode.STANDALONE, ProtocolMode.MANAGER_WITH_PX4_CLIENT]
QGC = Peer(255, 190)
MAVSDK = Peer(245, 190)
OTHER = Peer(250, 191)
PX4 = Peer(1, 1)
D = math.pi / 180


def proto(mode=ProtocolMode.STANDALONE, **kw) -> GimbalProtocol:
    p = GimbalProtocol(mode=mode, own_system=1, own_component=154, **kw)
    p.tick(0.0, gimbal_state())
    return p


def result(out) -> int:
    a = acks(out)
    assert len(a) == 1
    return a[0].result


def status(p: GimbalProtocol, t: float = 5.0):
    return of_type(p.handle(QGC.long(512, 281), t, "gcs"), "GIMBAL_MANAGER_STATUS")[0]


# ---------------------------------------------------------------- C: information and status


@pytest.mark.parametrize("mode", MANAGER_MODES)
@pytest.mark.parametrize("enc,expected", [("own_compid", 154), ("small_id", 1)])
def test_s19_manager_information_device_id(mode, enc, expected):
    p = proto(mode, device_id_encoding=enc)
    info = of_type(p.handle(QGC.long(512, 280), 1.0, "gcs"), "GIMBAL_MANAGER_INFORMATION")[0]
    assert on_wire(info).gimbal_device_id == expected != 0
    assert on_wire(status(p)).gimbal_device_id == expected


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s20_manager_cap_flags(mode):
    info = of_type(proto(mode).handle(QGC.long(512, 280), 1.0, "gcs"), "GIMBAL_MANAGER_INFORMATION")[0]
    caps = info.cap_flags
    assert caps & 1954 == 1954
    assert caps & 4096  # earth-frame yaw is implemented (heading lock)
    assert caps & 131072  # ROI implemented
    assert not caps & (4 | 8 | 16 | 1)  # no roll axis/follow/lock, no retract
    no_extras = proto(mode, earth_frame_yaw=False, roi=False)
    caps = of_type(no_extras.handle(QGC.long(512, 280), 1.0, "gcs"), "GIMBAL_MANAGER_INFORMATION")[0]\
        .cap_flags
    assert not caps & (4096 | 131072 | 1024)
    with_retract = proto(mode, has_retract=True)
    caps = of_type(with_retract.handle(QGC.long(512, 280), 1.0, "gcs"),
                   "GIMBAL_MANAGER_INFORMATION")[0].cap_flags
    assert caps & 1


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s21_manager_limits_equal_device_limits_in_radians(mode):
    p = proto(mode, pitch_min_deg=-100.0, pitch_max_deg=20.0, yaw_min_deg=-150.0, yaw_max_deg=160.0)
    mi = on_wire(of_type(p.handle(QGC.long(512, 280), 1.0, "gcs"), "GIMBAL_MANAGER_INFORMATION")[0])
    di = on_wire(of_type(p.handle(QGC.long(512, 283), 1.0, "gcs"), "GIMBAL_DEVICE_INFORMATION")[0])
    assert mi.roll_min == mi.roll_max == 0.0
    assert mi.pitch_min == pytest.approx(-100 * D, abs=1e-6)
    assert mi.yaw_max == pytest.approx(160 * D, abs=1e-6)
    for f in ("pitch_min", "pitch_max", "yaw_min", "yaw_max"):
        assert getattr(mi, f) == getattr(di, f)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s22_manager_status_5hz_with_flags_and_control(mode):
    p = proto(mode)
    p.handle(QGC.long(1001, 255, 190, -1, -1, NAN, NAN, 154), 0.5, "gcs")
    p.handle(QGC.long(1000, -10, 0, NAN, NAN, 28 | 64, 0, 154), 0.5, "gcs")  # earth, locked
    times, msgs = [], []
    for i in range(3000):
        t = 1.0 + i * 0.001
        for o in p.tick(t, gimbal_state(t_s=t)):
            if o.msg.get_type() == "GIMBAL_MANAGER_STATUS":
                assert o.link_name is None  # broadcast on every link
                times.append(t)
                msgs.append(o.msg)
    per = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(per) >= 13 and all(abs(x - 0.2) < 0.04 for x in per), per
    s = on_wire(msgs[-1])
    assert s.gimbal_device_id == 154
    assert (s.primary_control_sysid, s.primary_control_compid) == (255, 190)
    assert (s.secondary_control_sysid, s.secondary_control_compid) == (0, 0)
    assert s.flags & (16 | 64) == 16 | 64 and s.flags & 12 == 12


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s23_control_change_emits_status_at_once(mode):
    p = proto(mode)
    out = p.handle(QGC.long(1001, 255, 190, -1, -1, NAN, NAN, 154), 1.0, "gcs")
    st = of_type(out, "GIMBAL_MANAGER_STATUS")
    assert len(st) == 1 and st[0].primary_control_sysid == 255
    assert [o.link_name for o in out if o.msg.get_type() == "GIMBAL_MANAGER_STATUS"] == [None]
    # no change -> no extra status
    out = p.handle(QGC.long(1001, 255, 190, -1, -1, NAN, NAN, 154), 1.1, "gcs")
    assert of_type(out, "GIMBAL_MANAGER_STATUS") == []


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s24_nobody_in_control_after_start(mode):
    p = GimbalProtocol(mode=mode, own_system=1)
    out = p.tick(0.0, gimbal_state())
    s = of_type(out, "GIMBAL_MANAGER_STATUS")[0]
    assert (s.primary_control_sysid, s.primary_control_compid, s.secondary_control_sysid,
            s.secondary_control_compid) == (0, 0, 0, 0)


# ---------------------------------------------------------------- D: arbitration


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s25_configure_fields(mode):
    p = proto(mode)
    assert result(p.handle(OTHER.long(1001, 7, 8, 9, 10, NAN, NAN, 0), 1.0, "gcs")) == 0
    assert (p.primary, p.secondary) == ((7, 8), (9, 10))
    assert result(p.handle(OTHER.long(1001, -1, -1, -2, -2, NAN, NAN, 0), 1.0, "gcs")) == 0
    assert (p.primary, p.secondary) == ((7, 8), (250, 191))
    # -3 clears only fields equal to the sender's ids
    assert result(p.handle(OTHER.long(1001, -3, -3, -3, -3, NAN, NAN, 0), 1.0, "gcs")) == 0
    assert (p.primary, p.secondary) == ((7, 8), (0, 0))
    assert result(p.handle(OTHER.long(1001, 0, 0, -1, -1, NAN, NAN, 0), 1.0, "gcs")) == 0
    assert p.primary == (0, 0)
    p.handle(OTHER.long(1001, 7, 8, 9, 10, NAN, NAN, 0), 1.0, "gcs")
    for bad in ((256, 1, -1, -1, NAN, NAN, 0), (-4, 1, -1, -1, NAN, NAN, 0), (1.5, 1, -1, -1, NAN, NAN, 0),
                (NAN, 1, -1, -1, NAN, NAN, 0), (float("inf"), 1, -1, -1, NAN, NAN, 0),
                (1, 1, -1, -1, NAN, NAN, 99)):
        assert result(p.handle(OTHER.long(1001, *bad), 1.0, "gcs")) == m.MAV_RESULT_DENIED, bad
        assert (p.primary, p.secondary) == ((7, 8), (9, 10))


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s26_qgc_acquire_and_release(mode):
    p = proto(mode)
    p.handle(MAVSDK.long(1001, -1, -1, 245, 190, NAN, NAN, 154), 1.0, "gcs")
    assert result(p.handle(QGC.long(1001, 255, 190, -1, -1, NAN, NAN, 154), 1.0, "gcs")) == 0
    s = status(p)
    assert (s.primary_control_sysid, s.primary_control_compid) == (255, 190)
    assert (s.secondary_control_sysid, s.secondary_control_compid) == (245, 190)  # unchanged
    assert result(p.handle(QGC.long(1001, -3, -3, -1, -1, NAN, NAN, 154), 1.0, "gcs")) == 0
    s = status(p)
    assert (s.primary_control_sysid, s.primary_control_compid) == (0, 0)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s27_mavsdk_take_and_release(mode):
    p = proto(mode)
    assert result(p.handle(MAVSDK.long(1001, 245, 190, 245, 190, NAN, NAN, 154), 1.0, "gcs")) == 0
    s = status(p)
    assert (s.primary_control_sysid, s.primary_control_compid, s.secondary_control_sysid,
            s.secondary_control_compid) == (245, 190, 245, 190)
    assert result(p.handle(MAVSDK.long(1001, -3, -3, -3, -3, NAN, NAN, 154), 1.0, "gcs")) == 0
    s = status(p)
    assert (s.primary_control_sysid, s.primary_control_compid, s.secondary_control_sysid,
            s.secondary_control_compid) == (0, 0, 0, 0)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s28_anyone_while_free_else_primary_or_secondary(mode):
    p = proto(mode)
    assert result(p.handle(OTHER.long(1000, -10, 0, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == 0
    assert p.setpoint.pitch_rad == pytest.approx(-10 * D)
    p.handle(QGC.long(1001, 255, 190, 245, 190, NAN, NAN, 0), 1.0, "gcs")
    assert result(p.handle(QGC.long(1000, -20, 0, NAN, NAN, 12, 0, 0), 1.1, "gcs")) == 0
    assert p.setpoint.pitch_rad == pytest.approx(-20 * D)
    assert result(p.handle(MAVSDK.long(1000, -25, 0, NAN, NAN, 12, 0, 0), 1.2, "gcs")) == 0
    assert p.setpoint.pitch_rad == pytest.approx(-25 * D)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s29_not_in_control_denied_and_streams_ignored(mode):
    p = proto(mode)
    p.handle(PX4.heartbeat(), 0.1, "autopilot")
    p.handle(PX4.wire(m.MAVLink_global_position_int_message(0, 473_977_000, 85_455_000, 500_000, 20_000,
                                                            0, 0, 0, 0)), 0.5, "autopilot")
    p.handle(QGC.long(1001, 255, 190, -1, -1, NAN, NAN, 0), 1.0, "gcs")
    p.handle(QGC.long(1000, -15, 5, NAN, NAN, 12, 0, 0), 1.0, "gcs")
    before = p.setpoint
    for cmd in (OTHER.long(1000, -40, 30, NAN, NAN, 12, 0, 0),
                OTHER.int_(195, 0, x=473_980_000, y=85_460_000, z=0, frame=3),
                OTHER.long(197)):
        assert result(p.handle(cmd, 1.1, "gcs")) == m.MAV_RESULT_DENIED
        assert p.setpoint == before and not p.roi_active
    assert p.counters["denied_not_in_control"] == 3  # the three commands, each counted once
    q = list(euler_to_quat(0, -0.5, 0.3))
    for msg in (m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, q, NAN, NAN, NAN),
                m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, -0.5, 0.3, NAN, NAN),
                m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, 12, 0, -0.5, 0.3, NAN, NAN)):
        assert p.handle(OTHER.wire(msg), 1.2, "gcs") == []
        assert p.setpoint == before


@pytest.mark.parametrize("mode", MANAGER_MODES)
@pytest.mark.parametrize("enc,adv", [("own_compid", 154), ("small_id", 1)])
def test_s30_device_id_filter(mode, enc, adv):
    p = proto(mode, device_id_encoding=enc)
    for dev in (0, NAN, adv):
        assert result(p.handle(QGC.long(1000, -10, 0, NAN, NAN, 12, 0, dev), 1.0, "gcs")) == 0
    before = p.setpoint
    for dev in (2 if adv == 1 else 1, 171, 155):
        assert result(p.handle(QGC.long(1000, -50, 0, NAN, NAN, 12, 0, dev), 1.0, "gcs")) == 2
        assert p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, dev, -0.9, 0,
                                                                               NAN, NAN)), 1.0, "gcs") == []
        assert p.setpoint == before
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, adv, -0.4, 0, NAN, NAN)),
             1.0, "gcs")
    assert p.setpoint.pitch_rad == pytest.approx(-0.4)


def test_mode_c_px4_minus2_release_and_mode_a_spec_reading():
    c = proto(ProtocolMode.MANAGER_WITH_PX4_CLIENT)
    a = proto(ProtocolMode.STANDALONE)
    for p in (a, c):
        p.handle(PX4.long(1001, 1, 1, -1, -1, NAN, NAN, 154), 1.0, "autopilot")
        assert p.primary == (1, 1)
        p.handle(PX4.long(1001, -2, -2, -1, -1, NAN, NAN, 154), 2.0, "autopilot")
    assert c.primary == (0, 0)  # PX4's "release"
    assert a.primary == (1, 1)  # the spec: -2 = the sender
    # -2 from someone who is not primary always means "the sender"
    c.handle(QGC.long(1001, -2, -2, -1, -1, NAN, NAN, 154), 3.0, "gcs")
    assert c.primary == (255, 190)


def test_mode_c_px4_client_streams_287_with_its_flags():
    p = proto(ProtocolMode.MANAGER_WITH_PX4_CLIENT)
    p.tick(0.1, gimbal_state(heading_deg=10.0))
    p.handle(PX4.long(1001, 1, 1, -1, -1, NAN, NAN, 154), 1.0, "autopilot")
    p.handle(PX4.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 8, 154, -0.3, 0.2, NAN, NAN)),
             1.1, "autopilot")
    sp = p.setpoint
    assert (sp.mode, sp.yaw_frame) == (SetpointMode.ANGLE, YawFrame.VEHICLE)
    assert sp.pitch_rad == pytest.approx(-0.3) and sp.yaw_rad == pytest.approx(0.2)
    p.handle(PX4.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 88, 154, -0.3, 2.0, NAN, NAN)),
             1.2, "autopilot")
    assert p.setpoint.yaw_frame is YawFrame.EARTH and p.setpoint.yaw_rad == pytest.approx(2.0)


# ---------------------------------------------------------------- E: setpoints


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s31_units(mode):
    p = proto(mode)
    p.handle(QGC.long(1000, -30, 20, NAN, NAN, 12, 0, 0), 1.0, "gcs")
    assert (p.setpoint.pitch_rad, p.setpoint.yaw_rad) == pytest.approx((-30 * D, 20 * D))
    p.handle(QGC.long(1000, NAN, NAN, 10, -5, 12, 0, 0), 1.0, "gcs")
    assert (p.setpoint.pitch_rate_rad_s, p.setpoint.yaw_rate_rad_s) == pytest.approx((10 * D, -5 * D))
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, -0.5, 0.25, NAN, NAN)),
             1.0, "gcs")
    assert (p.setpoint.pitch_rad, p.setpoint.yaw_rad) == pytest.approx((-0.5, 0.25))
    q = list(euler_to_quat(0.0, -0.4, 0.6))
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, q, NAN, NAN, NAN)),
             1.0, "gcs")
    assert (p.setpoint.pitch_rad, p.setpoint.yaw_rad) == pytest.approx((-0.4, 0.6), abs=1e-6)
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, [NAN] * 4, NAN, 0.1,
                                                                    -0.2)), 1.0, "gcs")
    assert (p.setpoint.pitch_rate_rad_s, p.setpoint.yaw_rate_rad_s) == pytest.approx((0.1, -0.2))
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, 12, 0, 1.0, -0.5, NAN,
                                                                          NAN)), 1.0, "gcs")
    assert p.setpoint.pitch_rad == pytest.approx(30 * D)  # +1 = pitch max
    assert p.setpoint.yaw_rad == pytest.approx(-80 * D)  # -0.5 of yaw min -160


@pytest.mark.parametrize("flags,expected", [(32, YawFrame.VEHICLE), (64, YawFrame.EARTH),
                                            (0, YawFrame.VEHICLE), (16, YawFrame.EARTH),
                                            (32 | 16, YawFrame.VEHICLE), (64 | 12, YawFrame.EARTH),
                                            (32 | 64, YawFrame.VEHICLE), (32 | 64 | 16, YawFrame.EARTH)])
def test_s32_frame_rules(flags, expected):
    assert yaw_frame_from_flags(flags) is expected
    p = proto()
    p.tick(0.5, gimbal_state(heading_deg=0.0))
    assert result(p.handle(QGC.long(1000, -5, 10, NAN, NAN, flags, 0, 0), 1.0, "gcs")) == 0
    assert p.setpoint.yaw_frame is expected


@pytest.mark.parametrize("mode", MANAGER_MODES)
@pytest.mark.parametrize("flags,frame", [(44, YawFrame.VEHICLE), (12, YawFrame.VEHICLE),
                                         (92, YawFrame.EARTH), (28, YawFrame.EARTH)])
def test_s33_test_vectors(mode, flags, frame):
    p = proto(mode)
    p.tick(0.5, gimbal_state(heading_deg=100.0))
    assert result(p.handle(QGC.long(1000, -30, 40, NAN, NAN, flags, 0, 0), 1.0, "gcs")) == 0
    sp = p.setpoint
    assert sp.mode is SetpointMode.ANGLE and sp.yaw_frame is frame
    assert sp.pitch_rad == pytest.approx(-30 * D)  # horizon-relative in all four cases
    assert sp.yaw_rad == pytest.approx(40 * D)  # 40° right of the nose, or heading 040° true


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s34_nan_combinations(mode):
    p = proto(mode)
    p.handle(QGC.long(1000, NAN, NAN, NAN, 15, 12, 0, 0), 1.0, "gcs")
    sp = p.setpoint
    assert sp.mode is SetpointMode.RATE and sp.yaw_rate_rad_s == pytest.approx(15 * D)
    assert sp.pitch_rate_rad_s == 0.0  # NaN rate ignored: no pitch motion
    p.handle(QGC.long(1000, -20, NAN, 5, NAN, 12, 0, 0), 1.0, "gcs")
    sp = p.setpoint
    assert sp.mode is SetpointMode.ANGLE and sp.pitch_rad == pytest.approx(-20 * D)
    assert sp.pitch_rate_rad_s == pytest.approx(5 * D) and sp.yaw_rad is None  # speed limit, yaw kept
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, [NAN] * 4, NAN, -0.1,
                                                                    NAN)), 1.0, "gcs")
    sp = p.setpoint
    assert sp.mode is SetpointMode.RATE and sp.pitch_rate_rad_s == pytest.approx(-0.1)
    assert sp.yaw_rate_rad_s == 0.0


@pytest.mark.parametrize("mode", MANAGER_MODES)
@pytest.mark.parametrize("kind", [282, 287, 288])
def test_s35_streamed_rates_expire_after_1s_and_zero_stops(mode, kind):
    """The protocol passes each refresh on with its time; the shaper (the one owner of expiry) takes a
    rate older than 1 s as 0 and stops, and a fresh explicit 0 stops at once."""
    p = proto(mode)
    sh = SetpointShaper(p.limits)
    clock = {"t": 1.0}

    def send(rate: float, t: float):
        if kind == 282:
            msg = m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, [NAN] * 4, NAN, rate, NAN)
        elif kind == 287:
            msg = m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, NAN, NAN, rate, NAN)
        else:
            msg = m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, 12, 0, NAN, NAN, rate, NAN)
        p.handle(QGC.wire(msg), t, "gcs")

    def run_to(t1: float, dt: float = 0.005):
        while clock["t"] < t1 - 1e-9:
            clock["t"] += dt
            sh.update(p.setpoint, clock["t"], dt, camera_pitch_rad=sh.pitch_rad, camera_yaw_vehicle_rad=0.0,
                      frame_pitch_rad=sh.pitch_rad, frame_yaw_rad=0.0, heading_rad=0.0)

    send(-0.3, 1.0)
    run_to(1.9)
    assert sh.pitch_rate_rad_s < -0.1 and not sh.rates_expired
    send(-0.3, 1.9)  # refresh
    assert p.setpoint.t_s == 1.9
    run_to(2.85)
    assert sh.pitch_rate_rad_s < -0.1 and not sh.rates_expired
    run_to(2.95)
    assert sh.rates_expired  # 1.05 s after the last refresh
    run_to(3.3)
    assert sh.pitch_rate_rad_s == pytest.approx(0.0, abs=1e-9)  # stopped (at the acceleration limit)
    send(-0.3, 3.3)
    run_to(3.6)
    assert sh.pitch_rate_rad_s < -0.1
    send(0.0, 3.6)  # explicit zero: stops at once
    assert p.setpoint.pitch_rate_rad_s == 0.0
    run_to(3.9)
    assert sh.pitch_rate_rad_s == pytest.approx(0.0, abs=1e-9) and not sh.rates_expired


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s36_clamped_with_limit_flags(mode):
    """The request goes on as asked; the shaper clamps it and raises the limit flag; 285 reports the
    flags of the gimbal's state (the stabilizer fills them from the shaper)."""
    p = proto(mode)
    sh = SetpointShaper(p.limits)

    def shaped(t: float):
        sh.update(p.setpoint, t, 0.01, camera_pitch_rad=0.0, camera_yaw_vehicle_rad=0.0, frame_pitch_rad=0.0,
                  frame_yaw_rad=0.0, heading_rad=0.0)
        return (GimbalDeviceError.AT_PITCH_LIMIT if sh.at_pitch_limit else GimbalDeviceError.NONE) | \
            (GimbalDeviceError.AT_YAW_LIMIT if sh.at_yaw_limit else GimbalDeviceError.NONE)

    p.handle(QGC.long(1000, -120, 0, NAN, NAN, 12, 0, 0), 1.0, "gcs")
    assert p.setpoint.pitch_rad == pytest.approx(-120 * D)  # what was asked
    flags = shaped(1.0)
    assert flags == GimbalDeviceError.AT_PITCH_LIMIT
    st = of_type(p.tick(1.1, gimbal_state(t_s=1.1, pitch_deg=-90, failure=flags)),
                 "GIMBAL_DEVICE_ATTITUDE_STATUS")[0]
    assert st.failure_flags == GimbalDeviceError.AT_PITCH_LIMIT
    p.handle(QGC.long(1000, -10, 175, NAN, NAN, 12, 0, 0), 1.2, "gcs")
    assert p.setpoint.yaw_rad == pytest.approx(175 * D)
    flags = shaped(1.2)
    assert flags == GimbalDeviceError.AT_YAW_LIMIT  # the limit is 160°
    st = of_type(p.tick(1.3, gimbal_state(t_s=1.3, failure=flags)), "GIMBAL_DEVICE_ATTITUDE_STATUS")[0]
    assert st.failure_flags == GimbalDeviceError.AT_YAW_LIMIT
    p.handle(QGC.long(1000, -10, 10, NAN, NAN, 12, 0, 0), 1.4, "gcs")
    assert shaped(1.4) == GimbalDeviceError.NONE
    st = of_type(p.tick(1.5, gimbal_state(t_s=1.5)), "GIMBAL_DEVICE_ATTITUDE_STATUS")[0]
    assert st.failure_flags == 0


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s37_yaw_wrapping(mode):
    p = proto(mode, yaw_min_deg=-180.0, yaw_max_deg=180.0)
    for yaw, expected in ((-180, -180), (270, -90), (359.5, -0.5), (90, 90)):
        assert result(p.handle(QGC.long(1000, 0, yaw, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == 0
        assert math.remainder(p.setpoint.yaw_rad - expected * D, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    before = p.setpoint
    for yaw in (360, 400, -181):
        assert result(p.handle(QGC.long(1000, 0, yaw, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == 2
        assert p.setpoint == before


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s38_neutral_and_retract(mode):
    p = proto(mode)
    assert result(p.handle(QGC.long(1000, -30, 40, NAN, NAN, 2 | 12, 0, 0), 1.0, "gcs")) == 0
    sp = p.setpoint
    assert (sp.mode, sp.pitch_rad, sp.yaw_rad, sp.yaw_frame) == (SetpointMode.NEUTRAL, 0.0, 0.0,
                                                                  YawFrame.VEHICLE)
    st = of_type(p.tick(1.1, gimbal_state(mode=SetpointMode.NEUTRAL)), "GIMBAL_DEVICE_ATTITUDE_STATUS")[0]
    assert st.flags & 2
    st = of_type(p.tick(1.3, gimbal_state(mode=SetpointMode.ANGLE)), "GIMBAL_DEVICE_ATTITUDE_STATUS")[0]
    assert not st.flags & 2
    assert result(p.handle(QGC.long(1000, 0, 0, NAN, NAN, 1, 0, 0), 1.4, "gcs")) == m.MAV_RESULT_DENIED
    assert p.setpoint is sp
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 1, 0, 0, 0, NAN, NAN)), 1.5,
             "gcs")
    assert p.setpoint is sp
    r = proto(mode, has_retract=True)
    assert result(r.handle(QGC.long(1000, 0, 0, NAN, NAN, 1, 0, 0), 1.4, "gcs")) == 0
    assert r.setpoint.mode is SetpointMode.RETRACT


def _vehicle(t: float, lat_deg: float = 47.3977) -> VehicleState:
    """The autopilot as the vehicle module publishes it: heading north, 500 m AMSL, 20 m above home (480 m)."""
    att = CarrierState(t, t, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, "ATTITUDE")
    return VehicleState(t, 1, 1, "autopilot", att, VehiclePosition(t, lat_deg, 8.5455, 500.0, 20.0))


def _with_position(p: GimbalProtocol, t: float = 0.5) -> None:
    p.set_vehicle(_vehicle(t))
    p.tick(t, gimbal_state(t_s=t, heading_deg=0.0))


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_s39_roi(mode):
    p = proto(mode)
    # without a vehicle position: temporarily rejected
    assert result(p.handle(QGC.int_(195, 0, x=473_986_000, y=85_455_000, z=0, frame=3), 0.4, "gcs")) == 1
    _with_position(p)
    p.handle(QGC.long(1000, -10, 5, NAN, NAN, 12, 0, 0), 0.6, "gcs")
    manual = p.setpoint
    # 100 m north, at home altitude (relative 0) = 20 m below: pitch atan(-20/100)
    assert result(p.handle(QGC.int_(195, 0, x=473_986_000, y=85_455_000, z=0.0, frame=3), 1.0, "gcs")) == 0
    dn = 0.0009 * D * 6378137.0
    sp = p.setpoint
    assert sp.yaw_frame is YawFrame.EARTH and sp.yaw_rad == pytest.approx(0.0, abs=1e-6)
    assert sp.pitch_rad == pytest.approx(math.atan2(-20.0, dn), abs=1e-4)
    # frame 6 = relative too; 0 and 5 = AMSL: 500 m AMSL target east = level
    assert result(p.handle(QGC.int_(195, 0, x=473_977_000, y=85_470_000, z=500.0, frame=0), 1.0, "gcs")) == 0
    assert p.setpoint.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
    assert p.setpoint.pitch_rad == pytest.approx(0.0, abs=1e-6)
    for frame in (5, 6):
        assert result(p.handle(QGC.int_(195, 0, x=473_986_000, y=85_455_000, z=480.0, frame=frame),
                               1.0, "gcs")) == 0
    for frame in (1, 10, 11):  # local / terrain frames
        assert result(p.handle(QGC.int_(195, 0, x=473_986_000, y=85_455_000, z=0, frame=frame),
                               1.0, "gcs")) == m.MAV_RESULT_DENIED
    # COMMAND_LONG: degrees and AMSL metres
    assert result(p.handle(QGC.long(195, 0, 0, 0, 0, 47.3977, 8.5470, 480.0), 1.0, "gcs")) == 0
    assert p.setpoint.yaw_rad == pytest.approx(math.pi / 2, abs=5e-3)  # float32 degrees: ~5 m
    assert p.setpoint.pitch_rad < 0
    assert p.roi_active
    # ROI_NONE returns to the manual setpoint
    assert result(p.handle(QGC.long(197, 0), 1.1, "gcs")) == 0
    assert not p.roi_active and p.setpoint == manual
    # bad coordinates change nothing
    for bad in ((0, 0, 0, 0, 91.0, 8.0, 0.0), (0, 0, 0, 0, NAN, 8.0, 0.0), (0, 0, 0, 0, 47.0, 8.0,
                                                                             float("inf"))):
        assert result(p.handle(QGC.long(195, *bad), 1.2, "gcs")) == m.MAV_RESULT_DENIED
        assert p.setpoint == manual
    # ROI not implemented -> unsupported
    q = proto(mode, roi=False)
    assert result(q.handle(QGC.long(195, 0, 0, 0, 0, 47.0, 8.0, 0.0), 1.0, "gcs")) == m.MAV_RESULT_UNSUPPORTED
    assert result(q.handle(QGC.long(197, 0), 1.0, "gcs")) == m.MAV_RESULT_UNSUPPORTED


def test_roi_follows_the_vehicle_as_it_moves():
    p = proto()
    _with_position(p)
    p.handle(QGC.int_(195, 0, x=473_986_000, y=85_455_000, z=20.0, frame=3), 1.0, "gcs")  # 100 m N
    assert p.setpoint.yaw_rad == pytest.approx(0.0, abs=1e-6)
    # the vehicle flies 200 m north, past the ROI: now it is behind
    p.set_vehicle(_vehicle(1.5, lat_deg=47.3995))
    p.tick(1.6, gimbal_state(t_s=1.6))
    assert abs(p.setpoint.yaw_rad) == pytest.approx(math.pi, abs=1e-6)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_bad_input_changes_nothing(mode):
    """NaN, infinity and out-of-range parameters: the right MAV_RESULT and no state change."""
    p = proto(mode)
    p.handle(QGC.long(1000, -10, 5, NAN, NAN, 12, 0, 0), 1.0, "gcs")
    sp = p.setpoint
    inf = float("inf")
    for params in ((inf, 0, NAN, NAN, 12, 0, 0), (0, -inf, NAN, NAN, 12, 0, 0), (0, 0, inf, NAN, 12, 0, 0),
                   (181, 0, NAN, NAN, 12, 0, 0), (-181, 0, NAN, NAN, 12, 0, 0), (0, 0, NAN, NAN, -1, 0, 0),
                   (0, 0, NAN, NAN, 1.5, 0, 0), (0, 0, NAN, NAN, 2**33, 0, 0),
                   (NAN, NAN, NAN, NAN, 12, 0, 0)):
        assert result(p.handle(QGC.long(1000, *params), 2.0, "gcs")) == m.MAV_RESULT_DENIED, params
        assert p.setpoint is sp
    for msg in (m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, inf, 0, NAN, NAN),
                m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, 4.0, 0, NAN, NAN),
                m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 12, 0, NAN, NAN, inf, NAN),
                m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, [2.0, 0, 0, 0], NAN, NAN, NAN),
                m.MAVLink_gimbal_manager_set_attitude_message(1, 154, 12, 0, [inf, 0, 0, 0], NAN, NAN, NAN),
                m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, 12, 0, 1.5, 0, NAN, NAN)):
        p.handle(QGC.wire(msg), 2.0, "gcs")
        assert p.setpoint is sp
    # rates beyond the maximum are accepted as asked; the shaper moves at most at its fastest rate
    assert result(p.handle(QGC.long(1000, NAN, NAN, 1000, NAN, 12, 0, 0), 2.0, "gcs")) == 0
    assert p.setpoint.pitch_rate_rad_s == pytest.approx(1000 * D)
    sh = SetpointShaper(p.limits)
    for i in range(100):
        sh.update(p.setpoint, 2.0 + i * 0.005, 0.005, camera_pitch_rad=-0.5, camera_yaw_vehicle_rad=0.0,
                  frame_pitch_rad=-0.5, frame_yaw_rad=0.0, heading_rad=0.0)
    assert sh.pitch_rate_rad_s <= 90 * D + 1e-9


def test_earth_frame_yaw_without_heading_is_temporarily_rejected():
    p = proto()
    p.tick(0.5, gimbal_state(heading_deg=None))
    before = p.setpoint
    assert result(p.handle(QGC.long(1000, -10, 40, NAN, NAN, 28, 0, 0), 1.0, "gcs")) == \
        m.MAV_RESULT_TEMPORARILY_REJECTED
    assert p.setpoint is before
    # vehicle-frame yaw still works
    assert result(p.handle(QGC.long(1000, -10, 40, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == 0


def test_s62_second_manager_warning_at_most_every_10s(caplog):
    p = proto()
    ap = Peer(1, 1)
    msg = m.MAVLink_gimbal_manager_status_message(0, 12, 154, 0, 0, 0, 0)
    dev = m.MAVLink_gimbal_device_set_attitude_message(1, 154, 12, [1, 0, 0, 0], NAN, NAN, NAN)
    with caplog.at_level("WARNING", logger="mavgimbal.protocol"):
        for i in range(100):  # 20 s of 5 Hz
            p.handle(ap.wire(msg if i % 2 else dev), 1.0 + i * 0.2, "autopilot")
    warnings = [r for r in caplog.records if "second gimbal manager" in r.getMessage()]
    assert 2 <= len(warnings) <= 3
    assert p.setpoint.mode is SetpointMode.NEUTRAL  # 284 not executed by a manager
    # a status about another device is no warning
    q = proto()
    q.handle(ap.wire(m.MAVLink_gimbal_manager_status_message(0, 12, 1, 0, 0, 0, 0)), 1.0, "autopilot")
    assert q.warnings == []



def _params():
    from hypothesis import strategies as st

    special = st.sampled_from([NAN, float("inf"), -float("inf"), 0.0, -1.0, -2.0, -3.0, 154.0, 1e9, -1e9,
                               255.0, 256.0, 0.5])
    return st.lists(st.one_of(special, st.floats(-1e6, 1e6, width=32)), min_size=7, max_size=7)


def test_random_commands_never_raise_and_rejected_ones_change_nothing():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    cmds = st.sampled_from([512, 511, 510, 1000, 1001, 195, 197, 196, 204, 205, 31000])

    @settings(max_examples=400, deadline=None)
    @given(cmds, _params(), st.booleans(), st.sampled_from([0, 154, 155]),
           st.sampled_from(list(MANAGER_MODES) + [ProtocolMode.DEVICE]))
    def check(cmd, params, as_int, tcomp, mode):
        p = GimbalProtocol(mode=mode, own_system=1)
        p.tick(0.5, gimbal_state(t_s=0.5))
        p.handle(PX4.wire(m.MAVLink_global_position_int_message(0, 473_977_000, 85_455_000, 500_000,
                                                                20_000, 0, 0, 0, 0)), 0.5, "autopilot")
        p.handle(MAVSDK.long(1001, 245, 190, -1, -1, NAN, NAN, 0), 0.6, "gcs")
        before = (p.setpoint, p.primary, p.secondary, dict(p.interval_us), p.roi_active)
        sender = QGC if params[0] > 0 else MAVSDK
        if as_int:
            x = 0 if not math.isfinite(params[4]) else int(max(-2**31, min(2**31 - 1, params[4])))
            y = 0 if not math.isfinite(params[5]) else int(max(-2**31, min(2**31 - 1, params[5])))
            msg = sender.int_(cmd, *params[:4], x=x, y=y, z=params[6], frame=int(abs(x)) % 12,
                              target_component=tcomp)
        else:
            msg = sender.long(cmd, *params, target_component=tcomp)
        out = p.handle(msg, 1.0, "gcs")
        a = acks(out)
        assert len(a) <= 1
        if tcomp == 155:
            assert out == []
        if tcomp == 154:
            assert len(a) == 1  # addressed: always exactly one answer
        if not a or a[0].result != m.MAV_RESULT_ACCEPTED:
            assert (p.setpoint, p.primary, p.secondary, dict(p.interval_us), p.roi_active) == before
        for o in out:  # everything we answer encodes
            on_wire(o.msg)

    check()


def test_random_streamed_setpoints_never_raise():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from tests.mavpeer import Peer as _Peer

    f = st.one_of(st.sampled_from([NAN, float("inf"), -float("inf"), 0.0, 1.0, -1.0, 7.0]),
                  st.floats(-10, 10, width=32))

    @settings(max_examples=300, deadline=None)
    @given(st.sampled_from([282, 284, 287, 288]), st.integers(0, 2**16 - 1), st.lists(f, min_size=7, max_size=7),
           st.sampled_from([0, 1, 154, 200]), st.sampled_from(list(MANAGER_MODES) + [ProtocolMode.DEVICE]))
    def check(kind, flags, v, dev, mode):
        p = GimbalProtocol(mode=mode, own_system=1)
        p.tick(0.5, gimbal_state(t_s=0.5))
        sender = _Peer(1, 1) if kind == 284 else QGC
        if kind == 282:
            msg = m.MAVLink_gimbal_manager_set_attitude_message(1, 154, flags, dev, v[:4], v[4], v[5], v[6])
        elif kind == 284:
            msg = m.MAVLink_gimbal_device_set_attitude_message(1, 154, flags, v[:4], v[4], v[5], v[6])
        elif kind == 287:
            msg = m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, flags, dev, *v[:4])
        else:
            msg = m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, flags, dev, *v[:4])
        assert p.handle(sender.wire(msg), 1.0, "gcs") == []
        sp = p.setpoint
        for x in (sp.pitch_rad, sp.yaw_rad, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s):
            assert x is None or math.isfinite(x)  # nothing non-finite ever reaches the stabilizer
        if sp.pitch_rad is not None and kind in (282, 284):
            assert abs(sp.pitch_rad) <= math.pi / 2 + 1e-9  # an attitude quaternion's pitch
        # the protocol passes on what was requested (SET_PITCHYAW's pitch may be any finite angle); the
        # shaper, the one owner of the limits, keeps the reference within them
        sh = SetpointShaper(p.limits)
        dt = 1.0 / 819.2  # the control cycle
        tol = p.limits.pitch_max_accel_rad_s2 * dt * dt  # the shaper's one-step discretisation bound
        for k in range(1000):
            sh.update(sp, 1.0 + dt * k, dt, camera_pitch_rad=sh.pitch_rad, camera_yaw_vehicle_rad=0.0,
                      frame_pitch_rad=sh.pitch_rad, frame_yaw_rad=0.0, heading_rad=0.0)
            assert p.limits.pitch_min_rad - tol <= sh.pitch_rad <= p.limits.pitch_max_rad + tol
        for o in p.tick(1.1, gimbal_state(t_s=1.1)):
            on_wire(o.msg)

    check()


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_configure_refuses_identities_that_cannot_exist(mode):
    """(0, 190) or (42, 0) names no sender: accepting it would lock every real one out of control."""
    p = proto(mode)
    for params in ((0, 190, -1, -1), (42, 0, -1, -1), (-1, -1, 0, 5), (-1, -1, 9, 0)):
        out = p.handle(QGC.long(1001, *params, NAN, NAN, 0), 1.0, "gcs")
        assert result(out) == m.MAV_RESULT_DENIED, params
        assert (p.primary, p.secondary) == ((0, 0), (0, 0))
    assert result(p.handle(QGC.long(1001, 255, 190, 0, 0, NAN, NAN, 0), 1.0, "gcs")) == 0
    assert p.primary == (255, 190)
    assert result(p.handle(QGC.long(1001, 0, 0, -1, -1, NAN, NAN, 0), 1.0, "gcs")) == 0  # no one
    assert p.primary == (0, 0)


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_pitchyaw_accepts_the_ends_of_its_pitch_range(mode):
    """MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW param 1: pitch in degrees, -180 to 180, both ends included
    (common.xml); the mechanical limits are the shaper's business, not a reason to deny."""
    for pitch in (180.0, -180.0):
        p = proto(mode)
        assert result(p.handle(QGC.long(1000, pitch, 0, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == \
            m.MAV_RESULT_ACCEPTED, pitch
        assert abs(p.setpoint.pitch_rad) == pytest.approx(math.pi)
    p = proto(mode)
    assert result(p.handle(QGC.long(1000, 180.01, 0, NAN, NAN, 12, 0, 0), 1.0, "gcs")) == \
        m.MAV_RESULT_DENIED


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_the_ack_counter_counts_the_acks_on_the_wire(mode):
    """counters["acks"] is what a diagnostics reader compares with the COMMAND_ACKs a ground station saw:
    one per answered command, accepted, denied or unsupported alike."""
    p = proto(mode)
    sent = 0
    for params in ((1000, -10, 5, NAN, NAN, 12, 0, 0), (1000, 500, 0, NAN, NAN, 12, 0, 0), (31999,),
                   (512, 280), (1000, -20, 0, NAN, NAN, 12, 0, 0)):
        sent += len(acks(p.handle(QGC.long(*params), 1.0, "gcs")))
    assert sent == 5
    assert p.counters["acks"] == sent


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_manual_control_downwards_is_a_share_of_the_lowest_pitch(mode):
    """GIMBAL_MANAGER_SET_MANUAL_CONTROL pitch -1..1 (unitless, negative: down): -0.5 is half-way down to
    the pitch minimum (-90°), -1 all the way."""
    p = proto(mode)
    for share, deg in ((-0.5, -45.0), (-1.0, -90.0)):
        p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_manual_control_message(1, 154, 12, 0, share, NAN, NAN,
                                                                              NAN)), 1.0, "gcs")
        assert p.setpoint.pitch_rad == pytest.approx(deg * D), share


def test_the_gimbal_starts_neutral_looking_forward_and_level():
    p = GimbalProtocol(mode=ProtocolMode.STANDALONE, own_system=1, own_component=154)
    sp = p.setpoint
    assert sp.mode is SetpointMode.NEUTRAL and (sp.pitch_rad, sp.yaw_rad) == (0.0, 0.0)


def test_limits_that_cannot_be_are_refused_naming_the_stabilizer_keys():
    """The protocol advertises the stabilizer's mechanical limits: a minimum not below its maximum is a
    config error naming the stabilizer's key (where the user set it)."""
    from mavgimbal.schema import ConfigError

    with pytest.raises(ConfigError) as err:
        GimbalProtocol(mode=ProtocolMode.STANDALONE, own_system=1, own_component=154, pitch_min_deg=0.0,
                       pitch_max_deg=0.0)
    assert err.value.problems[0].startswith("stabilizer.pitch_min_deg: must be below pitch_max_deg")


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_a_new_status_rate_set_by_parameter_applies_at_once(mode):
    """PARAM_SET of the status rate (apply_config): the attitude status goes out at the new rate from
    then on, 20 Hz = every 50 ms; the manager status keeps its own 5 Hz."""
    p = proto(mode)
    p.apply_config({"status_rate_hz": 20.0})
    times, manager = [], []
    for i in range(1000):
        t = 1.0 + i * 0.001
        for o in p.tick(t, gimbal_state(t_s=t)):
            if o.msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
                times.append(t)
            elif o.msg.get_type() == "GIMBAL_MANAGER_STATUS":
                manager.append(t)
    per = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(per) >= 18 and all(abs(x - 0.05) < 0.002 for x in per), per
    assert 4 <= len(manager) <= 6


@pytest.mark.parametrize("mode", MANAGER_MODES)
def test_commands_for_others_and_unknown_ones_are_counted_once(mode):
    """Diagnostics: a command or a streamed setpoint addressed to another component is not ours (counted,
    not answered, not applied); a command we do not implement is answered UNSUPPORTED and counted."""
    p = proto(mode)
    assert p.handle(QGC.long(1000, -10, 0, NAN, NAN, 12, 0, 0, target_component=100), 1.0, "gcs") == []
    assert p.counters["not_for_us"] == 1
    assert result(p.handle(QGC.long(31999), 1.0, "gcs")) == m.MAV_RESULT_UNSUPPORTED
    assert p.counters["unsupported"] == 1
    before = p.setpoint
    p.handle(QGC.wire(m.MAVLink_gimbal_manager_set_pitchyaw_message(1, 100, 12, 0, -0.5, 0.0, NAN, NAN)), 1.0,
             "gcs")  # a stream for another gimbal manager (component 100)
    assert p.setpoint is before and p.counters["not_for_us"] == 2
