"""Pacer: the steps of a free-running simulation due on a wall-clock schedule, catch-up bounded."""

import pytest

from spanmorph_ros.core.pacer import MAX_CATCH_UP, Pacer

MS = 1_000_000  # ns
PERIOD = 10 * MS  # one step of 10 ms (100 Hz)
T0 = 5_000 * MS  # the schedule's start on the caller's clock


def started(factor: float = 1.0, steps: int = 0, max_catch_up: int = MAX_CATCH_UP) -> Pacer:
    pacer = Pacer(PERIOD, max_catch_up)
    pacer.start(T0, steps, factor)
    return pacer


def run(pacer: Pacer, wakeups: list[int], steps: int = 0) -> list[int]:
    """The steps handed out at each wake-up [ns], each taken before the next."""
    handed = []
    for now in wakeups:
        due = pacer.due(now, steps)
        handed.append(due)
        steps += due
    return handed


def test_one_step_is_due_per_period_of_wall_time_from_the_start() -> None:
    pacer = started()
    assert pacer.due(T0, 0) == 0
    assert run(pacer, [T0 + k * PERIOD for k in range(1, 6)]) == [1, 1, 1, 1, 1]


def test_due_is_the_nearest_whole_number_of_periods_less_the_steps_taken() -> None:
    pacer = started(steps=7)  # steps counted before the start do not count
    assert pacer.due(T0 + 3 * PERIOD + 4 * MS, 7) == 3  # 3.4 periods
    assert pacer.due(T0 + 3 * PERIOD + 6 * MS, 7) == 4  # 3.6 periods
    assert pacer.due(T0 + 3 * PERIOD + 6 * MS, 9) == 2


def test_a_late_wake_up_catches_up_the_steps_it_missed() -> None:
    pacer = started()
    assert run(pacer, [T0 + PERIOD, T0 + 5 * PERIOD, T0 + 6 * PERIOD]) == [1, 4, 1]


def test_a_backlog_beyond_the_catch_up_bound_is_dropped_and_the_schedule_restarts_there() -> None:
    pacer = started()
    late = T0 + 25 * PERIOD
    assert pacer.due(late, 0) == MAX_CATCH_UP == 10
    assert pacer.due(late, MAX_CATCH_UP) == 0  # the other 15 are gone
    assert run(pacer, [late + PERIOD, late + 2 * PERIOD], steps=MAX_CATCH_UP) == [1, 1]


@pytest.mark.parametrize("bound", [1, 3])
def test_the_catch_up_bound_is_a_parameter(bound: int) -> None:
    pacer = started(max_catch_up=bound)
    assert pacer.due(T0 + 4 * PERIOD, 0) == bound
    assert pacer.due(T0 + 4 * PERIOD + bound * PERIOD, bound) == bound  # just at the bound: not dropped
    assert pacer.due(T0 + 4 * PERIOD + bound * PERIOD, 2 * bound) == 0


def test_steps_handed_out_but_not_taken_stay_due() -> None:
    pacer = started()
    assert pacer.due(T0 + 3 * PERIOD, 0) == 3
    assert pacer.due(T0 + 3 * PERIOD, 1) == 2  # the caller took one, then stopped
    assert pacer.due(T0 + 4 * PERIOD, 1) == 3


def test_no_time_passed_or_a_clock_that_goes_back_hands_out_nothing() -> None:
    pacer = started()
    assert pacer.due(T0 + 2 * PERIOD, 0) == 2
    assert pacer.due(T0 + 2 * PERIOD, 2) == 0  # dt = 0
    assert pacer.due(T0 + PERIOD, 2) == 0  # the clock went back one period
    assert pacer.due(T0 - 100 * PERIOD, 2) == 0  # before the start: never negative, no re-anchoring
    assert pacer.due(T0 + 3 * PERIOD, 2) == 1  # past the schedule again: it resumes as it was


def test_the_factor_scales_wall_time_to_simulated_time() -> None:
    fast, slow = started(factor=5.0), started(factor=0.5)
    assert fast.wall_period == pytest.approx(2e-3) and slow.wall_period == pytest.approx(20e-3)
    assert fast.due(T0 + 2 * PERIOD, 0) == 10
    assert slow.due(T0 + 2 * PERIOD, 0) == 1


def test_a_rate_changed_at_run_time_restarts_the_schedule_from_then_without_a_burst() -> None:
    pacer = started()
    steps = sum(run(pacer, [T0 + k * PERIOD for k in range(1, 101)]))  # 1 s at 1x
    assert steps == 100
    now = T0 + 100 * PERIOD + 4 * MS
    pacer.start(now, steps, factor=4.0)
    assert pacer.wall_period == pytest.approx(2.5e-3)
    assert pacer.due(now, steps) == 0  # nothing of the old schedule stays due
    assert run(pacer, [now + k * PERIOD // 4 for k in range(1, 5)], steps) == [1, 1, 1, 1]


def test_a_restart_drops_a_pending_backlog() -> None:
    pacer = started()
    pacer.start(T0 + 7 * PERIOD, 0)
    assert pacer.due(T0 + 7 * PERIOD, 0) == 0
    assert pacer.due(T0 + 8 * PERIOD, 0) == 1


@pytest.mark.parametrize(("period_ns", "bound", "message"), [(0, 1, "period_ns must be > 0"),
                                                             (-PERIOD, 1, "period_ns must be > 0"),
                                                             (PERIOD, 0, "max_catch_up must be >= 1")])
def test_a_period_or_bound_out_of_range_is_refused(period_ns: int, bound: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Pacer(period_ns, bound)


@pytest.mark.parametrize("factor", [0.0, -1.0, float("nan")])
def test_a_factor_that_is_not_positive_is_refused(factor: float) -> None:
    with pytest.raises(ValueError, match="factor must be > 0"):
        Pacer(PERIOD).start(T0, 0, factor)
