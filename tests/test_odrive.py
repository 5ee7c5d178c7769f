"""ODrive backend against the simulated ODrive on its ASCII line: protocol bytes, start-up, feedback,
states, every injected fault ending in failure flags and idle or held motors, the byte budget."""

from __future__ import annotations

import math
import random

import pytest

from mavgimbal import config
from mavgimbal.clock import SimClock
from mavgimbal.motors import MotorCommand, MotorState, budget_text, make_motor_output, validate
from mavgimbal.motors.odrive import (
    AxisError,
    OdriveAxis,
    OdriveOutput,
    OdriveParams,
    Phase,
    checksum,
    decode_reply,
    encode_line,
    failure_flags_of,
    line_budget,
)
from mavgimbal.schema import ConfigError
from mavgimbal.types import GimbalDeviceError
from sitl.motion import CarrierTruth
from sitl.odrive import CLOSED_LOOP, IDLE, TwinAxis, TwinAxisConfig, odrive_on_pipe
from sitl.plant import GimbalPlant

DT = 1.0 / 819.2
STILL = CarrierTruth(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
DRIVE = MotorCommand(MotorState.DRIVE, math.radians(10.0), math.radians(-20.0))


class Rig:
    """Backend + simulated board + plant, stepped like the lockstep simulation."""

    def __init__(self, params: OdriveParams | None = None, **board: object) -> None:
        self.clock = SimClock()
        self.board, self.line = odrive_on_pipe(seed=1, clock=self.clock, **board)  # type: ignore[arg-type]
        self.plant = GimbalPlant()
        p = params or OdriveParams()
        self.board.attach(self.plant, p.pitch.axis, p.yaw.axis)
        self.out = OdriveOutput(p, self.clock, self.line)
        self.t = 0.0

    def run(self, cmd: MotorCommand, seconds: float, app: bool = True) -> None:
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            self.clock.advance_to(self.t)
            self.board.service()
            self.plant.step(DT, STILL)
            if app:
                self.out.command(cmd)

    def states(self) -> list[int]:
        return [a.current_state for a in self.board.axes]


def talk(board: object, line: bytes, t: float = 0.0) -> bytes:
    board_end = board.transport  # type: ignore[attr-defined]
    host = board_end.peer
    host.write(line)
    board.service(t)  # type: ignore[attr-defined]
    return host.read()


# ---------------------------------------------------------------- the line, byte by byte


def test_checksum_is_the_xor_of_the_bytes_before_the_star():
    assert checksum(b"f 0") == ord("f") ^ ord(" ") ^ ord("0")
    assert encode_line("f 0", True) == b"f 0*%d\n" % (ord("f") ^ ord(" ") ^ ord("0"))
    assert encode_line("u 1", False) == b"u 1\n"
    good = b"0.500000 0.000000*%d" % checksum(b"0.500000 0.000000")
    assert decode_reply(good, True) == "0.500000 0.000000"
    assert decode_reply(good[:-1] + b"9", True) is None and decode_reply(b"no checksum", True) is None


def test_the_firmware_numbers_are_the_same_in_the_backend_and_the_board():
    # odrive-interface.yaml (0.5.x) numbers enums and flag bits in the order listed: AxisState Undefined,
    # Idle (1), ..., ClosedLoopControl (8); MotorType Gimbal {value: 2}; ControlMode Voltage, Torque,
    # Velocity (2), Position; InputMode Inactive, Passthrough (1); Axis.error InvalidState bit 0,
    # MotorFailed 6, EncoderFailed 8, ControllerFailed 9, WatchdogTimerExpired 11, HomingWithoutEndstop
    # {bit: 17}, OverTemp 18; Motor.error CurrentLimitViolation {bit: 12}; Encoder.error AbsSpiComFail bit 7;
    # Controller.error Overspeed bit 0.
    from mavgimbal.motors import odrive as backend
    from sitl import odrive as board
    assert backend.AXIS_STATE_IDLE == board.IDLE == 1
    assert backend.AXIS_STATE_CLOSED_LOOP_CONTROL == board.CLOSED_LOOP == 8
    assert backend.MOTOR_TYPE_GIMBAL == board.MOTOR_TYPE_GIMBAL == 2
    assert backend.CONTROL_MODE_VELOCITY_CONTROL == board.CONTROL_MODE_VELOCITY == 2
    assert (board.CONTROL_MODE_TORQUE, board.CONTROL_MODE_POSITION) == (1, 3)
    assert backend.INPUT_MODE_PASSTHROUGH == board.INPUT_MODE_PASSTHROUGH == 1
    assert [e.value for e in AxisError] == [1 << b for b in (*range(15), 17, 18)]
    assert AxisError.INVALID_STATE == board.AXIS_ERROR_INVALID_STATE == 0x1
    assert AxisError.MOTOR_FAILED == board.AXIS_ERROR_MOTOR_FAILED == 0x40
    assert AxisError.ENCODER_FAILED == board.AXIS_ERROR_ENCODER_FAILED == 0x100
    assert AxisError.WATCHDOG_TIMER_EXPIRED == board.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED == 0x800
    assert AxisError.CONTROLLER_FAILED == board.AXIS_ERROR_CONTROLLER_FAILED == 0x200
    assert backend.ControllerError.OVERSPEED == board.CONTROLLER_ERROR_OVERSPEED == 0x1
    assert backend.MotorError.CURRENT_LIMIT_VIOLATION == board.MOTOR_ERROR_CURRENT_LIMIT_VIOLATION == 0x1000
    assert [e.value for e in backend.MotorError][:11] == [1 << b for b in range(11)]
    assert [e.value for e in backend.EncoderError] == [1 << b for b in range(9)]
    assert backend.EncoderError.ABS_SPI_COM_FAIL == board.ENCODER_ERROR_ABS_SPI_COM_FAIL == 0x80
    assert [e.value for e in backend.ControllerError] == [1 << b for b in range(6)]
    # ascii_protocol.cpp: MAX_LINE_LENGTH 256, a property's reply formatted into `char response[10]`
    assert board.MAX_LINE_LENGTH == 256 and board.PROPERTY_REPLY_BYTES == 10
    assert board._fmt_float(12.3456789) == "12.345679" and board._fmt_float(-1234.5) == "-1234.500"


def test_board_speaks_the_ascii_protocol():
    board, _ = odrive_on_pipe()
    assert talk(board, b"r fw_version_minor\n") == b"5\r\n"
    reply = talk(board, encode_line("r fw_version_major", True))
    assert decode_reply(reply.rstrip(b"\r\n"), True) == "0"  # a checksummed request gets a checksummed reply
    assert talk(board, b"r fw_version_major*1\n") == b""  # wrong checksum: dropped without a reply
    assert talk(board, b"x 1\n") == b"unknown command\r\n"
    assert talk(board, b"r axis0.nothing\n") == b"invalid property\r\n"
    assert talk(board, b"w axis0.current_state 8\n") == b"not implemented\r\n"  # read-only
    assert talk(board, b"v 7 1.0\n") == b"invalid motor 7\r\n"
    assert talk(board, b"v 0\n") == b"invalid command format\r\n"
    assert talk(board, b"f 1 ; comment\n") == b"0.000000 0.000000\r\n"
    assert talk(board, b"v 0 " + b"1" * 300 + b"\nf 0!") == b"0.000000 0.000000\r\n"  # too long: dropped
    assert talk(board, b"w axis0.config.watchdog_timeout 0.25\rr axis0.config.watchdog_timeout\r") == b"0.250000\r\n"
    board.axes[0].error = 0x800
    assert talk(board, b"sc\nr axis0.error\n") == b"0\r\n"


def test_closed_loop_is_refused_when_not_calibrated():
    board, _ = odrive_on_pipe(axes=(TwinAxisConfig(is_calibrated=False), TwinAxisConfig()))
    assert talk(board, b"w axis0.requested_state 8\nr axis0.current_state\nr axis0.error\n") == b"1\r\n1\r\n"


def _board_state(board: object) -> list[tuple[object, ...]]:
    return [(a.input_vel, a.input_torque, a.control_mode, a.last_feed_s, a.current_state, a.error)
            for a in board.axes]  # type: ignore[attr-defined]


def test_the_board_answers_the_same_to_a_chunk_whole_or_byte_by_byte():
    # the lines a batch repeats take short ways through the board's parser: they must end where the
    # general parser (which a line split across reads goes through) does, for good and bad lines alike
    lines = [encode_line("v 0 0.12500", True), encode_line("v 1 -0.25000", True), encode_line("f 0", True),
             encode_line("f 1", True), encode_line("r axis1.error", True), encode_line("u 1", True),
             encode_line("v 0 0.5 0.01", True), b"v 1 0.3\n", b"v 0 0.1 ; note\n", encode_line("v 0 x", True),
             b"v 1 0.75000*1\n", encode_line("v 3 0.1", True), b"f 1\n", encode_line("r vbus_voltage", True),
             b"v 1 0.62500*0%d\n" % checksum(b"v 1 0.62500"),  # a good checksum written with a leading zero
             encode_line("r axis0.error", True)]
    whole, _ = odrive_on_pipe()
    split, _ = odrive_on_pipe()
    for board in (whole, split):
        board.axes[0].pos_estimate, board.axes[1].vel_estimate = 0.3125, -0.046875
        board.axes[1].error = 0x800
    t = 1.0
    for error in (0x800, 0, 0x800):  # again and again: from the second time the repeated lines are known
        for board in (whole, split):
            board.axes[0].error = error  # (the reply to a repeated read follows the value)
        for line in [b"".join(lines), *lines]:  # all at once, then one by one (each at its own time)
            t += 0.01
            replies = talk(whole, line, t)
            assert replies == b"".join(talk(split, line[i:i + 1], t) for i in range(len(line)))
            assert _board_state(whole) == _board_state(split) and whole.counters == split.counters
    assert whole.counters["bad_checksum"] == 6  # one bad line, sent 3 x 2 times
    assert whole.axes[1].input_vel == 0.625
    assert talk(whole, encode_line("v 3 0.1", True)) == b"invalid motor 3*%d\r\n" % checksum(b"invalid motor 3")


def test_a_watchdog_switched_on_later_runs_out_on_time():
    board, _ = odrive_on_pipe()
    board.service(5.0)  # no watchdog enabled: none can run out
    talk(board, b"w axis0.config.watchdog_timeout 0.05\nw axis0.config.enable_watchdog 1\nu 0\n", 10.0)
    board.service(10.04)
    assert board.axes[0].error == 0
    board.service(10.06)
    assert board.axes[0].error == AxisError.WATCHDOG_TIMER_EXPIRED and board.axes[0].current_state == IDLE
    axis = board.axes[1]  # set directly, not through the line: the board's next check is due at once
    axis.watchdog_timeout, axis.enable_watchdog = 0.01, True
    board.service(10.061)
    assert axis.error == AxisError.WATCHDOG_TIMER_EXPIRED


def test_the_backend_reads_a_batch_the_same_whole_or_split_across_reads():
    # a batch that arrives whole takes a short way; split, it goes line by line: the same end, also for
    # feedback that is not finite (kept out) or huge
    odd = []
    for bodies in ((b"-inf 0.500000", b"0.125000 0.000000"), (b"0.125000 0.000000", b"-nan 0.000000"),
                   (b"1e308 1e308", b"0.125000 0.000000")):
        replies = b"".join(b"%s*%d\r\n" % (body, checksum(body)) for body in bodies) + b"0*48\r\n"
        seen = []
        for cut in (None, 9):
            rig = Rig()
            rig.run(DRIVE, 0.5)
            for part in ((replies,) if cut is None else (replies[:cut], replies[cut:])):
                rig.line.inbox += part
                rig.out._receive(rig.clock.now_s())
            seen.append((rig.out.joint_angles_rad(), rig.out._pos_turns, dict(rig.out.counters)))
        assert seen[0] == seen[1]
        odd.append(seen[0][1])
    assert odd[0][1] == odd[1][0] == 0.125 and odd[2] == [1e308, 0.125]
    replies = b"".join(b"%s*%d\r\n" % (body, checksum(body)) for body in (b"0.250000 -0.125000", b"-0.500000 0.062500"))
    replies += b"0*48\r\n"
    seen = []
    for cut in (None, 9, 30):
        rig = Rig()
        rig.run(DRIVE, 0.5)
        now = rig.clock.now_s()
        for part in ((replies,) if cut is None else (replies[:cut], replies[cut:])):
            rig.line.inbox += part
            rig.out._receive(now)
        seen.append((rig.out.joint_angles_rad(), rig.out.joint_rates_rad_s(), dict(rig.out.counters)))
    assert seen[0] == seen[1] == seen[2]
    assert seen[0][0] == pytest.approx((0.25 * 2 * math.pi, -0.5 * 2 * math.pi))
    # a good checksum written with a leading zero, a wrong one: the whole batch's short way declines both,
    # the line-by-line check takes the first and drops the second
    for ck_text, batches, bad in ((b"0%d", 1, 0), (b"%d1", 0, 1)):
        rig = Rig()
        rig.run(DRIVE, 0.5)
        before = dict(rig.out.counters)
        body = b"0.250000 -0.125000"
        rig.line.inbox += b"%s*%s\r\n" % (body, ck_text % checksum(body)) + replies[replies.index(b"\r\n") + 2:]
        rig.out._receive(rig.clock.now_s())
        assert rig.out.counters["batches"] - before["batches"] == batches
        assert rig.out.counters["bad_checksum"] - before["bad_checksum"] == bad
        if batches:
            assert rig.out.joint_angles_rad() == seen[0][0]


def test_a_configuration_written_over_the_line_reaches_the_velocity_loop():
    # the loop derives its constants once per configuration: a write through the property tree renews them
    board, _ = odrive_on_pipe()
    written = board.axes[0]
    written.joint_rate(0.0, 0.0, 2.5e-4, 0.0, DT)  # (constants of the default configuration derived)
    talk(board, b"w axis0.controller.config.vel_gain 0.9\nw axis0.motor.config.current_lim 1.5\n"
                b"w axis0.controller.config.vel_limit 0.8\nw axis0.controller.config.vel_integrator_gain 20\n"
                b"w axis0.encoder.config.cpr 4096\nw axis0.requested_state 8\nv 0 0.7\n")
    fresh = TwinAxis(TwinAxisConfig(vel_gain=0.9, current_lim=1.5, vel_limit=0.8, vel_integrator_gain=20.0,
                                    cpr=4096))
    default = TwinAxis(TwinAxisConfig())
    for axis in (fresh, default):
        axis.request(CLOSED_LOOP)
        axis.control_mode, axis.input_vel = 2, 0.7
    runs = []
    for axis in (written, fresh, default):
        rate, angle, seen = 0.0, 0.0, []
        for _ in range(200):
            rate = axis.joint_rate(rate, angle, 2.5e-4, 0.5, DT)
            angle += DT * rate
            seen.append((rate, axis.torque_nm, axis.integrator_nm, axis.pos_estimate))
        runs.append(seen)
    assert runs[0] == runs[1]  # bit for bit
    assert runs[0] != runs[2]


# ---------------------------------------------------------------- start-up, feedback, states


def test_starts_up_into_closed_loop_and_reads_joint_angles_from_the_encoders():
    # encoders mounted reversed and offset: the configured direction and zero offset undo that
    boards = (TwinAxisConfig(encoder_direction=-1, encoder_offset_turns=0.3),
              TwinAxisConfig(vel_gain=1.45, vel_integrator_gain=91.0, encoder_offset_turns=-2.0))
    params = OdriveParams(pitch=OdriveAxis(0, -1, 0.3), yaw=OdriveAxis(1, 1, -2.0))
    rig = Rig(params, axes=boards)
    rig.run(DRIVE, 2.0)
    rig.run(MotorCommand(MotorState.HOLD), 0.3)
    assert rig.out.phase is Phase.RUNNING and rig.out.firmware == "0.5.6"
    assert rig.states() == [CLOSED_LOOP, CLOSED_LOOP]
    assert rig.out.failure_flags() == GimbalDeviceError.NONE
    lsb = 2.0 * math.pi / 16384
    pitch, yaw = rig.out.joint_angles_rad()
    # joints from the encoders (the plant), not from the commands
    assert pitch == pytest.approx(rig.plant.pitch_rad, abs=3 * lsb) and yaw == pytest.approx(rig.plant.yaw_rad,
                                                                                                 abs=3 * lsb)
    assert math.degrees(rig.plant.pitch_rad) == pytest.approx(10.0 * 2.0, abs=2.0)  # it did move at 10°/s
    assert math.degrees(rig.plant.yaw_rad) == pytest.approx(-20.0 * 2.0, abs=4.0)
    assert rig.out.counters["desync"] == 0 and rig.out.counters["batches"] > 700


def test_off_idles_the_axes_and_drive_enters_closed_loop_again():
    rig = Rig()
    rig.run(DRIVE, 0.5)
    assert rig.out.driving() is True
    rig.run(MotorCommand(MotorState.OFF), 0.3)
    assert rig.states() == [IDLE, IDLE] and rig.out.failure_flags() == GimbalDeviceError.NONE  # watchdog fed
    assert rig.out.driving() is False  # a bool: the onboard log records it as one
    rig.run(MotorCommand(MotorState.HOLD), 0.3)
    assert rig.states() == [CLOSED_LOOP, CLOSED_LOOP] and rig.out.driving() is True
    before = rig.plant.pitch_rad
    rig.run(MotorCommand(MotorState.HOLD), 0.5)
    assert rig.plant.pitch_rad == pytest.approx(before, abs=math.radians(0.2))  # held
    rig.run(MotorCommand(MotorState.NEUTRAL), 2.0)
    assert abs(rig.plant.pitch_rad) < math.radians(0.5)
    rig.out.close()
    rig.run(MotorCommand(MotorState.HOLD), 0.01, app=False)
    assert rig.states() == [IDLE, IDLE]


@pytest.mark.parametrize(("board", "flag", "words"), [
    ({"axes": (TwinAxisConfig(is_calibrated=False), TwinAxisConfig())}, GimbalDeviceError.MOTOR_ERROR,
     "is_calibrated"),
    ({"axes": (TwinAxisConfig(), TwinAxisConfig(motor_type=0))}, GimbalDeviceError.SOFTWARE_ERROR,
     "motor_type is 0, expected 2"),
    ({"firmware": (0, 6, 10)}, GimbalDeviceError.SOFTWARE_ERROR, "firmware 0.6.10"),
])
def test_start_up_checks_fail_into_flags_with_idle_axes(board, flag, words):
    rig = Rig(**board)
    rig.run(DRIVE, 1.0)
    assert rig.out.phase is Phase.FAULT and flag in rig.out.failure_flags() and words in rig.out.reason
    assert rig.states() == [IDLE, IDLE]


# ---------------------------------------------------------------- faults in closed loop


@pytest.mark.parametrize(("inject", "flag"), [
    (lambda b: b.inject_encoder_error(0), GimbalDeviceError.ENCODER_ERROR),
    (lambda b: b.inject_overcurrent(1), GimbalDeviceError.MOTOR_ERROR),
])
def test_a_driver_error_in_closed_loop_latches_flags_and_idles_both_axes(inject, flag):
    rig = Rig()
    rig.run(DRIVE, 0.5)
    inject(rig.board)
    rig.run(DRIVE, 0.5)
    assert rig.out.phase is Phase.FAULT and flag in rig.out.failure_flags()
    assert rig.states() == [IDLE, IDLE]
    rig.run(DRIVE, 0.5)  # latched: the app's commands do not bring it back
    assert rig.states() == [IDLE, IDLE] and rig.out.joint_angles_rad() is not None


def test_a_stalled_host_trips_the_watchdog_into_comms_error():
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.run(DRIVE, 0.3, app=False)  # the control loop stalls for longer than the watchdog timeout
    assert rig.states() == [IDLE, IDLE]
    rig.run(DRIVE, 0.3)
    assert GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags() and "WATCHDOG" in rig.out.reason
    assert rig.states() == [IDLE, IDLE]


def test_a_silent_line_is_comms_error_and_the_board_idles_then_it_recovers():
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.silent = True
    rig.run(DRIVE, 0.5)
    assert rig.out.phase is Phase.LOST and GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags()
    assert rig.states() == [IDLE, IDLE]  # the board's watchdog: nothing came through
    # the last report no longer describes the joints: no angles or rates rather than stale ones as fresh
    assert rig.out.joint_angles_rad() is None and rig.out.joint_rates_rad_s() is None
    rig.board.silent = False
    rig.run(DRIVE, 1.5)
    assert rig.out.phase is Phase.RUNNING and rig.out.failure_flags() == GimbalDeviceError.NONE
    assert rig.out.joint_angles_rad() is not None and rig.out.joint_rates_rad_s() is not None
    assert rig.states() == [CLOSED_LOOP, CLOSED_LOOP] and rig.out.counters["restarts"] >= 1


def test_an_unplugged_line_is_comms_error_and_a_replug_resumes():
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.disconnect()
    rig.run(DRIVE, 0.7)
    assert GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags() and rig.states() == [IDLE, IDLE]
    rig.board.reconnect()
    rig.run(DRIVE, 1.5)
    assert rig.out.phase is Phase.RUNNING and rig.states() == [CLOSED_LOOP, CLOSED_LOOP]


def test_a_garbled_line_costs_batches_not_the_loop_and_a_dead_one_ends_idle():
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.garble_share = 0.2
    rig.run(DRIVE, 1.0)
    c = rig.out.counters
    assert c["bad_checksum"] + c["desync"] > 0 and rig.board.counters["bad_checksum"] > 0
    assert rig.out.joint_angles_rad() is not None
    rig.board.garble_share = 1.0  # nothing gets through intact
    rig.run(DRIVE, 1.0)
    assert GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags() and rig.states() == [IDLE, IDLE]


def test_error_bits_map_to_gimbal_device_flags():
    assert failure_flags_of(AxisError.ENCODER_FAILED, encoder_error=0x80) == GimbalDeviceError.ENCODER_ERROR
    assert failure_flags_of(AxisError.MOTOR_FAILED, motor_error=0x1000) == GimbalDeviceError.MOTOR_ERROR
    assert failure_flags_of(AxisError.DC_BUS_UNDER_VOLTAGE) == GimbalDeviceError.POWER_ERROR
    assert failure_flags_of(AxisError.WATCHDOG_TIMER_EXPIRED) == GimbalDeviceError.COMMS_ERROR
    assert failure_flags_of(AxisError.ESTOP_REQUESTED) == GimbalDeviceError.SOFTWARE_ERROR


# ---------------------------------------------------------------- config and the byte budget


def test_the_default_command_rate_fits_usb_and_a_921600_uart():
    cfg = config.default_config()["motors"]
    assert cfg["backend"] == "odrive"
    od = cfg["odrive"]
    for line in ("usb", "uart"):
        od["line"] = line
        b = line_budget(od)
        assert b.use <= od["max_line_use"] and b.max_rate_hz > od["command_rate_hz"]
    assert "ODrive UART 921600 baud: 409.6 Hz" in budget_text(cfg)
    assert validate(cfg, config.default_config()) == []


def test_a_rate_the_line_cannot_carry_is_a_config_error_naming_keys(tmp_path):
    f = tmp_path / "slow.yaml"
    f.write_text("motors:\n  odrive:\n    line: uart\n    baud: 115200\n")
    with pytest.raises(ConfigError) as err:
        config.load(f)
    text = str(err.value)
    assert "motors.odrive.command_rate_hz" in text and "motors.odrive.baud" in text and "at most" in text
    f.write_text("motors:\n  odrive:\n    line: uart\n    baud: 115200\n    command_rate_hz: 51.2\n")
    assert config.load(f)["motors"]["odrive"]["command_rate_hz"] == 51.2


def test_the_factory_needs_the_line_for_an_odrive():
    from mavgimbal.motors import MotorLineMissing

    cfg = config.default_config()["motors"]
    with pytest.raises(MotorLineMissing, match="motors.odrive.port"):
        make_motor_output(cfg, SimClock())
    _, line = odrive_on_pipe()
    assert isinstance(make_motor_output(cfg, SimClock(), transport=line), OdriveOutput)


# ---------------------------------------------------------------- in the simulation (the default path)


def _run(sim, seconds: float) -> None:
    from sitl.simulation import SAMPLE_PERIOD_S

    clock = sim.clock
    for _ in range(int(round(seconds / SAMPLE_PERIOD_S))):
        t = clock.now_s() + SAMPLE_PERIOD_S
        clock.advance_to(t)
        sim.step(t, SAMPLE_PERIOD_S)


def test_the_simulation_runs_the_odrive_backend_over_its_line_and_reports_it():
    from sitl.simulation import SimOptions, Simulation

    sim = Simulation(SimOptions(scenario="sway", duration_s=3.0))
    summary = sim.run()
    motors = summary["motors"]
    assert motors["backend"] == "odrive" and motors["command_rate_hz"] == 409.6 and motors["phase"] == "running"
    assert motors["counters"]["batches"] > 1000 and motors["counters"]["desync"] == 0
    assert summary["los_error_deg"]["pitch"]["rms"] < 1.0


def test_in_the_simulation_a_driver_fault_reaches_the_gimbal_flags_and_a_dead_imu_idles_the_axes():
    from sitl.simulation import SimOptions, Simulation

    sim = Simulation(SimOptions(scenario="sway", duration_s=10.0))
    _run(sim, 1.0)
    sim.motor_twin.inject_encoder_error(1)
    _run(sim, 0.2)
    assert GimbalDeviceError.ENCODER_ERROR in sim.app.state().failure_flags
    assert [a.current_state for a in sim.motor_twin.axes] == [IDLE, IDLE]

    sim = Simulation(SimOptions(scenario="sway", duration_s=10.0))
    _run(sim, 1.0)
    sim.sensor.inject_fault(stall=True)
    _run(sim, 0.5)
    assert [a.current_state for a in sim.motor_twin.axes] == [CLOSED_LOOP, CLOSED_LOOP]  # held at first
    _run(sim, 1.0)
    assert [a.current_state for a in sim.motor_twin.axes] == [IDLE, IDLE]
    assert sim.app.state().failure_flags != GimbalDeviceError.NONE


def test_a_clean_start_is_one_start():
    rig = Rig()
    rig.run(DRIVE, 1.0)
    assert rig.out.counters["restarts"] == 0 and rig.out.failure_flags() == GimbalDeviceError.NONE


def test_the_folded_checksum_is_the_byte_by_byte_xor_at_every_length():
    from functools import reduce
    from operator import xor

    from mavgimbal.motors import odrive as backend
    from sitl import odrive as twin
    rng = random.Random(7)
    for n in range(0, 70):
        for _ in range(50):
            body = bytes(rng.randrange(256) for _ in range(n))
            other = bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
            assert twin._fold_checksum(body) == reduce(xor, body, 0)
            assert backend._checksum_pair(body, other) == (reduce(xor, body, 0), reduce(xor, other, 0))
            assert backend._checksum_pair(other, body) == (reduce(xor, other, 0), reduce(xor, body, 0))


def test_a_report_is_carried_forward_by_its_velocity_for_at_most_10_ms():
    # Hand-worked from one feedback reply (pitch: direction −1, zero 0.25 turn; yaw: +1, zero −2 turns).
    # A report describes the joints when its request went out; carried forward by the reported velocity,
    # it describes them now. Only up to 10 ms (four command periods at the default 409.6 Hz): a reply
    # older than that is a late one or a stalled line, whose velocity no longer predicts the joint.
    from mavgimbal.link import MemoryTransport
    clock = SimClock()
    params = OdriveParams(pitch=OdriveAxis(0, -1, 0.25), yaw=OdriveAxis(1, 1, -2.0))
    out = OdriveOutput(params, clock, MemoryTransport())
    assert out.joint_angles_rad() is None  # nothing reported yet
    out._pos_turns, out._vel_turns = [0.30, -0.30], [0.5, -0.5]
    for age_s, pitch_turns, yaw_turns in ((0.0, -0.050, 1.700),  # −(0.30 − 0.25); 1 · (−0.30 + 2)
                                          (0.004, -0.052, 1.698),  # 0.5 turn/s · 4 ms = 0.002 turn
                                          (0.010, -0.055, 1.695),
                                          (0.5, -0.055, 1.695),  # not 0.25 turn further: held at 10 ms
                                          (-0.003, -0.050, 1.700)):  # a report from the future: not carried back
        out._feedback_t_s = clock.now_s() - age_s
        pitch, yaw = out.joint_angles_rad()
        assert pitch == pytest.approx(pitch_turns * 2.0 * math.pi, abs=1e-12), age_s
        assert yaw == pytest.approx(yaw_turns * 2.0 * math.pi, abs=1e-12), age_s
    assert out.joint_rates_rad_s() == pytest.approx((-0.5 * 2.0 * math.pi, -0.5 * 2.0 * math.pi))


def test_joint_angles_track_the_moving_plant_within_an_encoder_count_and_a_command_period():
    # the backend's angles against the plant's truth while both joints turn (10 and −20 °/s commanded)
    rig = Rig(OdriveParams(pitch=OdriveAxis(0, -1, 0.3), yaw=OdriveAxis(1, 1, -2.0)),
              axes=(TwinAxisConfig(encoder_direction=-1, encoder_offset_turns=0.3),
                    TwinAxisConfig(vel_gain=1.45, vel_integrator_gain=91.0, encoder_offset_turns=-2.0)))
    rig.run(DRIVE, 1.0)
    lsb = 2.0 * math.pi / 16384
    worst = [0.0, 0.0]
    for _ in range(200):
        rig.run(DRIVE, DT)
        angles = rig.out.joint_angles_rad()
        for k, (got, truth) in enumerate(zip(angles, (rig.plant.pitch_rad, rig.plant.yaw_rad), strict=True)):
            worst[k] = max(worst[k], abs(got - truth))
    assert rig.plant.pitch_rate_rad_s == pytest.approx(math.radians(10.0), abs=math.radians(1.0))
    # measured: 0.49 / 0.50 counts (the encoder's quantisation); without the extrapolation the 2.4 ms
    # between a request and its use adds 1.1 / 2.2 counts
    assert worst[0] < 1.0 * lsb and worst[1] < 1.0 * lsb, [w / lsb for w in worst]


def test_remembered_velocity_lines_are_the_lines_and_their_memory_is_bounded(monkeypatch):
    # the backend keeps the checksummed line of each velocity value it formats, the board the value of
    # each velocity line it verified: the same bytes and the same effect as from scratch, in bounded memory
    from mavgimbal.motors import odrive as backend
    from sitl import odrive as twin
    monkeypatch.setattr(backend, "_V_LINES_KEPT", 8)
    monkeypatch.setattr(twin, "_VELOCITY_LINES_KEPT", 8)
    rig = Rig()
    rig.run(DRIVE, 0.5)
    assert rig.out.phase is Phase.RUNNING
    rng = random.Random(3)
    values = [k * 0.013 for k in range(-6, 7)]  # turns/s: some repeat, more than 8 distinct
    for _ in range(300):
        wp, wy = rng.choice(values) * 2.0 * math.pi, rng.choice(values) * 2.0 * math.pi  # joint rates, rad/s
        rig.run(MotorCommand(MotorState.DRIVE, wp, wy), 2 * DT)
        assert [a.input_vel for a in rig.board.axes] == [float(f"{w / (2.0 * math.pi):.5f}") for w in (wp, wy)]
        assert all(len(kept) <= 8 for kept in rig.out._v_lines) and len(rig.board._velocities) <= 8
    for axis, kept in enumerate(rig.out._v_lines):
        for value, line in kept.items():
            assert line == encode_line(f"v {axis} {value.decode()}", True)
    for line, (axis, value) in rig.board._velocities.items():
        assert line + b"\n" == encode_line(f"v {axis} {value:.5f}", True)
    assert rig.board.counters["bad_checksum"] == 0 and rig.out.counters["bad_checksum"] == 0


def test_reply_checksum_is_the_last_star_and_batch_lines_all_carry_one():
    # the firmware appends "*%u" to the reply it formatted: the checksum is after the last star
    assert decode_reply(b"a*b*%d" % checksum(b"a*b"), True) == "a*b"
    cfg = dict(config.default_config()["motors"]["odrive"], checksum=True)
    from mavgimbal.motors.odrive import batch_lines
    for line in batch_lines(cfg, (-9.99999, 9.99999), error_axis=1):
        body, _, tail = line.rstrip(b"\n").rpartition(b"*")
        assert tail == b"%d" % checksum(body), line


def test_a_reply_timeout_of_exactly_two_command_periods_is_allowed():
    from mavgimbal.motors.odrive import config_problems
    cfg = dict(config.default_config()["motors"]["odrive"], command_rate_hz=409.6)
    assert not any("reply_timeout_s" in p for p in config_problems(dict(cfg, reply_timeout_s=2.0 / 409.6)))
    assert any("reply_timeout_s" in p for p in config_problems(dict(cfg, reply_timeout_s=1.9 / 409.6)))


# ---------------------------------------------------------------- what the operator is told


def test_an_overspeed_in_closed_loop_is_a_motor_error_naming_the_controller():
    """0.5.x controller.cpp: a joint turning beyond vel_limit × tolerance sets controller.error OVERSPEED and
    the axis fails with CONTROLLER_FAILED: the backend idles both axes and says what the controller saw."""
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.inject_overspeed(1)
    rig.run(DRIVE, 0.5)
    assert rig.out.phase is Phase.FAULT and rig.out.failure_flags() == GimbalDeviceError.MOTOR_ERROR
    assert "axis1.error" in rig.out.reason and "controller.error" in rig.out.reason
    assert "OVERSPEED" in rig.out.reason
    assert rig.states() == [IDLE, IDLE]


def test_two_driver_errors_at_once_are_both_reported():
    """An encoder failing on the pitch axis while the yaw motor trips its current limit: both flags, both
    axes named; neither error hides the other."""
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.inject_encoder_error(0)
    rig.board.inject_overcurrent(1)
    rig.run(DRIVE, 0.5)
    flags = rig.out.failure_flags()
    assert rig.out.phase is Phase.FAULT
    assert GimbalDeviceError.ENCODER_ERROR in flags and GimbalDeviceError.MOTOR_ERROR in flags
    assert "axis0.error" in rig.out.reason and "axis1.error" in rig.out.reason


def test_a_failed_read_of_the_line_is_comms_error_and_the_line_is_tried_again():
    """The USB device reports an I/O error on a read (a CDC reset): the line is lost (COMMS_ERROR, the reason
    says why), the loop carries on, and the line is opened again once reads work."""
    rig = Rig()
    rig.run(DRIVE, 0.5)
    working = rig.line.read

    def broken() -> bytes:
        raise OSError(5, "Input/output error")

    rig.line.read = broken  # type: ignore[method-assign]
    rig.run(DRIVE, 0.05)
    assert rig.out.phase is Phase.LOST and GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags()
    assert rig.out.reason == "read failed: [Errno 5] Input/output error"
    rig.line.read = working  # type: ignore[method-assign]
    rig.run(DRIVE, 1.5)
    assert rig.out.phase is Phase.RUNNING and rig.states() == [CLOSED_LOOP, CLOSED_LOOP]


def test_a_stray_feedback_line_costs_one_desync():
    """One feedback line more than a batch asks for (a reply left over on the line): the oldest is dropped,
    counted once as a desync, and the batches go on."""
    rig = Rig()
    rig.run(DRIVE, 0.5)
    assert rig.out.counters["desync"] == 0
    batches = rig.out.counters["batches"]
    body = b"0.000000 0.000000"
    rig.board.transport.write(body + b"*%d\r\n" % checksum(body))
    rig.run(DRIVE, 0.5)
    assert rig.out.counters["desync"] == 1
    assert rig.out.counters["batches"] > batches + 150  # 409.6 per second
    assert rig.out.phase is Phase.RUNNING


def test_a_configuration_write_that_does_not_take_fails_the_start_naming_it():
    """A board that acknowledges the watchdog timeout but keeps its old value: the start-up reads every
    write back, so it stops there (SOFTWARE_ERROR) and says which write and what it read."""
    rig = Rig()
    props = rig.board._props
    getter = props["axis0.config.watchdog_timeout"][0]
    props["axis0.config.watchdog_timeout"] = (getter, lambda text: True)
    rig.run(DRIVE, 1.0)
    assert rig.out.phase is Phase.FAULT and rig.out.failure_flags() == GimbalDeviceError.SOFTWARE_ERROR
    assert rig.out.reason == "wrote axis0.config.watchdog_timeout = 0.1, reads back '0.000000'"
    assert rig.states() == [IDLE, IDLE]


def test_a_board_that_never_answers_is_comms_error_naming_the_first_request():
    """The wrong serial device, or a board still booting: nothing comes back from the first request on.
    The line is lost (COMMS_ERROR) with the request that went unanswered; the loop is not stopped."""
    rig = Rig()
    rig.board.silent = True
    rig.run(DRIVE, 0.4)  # the first request waits 2 reply timeouts + 0.1 s (0.3 s); then a retry each 0.5 s
    assert rig.out.phase is Phase.LOST and GimbalDeviceError.COMMS_ERROR in rig.out.failure_flags()
    assert rig.out.reason == "no reply to 'r fw_version_major'"
    rig.board.silent = False
    rig.run(DRIVE, 1.5)
    assert rig.out.phase is Phase.RUNNING


def test_after_a_fault_the_encoders_are_read_at_the_command_rate():
    """Latched in FAULT the axes idle, and the encoders are still read (the joint angles stay known) at
    the configured 409.6 reads per second, one `f` line per axis: not on every control cycle."""
    rig = Rig()
    rig.run(DRIVE, 0.5)
    rig.board.inject_overcurrent(1)
    rig.run(DRIVE, 0.2)
    assert rig.out.phase is Phase.FAULT
    lines = rig.board.counters["lines"]
    rig.run(DRIVE, 1.0)
    assert rig.board.counters["lines"] - lines == pytest.approx(2 * 409.6, abs=6)
    assert rig.out.joint_angles_rad() is not None


def test_an_axis_that_does_not_enter_closed_loop_fails_the_start_in_time():
    """A board that takes the closed-loop request but leaves the axis idle, with no error: after
    startup_timeout_s the start fails (MOTOR_ERROR) naming the axis and the state it stayed in."""
    from dataclasses import replace

    rig = Rig(replace(OdriveParams(), startup_timeout_s=0.2))
    props = rig.board._props
    props["axis1.requested_state"] = (props["axis1.requested_state"][0], lambda text: True)
    rig.run(DRIVE, 1.0)
    assert rig.out.phase is Phase.FAULT and rig.out.failure_flags() == GimbalDeviceError.MOTOR_ERROR
    assert rig.out.reason.startswith("axis1 did not enter CLOSED_LOOP_CONTROL (current_state 1;")
    assert rig.states() == [IDLE, IDLE]
