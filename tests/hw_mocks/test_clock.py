"""The simulated board clock: exact integer arithmetic, drift, inverse, 32-bit wrap start."""

import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hw_mocks.clock import DEFAULT_START_US, NEAR_WRAP32_START_US, SimClock


class FakeTime:
    def __init__(self, t=5_000_000_000):
        self.t = t

    def __call__(self):
        return self.t


def test_starts_at_the_offset_and_counts_host_time():
    ft = FakeTime()
    c = SimClock(start_us=123_456_789, time_ns=ft)
    assert c.now_us() == c() == 123_456_789
    ft.t += 1_500_999  # 1500.999 µs: whole µs only
    assert c.now_us() == 123_456_789 + 1500
    assert c.now_ns() == 123_456_789_000 + 1_500_999


def test_default_offset_is_not_zero_and_wrap_start_is_below_2_32():
    assert SimClock().now_us() >= DEFAULT_START_US > 0
    assert (1 << 32) - 2_000_000 < NEAR_WRAP32_START_US < (1 << 32)


@pytest.mark.parametrize("ppm", [0.0, 100.0, -250.0, 20_000.0])
def test_rate_is_one_plus_ppm(ppm):
    ft = FakeTime()
    c = SimClock(ppm=ppm, start_us=0, time_ns=ft)
    ft.t += 10_000_000_000  # 10 s of host time
    assert c.now_us() == pytest.approx(10_000_000 * (1 + ppm * 1e-6), abs=1)


def test_crosses_the_32_bit_wrap_as_a_64_bit_count():
    ft = FakeTime()
    c = SimClock(start_us=NEAR_WRAP32_START_US, time_ns=ft)
    ft.t += 2_000_000_000
    assert c.now_us() == NEAR_WRAP32_START_US + 2_000_000 > (1 << 32)


@given(ppm=st.floats(-1000, 1000), board_us=st.integers(0, 10**12))
def test_host_ns_at_inverts_board_us_at(ppm, board_us):
    c = SimClock(ppm=ppm, start_us=0, time_ns=FakeTime(0))
    h = c.host_ns_at(board_us)
    assert c.board_us_at(h) == board_us
    assert c.board_ns_at(h - 1) < board_us * 1000  # the first host ns that reads board_us


def test_follows_the_real_monotonic_clock():
    c = SimClock(ppm=50.0)
    a = time.monotonic_ns()
    b = c.now_us()
    z = time.monotonic_ns()
    assert c.board_us_at(a) <= b <= c.board_us_at(z)
    assert abs(c.host_time(b) - (a + z) / 2e9) < (z - a) / 1e9 + 1e-6


def test_rejects_nonsense():
    with pytest.raises(ValueError, match="start_us"):
        SimClock(start_us=-1)
    with pytest.raises(ValueError, match="ppm"):
        SimClock(ppm=1e6)
