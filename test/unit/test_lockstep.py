"""The lockstep contract's two sides, without ROS (spanmorph_ros.core.lockstep).

StepGate: the plant waits on every active joint's answer to the current sample, matched by stamp.
TargetPairing: a feedback is answered with the target of the previous feedback's tick, chosen by
stamps alone, so the answer does not depend on whether the target or the feedback came first.
"""

from __future__ import annotations

import pytest

from spanmorph_ros.core.freshness import Freshness, State
from spanmorph_ros.core.lockstep import StepGate, TargetPairing

MS = 1_000_000


class TestStepGate:
    def test_a_step_is_ready_only_when_every_joint_answered_its_stamp(self):
        gate = StepGate(("shoulder", "elbow"))
        gate.begin(10 * MS)
        assert not gate.answer("shoulder", 10 * MS)
        assert gate.waiting == ("elbow",)
        assert not gate.answer("elbow", 0)  # an answer to an earlier sample does not count
        assert gate.answer("elbow", 10 * MS)
        assert gate.ready and gate.answered_once

    def test_a_stale_step_is_counted_per_joint_that_had_not_answered(self):
        gate = StepGate(("shoulder", "elbow"))
        gate.begin(10 * MS)
        gate.answer("shoulder", 10 * MS)
        assert gate.stale() == ("elbow",)
        gate.begin(20 * MS)
        assert gate.stale() == ("shoulder", "elbow")
        assert (gate.steps, gate.stale_steps, gate.missed) == (2, 2, {"shoulder": 1, "elbow": 2})
        assert not gate.answered_once


class TestTargetPairing:
    def test_the_first_feedback_waits_for_the_target_of_its_own_tick(self):
        pairing = TargetPairing()
        assert pairing.pick(10 * MS) is None
        pairing.add(10 * MS, 0.5)
        assert pairing.pick(10 * MS) == 0.5

    @pytest.mark.parametrize("target_first", [True, False])
    def test_the_answer_is_the_previous_ticks_target_whichever_arrives_first(self, target_first):
        pairing = TargetPairing()
        pairing.add(10 * MS, 0.1)
        assert pairing.pick(10 * MS) == 0.1  # feedback at 10 ms answered
        # feedback at 20 ms: its previous is 10 ms; the target of 20 ms may or may not be in yet
        if target_first:
            pairing.add(20 * MS, 0.2)
        assert pairing.pick(10 * MS) == 0.1
        if not target_first:
            pairing.add(20 * MS, 0.2)
        assert pairing.pick(20 * MS) == 0.2  # feedback at 30 ms

    def test_it_waits_while_the_previous_ticks_target_is_missing(self):
        pairing = TargetPairing()
        pairing.add(10 * MS, 0.1)
        assert pairing.pick(20 * MS) is None
        pairing.add(20 * MS, 0.2)
        assert pairing.pick(20 * MS) == 0.2
        assert pairing.latest == 20 * MS

    def test_after_steps_without_waiting_the_earliest_held_target_is_used(self):
        pairing = TargetPairing()
        pairing.add(40 * MS, 0.4)
        pairing.add(50 * MS, 0.5)
        assert pairing.pick(30 * MS) == 0.4


def test_freshness_by_stamps_ages_on_the_sample_in_hand_not_on_arrival():
    now = [0]
    fresh = Freshness(("cmd",), 0.1, lambda: now[0])
    fresh.fresh("cmd", at=50 * MS)  # arrived whenever; fresh at its stamp
    now[0] = 150 * MS
    assert fresh.expire() == []  # 100 ms old: not beyond the timeout
    now[0] = 151 * MS
    assert fresh.expire() == ["cmd"]
    assert fresh.state("cmd") is State.STALE
