"""The driver never hands the app a stale or corrupted sample as fresh (§10 statements 18–19 and the
issue's acceptance): ND = 0, EA = 1, a stuck value, a broken frame, a silent part or a bad supply each
come back as a typed `ImuFault`, map onto gimbal failure flags, and reading just goes on.
"""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from mavgimbal.clock import SimClock
from mavgimbal.imu_adis import Adis16350, fault_failure_flags
from mavgimbal.spi_spidev import SpidevBus
from mavgimbal.types import GimbalDeviceError, ImuFault, ImuFaultKind, ImuSample
from sitl.adis16350 import ErrorModel, SimulatedAdis16350

G = 9.80665
E = GimbalDeviceError


def ready(taps: int = 4, rng: int = 300, seed: int = 3, **kw: object) \
        -> tuple[SimClock, SimulatedAdis16350, Adis16350]:
    clock = SimClock()
    sim = SimulatedAdis16350(clock, seed=seed, **kw)  # type: ignore[arg-type]
    drv = Adis16350(sim.bus, clock)
    drv.initialize(filter_taps=taps, gyro_range_dps=rng)
    return clock, sim, drv


def cycle(clock: SimClock, sim: SimulatedAdis16350, drv: Adis16350) -> ImuSample | ImuFault:
    clock.advance_by(sim.period_s)
    return drv.read_sample()


def kinds(results: list[ImuSample | ImuFault]) -> set[str]:
    return {r.kind.value if isinstance(r, ImuFault) else "sample" for r in results}


# ---------------------------------------------------------------- ND


def test_stale_read_is_no_new_data_and_sets_no_flag() -> None:
    # 18
    clock, sim, drv = ready()
    assert isinstance(cycle(clock, sim, drv), ImuSample)
    r = drv.read_sample()
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.NO_NEW_DATA
    assert fault_failure_flags(r) == E.NONE


def test_stalled_sensor_becomes_not_responding_then_recovers() -> None:
    clock, sim, drv = ready()
    cycle(clock, sim, drv)
    sim.inject_fault(stall=True)
    results = [cycle(clock, sim, drv) for _ in range(40)]  # 49 ms
    assert all(isinstance(r, ImuFault) for r in results)
    assert results[0].kind is ImuFaultKind.NO_NEW_DATA  # type: ignore[union-attr]
    assert results[-1].kind is ImuFaultKind.NOT_RESPONDING  # type: ignore[union-attr]
    assert "ND never set" in results[-1].detail  # type: ignore[union-attr]
    assert fault_failure_flags(results[-1]) == E.COMMS_ERROR  # type: ignore[arg-type]
    # stale for less than the timeout (20 ms) is only NO_NEW_DATA
    first_nr = next(i for i, r in enumerate(results) if r.kind is ImuFaultKind.NOT_RESPONDING)  # type: ignore[union-attr]
    assert first_nr * sim.period_s >= 0.02 - 2 * sim.period_s
    sim.clear_faults()
    assert isinstance(cycle(clock, sim, drv), ImuSample)


# ---------------------------------------------------------------- EA and STATUS, §10.19


@pytest.mark.parametrize("bit,kind,name,flag", [
    (12, ImuFaultKind.SELF_TEST, "Z-gyro self-diagnostic error", E.ENCODER_ERROR),
    (10, ImuFaultKind.SELF_TEST, "X-gyro self-diagnostic error", E.ENCODER_ERROR),
    (15, ImuFaultKind.SELF_TEST, "Z-accelerometer self-diagnostic error", E.ENCODER_ERROR),
    (5, ImuFaultKind.SELF_TEST, "self-test diagnostic error", E.ENCODER_ERROR),
    (4, ImuFaultKind.OVER_RANGE, "sensor over-range", E.ENCODER_ERROR),
    (3, ImuFaultKind.FRAME_ERROR, "SPI communication failure", E.COMMS_ERROR),
    (2, ImuFaultKind.ALARM, "control register update failed", E.SOFTWARE_ERROR),
    (9, ImuFaultKind.ALARM, "alarm 2 active", E.SOFTWARE_ERROR),
    (1, ImuFaultKind.SUPPLY, "power supply above 5.25 V", E.POWER_ERROR),
    (0, ImuFaultKind.SUPPLY, "power supply below 4.75 V", E.POWER_ERROR),
])
def test_ea_reads_status_and_names_each_bit(bit: int, kind: ImuFaultKind, name: str,
                                            flag: GimbalDeviceError) -> None:
    # 19
    clock, sim, drv = ready()
    sim.inject_fault(status_bits=1 << bit)
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is kind
    assert r.conditions == (name,)
    assert fault_failure_flags(r) == flag
    sim.clear_faults()
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuSample)  # STATUS read cleared, condition gone: data flows again


def test_several_conditions_combine_their_flags() -> None:
    clock, sim, drv = ready()
    sim.inject_fault(status_bits=(1 << 0) | (1 << 4) | (1 << 3))
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.SUPPLY
    assert fault_failure_flags(r) == E.POWER_ERROR | E.ENCODER_ERROR | E.COMMS_ERROR


def test_supply_out_of_range() -> None:
    clock, sim, drv = ready()
    sim.inject_fault(supply_v=4.5)
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.SUPPLY
    assert "power supply below 4.75 V" in r.conditions and fault_failure_flags(r) & E.POWER_ERROR


# ---------------------------------------------------------------- stuck


def test_stuck_output_is_reported_after_the_window() -> None:
    clock, sim, drv = ready()
    for _ in range(10):
        cycle(clock, sim, drv)
    sim.inject_fault(stuck=("YGYRO_OUT",))
    window = 16 * 4 + 16
    results = [cycle(clock, sim, drv) for _ in range(window + 5)]
    assert all(isinstance(r, ImuSample) for r in results[:window - 2])
    r = results[-1]
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.STUCK and "YGYRO_OUT" in r.detail
    assert fault_failure_flags(r) == E.ENCODER_ERROR
    sim.clear_faults()
    assert isinstance(cycle(clock, sim, drv), ImuSample)


@pytest.mark.parametrize("taps,rng", [(4, 300), (64, 75)])
def test_noise_never_looks_stuck(taps: int, rng: int) -> None:
    # the window must be long enough that a live, heavily filtered sensor at rest never trips it
    clock, sim, drv = ready(taps=taps, rng=rng, seed=11)
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    results = [cycle(clock, sim, drv) for _ in range(16384)]
    assert kinds(results) == {"sample"}


# ---------------------------------------------------------------- broken frames, silent part


def test_frame_slip_is_a_frame_error() -> None:
    clock, sim, drv = ready()
    sim.inject_fault(slip=True)
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.FRAME_ERROR
    assert fault_failure_flags(r) == E.COMMS_ERROR


@pytest.mark.parametrize("level", ["low", "high"])
def test_miso_stuck_is_not_responding(level: str) -> None:
    clock, sim, drv = ready()
    sim.inject_fault(miso=level)
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.NOT_RESPONDING
    assert fault_failure_flags(r) == E.COMMS_ERROR


@pytest.mark.parametrize("mask,regs", [(0x3000, ("SUPPLY_OUT",)), (0x1000, ("XTEMP_OUT",)),
                                       (0x0004, ("SMPL_PRD",)), (0x4000, ("ZACCL_OUT",)),
                                       (0x00C0, ("STATUS",))])
def test_corruption_of_checkable_bits_is_a_frame_error(mask: int, regs: tuple[str, ...]) -> None:
    clock, sim, drv = ready()
    if regs == ("STATUS",):
        sim.inject_fault(status_bits=1 << 8)  # make the driver read STATUS, then garble it
    sim.inject_fault(corrupt_mask=mask, corrupt_registers=regs)
    r = cycle(clock, sim, drv)
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.FRAME_ERROR, r
    assert fault_failure_flags(r) == E.COMMS_ERROR


def test_bus_error_is_not_responding() -> None:
    class BrokenDev:
        mode = max_speed_hz = bits_per_word = 0
        lsbfirst = False

        def open(self, bus: int, dev: int) -> None:
            pass

        def xfer2(self, data: list[int], speed_hz: int, delay_usecs: int) -> list[int]:
            raise OSError(errno.EIO, "Input/output error")

    class Module:
        SpiDev = BrokenDev

    import tempfile
    with tempfile.TemporaryDirectory() as d:
        path = f"{d}/spidev0.0"
        open(path, "w").close()
        bus = SpidevBus(path, spidev_module=Module)
    drv = Adis16350(bus, SimClock())
    r = drv.read_sample()
    assert isinstance(r, ImuFault) and r.kind is ImuFaultKind.NOT_RESPONDING


# ---------------------------------------------------------------- reading goes on, nothing bad gets through


def test_random_faults_never_yield_a_wrong_or_stale_sample() -> None:
    """A ramp input makes every fresh sample distinct; under random fault episodes, every ImuSample
    the driver returns must be exactly the fresh, uncorrupted value (noise-free model, 1 tap)."""
    clock = SimClock()
    sim = SimulatedAdis16350(clock, seed=5, error_model=ErrorModel.noiseless())
    drv = Adis16350(sim.bus, clock)
    drv.initialize(filter_taps=1)
    rng = np.random.default_rng(7)
    episodes = [dict(stall=True), dict(miso="low"), dict(miso="high"), dict(slip=True),
                dict(status_bits=1 << 11), dict(status_bits=1 << 3), dict(supply_v=5.4),
                dict(corrupt_mask=0x3000, corrupt_registers=("XTEMP_OUT",)),
                dict(corrupt_mask=0x4000, corrupt_registers=("XGYRO_OUT",)),
                dict(corrupt_mask=0x8000, corrupt_registers=("YACCL_OUT",)),
                dict(corrupt_mask=0x0010, corrupt_registers=("SMPL_PRD",))]
    seen: set[str] = set()
    samples = 0
    k = 0
    for _ in range(60):
        fault = episodes[int(rng.integers(len(episodes)))] if rng.random() < 0.6 else None
        if fault:
            sim.inject_fault(**fault)  # type: ignore[arg-type]
        for _ in range(int(rng.integers(5, 40))):
            k += 1
            # a new code on every channel every sample (a constant, noise-free channel *is* stuck)
            rates_dps = [((k * (j + 1)) % 4000) * 0.07326 for j in range(3)]
            forces_g = [((k * (j + 2)) % 3000 - 1500) * 2.522e-3 for j in range(3)]
            sim.set_truth([math.radians(x) for x in rates_dps], [x * G for x in forces_g])
            r = cycle(clock, sim, drv)
            if isinstance(r, ImuSample):
                samples += 1
                for j in range(3):
                    assert math.degrees(r.gyro_rad_s[j]) == pytest.approx(rates_dps[j], abs=1e-9)
                    assert r.accel_m_s2[j] == pytest.approx(forces_g[j] * G, abs=1e-9)
            else:
                seen.add(r.kind.value)
                assert isinstance(fault_failure_flags(r), GimbalDeviceError)
        sim.clear_faults()
    assert samples > 100
    assert {"frame_error", "not_responding", "self_test", "supply", "no_new_data"} <= seen


def test_every_fault_kind_has_a_flag_mapping() -> None:
    for kind in ImuFaultKind:
        flags = fault_failure_flags(ImuFault(0.0, kind))
        assert isinstance(flags, GimbalDeviceError)
        # no data between samples, or while the part does what the host told it to, is not a failure
        assert (flags == E.NONE) == (kind in (ImuFaultKind.NO_NEW_DATA, ImuFaultKind.BUSY))
