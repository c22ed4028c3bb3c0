"""`spanmorph sysid sweep --live --backend sim`: the sweep through the live graph agrees with the offline one.

The live sim sweep runs in lockstep (analysis/live_sweep.py): the sweep answers every joint state
stamped t with the valve commands stamped t, and the valve driver steps the plant only on those
answers, so the run is the same on a busy machine as on an idle one. The test also holds the
contract: every plant step from the first sample to the end of the sweep was answered (the bag's
command and joint-state stamps are exactly the sim-time grid), none stale (the driver's exit line).

Tolerances (justified by what differs between the two, not tuned to pass):
- GAIN_TOL = 8 % and PHASE_TOL = 4 deg. The live path sees (a) the potentiometer: 3.1 mrad
  (0.18 deg) per count on 11-20 deg amplitudes, < 0.1 % after a sine fit over ~300 samples, and the
  DAC's quantisation of the command; (b) one continuous run: each frequency starts from the state
  the previous one left (after one settle cycle, 2.1 s at 3 rad/s), where the offline sweep starts
  every frequency from the plant's initial state; (c) the window: the bag path finds its cycles
  from the command's zero crossings, the offline path knows them, and with only 2 analysed cycles
  of a strongly nonlinear response (angle sine-fit R^2 ~0.92) a shifted window moves the gain by a
  few %; (d) the plant's 10 ms step (the driver's 100 Hz) where the offline run steps at dt = 20 ms.
  Timing no longer differs: in lockstep each command holds over exactly its 20 ms (two plant steps).
  Measured on the deterministic twin: live vs offline gain +0.02 % and phase +0.01 deg at 1 rad/s,
  -5.2 % and +2.5 deg at 3 rad/s; the 3 rad/s difference is (b) alone (an offline run of the same
  continuous input reproduces the live numbers to 0.1 % and 0.14 deg; (d) changes nothing). The
  tolerances are those the real-time test had; they stay far below the 45 % gain drop from 1 to
  3 rad/s the test also checks.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

from harness import stop

from spanmorph_ros.cli import main
from spanmorph_ros.core.lockstep import parse_tally
from spanmorph_ros.recording.reader import Bag

GAIN_TOL = 0.08
PHASE_TOL = 4.0  # [deg]
CLI = [sys.executable, "-m", "spanmorph_ros.cli", "sysid", "sweep"]
SWEEP = ["--freqs", "1,3", "--cycles", "2", "--settle", "0", "--window", "0"]
PERIOD_NS = 10_000_000  # the valve driver's sample period (rig YAML sample_rate 100 Hz): one plant step
DT_NS = 20_000_000  # the sweep's dt (50 Hz)
SAMPLES = round(3 * 2 * math.pi / 0.02) + round(3 * 2 * math.pi / 3 / 0.02)
"""1 settle + 2 analysed cycles per frequency at 50 Hz."""


def _points(out: Path) -> dict[float, dict]:
    doc = json.loads((out / "results.json").read_text())
    return {p["omega_rad_per_s"]: p for p in doc["joints"]["shoulder"]["points"]}


def _stamps(bag: Path, topic: str) -> list[int]:
    """The distinct header stamps [ns] of ``topic`` in ``bag``, ascending."""
    with Bag(bag) as b:
        return sorted({m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                       for _topic, _log, m in b.decoded([topic])})


def test_live_sim_sweep_matches_the_offline_sweep(tmp_path):
    live, offline = tmp_path / "live", tmp_path / "offline"
    proc = subprocess.Popen([*CLI, "--live", "--backend", "sim", *SWEEP, "--out", str(live)], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        ref = subprocess.run([*CLI, "--backend", "sim", *SWEEP, "--workers", "1", "--out", str(offline)],
                             text=True, capture_output=True, stdin=subprocess.DEVNULL, timeout=60.0)
        out, err = proc.communicate(timeout=120.0)
    finally:
        stop(proc, signal.SIGINT, grace=15.0)  # if it still runs: SIGINT first, so that it stops its graph
    assert ref.returncode == 0, ref.stderr
    assert proc.returncode == 0, out + err
    for name in ("results.json", "bode.png", "validation.png"):
        assert (live / name).stat().st_size > 0
    doc = json.loads((live / "results.json").read_text())
    assert doc["source"]["backend"] == "live sim"
    assert doc["source"]["published"]["shoulder"] == {"samples": SAMPLES, "late": 0}
    bag = Path(doc["source"]["bags"]["shoulder"])
    assert bag.is_dir()
    # Lockstep: the plant's first step (to 10 ms) on the centre, then sweep sample n over
    # [10 ms + n dt, 10 ms + (n + 1) dt), answered on each plant step, the plant held at the end.
    end = PERIOD_NS + SAMPLES * DT_NS
    assert _stamps(bag, "/valve/shoulder/command") == list(range(PERIOD_NS, end, PERIOD_NS))
    assert _stamps(bag, "/joints/state") == list(range(PERIOD_NS, end + 1, PERIOD_NS))
    driver = parse_tally((live / "logs" / "valve_driver.log").read_text())
    assert driver is not None, "no lockstep line from the valve driver"
    assert driver[:3] == (end // PERIOD_NS, round(end * 1e-9, 3), 0), driver.line()
    got, want = _points(live), _points(offline)
    assert sorted(got) == [1.0, 3.0]
    print("live vs offline: " + ", ".join(
        f"{w:g} rad/s gain {got[w]['gain_rad_per_V'] / want[w]['gain_rad_per_V'] - 1:+.2%} phase "
        f"{got[w]['phase_deg'] - want[w]['phase_deg']:+.2f} deg" for w in sorted(got)))
    for w in (1.0, 3.0):
        g, r = got[w], want[w]
        assert g["ok"], g["problems"]
        assert abs(g["omega_analysed_rad_per_s"] / w - 1) < 0.01
        assert abs(g["gain_rad_per_V"] / r["gain_rad_per_V"] - 1) < GAIN_TOL, (w, g, r)
        assert abs(g["phase_deg"] - r["phase_deg"]) < PHASE_TOL, (w, g, r)
    assert got[3.0]["amplitude_deg"] < 0.75 * got[1.0]["amplitude_deg"]


def test_live_flags_are_checked_before_any_node_starts(tmp_path, capsys):
    for args, message in ((["--backend", "serial"], "add --live"),
                          (["--live", "--backend", "bag"], "--live runs a sweep"),
                          (["--live", "--backend", "sim", "--port", "/dev/null"], "--port is for"),
                          (["--live", "--backend", "sim", "--freqs", "200"], "Nyquist"),
                          (["--live", "--backend", "sim", "--supply", "9"], "exceeds the shoulder")):
        assert main(["sysid", "sweep", *args, "--out", str(tmp_path / "x")]) == 2, args
        assert message.lower() in capsys.readouterr().err.lower(), args
    assert not (tmp_path / "x" / "logs").exists()
