"""``spanmorph calibrate plant``: the twin calibrated from a bag of a rig whose parameters differ.

The round trip of issue 16: a bag of the simulated rig with perturbed parameters (shoulder lever
radius -20 %, the DMSP-20's antagonist stretch stiffness 2000 N per unit strain where the default
rig has none, shoulder exhaust restriction x 0.5), written as the graph records it (valve
commands, calibrated potentiometer angles and SPAU pressures decoded from the sensor counts, with
their noise, and /rig/supply with the rig's supply ripple), is calibrated from the default config
back to within 5 % of the true values; the calibrated twin then predicts a second bag of another
profile with an RMS angle error under 1 deg.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from spanmorph_ros.analysis import plant_calibration as pc
from spanmorph_ros.cli import main
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.calibration import Potentiometer, PressureSensor
from spanmorph_ros.core.plant.rig import PlantParams, Rig, load_plant_params
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic

T = default_types()
T0 = 1_800_000_000 * 10**9
DT = 0.01
FITTED = "radius,stretch_stiffness,exhaust_cda"


def _true_params(base: PlantParams) -> PlantParams:
    s = base.shoulder
    valve = dataclasses.replace(s.valve, exhaust_cda=0.5 * s.valve.exhaust_cda)
    dmsp20 = dataclasses.replace(base.pam.dmsp20, stretch_stiffness=2000.0)
    return dataclasses.replace(base, shoulder=dataclasses.replace(s, radius=0.8 * s.radius, valve=valve),
                               pam=dataclasses.replace(base.pam, dmsp20=dmsp20))


def _multisine(seconds: float) -> np.ndarray:
    """Both valves through their proportional band at 0.7-7.3 rad/s, faded in over 3 s."""
    t = np.arange(round(seconds / DT)) * DT
    fade = np.clip(t / 3.0, 0.0, 1.0)
    return 5.0 + fade[:, None] * np.stack([
        1.2 * np.sin(0.7 * t) + 0.6 * np.sin(2.3 * t + 1.0) + 0.3 * np.sin(6.1 * t),
        1.0 * np.sin(0.9 * t + 2.0) + 0.6 * np.sin(3.1 * t) + 0.3 * np.sin(7.3 * t + 0.5)], axis=1)


def _steps(seconds: float) -> np.ndarray:
    """Another profile: held steps of 2 s between 3.8 and 6.2 V, and a slow sine on the elbow."""
    t = np.arange(round(seconds / DT)) * DT
    levels = np.array([5.0, 6.0, 4.2, 5.6, 3.8, 6.2, 4.6, 5.3])
    return np.stack([levels[(t // 2.0).astype(int) % len(levels)], 5.0 + 0.9 * np.sin(0.4 * t)], axis=1)


def write_rig_bag(path: Path, params: PlantParams, volts: np.ndarray, seed: int = 1,
                  topics: tuple[str, ...] = ("command", "state", "pressure", "supply")) -> Path:
    """The rig's run under ``volts`` (n, 2) as the graph records it (compiled: the fit's own stepper)."""
    traj = Rig(params.compiled(), seed=seed).run(volts, DT)
    pots = [Potentiometer(j, getattr(params.sensors.pot, j), params.sensors.pot) for j in traj.joints]
    spau = PressureSensor("pressure", params.sensors.pressure)
    header = lambda ns: T.message_class("std_msgs/msg/Header")(
        T.message_class("builtin_interfaces/msg/Time")(ns // 10**9, ns % 10**9), "")
    vc, js = "spanmorph_msgs/msg/ValveCommand", "sensor_msgs/msg/JointState"
    fp = "sensor_msgs/msg/FluidPressure"
    with BagWriter(path) as w:
        add = lambda name, kind: w.add_topic(Topic(name, T.schema(kind)))
        cmd = {j: add(f"/valve/{j}/command", vc) for j in traj.joints} if "command" in topics else {}
        state = add("/joints/state", js) if "state" in topics else None
        pres = {m: add(f"/rig/pressure/{m}", fp) for m in traj.muscles} if "pressure" in topics else {}
        supply = add("/rig/supply", fp) if "supply" in topics else None
        fluid = lambda ns, pa: T.serialize(T.message_class(fp)(header(ns), float(pa), 0.0), fp)
        for k in range(len(traj.t)):
            start, end = T0 + round(k * DT * 1e9), T0 + round((k + 1) * DT * 1e9)
            for i, j in enumerate(cmd):
                command = T.message_class(vc)(header(start), j, float(volts[k, i]), 0)
                w.write(cmd[j], start, T.serialize(command, vc))
            if state is not None:
                angles = np.array([p.angle(int(c)) for p, c in zip(pots, traj.pot_counts[k], strict=True)])
                joints = T.message_class(js)(header(end), list(traj.joints), angles, np.zeros(2), np.zeros(0))
                w.write(state, end, T.serialize(joints, js))
            for i, m in enumerate(pres):
                w.write(pres[m], end, fluid(end, spau.pressure(int(traj.pressure_counts[k, i]))))
            if supply is not None:
                w.write(supply, end, fluid(end, traj.supply[k] + params.gas.p_atm))
    return path


@pytest.fixture(scope="module")
def rig():
    return load_plant_params(default_config())


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, rig):
    """The CLI's calibration of the shoulder from a 60 s multi-sine bag of the perturbed rig."""
    d = tmp_path_factory.mktemp("calibrate")
    bag = write_rig_bag(d / "sweep", _true_params(rig), _multisine(60.0))
    out = d / "calibrated.yaml"
    code = main(["calibrate", "plant", "--bag", str(bag), "--joint", "shoulder", "--params", FITTED,
                 "-o", str(out)])
    return code, out, d


def test_the_round_trip_recovers_the_true_parameters_within_5_percent(calibrated, rig):
    code, out, _ = calibrated
    assert code == 0
    fitted = load_plant_params(out)  # what `spanmorph bringup --config` reads
    true = _true_params(rig)
    assert fitted.shoulder.radius == pytest.approx(true.shoulder.radius, rel=0.05)
    assert fitted.pam.dmsp20.stretch_stiffness == pytest.approx(2000.0, rel=0.05)
    assert fitted.shoulder.valve.exhaust_cda == pytest.approx(true.shoulder.valve.exhaust_cda, rel=0.05)
    assert fitted.elbow == rig.elbow  # only what was fitted changes
    report = json.loads(out.with_suffix(".json").read_text())
    assert [p["name"] for p in report["parameters"]] == ["shoulder.radius", "pam.dmsp20.stretch_stiffness",
                                                         "shoulder.exhaust_cda"]
    assert all(p["ci95"] is not None and p["ci95"] > 0.0 for p in report["parameters"])
    # The calibrated twin matches its bag to the sensors' noise (pot noise 1.5e-3 rad = 0.09 deg).
    assert report["rms_after"]["shoulder"] < 0.2 < report["rms_before"]["shoulder"]
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_the_calibrated_twin_predicts_another_profile_within_1_deg(calibrated, rig):
    _, out, d = calibrated
    bag = write_rig_bag(d / "steps", _true_params(rig), _steps(30.0), seed=5)
    recording = pc.read_plant_bag(bag, ("shoulder",))
    keep = recording.t > 2.0
    for twin, worse in ((load_plant_params(out), False), (rig, True)):
        theta, _ = pc.simulate(twin, recording)
        rms = math.degrees(float(np.sqrt(np.mean((theta[keep, 0] - recording.theta[keep, 0]) ** 2))))
        assert (rms > 1.0) if worse else (rms < 1.0), rms  # the uncalibrated twin does not


def test_a_bag_without_the_supply_fits_its_droop(tmp_path, rig):
    """Without /rig/supply the regulator's droop is fitted beside the parameters: the radius and the
    exhaust come back within 5 %, the weakly identified stretch stiffness within 25 %."""
    bag = write_rig_bag(tmp_path / "nosupply", _true_params(rig), _multisine(60.0),
                        topics=("command", "state", "pressure"))
    recording = pc.read_plant_bag(bag, ("shoulder",))
    assert recording.supply is None
    result = pc.fit_plant(recording, rig, FITTED.split(","))
    radius, stiffness, exhaust = result.fitted
    true = _true_params(rig)
    assert radius == pytest.approx(true.shoulder.radius, rel=0.05)
    assert exhaust == pytest.approx(true.shoulder.valve.exhaust_cda, rel=0.05)
    assert stiffness == pytest.approx(2000.0, rel=0.25)
    knots, droop = result.droop
    assert len(knots) == 13 and 0.0 <= droop.min() and droop.max() <= pc.MAX_DROOP


@pytest.mark.parametrize(("case", "words"), [
    ("no joint states", "not in the bag: /joints/state"),
    ("too short", "too short"),
    ("saturated", "saturated throughout"),
    ("unknown parameter", "unknown parameter lever"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, rig, capsys, case, words):
    volts, topics, params = _multisine(20.0), ("command", "state", "pressure"), FITTED
    if case == "no joint states":
        topics = ("command", "pressure")
    elif case == "too short":
        volts = volts[:300]
    elif case == "saturated":
        volts = np.full_like(volts, 9.5)
    elif case == "unknown parameter":
        params = "radius,lever"
    bag = write_rig_bag(tmp_path / "bag", rig, volts, topics=topics)
    out = tmp_path / "out.yaml"
    assert main(["calibrate", "plant", "--bag", str(bag), "--params", params, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("spanmorph calibrate: error: ") and words in err, err
    assert not out.exists()


def test_a_joint_that_never_moves_is_refused(rig):
    n = 1000
    t = np.arange(1, n + 1) * DT
    volts = np.column_stack([5.0 + np.sin(t), 5.0 + np.sin(t)])
    theta = np.column_stack([0.5 + 0.1 * np.sin(t), np.full(n, 1.9)])  # the elbow stays put
    recording = pc.PlantRecording(("shoulder", "elbow"), t, volts, theta, np.full((n, 4), np.nan), DT, "bag")
    with pytest.raises(pc.FitError, match="bag: joint elbow does not move"):
        pc.check_recording(recording, rig, pc.FitOptions())


def test_fit_parameters_are_bounded_by_their_ranges(rig):
    params = pc.parameters(list(pc.PARAMETERS), ("shoulder", "elbow"), rig)
    names = [p.name for p in params]
    assert "pam.dmsp20.L0" in names and "pam.dmsp10.L0" in names and "shoulder.line_cda" in names
    moved = pc.apply(rig, params, [1.1 if p.kind == "scale" else 0.001 if p.kind == "offset" else 50.0
                                   for p in params])
    assert moved.shoulder.radius == pytest.approx(1.1 * rig.shoulder.radius)
    assert moved.shoulder.line.cda_a == pytest.approx(1.1 * rig.shoulder.line.cda_a)
    assert moved.shoulder.mounted_lengths == pytest.approx([m + 0.001 for m in rig.shoulder.mounted_lengths])
    assert moved.pam.dmsp20.stretch_stiffness == 50.0


def test_ctrl_c_stops_the_fit_with_the_best_values_so_far(tmp_path, rig, monkeypatch):
    bag = write_rig_bag(tmp_path / "bag", _true_params(rig), _multisine(20.0))
    real, calls = pc.simulate, []

    def interrupted_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 12:  # in the middle of the fit
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(pc, "simulate", interrupted_once)
    out = tmp_path / "out.yaml"
    assert main(["calibrate", "plant", "--bag", str(bag), "--joint", "shoulder", "--params", "radius",
                 "-o", str(out)]) == 130
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["interrupted"] and report["evaluations"] == 11
    assert report["rms_after"]["shoulder"] < report["rms_before"]["shoulder"]  # the best so far, kept
    assert load_plant_params(out).shoulder.radius == pytest.approx(report["parameters"][0]["fitted"])
