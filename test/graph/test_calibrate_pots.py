"""`spanmorph calibrate pots --sim`: the potentiometers calibrated from the end stops, through the live graph.

The sim sensor (valve_driver's ``plant.sensors.pot``: the hardware) is set away from the
pipeline's calibration (potentiometer_publisher's, as the rig YAML has it: offsets 100 and 0
counts, 325.6 counts/rad): offsets +60 and -40 counts, gains +8 % and -7 %, an error of 10-15 deg
at the stops. The calibration must recover the sensor within 0.5 deg over the range between the
stops (the issue's figure), the range the joint travels. What limits it: the YAML's end stops
are the twin's rest fully driven at the nominal supply (test_end_stops), and the sim supply droops
(1.7 % over 10 s), which moves the rest by about 0.1 deg; a reading is the mean of 100 samples
with 0.5 count noise (0.01 deg). Measured: 0.14 deg (shoulder), 0.08 deg (elbow).
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import Probe, stop
from spanmorph_msgs.msg import ValveCommand

from spanmorph_ros.analysis.pot_calibration import range_error
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.calibration import PotentiometerParams, PotParams
from spanmorph_ros.core.config import build, read_ros_params
from spanmorph_ros.core.dac import Dac, load_dac_params
from spanmorph_ros.core.end_stops import EndStopParams
from spanmorph_ros.graph import build_graph

CONFIG = default_config()
CLI = [sys.executable, "-m", "spanmorph_ros.cli", "calibrate", "pots", "--sim"]
MIS_SET = {"shoulder": PotParams(offset_counts=160.0, counts_per_rad=351.7, sign=1),
           "elbow": PotParams(offset_counts=-40.0, counts_per_rad=302.8, sign=1)}
TOLERANCE = math.radians(0.5)
TIMEOUT = 180.0  # s: one calibration takes about 20 s on a quiet machine; it judges nothing


def _sensor(joint: str, params: PotParams) -> list[str]:
    return [arg for key in ("offset_counts", "counts_per_rad", "sign")
            for arg in ("--set", f"valve_driver:plant.sensors.pot.{joint}.{key}:={getattr(params, key)}")]


def _pipeline() -> tuple[PotentiometerParams, EndStopParams]:
    values = read_ros_params(CONFIG, "potentiometer_publisher")
    return (build(PotentiometerParams, values["calibration"], prefix="calibration."),
            build(EndStopParams, values["end_stops"], prefix="end_stops."))


def test_a_mis_set_potentiometer_is_recovered_within_half_a_degree_over_the_range(tmp_path):
    out = tmp_path / "pots.yaml"
    args = [*CLI, *_sensor("shoulder", MIS_SET["shoulder"]), *_sensor("elbow", MIS_SET["elbow"]),
            "--log-dir", str(tmp_path / "logs"), "-o", str(out)]
    proc = subprocess.Popen(args, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    try:
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        stop(proc, signal.SIGINT, grace=15.0)  # if it still runs: SIGINT, so that it centres and stops
    assert proc.returncode == 0, stdout + stderr
    adc, stops = _pipeline()
    found = read_ros_params(out, "potentiometer_publisher")["calibration"]
    for joint, true in MIS_SET.items():
        before = getattr(adc, joint)
        after = build(PotParams, found[joint], prefix=f"calibration.{joint}.")
        assert range_error(true, before, getattr(stops, joint)) > math.radians(5.0), joint  # the precondition
        assert range_error(true, after, getattr(stops, joint)) <= TOLERANCE, (joint, after)
        assert f"{joint}: end stops" in stdout and f"(end_stops.{joint})" in stdout
    build_graph({"params": [out]})  # bringup --params takes it (raises GraphError if not)


def _run_watched(args: list[str], tmp_path: Path, interrupt_after: str | None = None
                 ) -> tuple[int | None, str, dict[str, list[ValveCommand]]]:
    """Run the CLI while a probe records the valve commands; SIGINT it once stdout has ``interrupt_after``."""
    import rclpy

    from spanmorph_ros.ros import dds

    dds.init()
    probe = Probe("calibrate_pots_test", diagnostics=False)
    commands = {j: probe.record(ValveCommand, f"/valve/{j}/command", 1000) for j in MIS_SET}
    log = tmp_path / "cli.log"
    with open(log, "w") as sink:
        proc = subprocess.Popen(args, text=True, stdout=sink, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
    try:
        if interrupt_after is not None:
            assert probe.poll(lambda: interrupt_after in log.read_text() or proc.poll() is not None, TIMEOUT)
            time.sleep(1.0)  # into the ramp
            proc.send_signal(signal.SIGINT)
        assert probe.poll(lambda: proc.poll() is not None, TIMEOUT)
        probe.spin_for(0.5)  # the last centre commands
    finally:
        code = stop(proc, signal.SIGINT, grace=15.0)
        probe.node.destroy_node()
        rclpy.try_shutdown()
    return code, log.read_text(), {j: [m for _t, m in c] for j, c in commands.items()}


@pytest.mark.parametrize("interrupt", [False, True], ids=["reversed", "interrupted"])
def test_a_reversed_pot_is_an_error_naming_the_joint_and_every_end_centres_the_valves(tmp_path, interrupt):
    out = tmp_path / "pots.yaml"
    reversed_elbow = PotParams(offset_counts=1000.0, counts_per_rad=325.6, sign=-1)
    args = [*CLI, *_sensor("elbow", reversed_elbow), "--joint", "elbow", "-o", str(out)]
    code, text, commands = _run_watched(args, tmp_path, "driving elbow" if interrupt else None)
    if interrupt:
        assert code == 130 and "interrupted; valves centred, nothing written" in text, text
    else:
        assert code == 1, text
        assert "error: elbow: the counts fall" in text and "reversed potentiometer" in text, text
    assert not out.exists()
    centre_v, centre = Dac(load_dac_params(CONFIG)).centre
    driven = [m for m in commands["elbow"] if m.dac_counts != centre]
    assert driven, "the elbow was never driven"  # the precondition
    for joint, got in commands.items():
        assert got and all(m.dac_counts == centre and m.volts == centre_v for m in got[-10:]), joint
    assert all(m.dac_counts == centre for m in commands["shoulder"])  # not calibrated: held at the centre
