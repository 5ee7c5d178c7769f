"""The app's control loop reads the sensor through this driver and this simulator; faults injected into the
simulated part become the gimbal's failure flags (GIMBAL_DEVICE_ATTITUDE_STATUS) and the loop keeps
running, then recovers."""

from __future__ import annotations

from mavgimbal.clock import SimClock
from mavgimbal.imu_adis import Adis16350
from mavgimbal.types import GimbalDeviceError, ImuSample
from sitl.adis16350 import SimulatedAdis16350
from sitl.simulation import SAMPLE_PERIOD_S, SimOptions, Simulation

E = GimbalDeviceError


def test_the_control_loop_uses_this_driver_and_simulator() -> None:
    sim = Simulation(SimOptions(scenario="still", duration_s=1.0, seed=0))
    assert type(sim.sensor) is SimulatedAdis16350
    assert type(sim.app.imu) is Adis16350
    assert sim.app.imu.bus is sim.sensor.bus


def run_steps(sim: Simulation, n: int, state: dict[str, float]) -> list[object]:
    clock = sim.clock
    assert isinstance(clock, SimClock)
    out = []
    for _ in range(n):
        state["t"] += SAMPLE_PERIOD_S
        clock.advance_to(state["t0"] + state["t"])
        sim.step(state["t"], SAMPLE_PERIOD_S)
        out.append(sim.app.imu_failure)
    return out


def test_injected_faults_become_failure_flags_and_the_loop_recovers() -> None:
    sim = Simulation(SimOptions(scenario="still", duration_s=10.0, seed=1))
    state = {"t0": sim.clock.now_s(), "t": 0.0}
    assert set(run_steps(sim, 400, state)) == {E.NONE}
    for fault, flag in ((dict(stall=True), E.COMMS_ERROR), (dict(miso="high"), E.COMMS_ERROR),
                        (dict(slip=True), E.COMMS_ERROR), (dict(supply_v=4.5), E.POWER_ERROR),
                        (dict(status_bits=1 << 11), E.ENCODER_ERROR), (dict(stuck=("XACCL_OUT",)), E.ENCODER_ERROR)):
        sim.sensor.inject_fault(**fault)  # type: ignore[arg-type]
        flags = run_steps(sim, 200, state)
        assert flags[-1] & flag, (fault, flags[-1])
        state_msg = sim.app.state()
        assert state_msg is not None and state_msg.failure_flags & flag
        sim.sensor.clear_faults()
        flags = run_steps(sim, 50, state)
        assert flags[-1] == E.NONE, fault
        assert sim.app.state().failure_flags == E.NONE  # type: ignore[union-attr]
    assert sim.app.cycles >= 400 + 6 * 250
    counts = sim.app.imu_faults
    assert counts["not_responding"] and counts["frame_error"] and counts["supply"] and counts["stuck"]
    # and fresh samples flow again: the next cycle's read is a sample
    sim.clock.advance_to(sim.clock.now_s() + SAMPLE_PERIOD_S)  # type: ignore[union-attr]
    assert isinstance(sim.app.imu.read_sample(), ImuSample)


def test_a_flash_write_the_host_commanded_holds_the_loop_without_a_failure() -> None:
    from mavgimbal.imu_adis import CMD_FLASH_UPDATE, FLASH_UPDATE_S

    sim = Simulation(SimOptions(scenario="still", duration_s=10.0, seed=2))
    state = {"t0": sim.clock.now_s(), "t": 0.0}
    assert set(run_steps(sim, 400, state)) == {E.NONE}
    retries = sim.app.imu_retries
    sim.app.imu.command(CMD_FLASH_UPDATE)  # the part answers nothing for ~100 ms (data sheet)
    flags = run_steps(sim, int(3 * FLASH_UPDATE_S / SAMPLE_PERIOD_S), state)
    assert set(flags) == {E.NONE} and not sim.app.imu_faults
    # the part really was silent that long (at least 80 % of the flash time: the loop held, then went on)
    assert sim.app.imu_retries - retries >= 0.8 * FLASH_UPDATE_S / SAMPLE_PERIOD_S
    sim.clock.advance_to(sim.clock.now_s() + SAMPLE_PERIOD_S)  # type: ignore[union-attr]
    assert isinstance(sim.app.imu.read_sample(), ImuSample)
