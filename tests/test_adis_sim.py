"""Simulated ADIS16350 behaviour: §10 statements 20–22 (simulator half), 27, 31–36, plus over-range,
temperature/supply inputs, AUX ADC/DAC and autonull.

Most tests use the noise-free error model so that a single sample can be checked to the LSB; the
statistical properties of the noise model are in test_adis_noise.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mavgimbal.clock import SimClock
from mavgimbal.imu_adis import Adis16350, decode_word, write_command
from mavgimbal.types import ImuSample
from sitl.adis16350 import ErrorModel, SimulatedAdis16350

G = 9.80665


MOTION = ("XGYRO_OUT", "YGYRO_OUT", "ZGYRO_OUT", "XACCL_OUT", "YACCL_OUT", "ZACCL_OUT")


def ready(taps: int = 4, rng: int = 300, **kw: object) -> tuple[SimClock, SimulatedAdis16350, Adis16350]:
    clock = SimClock()
    kw.setdefault("error_model", ErrorModel.noiseless())
    sim = SimulatedAdis16350(clock, seed=1, **kw)  # type: ignore[arg-type]
    drv = Adis16350(sim.bus, clock)
    drv.initialize(filter_taps=taps, gyro_range_dps=rng)
    return clock, sim, drv


def step(clock: SimClock, sim: SimulatedAdis16350, n: int = 1) -> None:
    for _ in range(n):
        clock.advance_by(sim.period_s)


def code(sim: SimulatedAdis16350, name: str) -> int:
    return decode_word(name, sim.register(name)).raw


# ---------------------------------------------------------------- 20, 21: STATUS


def test_status_latches_clears_on_read_and_reasserts_persisting_conditions() -> None:
    # 20
    clock, sim, drv = ready()
    sim.inject_fault(status_bits=1 << 8)  # alarm 1, persisting
    step(clock, sim)
    assert drv.read_register("STATUS") == 0x0100
    assert drv.read_register("STATUS") == 0x0000  # cleared by the read
    step(clock, sim)
    assert drv.read_register("STATUS") == 0x0100  # still present: set again at the next update
    sim.clear_faults()
    # a latched condition (SPI failure from a timing violation) stays until read, even after it ends
    sim.bus.configure(3, 3_000_000, 35.0)
    drv.read_register("ENDURANCE")
    sim.bus.configure(3, drv.speed_hz, drv.stall_us)
    step(clock, sim, 5)
    assert drv.read_register("STATUS") & 0x0008
    step(clock, sim, 5)
    assert drv.read_register("STATUS") == 0


def test_supply_and_over_range_bits_clear_by_themselves() -> None:
    # 20, 21
    clock, sim, drv = ready()
    sim.set_supply_v(4.6)
    step(clock, sim)
    assert sim.register("STATUS") & 0x0003 == 0x0001
    sim.set_supply_v(5.4)
    step(clock, sim)
    assert sim.register("STATUS") & 0x0003 == 0x0002
    sim.set_supply_v(5.0)
    step(clock, sim)
    assert sim.register("STATUS") == 0  # nobody read STATUS: the bits went by themselves
    sim.set_truth((math.radians(400.0), 0.0, 0.0), (0.0, 0.0, -G))
    step(clock, sim)
    assert sim.register("STATUS") == 0x0010
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    step(clock, sim)
    assert sim.register("STATUS") == 0


@pytest.mark.parametrize("volts", [4.5, 4.75, 5.0, 5.25, 5.5])
def test_supply_out_tracks_the_supply(volts: float) -> None:
    # 21
    clock, sim, drv = ready()
    sim.set_supply_v(volts)
    step(clock, sim, 20)  # the FIR also smooths SUPPLY_OUT
    assert drv.read_supply_v() == pytest.approx(volts, abs=1.8315e-3)
    assert code(sim, "SUPPLY_OUT") == round(volts / 1.8315e-3)


# ---------------------------------------------------------------- 22: offsets in the simulator


def test_zgyro_offset_lowers_the_output_by_the_data_sheet_amount() -> None:
    # 22: 0x1FF6 = -10 LSB x 0.018315 = -0.18315 °/s; at ±75 °/s one output LSB is one offset LSB
    clock, sim, drv = ready(taps=16, rng=75, gyro_turn_on_bias_dps=0.0)
    sim.set_truth((0.0, 0.0, math.radians(10.0)), (0.0, 0.0, -G))
    step(clock, sim, 40)
    before = code(sim, "ZGYRO_OUT")
    drv.write_register("ZGYRO_OFF", 0x1FF6)
    step(clock, sim)
    assert code(sim, "ZGYRO_OUT") == before - 10
    drv.write_register("ZGYRO_OFF", 0xFFF6)  # bits above the 13-bit field are ignored
    assert sim.register("ZGYRO_OFF") == 0x1FF6
    drv.write_register("XACCL_OFF", 0xF00A)  # 12-bit accel offset: +10 LSB of 2.522 mg
    assert sim.register("XACCL_OFF") == 0x000A
    x0 = code(sim, "XACCL_OUT")
    step(clock, sim)
    assert code(sim, "XACCL_OUT") == x0 + 10


def test_offsets_written_through_the_driver_in_si_units() -> None:
    clock, sim, drv = ready(taps=16, rng=75, gyro_turn_on_bias_dps=0.0, accel_turn_on_bias_mg=0.0)
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    drv.write_gyro_offsets_rad_s([math.radians(0.5), 0.0, math.radians(-1.0)])
    drv.write_accel_offsets_m_s2([0.0, 0.1 * G, 0.0])
    assert drv.read_gyro_offsets_rad_s()[2] == pytest.approx(math.radians(-1.0), abs=math.radians(0.01))
    step(clock, sim, 40)
    r = drv.read_sample()
    assert isinstance(r, ImuSample)
    assert math.degrees(r.gyro_rad_s[0]) == pytest.approx(0.5, abs=0.02)
    assert r.accel_m_s2[1] == pytest.approx(0.1 * G, abs=0.03)


# ---------------------------------------------------------------- 27: autonull, precision autonull


def test_precision_autonull_nulls_within_one_offset_lsb() -> None:
    # 27 (simulator acceptance: within 1 offset LSB, a design choice, not a data-sheet figure)
    clock, sim, drv = ready(taps=16, rng=75, gyro_turn_on_bias_dps=2.0)
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    bias = sim.turn_on_bias_dps()
    assert max(abs(b) for b in bias) > 0.1
    t0 = clock.now_s()
    drv.precision_autonull()
    assert clock.now_s() - t0 >= 30.0
    offs = [decode_word(n, sim.register(n)).raw for n in ("XGYRO_OFF", "YGYRO_OFF", "ZGYRO_OFF")]
    for b, o in zip(bias, offs, strict=True):
        assert abs(b + o * 0.018315) <= 0.018315
    step(clock, sim, 40)
    for n in ("XGYRO_OUT", "YGYRO_OUT", "ZGYRO_OUT"):
        assert abs(code(sim, n)) <= 1


def test_reset_aborts_the_precision_autonull() -> None:
    # 27
    clock, sim, drv = ready(gyro_turn_on_bias_dps=2.0)
    e0 = sim.register("ENDURANCE")
    drv.command(0x10)
    clock.advance_by(10.0)
    drv.software_reset()
    clock.advance_by(30.0)
    assert [sim.register(n) for n in ("XGYRO_OFF", "YGYRO_OFF", "ZGYRO_OFF")] == [0, 0, 0]
    assert sim.register("ENDURANCE") == e0


def test_autonull_loads_offsets_that_cancel_the_present_output() -> None:
    clock, sim, drv = ready(taps=16, rng=75, gyro_turn_on_bias_dps=2.0)
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    step(clock, sim, 40)
    offs = drv.autonull()
    for b, o in zip(sim.turn_on_bias_dps(), offs, strict=True):
        assert b + math.degrees(o) == pytest.approx(0.0, abs=0.0184)


# ---------------------------------------------------------------- 31: the Bartlett FIR


@pytest.mark.parametrize("m,divisor", [(1, 5.49), (2, 12.2), (3, 24.9), (4, 50.1), (5, 100.3), (6, 200.7)])
def test_fir_minus_3_db_points(m: int, divisor: float) -> None:
    # 31: the amplitude of a sine at f_S/divisor comes out at 1/√2 of the input
    clock, sim, drv = ready(taps=1 << m, gyro_turn_on_bias_dps=0.0)
    fs = 1.0 / sim.period_s
    f = fs / divisor
    amp_dps = 200.0
    n = 4096
    out = []
    for k in range(n + 256):
        sim.set_truth((0.0, 0.0, math.radians(amp_dps * math.sin(2 * math.pi * f * k / fs))), (0, 0, -G))
        step(clock, sim)
        if k >= 256:
            out.append(code(sim, "ZGYRO_OUT") * 0.07326)
    k = np.arange(256, n + 256)
    basis = np.column_stack([np.sin(2 * np.pi * f * k / fs), np.cos(2 * np.pi * f * k / fs)])
    coef, *_ = np.linalg.lstsq(basis, np.array(out), rcond=None)
    gain = math.hypot(*coef) / amp_dps
    assert gain == pytest.approx(1 / math.sqrt(2), abs=0.01)


def test_fir_is_the_bartlett_window_on_every_output_register() -> None:
    # 31: the step response of H_A² (two cascaded N-boxcars), for motion, temperature and supply
    clock, sim, drv = ready(taps=8, gyro_turn_on_bias_dps=0.0, accel_turn_on_bias_mg=0.0)
    window = np.convolve(np.ones(8) / 8, np.ones(8) / 8)
    response = np.cumsum(window)
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), temperature_c=25.0)
    step(clock, sim, 40)
    sim.set_truth((math.radians(100.0), 0.0, 0.0), (0.0, 2.0 * G, 0.0), temperature_c=45.0, supply_v=5.2)
    got = {"XGYRO_OUT": [], "YACCL_OUT": [], "XTEMP_OUT": [], "SUPPLY_OUT": []}
    for _ in range(20):
        step(clock, sim)
        for name in got:
            got[name].append(decode_word(name, sim.register(name)).raw)
    expect = {"XGYRO_OUT": 100.0 / 0.07326, "YACCL_OUT": 2.0 / 2.522e-3, "XTEMP_OUT": 20.0 / 0.1453}
    for name, full in expect.items():
        ideal = np.concatenate([full * response, np.full(20 - len(response), full)])
        assert np.max(np.abs(np.array(got[name]) - ideal)) <= 1.0, name
    supply_ideal = 5.0 / 1.8315e-3 + 0.2 / 1.8315e-3 * np.concatenate([response, np.ones(5)])
    assert np.max(np.abs(np.array(got["SUPPLY_OUT"]) - supply_ideal)) <= 1.0


def test_one_tap_is_unfiltered() -> None:
    clock, sim, drv = ready(taps=1, gyro_turn_on_bias_dps=0.0)
    sim.set_truth((0.0, math.radians(50.0), 0.0), (0, 0, -G))
    step(clock, sim)
    assert code(sim, "YGYRO_OUT") == round(50.0 / 0.07326)


# ---------------------------------------------------------------- over-range and saturation


def test_over_range_saturates_and_flags() -> None:
    clock, sim, drv = ready(taps=1, gyro_turn_on_bias_dps=0.0, accel_turn_on_bias_mg=0.0)
    sim.set_truth((math.radians(900.0), math.radians(-900.0), 0.0), (25.0 * G, 0.0, -G))
    step(clock, sim)
    assert code(sim, "XGYRO_OUT") == 8191 and code(sim, "YGYRO_OUT") == -8192
    assert code(sim, "XACCL_OUT") == 8191
    r = drv.read_sample()
    assert r.kind.value == "over_range" and "sensor over-range" in r.conditions  # type: ignore[union-attr]


# ---------------------------------------------------------------- 32, 33: self-test


def test_internal_self_test_bit_and_result() -> None:
    # 32
    clock, sim, drv = ready()
    drv.write_byte(0x35, 0x04)
    assert drv.read_register("MSC_CTRL") & 0x0400
    drv.read_register("XGYRO_OUT")
    clock.advance_by(0.02)
    assert drv.read_register("MSC_CTRL") & 0x0400  # still running
    assert not drv.read_register("XGYRO_OUT") & 0x8000  # outputs "not available": ND stays 0
    clock.advance_by(0.015)
    assert not drv.read_register("MSC_CTRL") & 0x0400  # done within 25..35 ms
    assert drv.read_register("STATUS") == 0
    sim.inject_fault(self_test_fail=("YGYRO", "ZACCL"))
    sim.bus.record = True
    result = drv.run_self_test()
    # bit 10 of MSC_CTRL by an upper-byte write (0xB504), not the kernel's bit-11 16-bit write (Q5)
    writes = [d for _, d, *_ in sim.bus.log if d & 0x8000]
    assert writes == [0xB504]
    assert not result.passed
    assert 0.025 <= result.duration_s <= 0.035 + 0.003
    assert set(result.conditions) == {"self-test diagnostic error", "Y-gyro self-diagnostic error",
                                      "Z-accelerometer self-diagnostic error"}
    sim.clear_faults()
    assert drv.run_self_test().passed


def test_failed_start_up_self_test_is_reported_by_every_read() -> None:
    clock = SimClock()
    sim = SimulatedAdis16350(clock, seed=0)
    sim.inject_fault(self_test_fail=("XGYRO",))
    drv = Adis16350(sim.bus, clock)
    info = drv.initialize()
    assert info.self_test_passed is False and "X-gyro self-diagnostic error" in info.self_test_conditions
    step(clock, sim)
    r = drv.read_sample()
    assert r.kind.value == "self_test"  # type: ignore[union-attr]


def test_manual_stimulus_shifts_the_outputs() -> None:
    # 33: +723 LSB gyro, +146 LSB accel (positive); -723 LSB gyro, accel unchanged (negative)
    clock, sim, drv = ready()
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G))
    step(clock, sim, 20)
    base = [code(sim, n) for n in MOTION]
    drv.set_manual_stimulus(positive=True)
    step(clock, sim, 20)
    pos = [code(sim, n) for n in MOTION]
    drv.set_manual_stimulus(negative=True)
    step(clock, sim, 20)
    neg = [code(sim, n) for n in MOTION]
    for i in range(3):
        assert abs(pos[i] - base[i] - 723) <= 1 and abs(neg[i] - base[i] + 723) <= 1
        assert abs(pos[3 + i] - base[3 + i] - 146) <= 1 and abs(neg[3 + i] - base[3 + i]) <= 1
    drv.set_manual_stimulus()
    # at ±150 the stimulus is the same rate, so twice the LSB
    drv.configure(819.2, 4, 150)
    drv.set_manual_stimulus(positive=True)
    step(clock, sim, 20)
    assert abs(code(sim, "XGYRO_OUT") - 2 * (base[0] + 723)) <= 3


# ---------------------------------------------------------------- 34, 35: data ready, GPIO


def test_data_ready_on_the_chosen_line_once_per_sample() -> None:
    # 34
    clock, sim, drv = ready()
    step(clock, sim, 10)
    assert sim.data_ready_pulses == {1: 0, 2: 0}
    drv.write_byte(0x34, 0x07)  # enable, active high, DIO2
    step(clock, sim, 10)
    assert sim.data_ready_pulses == {1: 0, 2: 10} and sim.data_ready_active_high
    drv.write_byte(0x34, 0x04)  # enable, active low, DIO1
    step(clock, sim, 5)
    assert sim.data_ready_pulses == {1: 5, 2: 10} and not sim.data_ready_active_high


def test_gpio_output_and_input() -> None:
    # 35
    clock, sim, drv = ready()
    drv.write_register("GPIO_CTRL", 0x0202)
    assert sim.dio_output(2) is True and sim.dio_output(1) is None
    sim.set_dio_input(1, True)
    assert drv.read_register("GPIO_CTRL") == 0x0302  # bit 8 shows the input level of DIO1
    sim.set_dio_input(1, False)
    assert drv.read_register("GPIO_CTRL") == 0x0202
    drv.write_register("GPIO_CTRL", 0x0002)
    assert sim.dio_output(2) is False


# ---------------------------------------------------------------- 36: sleep


def test_sleep_for_slp_cnt_and_wake_on_chip_select() -> None:
    # 36
    clock, sim, drv = ready()
    step(clock, sim)
    drv.write_byte(0x3A, 2)  # 2 x 0.5 s
    u0 = sim.updates
    clock.advance_by(0.9)
    assert sim.updates == u0  # asleep: no samples
    clock.advance_by(0.1 + 0.0031)  # wakes at 1 s, first data >= 3 ms later
    sim.register("STATUS")
    assert sim.updates == u0 + 1
    # woken early by a chip-select pulse (any frame)
    drv.write_byte(0x3A, 200)
    clock.advance_by(1.0)
    u1 = sim.updates
    assert sim.bus.transfer([0x0000]) == [0x0000]
    clock.advance_by(0.0029)
    sim.register("STATUS")
    assert sim.updates == u1
    clock.advance_by(0.0005)
    assert sim.updates == u1 + 1


# ---------------------------------------------------------------- temperature, AUX


def test_temperature_output_and_drift() -> None:
    clock, sim, drv = ready(taps=16, rng=75, error_model=ErrorModel(
        **{**ErrorModel.noiseless().__dict__, "gyro_bias_tc_dps_per_c": 0.1, "accel_bias_tc_mg_per_c": 4.0}))
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G), temperature_c=25.0)
    step(clock, sim, 40)
    g25, a25 = code(sim, "XGYRO_OUT"), code(sim, "XACCL_OUT")
    sim.set_truth((0.0, 0.0, 0.0), (0.0, 0.0, -G), temperature_c=35.0)
    step(clock, sim, 40)
    assert drv.read_temperatures_c() == pytest.approx((35.0, 35.0, 35.0), abs=0.0727)
    assert (code(sim, "XGYRO_OUT") - g25) * 0.018315 == pytest.approx(1.0, abs=0.02)  # 0.1 °/s/°C
    assert (code(sim, "XACCL_OUT") - a25) * 2.522 == pytest.approx(40.0, abs=2.6)  # 4 mg/°C


def test_aux_adc_and_dac() -> None:
    clock, sim, drv = ready()
    sim.set_aux_input_v(1.25)
    step(clock, sim, 20)
    assert drv.read_aux_adc_v() == pytest.approx(1.25, abs=0.6105e-3)
    drv.write_register("AUX_DAC", 0x0800)
    assert sim.aux_dac_v == 0.0  # not latched yet
    drv.command(0x04)
    assert sim.aux_dac_v == pytest.approx(0x800 * 2.5 / 4095)
    sim.bus.transfer([write_command(0x31, 0x0F)])
    assert sim.register("AUX_DAC") == 0x0F00


def assert_quantized(value: float, truth: float, lsb: float) -> None:
    """``value`` is a whole number of LSBs, the nearest to ``truth`` (either neighbour at a tie).

    The twin rounds half away from zero, but what it rounds is the FIR's output, a floating-point sum
    of the taps: a truth exactly halfway between two codes (9.99999 dps, 136.5 LSB at ±300 °/s, where
    the conversions to radians and back are exact) leaves the FIR a rounding error below the tie.
    """
    codes = round(value / lsb)
    assert value == pytest.approx(codes * lsb, abs=1e-9)
    assert abs(codes * lsb - truth) <= lsb / 2 + 1e-9


@given(st.sampled_from([300, 150, 75]),
       st.lists(st.floats(-70.0, 70.0), min_size=3, max_size=3),
       st.lists(st.floats(-9.5, 9.5), min_size=3, max_size=3))
@example(300, [0.0, 0.0, 9.99999], [0.0, 0.0, 0.0])  # a tie, 136.5 LSB
@example(300, [0.0, 0.0, 10.0], [0.0, 0.0, 1.0])  # 136.5001 LSB: the nearest code only
@settings(max_examples=40, deadline=None)
def test_driver_returns_the_truth_quantized_to_the_lsb(rng: int, rates_dps: list[float],
                                                        forces_g: list[float]) -> None:
    clock, sim, drv = ready(taps=16, rng=rng, gyro_turn_on_bias_dps=0.0, accel_turn_on_bias_mg=0.0)
    sim.set_truth([math.radians(r) for r in rates_dps], [f * G for f in forces_g])
    step(clock, sim, 40)  # past the FIR's 2N - 1 taps
    r = drv.read_sample()
    assert isinstance(r, ImuSample)
    lsb = {300: 0.07326, 150: 0.03663, 75: 0.018315}[rng]
    for j in range(3):
        assert_quantized(math.degrees(r.gyro_rad_s[j]), rates_dps[j], lsb)
        assert_quantized(r.accel_m_s2[j], forces_g[j] * G, 2.522e-3 * G)
