"""The freshness watchdog of every safety path, without ROS, on a hand-driven age source."""

from __future__ import annotations

import pytest

from spanmorph_ros.core.freshness import Freshness, State

MS = 1_000_000


class FakeClock:
    """An age source the test advances by hand [ns]."""

    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def make(*names: str, timeout: float = 0.1) -> tuple[Freshness, FakeClock]:
    clock = FakeClock()
    return Freshness(names or ("shoulder", "elbow"), timeout, clock), clock


def test_waits_then_expires_strictly_after_the_timeout_once():
    wd, clock = make()
    clock.ns = 10**12
    assert wd.expire() == []  # never recorded: nothing to expire (still waiting)
    assert wd.state("shoulder") is State.WAITING and wd.age("shoulder") is None
    clock.ns = 0
    assert wd.fresh("shoulder") is True
    clock.ns = 5 * MS
    assert wd.fresh("shoulder") is False  # already fresh
    clock.ns = 105 * MS
    assert wd.expire() == []  # exactly the timeout: still fresh
    assert wd.age("shoulder") == pytest.approx(0.1)
    clock.ns += 1
    assert wd.expire() == ["shoulder"]
    assert wd.state("shoulder") is State.STALE and wd.state("elbow") is State.WAITING
    clock.ns = 200 * MS
    assert wd.expire() == []  # named once
    assert wd.state("shoulder") is State.STALE
    clock.ns = 210 * MS
    assert wd.fresh("shoulder") is True  # recovers
    assert wd.state("shoulder") is State.FRESH


def test_the_timeout_can_change_while_running():
    wd, clock = make("elbow", timeout=1.0)
    wd.fresh("elbow")
    clock.ns = 500 * MS
    assert wd.expire() == []
    wd.timeout = 0.2
    assert wd.timeout == pytest.approx(0.2)
    assert wd.expire() == ["elbow"]


def test_inputs_age_independently():
    wd, clock = make("/joints/state", "/joints/target")
    wd.fresh("/joints/state")
    wd.fresh("/joints/target")
    for k in range(1, 20):  # feedback keeps coming every 10 ms, the target stopped at 0
        clock.ns = 10 * MS * k
        wd.fresh("/joints/state")
        stale = wd.expire()
        assert stale == ([] if k <= 10 else ["/joints/target"] if k == 11 else [])
    assert wd.state("/joints/state") is State.FRESH and wd.state("/joints/target") is State.STALE
    assert wd.age("/joints/target") == pytest.approx(0.19)


@pytest.mark.parametrize("timeout", [0.005, 0.1, 10.0])
def test_ages_are_exact_integers_of_the_age_source(timeout):
    wd, clock = make("raw", timeout=timeout)
    clock.ns = 123_456_789
    wd.fresh("raw")
    clock.ns += round(timeout * 1e9)
    assert wd.expire() == []
    clock.ns += 1
    assert wd.expire() == ["raw"]


def test_an_age_source_that_stops_is_the_callers_choice_never_a_default():
    """The watchdog measures ages only on the source it is given: a source that stops stops expiry,
    which is why the nodes give the steady clock (this is the lockstep seam, see the module doc)."""
    wd, clock = make("raw")
    wd.fresh("raw")
    for _ in range(100):
        assert wd.expire() == []  # the source never advances: nothing goes stale
    clock.ns = 101 * MS
    assert wd.expire() == ["raw"]

