"""The lockstep contract's two sides, without ROS (spanmorph_ros.core.lockstep).

StepGate: the plant waits on every active joint's answer to the current sample, matched by stamp;
its tally line (printed by valve_driver at exit) parses back with parse_tally.
TargetPairing: a feedback is answered with the target of the previous feedback's tick, chosen by
stamps alone, so the answer does not depend on whether the target or the feedback came first.
"""

from __future__ import annotations

import pytest

from spanmorph_ros.core.freshness import Freshness, State
from spanmorph_ros.core.lockstep import StepGate, Tally, TargetPairing, parse_tally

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


class TestTally:
    def test_the_line_is_the_one_the_readme_quotes_and_parses_back(self):
        gate = StepGate(("shoulder", "elbow"))
        for k in range(1, 601):
            gate.begin(k * 10 * MS)
            gate.answer("shoulder", k * 10 * MS)
            gate.answer("elbow", k * 10 * MS)
        tally = gate.tally(6000 * MS)
        assert tally.line() == "lockstep: 600 steps to sim time 6.000 s, 0 stale (shoulder 0, elbow 0)"
        log = f"starting\n[valve_driver] {tally.line()}\n[INFO] shutdown\n"
        assert parse_tally(log) == Tally(600, 6.0, 0, {"shoulder": 0, "elbow": 0}) == tally

    def test_stale_steps_per_joint_and_the_sim_time_to_the_ms_round_trip(self):
        gate = StepGate(("shoulder", "elbow"))
        gate.begin(10 * MS)
        gate.answer("shoulder", 10 * MS)
        gate.stale()
        gate.begin(20 * MS)
        gate.stale()
        line = gate.tally(1_234_567_891).line()
        assert line == "lockstep: 2 steps to sim time 1.235 s, 2 stale (shoulder 1, elbow 2)"
        assert parse_tally(line) == Tally(2, 1.235, 2, {"shoulder": 1, "elbow": 2})

    def test_a_gate_without_joints_round_trips(self):
        line = StepGate(()).tally(0).line()
        assert line == "lockstep: 0 steps to sim time 0.000 s, 0 stale ()"
        assert parse_tally(line) == Tally(0, 0.0, 0, {})

    def test_a_log_without_the_line_gives_none(self):
        assert parse_tally("") is None
        assert parse_tally("[valve_driver] lockstep: at sim.end_time, holding; 0 stale steps\n") is None

    @pytest.mark.parametrize("line", [
        "lockstep: 600 steps to sim time 6.000 s, 0 stale",  # the per-joint counts cut off
        "lockstep: 600 steps to sim time 6 s, 0 stale (shoulder 0, elbow 0)",  # not to the ms
        "lockstep: 600 steps to sim time 6.000 s, 0 stale (shoulder 0, elbow)",
        "lockstep: 600 steps to sim time 6.000 s, 0 stale (shoulder 0, elbow 0) and more",
    ])
    def test_a_malformed_tally_line_is_an_error_naming_it(self, line):
        with pytest.raises(ValueError, match=r"^malformed lockstep tally line: '\[valve_driver\] lockstep: "):
            parse_tally(f"before\n[valve_driver] {line}\nafter\n")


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
