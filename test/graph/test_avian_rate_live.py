"""`spanmorph experiment avian-rate --live`: rates through the lockstep graph agree with the offline chain.

The live run plays the ramp as span_command's CSV profile through `spanmorph bringup --lockstep
--record` (rate limits lifted) and reads /span/command and /wing/measured from the bag, so load
only makes it slower. What differs from the offline chain, and the tolerances it justifies:
the live PIDs see the potentiometers (0.5 count noise, 0.18 deg a count) where the offline chain
reads the true angles, and the span command is one tick (10 ms) later. Measured at 10 %/s: mean
rates 9.37 / 8.86 %/s live against 9.45 / 8.92 offline (under 1 %), lags -0.001 / 0.094 s against
0.058 / 0.061 s. RATE_TOL = 5 % and LAG_TOL = 0.15 s, both far inside the 10 %/s -> 20 %/s change
of the extension rate (9.4 -> 14.2 %/s) the experiment is there to find.
"""

from __future__ import annotations

import csv
import subprocess
import sys

RATE_TOL = 0.05
LAG_TOL = 0.15  # [s]
CLI = [sys.executable, "-m", "spanmorph_ros.cli", "experiment", "avian-rate", "--rates", "10",
       "--refine", "0"]


def _rows(out) -> dict[str, dict[str, str]]:
    with open(out / "rates.csv") as f:
        return {r["direction"]: r for r in csv.DictReader(f)}


def test_a_live_ramp_matches_the_offline_chain(tmp_path):
    live, offline = tmp_path / "live", tmp_path / "offline"
    done = subprocess.run([*CLI, "--live", "--out", str(live)], capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout + done.stderr
    ref = subprocess.run([*CLI, "--out", str(offline)], capture_output=True, text=True, timeout=120,
                         stdin=subprocess.DEVNULL)
    assert ref.returncode == 0, ref.stderr
    assert "ramp 10 %/s (live)" in done.stdout
    got, want = _rows(live), _rows(offline)
    assert set(got) == set(want) == {"extension", "retraction"}
    for direction in got:
        assert float(got[direction]["demanded_mean_pct_s"]) == float(want[direction]["demanded_mean_pct_s"])
        rate, expected = float(got[direction]["mean_rate_pct_s"]), float(want[direction]["mean_rate_pct_s"])
        assert abs(rate - expected) <= RATE_TOL * expected, (direction, rate, expected)
        assert abs(float(got[direction]["lag_s"]) - float(want[direction]["lag_s"])) <= LAG_TOL, direction
    assert (live / "bag_ramp_10_pct_per_s" / "metadata.yaml").is_file()
