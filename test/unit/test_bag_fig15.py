"""Fig 15 from a synthetic bag whose tracking figures are known."""

import math
from pathlib import Path

import numpy as np
import pytest

from spanmorph_ros.analysis.fig15 import Fig15Options, fit_sine, load_stages, span_omega, tracking
from spanmorph_ros.cli import main
from spanmorph_ros.recording.errors import UnknownTopicError, UnknownTypeError
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic

T = default_types()
T0 = 1_800_000_000_000_000_000
W = 0.5  # rad/s
TARGET = {"shoulder": (0.5, 0.2), "elbow": (-0.8, 1.0)}  # amplitude [rad], offset [rad]
RATIO, LAG = 0.45, 0.3  # measured/target amplitude, phase lag [rad]


def _msg(typename: str, *args):
    return T.serialize(T.message_class(typename)(*args), typename)


def _header(t: float):
    H, Tm = T.message_class("std_msgs/msg/Header"), T.message_class("builtin_interfaces/msg/Time")
    return H(Tm(int(t), int((t % 1) * 1e9)), "")


def _joints(t: float, values: dict[str, float]) -> bytes:
    return _msg("sensor_msgs/msg/JointState", _header(t), list(values), np.array(list(values.values())),
                np.zeros(len(values)), np.zeros(0))


def _span(t: float, value: float, typename: str) -> bytes:
    """A /span/command message: spanmorph_msgs/SpanCommand, or a headerless std_msgs scalar (older bags)."""
    if typename.startswith("std_msgs/"):
        return _msg(typename, value)
    return _msg(typename, _header(t), value)


def write_fig15_bag(path: Path, seconds: float = 37.7, step_target: bool = False,
                    skip: tuple[str, ...] = (), span_type: str = "spanmorph_msgs/msg/SpanCommand",
                    area: bool = False) -> Path:
    """50 Hz of every Fig 15 topic; measured = RATIO x target amplitude, lagging by LAG. With ``area``
    also /wing/area/measured (0.1 + 0.01 sin w t m^2) and two /wing/area/setpoint messages."""
    names = {"/span/command": span_type, "/wing/target": "spanmorph_msgs/msg/WingTarget",
             "/joints/target": "sensor_msgs/msg/JointState", "/joints/state": "sensor_msgs/msg/JointState",
             "/rig/pressure/shoulder_A": "sensor_msgs/msg/FluidPressure",
             "/rig/pressure/shoulder_B": "sensor_msgs/msg/FluidPressure"}
    if area:
        names |= dict.fromkeys(("/wing/area/measured", "/wing/area/setpoint"), "std_msgs/msg/Float64")
    with BagWriter(path) as w:
        ids = {n: w.add_topic(Topic(n, T.schema(t))) for n, t in names.items() if n not in skip}

        def put(name: str, stamp: int, data: bytes) -> None:
            if name in ids:
                w.write(ids[name], stamp, data)

        for k in range(int(seconds * 50)):
            t = k / 50
            stamp = T0 + round(t * 1e9)
            s = math.sin(W * t)
            put("/span/command", stamp, _span(t, 50 + 20 * s, span_type))
            put("/wing/target", stamp + 1, _msg("spanmorph_msgs/msg/WingTarget", _header(t), 50 + 20 * s,
                                                0.35 + 0.14 * s, 0.13 - 0.01 * s * s, 1.5 - 0.3 * s,
                                                "coupled_xy", True, False))
            if step_target:
                target = {"shoulder": 0.3 if t > seconds / 3 else -0.3}
                measured = {j: RATIO * v for j, v in target.items()}
            else:
                target = {j: a * s + c for j, (a, c) in TARGET.items()}
                measured = {j: RATIO * a * math.sin(W * t - LAG) + c for j, (a, c) in TARGET.items()}
            put("/joints/target", stamp + 2, _joints(t, {**target, "wrist": 0.1}))
            put("/joints/state", stamp + 3, _joints(t, measured))
            put("/wing/area/measured", stamp + 3, _msg("std_msgs/msg/Float64", 0.1 + 0.01 * s))
            if k in (100, 1000):
                put("/wing/area/setpoint", stamp, _msg("std_msgs/msg/Float64", 0.095 if k == 100 else 0.105))
            for i, muscle in enumerate(("shoulder_A", "shoulder_B")):
                pa = 4e5 + (-1) ** i * 1e5 * s
                put(f"/rig/pressure/{muscle}", stamp + 4 + i,
                    _msg("sensor_msgs/msg/FluidPressure", _header(t), pa, 0.0))
    return path


def test_sine_fit_finds_frequency_amplitude_and_phase():
    t = np.linspace(0, 40, 2000)
    fit = fit_sine(t, 3.0 + 2.0 * np.sin(0.7 * t + 0.4) + 0.01 * t)
    assert fit.omega == pytest.approx(0.7, rel=1e-3)
    assert (fit.amplitude, fit.phase) == (pytest.approx(2.0, rel=1e-3), pytest.approx(0.4, abs=1e-2))
    assert fit.r2 > 0.999


def test_tracking_recovers_amplitude_ratio_phase_lag_and_rms(tmp_path):
    stages = load_stages(write_fig15_bag(tmp_path / "b"))
    omega = span_omega(stages)
    assert omega == pytest.approx(W, rel=2e-3)
    rows = {r.joint: r for r in tracking(stages, omega)}
    assert set(rows) == {"shoulder", "elbow"}  # the wrist has a target only
    for joint, (amp, _) in TARGET.items():
        r = rows[joint]
        assert r.method == "sine fit"
        assert r.amplitude_ratio == pytest.approx(RATIO, rel=0.01)
        assert r.phase_lag == pytest.approx(LAG, abs=0.01) and r.time_lag == pytest.approx(LAG / W, abs=0.02)
        rms = abs(amp) * math.sqrt((1 + RATIO**2 - 2 * RATIO * math.cos(LAG)) / 2)
        assert r.rms_error == pytest.approx(rms, rel=0.03)


def test_non_sine_target_falls_back_to_std_ratio(tmp_path):
    stages = load_stages(write_fig15_bag(tmp_path / "b", step_target=True))
    (row,) = tracking(stages, span_omega(stages))
    assert row.method == "std ratio" and math.isnan(row.phase_lag)
    assert row.amplitude_ratio == pytest.approx(RATIO, rel=0.05)


def test_bags_of_older_versions_with_float64_span_commands_read_the_same(tmp_path):
    new = load_stages(write_fig15_bag(tmp_path / "new", seconds=5.0))
    old = load_stages(write_fig15_bag(tmp_path / "old", seconds=5.0, span_type="std_msgs/msg/Float64"))
    (t_new, v_new), (t_old, v_old) = new.span.signals["span"], old.span.signals["span"]
    assert len(v_new) == 250 and np.array_equal(t_new, t_old) and np.array_equal(v_new, v_old)
    assert v_new == pytest.approx(50 + 20 * np.sin(W * t_new), abs=1e-9)


def test_a_span_command_of_another_type_is_refused_in_one_line(tmp_path, capsys):
    bag = write_fig15_bag(tmp_path / "b", seconds=1.0, span_type="std_msgs/msg/Float32")
    with pytest.raises(UnknownTypeError, match="/span/command carries std_msgs/msg/Float32; Fig 15 reads "
                                               "spanmorph_msgs/msg/SpanCommand or std_msgs/msg/Float64"):
        load_stages(bag)
    assert main(["plot", str(bag), "-o", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "std_msgs/msg/Float32" in err and not (tmp_path / "f.png").exists()


def test_window_selects_part_of_the_bag(tmp_path):
    stages = load_stages(write_fig15_bag(tmp_path / "b"), Fig15Options(start=10.0, end=20.0))
    t, _ = stages.span.signals["span"]
    assert t[0] == pytest.approx(0.0, abs=0.03) and t[-1] == pytest.approx(10.0, abs=0.03)


def test_plot_cli_writes_the_figure_and_prints_tracking(tmp_path, capsys):
    bag = write_fig15_bag(tmp_path / "b", seconds=20.0)
    out = tmp_path / "fig15.png"
    assert main(["plot", str(bag), "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    text = capsys.readouterr().out
    assert "shoulder" in text and "elbow" in text and "sine fit" in text


def test_the_measured_panel_draws_each_joint_over_its_target(tmp_path):
    """Panel (e) holds each measured angle and, dashed in its colour, the IK target it tracks [deg]."""
    from matplotlib.figure import Figure

    from spanmorph_ros.analysis.fig15 import _measured_panel

    stages = load_stages(write_fig15_bag(tmp_path / "b"), Fig15Options())
    ax = Figure().subplots()
    _measured_panel(ax, stages.measured, stages.targets)
    lines = ax.get_lines()
    assert len(lines) == 2 * len(stages.measured.signals)
    for name, solid, dashed in zip(stages.measured.signals, lines[::2], lines[1::2], strict=True):
        assert solid.get_label() == name and solid.get_linestyle() == "-"
        assert dashed.get_linestyle() == "--" and dashed.get_color() == solid.get_color()
        assert dashed.get_ydata() == pytest.approx(np.degrees(stages.targets.signals[name][1]))
        assert solid.get_ydata() == pytest.approx(np.degrees(stages.measured.signals[name][1]))


def test_missing_topics_are_named_in_one_line(tmp_path, capsys):
    bag = write_fig15_bag(tmp_path / "b", seconds=1.0, skip=("/wing/target", "/rig/pressure/shoulder_A",
                                                              "/rig/pressure/shoulder_B"))
    with pytest.raises(UnknownTopicError, match="/wing/target, /rig/pressure/\\*"):
        load_stages(bag)
    assert main(["plot", str(bag), "-o", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "/wing/target" in err and not (tmp_path / "f.png").exists()


def test_empty_window_and_bad_output_folder(tmp_path, capsys):
    bag = write_fig15_bag(tmp_path / "b", seconds=2.0)
    assert main(["plot", str(bag), "-o", str(tmp_path / "f.png"), "--start", "100"]) == 2
    assert "no messages in the plotted window" in capsys.readouterr().err
    assert main(["plot", str(bag), "-o", str(tmp_path / "nodir" / "f.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_the_area_stage_comes_with_a_bag_that_has_the_measured_area(tmp_path):
    without = load_stages(write_fig15_bag(tmp_path / "plain"))
    assert without.area is None
    stages = load_stages(write_fig15_bag(tmp_path / "area", area=True))
    t, v = stages.area.signals["measured"]
    assert len(t) == 1885
    assert (v.min(), v.max()) == pytest.approx((0.09, 0.11), abs=1e-4)
    rt, rv = stages.area.signals["requested"]
    assert list(rt) == pytest.approx([2.0, 20.0], abs=1e-6) and list(rv) == [0.095, 0.105]
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path / "area"), "-o", str(out)]) == 0
    assert out.stat().st_size > 0
