"""The real-time simulation's clock: simulated time stops over a stall of the process instead of
jumping, never goes backwards, and honours the waits that were asked for."""

from __future__ import annotations

import time

import pytest

from sitl.realtime_clock import SlippingClock


def test_a_stall_advances_time_by_the_max_gap_only_and_is_counted():
    clock = SlippingClock(0.005)
    t0 = clock.now_s()
    time.sleep(0.06)  # the process "not running" for 60 ms, without having asked to wait
    t1 = clock.now_s()
    assert t0 < t1 <= t0 + 0.005 + 1e-9
    assert clock.slips == 1 and clock.slipped_s >= 0.06 - 0.005 - 1e-3
    t2 = clock.now_s()
    assert t1 <= t2 < t1 + 0.005  # and from there on it runs at wall-clock rate again
    assert clock.stats()["count"] == 1


def test_a_wait_that_was_asked_for_is_not_a_stall():
    clock = SlippingClock(0.005)
    t0 = clock.now_s()
    clock.sleep_until(t0 + 0.05)
    t1 = clock.now_s()
    # at least the wait; at most the wait + one max gap however late the process woke
    assert t0 + 0.05 <= t1 <= t0 + 0.05 + 0.005 + 1e-9


def test_never_goes_backwards():
    clock = SlippingClock(0.002)
    last = clock.now_s()
    for i in range(2000):
        if i % 400 == 0:
            time.sleep(0.01)
        t = clock.now_s()
        assert t >= last
        last = t


def test_max_gap_must_be_positive():
    with pytest.raises(ValueError):
        SlippingClock(0.0)


def test_the_lag_is_won_back_in_pieces_and_bounded():
    clock = SlippingClock(0.005, max_lag_s=0.03)
    clock.now_s()
    time.sleep(0.1)  # a 100 ms stall: 95 ms behind, of which 30 ms may be won back
    t1 = clock.now_s()
    assert clock.lag_s == pytest.approx(0.03) and clock.given_up_s >= 0.06
    clock.catch_up(0.001)
    t2 = clock.now_s()
    assert t2 - t1 >= 0.001 and clock.lag_s == pytest.approx(0.029)
    for _ in range(100):
        clock.catch_up(0.001)
    assert clock.lag_s == 0.0 and clock.now_s() >= t1 + 0.03
    assert clock.stats()["lag_at_end_s"] == 0.0
