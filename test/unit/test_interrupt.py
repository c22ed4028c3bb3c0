"""The tools' interrupt is held while rclpy runs and delivered, to the handler in place, after it."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import pytest

from spanmorph_ros.ros.interrupt import deferred_interrupt


@pytest.fixture
def handlers() -> Iterator[None]:
    """Both signals as the ``spanmorph`` CLI sets them (KeyboardInterrupt); restored afterwards."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in saved:
        signal.signal(s, signal.default_int_handler)
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_the_block_interrupts_at_its_end_not_inside(handlers, signum):
    after: list[str] = []
    with pytest.raises(KeyboardInterrupt), deferred_interrupt():
        os.kill(os.getpid(), signum)
        after.append("the rest of the block ran")  # a KeyboardInterrupt here is what rclpy must not see
    assert after == ["the rest of the block ran"]
    assert signal.getsignal(signum) is signal.default_int_handler


def test_two_signals_interrupt_once_and_none_leaves_the_handlers_as_they_were(handlers):
    with pytest.raises(KeyboardInterrupt), deferred_interrupt():
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
    with deferred_interrupt():
        pass  # nothing raised
    assert all(signal.getsignal(s) is signal.default_int_handler for s in (signal.SIGINT, signal.SIGTERM))


def test_an_ignored_signal_stays_ignored(handlers):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with deferred_interrupt():
        os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
