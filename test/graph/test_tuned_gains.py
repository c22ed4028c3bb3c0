"""Issue 7, "tuned gains work": sweep -> `spanmorph tune` -> the sim graph tracks a 0.5 rad/s span sine
with less RMS joint error than the rig config's hand-tuned gains, by the figures the README quotes.

The test runs bench/tuned_gains.py's procedure (:func:`compare`), the one whose figures the README
quotes ("Tracking on the simulated rig"): the short 6 bar sim sweep (1 and 3 rad/s, band 1-3, 2
cycles, 2 s windows), `spanmorph tune` per joint (band 1-3 rad/s, SIMC, closed-loop tau 0.3 s),
then the `make demo` bring-up in lockstep, 20 s of sim time with and without the tuned gains, RMS
joint error from 5 s on (on the messages' header stamps). Each run must hold the lockstep
contract: every plant step answered (2000 steps to 20 s, 0 stale) and every step's target and joint
state in the analysed window recorded.

Tolerance: QUOTED, half a unit of the README's last quoted digit (1e-4 rad). The lockstep twin is
the same to the last bit in every run, idle or loaded (test_determinism.py), so the README's
rounding is the only slack; a change of the plant, the sweep, the tuning or the graph that moves a
figure by more fails here until the README quotes the new figure.
"""

from __future__ import annotations

import pytest
from harness import bench_module

JOINTS = ("shoulder", "elbow")
README_RMS = {"shoulder": (0.0081, 0.0037), "elbow": (0.0075, 0.0045)}
"""[rad] RMS joint error, (hand-tuned defaults, tuned): README, "Tracking on the simulated rig"."""
QUOTED = 0.5e-4  # [rad]


def test_gains_from_tune_track_better_than_the_default_gains_by_the_readme_figures(tmp_path):
    bench = bench_module("tuned_gains")
    result = bench.compare(tmp_path, "short")
    print(bench.report(result))
    for run in (result.default, result.tuned):
        assert run.tally == (bench.DURATION * 10**9 // bench.STEP_NS, float(bench.DURATION), 0), run.tally
        assert run.missing == dict.fromkeys(bench.TOPICS, 0), f"steps of the window missing: {run.missing}"
        assert run.omega == pytest.approx(0.5, rel=0.05)
    default, tuned = result.default.rms, result.tuned.rms
    for joint in JOINTS:
        assert tuned[joint] < 0.85 * default[joint], (joint, default, tuned)
        assert (default[joint], tuned[joint]) == pytest.approx(README_RMS[joint], abs=QUOTED), joint
