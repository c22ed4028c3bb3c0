"""Issue 7, "tuned gains work": sweep -> `spanmorph tune` -> the sim graph tracks a 0.5 rad/s span sine
with less RMS joint error than the rig config's hand-tuned gains.

The sweep is the short one (1 and 3 rad/s, the 1-3 band) on the 6 bar rig; both graph runs are the
`make demo` bring-up (span 50 +/- 20 % at 0.5 rad/s), 20 s each, analysed from 5 s on as `spanmorph plot`.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from spanmorph_ros.analysis import sweep
from spanmorph_ros.analysis.fig15 import Fig15Options, load_stages, span_omega, tracking
from spanmorph_ros.cli import main
from spanmorph_ros.core.config import build
from spanmorph_ros.core.plant.rig import load_plant_params
from spanmorph_ros.graph import default_config

JOINTS = ("shoulder", "elbow")


def _rms_errors(tmp_path: Path, name: str, extra: list[str]) -> dict[str, float]:
    bag = tmp_path / name
    subprocess.run([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--record",
                    "--bag", str(bag), "--duration", "20", "--set", "span_command:profile.kind:=sine",
                    *extra],
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, check=True, timeout=90)
    stages = load_stages(bag, Fig15Options(start=5.0))
    omega = span_omega(stages)
    assert omega == pytest.approx(0.5, rel=0.05)
    return {row.joint: row.rms_error for row in tracking(stages, omega)}


def test_gains_from_tune_track_better_than_the_default_gains(tmp_path):
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0], "bands": ["1-3"], "cycles": 2, "window": 2.0,
                                         "supply": 6.0e5})
    records = sweep.run_sim_sweep(load_plant_params(default_config()), JOINTS, options, workers=2)
    results = {j: sweep.analyse(j, records[j], options) for j in JOINTS}
    document = sweep.to_json(results, options, {"backend": "sim"})
    model = sweep.write_results(tmp_path / "results.json", document)
    gains = tmp_path / "gains.yaml"
    for joint in JOINTS:
        assert main(["tune", "--model", str(model), "--joint", joint, "--band", "1-3",
                     "--method", "skogestad", "--closed-loop-tau", "0.3", "-o", str(gains)]) == 0

    default = _rms_errors(tmp_path, "default", [])
    tuned = _rms_errors(tmp_path, "tuned", ["--params", str(gains)])
    print(f"RMS joint error [rad] default {default}, tuned {tuned}")
    for joint in JOINTS:
        assert tuned[joint] < 0.85 * default[joint], (joint, default, tuned)
