"""RateMeter: the mean rate of the arrivals in a sliding window."""

import pytest

from spanmorph_ros.core.rate import RateMeter

MS = 1_000_000  # ns


def test_the_rate_is_the_mean_rate_between_the_arrivals_in_the_window() -> None:
    meter = RateMeter(1.0)
    for k in range(11):
        meter.arrive(k * 10 * MS)  # 100 Hz for 100 ms
    assert meter.rate(100 * MS) == pytest.approx(100.0)


def test_arrivals_older_than_the_window_no_longer_count() -> None:
    meter = RateMeter(0.5)
    for k in range(100):
        meter.arrive(k * 10 * MS)  # 100 Hz for 1 s ...
    for k in range(1, 11):
        meter.arrive(990 * MS + k * 50 * MS)  # ... then 20 Hz for 0.5 s
    assert meter.rate(1490 * MS) == pytest.approx(20.0)


@pytest.mark.parametrize("arrivals", [[], [5 * MS], [5 * MS, 5 * MS]])
def test_fewer_than_two_distinct_arrival_times_give_zero(arrivals: list[int]) -> None:
    meter = RateMeter(1.0)
    for t in arrivals:
        meter.arrive(t)
    assert meter.rate(10 * MS) == 0.0


def test_the_window_can_change_at_run_time_and_must_be_positive() -> None:
    meter = RateMeter(1.0)
    for k in range(101):
        meter.arrive(k * 10 * MS)
    meter.window = 0.1
    assert meter.window == pytest.approx(0.1)
    assert meter.rate(1000 * MS) == pytest.approx(100.0)
    with pytest.raises(ValueError, match="window must be > 0 s"):
        meter.window = 0.0
