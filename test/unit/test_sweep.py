"""The sweep on the simulated rig (paper §II.A.2 findings), from a bag, results.json and the CLI."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from spanmorph_ros.analysis import sweep
from spanmorph_ros.cli import main
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.plant.rig import load_plant_params
from spanmorph_ros.core.sysid import Dataset, InsufficientDataError, Model, NyquistError, simulate, validate
from spanmorph_ros.recording.errors import UnknownTopicError
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic

SHORT = {"freqs": [0.5, 1.0, 3.0, 5.0, 7.0, 10.0], "cycles": 2, "window": 2.0}
"""A sweep short enough for CI: six of the paper's frequencies, 2 cycles (2 s at least) after 5 s."""
T = default_types()
T0 = 1_800_000_000 * 10**9


@pytest.fixture(scope="module")
def short():
    options = build(sweep.SweepOptions, SHORT)
    params = load_plant_params(default_config()).compiled()
    records = sweep.run_sim_sweep(params, ["shoulder"], options, workers=2)
    return options, records["shoulder"], sweep.analyse("shoulder", records["shoulder"], options)


def write_sweep_bag(path: Path, records, joint="shoulder", state_joint=None, skip=(), centre=5.0,
                    command="/valve/{joint}/command", state="/joints/state") -> Path:
    """One ValveCommand per period (stamped at its start) and one JointState at its end."""
    header = lambda ns: T.message_class("std_msgs/msg/Header")(
        T.message_class("builtin_interfaces/msg/Time")(ns // 10**9, ns % 10**9), "")
    vc, js = "spanmorph_msgs/msg/ValveCommand", "sensor_msgs/msg/JointState"
    command = command.format(joint=joint)
    with BagWriter(path) as w:
        ids = {n: w.add_topic(Topic(n, T.schema(t)))
               for n, t in ((command, vc), (state, js)) if n not in skip}
        t = T0
        for d in records:
            for u, y in zip(d.u, d.y, strict=True):
                if command in ids:
                    w.write(ids[command], t,
                            T.serialize(T.message_class(vc)(header(t), joint, float(u + centre), 0), vc))
                t += round(d.dt * 1e9)
                if state in ids:
                    w.write(ids[state], t + 1000, T.serialize(T.message_class(js)(
                        header(t), [state_joint or joint], np.array([y]), np.zeros(1), np.zeros(0)), js))
    return path


FIRST = Model(1, 0.2, tau=0.5)


def first_order_records(omegas, cycles=8, settle=5.0, model=FIRST):
    out = []
    for w in omegas:
        n = round((settle + max(cycles * 2 * math.pi / w, 2.0)) / 0.02)
        u = 2.0 * np.sin(w * np.arange(n) * 0.02)
        out.append(Dataset(u, simulate(model, u, 0.02), 0.02, omega=w, start=round(settle / 0.02)))
    return out


# --- the paper's findings on the simulated rig --------------------------------------------------


def test_amplitude_falls_with_frequency(short):
    _, _, result = short
    amplitudes = [p.point.y_amplitude for p in result.points]
    assert all(p.ok for p in result.points)
    assert all(a > b for a, b in zip(amplitudes, amplitudes[1:], strict=False))
    phases = [p.point.phase for p in result.points]
    assert all(a > b for a, b in zip(phases, phases[1:], strict=False))  # lag grows: first-order-like


@pytest.mark.xfail(strict=True, reason="0.6 deg at 10 rad/s on the calibrated shoulder (test_plant_joint, "
                   "docs/plant.md: the finding yields to Figs 5 and 15)")
def test_the_amplitude_at_10_rad_s_is_1_to_5_degrees(short):
    _, _, result = short
    assert 1.0 < math.degrees(result.points[-1].point.y_amplitude) < 5.0  # paper: 1-5 deg at high w


def test_each_band_model_fits_its_own_band_best(short):
    """Scored by the band fit's own criterion (mean R^2 with each record's initial state, offset and
    trend free). The own model is the least-squares optimum over all first-order models, so this checks
    the search converged; how far the others fall behind shows how distinct the bands are."""
    _, _, result = short
    names = [b.band.name for b in result.bands]
    assert names == ["0.1-1", "1-3", "3-5", "5-7", "7-10"]
    for b in result.bands:
        assert b.ok, b.problems
        own = [result.validation[(b.band.name, w)].fit_r2 for w in b.freqs]
        assert own == pytest.approx(b.fit.r2, abs=1e-9)
        score = {n: np.mean([result.validation[(n, w)].fit_r2 for w in b.freqs]) for n in names}
        assert max(score, key=score.get) == b.band.name, score


def test_band_models_do_not_transfer(short):
    _, _, result = short
    error = lambda band, w: result.validation[(band, w)].amplitude_error
    assert abs(error("0.1-1", 0.5)) < 10 and abs(error("7-10", 10.0)) < 5
    assert error("5-7", 0.5) > 25 and error("7-10", 0.5) > 50  # high-band models miss the low band
    fit = lambda band, freqs: np.mean([result.validation[(band, w)].fit_r2 for w in freqs])
    assert fit("0.1-1", (0.5, 1.0)) - fit("7-10", (0.5, 1.0)) > 0.5  # ... by far, in time too
    assert fit("7-10", (7.0, 10.0)) - fit("0.1-1", (7.0, 10.0)) > 0.01


def test_low_band_models_over_predict_at_higher_frequencies(short):
    """Paper Fig 9c-d: the 0.1-1 and 1-3 rad/s models overshoot the measured amplitude above 3 rad/s."""
    _, _, result = short
    for band in ("0.1-1", "1-3"):
        for w in (5.0, 7.0, 10.0):
            assert result.validation[(band, w)].amplitude_error > 2.0, (band, w)


@pytest.mark.xfail(strict=True, reason=(
    "+3.5 % on the calibrated shoulder (the 0.1-1 model +2.9 %): the stiff, pre-tensioned pair of "
    "Figs 5 and 15 responds near first order; the extra roll-off above 3 rad/s is not modelled "
    "(docs/plant.md)"))
def test_the_1_to_3_rad_s_model_over_predicts_at_5_rad_s_by_about_half(short):
    """Paper Fig 9: the 1-3 rad/s model over-predicts the 5 rad/s amplitude by about 50 % (30 % or more)."""
    _, _, result = short
    assert result.validation[("1-3", 5.0)].amplitude_error >= 30.0


@pytest.fixture(scope="module")
def slowest():
    """The 0.1 rad/s record of the same bench (two cycles after 5 s: 131 s simulated)."""
    options = build(sweep.SweepOptions, {**SHORT, "freqs": [0.1]})
    params = load_plant_params(default_config()).compiled()
    return sweep.run_sim_sweep(params, ["shoulder"], options, workers=1)["shoulder"][0]


@pytest.mark.xfail(strict=True, reason=(
    "0.1-1 +2.5 %, 5-7 +248 %, 7-10 +755 % (1-3 -3.1 % and 3-5 -7.9 % do under-predict): the twin "
    "has no slow mode below 0.5 rad/s (bladder creep, heat exchange) to lift the slowest amplitude "
    "above every band's first-order model (docs/plant.md)"))
def test_every_band_model_under_predicts_the_0_1_rad_s_amplitude(short, slowest):
    """Paper Fig 9a: at 0.1 rad/s the measured amplitude exceeds what every band model predicts."""
    _, _, result = short
    errors = {b.band.name: validate(b.fit.model, slowest).amplitude_error for b in result.bands}
    assert all(e < 0.0 for e in errors.values()), errors


@pytest.mark.xfail(strict=True, reason=(
    "-0.02 deg from 0.5 to 10 rad/s: both muscles, lines and exhaust ports are alike, and a line "
    "asymmetry moves the midpoint most near 1 rad/s, not toward the limit as the swing shrinks "
    "(docs/plant.md)"))
def test_the_midpoint_drifts_toward_the_positive_limit_as_the_swing_shrinks(short):
    """Paper §II.A.2, Fig 8: at high w the joint centres nearer its positive maximum. The drift asked is
    more than the 1 deg the paper gives for the midpoint's own oscillation."""
    _, _, result = short
    midpoint = {p.nominal: math.degrees(p.point.midpoint) for p in result.points}
    assert midpoint[10.0] - midpoint[0.5] > 1.0, midpoint


# --- plan and quality checks ---------------------------------------------------------------------


def test_plan_settles_and_analyses_whole_cycles():
    runs = {r.omega: r for r in sweep.plan(sweep.SweepOptions())}
    assert sorted(runs) == list(sweep.PAPER_FREQS)
    assert (runs[0.1].settle_cycles, runs[0.1].cycles) == (1, 3)  # one 63 s cycle settles, 3 analysed
    assert (runs[10.0].settle_cycles, runs[10.0].cycles) == (8, 8)  # 5 s settle, 5 s window
    assert runs[10.0].start == round(8 * 2 * math.pi / 10 / 0.02)


def test_plan_refuses_nyquist_and_too_few_cycles():
    with pytest.raises(NyquistError, match="200 rad/s is at or above the Nyquist limit"):
        sweep.plan(build(sweep.SweepOptions, {"freqs": [1.0, 200.0]}))
    with pytest.raises(InsufficientDataError, match="1 cycles per frequency cannot be fitted"):
        sweep.plan(build(sweep.SweepOptions, {"cycles": 1.0}))


def test_options_refuse_bad_bands_and_a_sine_outside_0_to_10_volts():
    with pytest.raises(ConfigError, match=r"bands\[1\]"):
        build(sweep.SweepOptions, {"bands": ["1-3", "5"]})
    with pytest.raises(ConfigError, match="leaves the valve's 0-10 V range"):
        build(sweep.SweepOptions, {"offset": 8.0, "amplitude": 3.0})


def test_a_record_with_no_response_is_flagged_and_left_out_of_its_band():
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0], "bands": ["1-3", "3-5"]})
    good, bad = first_order_records([1.0, 3.0])
    noise = np.random.default_rng(0).standard_normal(len(bad.y)) * 0.01
    bad = Dataset(bad.u, noise, bad.dt, omega=3.0, start=bad.start)
    result = sweep.analyse("shoulder", [good, bad], options)
    assert result.points[0].ok and not result.points[1].ok
    assert "angle sine fit R^2" in result.points[1].problems[0]
    one_three, three_five = result.bands
    assert one_three.freqs == (1.0,) and one_three.ok
    assert three_five.fit is None and "no usable record in 3-5" in three_five.problems[0]


def test_a_poorly_fitting_band_model_is_flagged():
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0], "bands": ["1-3"], "min_model_r2": 0.999})
    recs = first_order_records([1.0, 3.0])
    rng = np.random.default_rng(1)
    noisy = [Dataset(d.u, d.y + 0.05 * np.std(d.y) * rng.standard_normal(len(d.y)), d.dt, omega=d.omega,
                     start=d.start) for d in recs]
    band = sweep.analyse("shoulder", noisy, options).bands[0]
    assert band.fit is not None and not band.ok and "< min_model_r2 0.999" in band.problems[0]


# --- bags ------------------------------------------------------------------------------------------


def test_a_recorded_sweep_gives_the_sim_result(short, tmp_path):
    options, records, result = short
    results = sweep.analyse_bag(write_sweep_bag(tmp_path / "sweep", records), ["shoulder"], options)
    from_bag = results["shoulder"]
    for p, q in zip(from_bag.points, result.points, strict=True):
        assert p.nominal == q.nominal
        assert p.point.omega == pytest.approx(q.nominal, rel=2e-3)
        assert p.point.gain == pytest.approx(q.point.gain, rel=0.02)
        assert p.point.phase == pytest.approx(q.point.phase, abs=math.radians(1.5))
    for b, c in zip(from_bag.bands, result.bands, strict=True):  # the same response over each band
        # (K and tau alone are loose where the band is integrator-like: 7-10 rad/s)
        for w in c.freqs:
            assert abs(b.fit.model.response(w)) == pytest.approx(abs(c.fit.model.response(w)), rel=0.02)


def test_a_bag_without_the_needed_topics_is_named(tmp_path):
    recs = first_order_records([1.0])
    bag = write_sweep_bag(tmp_path / "b", recs, skip=("/joints/state",))
    with pytest.raises(UnknownTopicError, match="not in the bag: /joints/state"):
        sweep.read_bag(bag, "shoulder", sweep.SweepOptions())
    bag = write_sweep_bag(tmp_path / "c", recs, state_joint="elbow")
    with pytest.raises(UnknownTopicError, match="/joints/state has no position for joint 'shoulder'"):
        sweep.read_bag(bag, "shoulder", sweep.SweepOptions())


def test_a_bag_missing_a_frequency_or_cycles_is_refused(tmp_path):
    bag = write_sweep_bag(tmp_path / "b", first_order_records([3.0, 5.0]))
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0, 5.0]})
    with pytest.raises(sweep.SweepError, match=r"no sweep segment at 1 rad/s .* \(found 3, 5\)"):
        sweep.read_bag_sweep(bag, ["shoulder"], options)
    short_bag = write_sweep_bag(tmp_path / "c", first_order_records([1.0], cycles=2, settle=0.0))
    with pytest.raises(InsufficientDataError, match=r"1 rad/s: 2 cycles recorded, 1 settle, 1 left to fit"):
        sweep.read_bag_sweep(short_bag, ["shoulder"], build(sweep.SweepOptions, {"freqs": [1.0]}))


# --- results.json and the CLI ----------------------------------------------------------------------


def test_results_round_trip_to_the_band_model(short, tmp_path):
    options, _, result = short
    path = sweep.write_results(tmp_path / "results.json", sweep.to_json({"shoulder": result}, options, {}))
    doc = json.loads(path.read_text())
    assert doc["format"] == sweep.FORMAT
    v = doc["joints"]["shoulder"]["validation"]
    assert v["bands"] == ["0.1-1", "1-3", "3-5", "5-7", "7-10"] and v["freqs_rad_per_s"] == SHORT["freqs"]
    assert v["amplitude_error_pct"][0][0] == pytest.approx(result.validation[("0.1-1", 0.5)].amplitude_error)
    joint, model, entry = sweep.load_band_model(path, "1-3")
    assert joint == "shoulder" and model == result.bands[1].fit.model and entry["ok"]
    with pytest.raises(sweep.SweepError, match="no band '2-4'"):
        sweep.load_band_model(path, "2-4")
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(sweep.SweepError, match="not a spanmorph-sysid/1 results file"):
        sweep.load_band_model(tmp_path / "other.json", "1-3")


def test_cli_sweep_from_a_bag_writes_results_and_figures(short, tmp_path, capsys):
    _, records, _ = short
    bag = write_sweep_bag(tmp_path / "sweep", records[1:4])
    out = tmp_path / "out"
    assert main(["sysid", "sweep", "--backend", "bag", "--bag", str(bag), "--freqs", "1,3,5", "--cycles", "2",
                 "--window", "2", "--bands", "1-3,3-5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in ("results.json", "bode.png", "validation.png"):
        assert (out / name).stat().st_size > 1000
    doc = json.loads((out / "results.json").read_text())
    bands = doc["joints"]["shoulder"]["bands"]
    assert set(bands) == {"1-3", "3-5"}
    printed = Model.from_dict(bands["1-3"]["model"]).describe()  # the table shows the model it saved
    assert "band models" in text and f"1-3: {printed}" in text
    point = doc["joints"]["shoulder"]["points"][0]  # 1 rad/s: its midpoint [deg] saved and printed
    assert point["midpoint_deg"] == pytest.approx(math.degrees(np.mean(records[1].y[records[1].start:])),
                                                  abs=0.01)
    assert "mid [deg]" in text and f"{point['midpoint_deg']:>9.2f}" in text


@pytest.mark.parametrize(("argv", "message"), [
    (["--backend", "sim", "--freqs", "1,200"], "Nyquist limit pi/dt = 157.1 rad/s"),
    (["--backend", "sim", "--cycles", "1"], "need at least min_cycles = 2"),
    (["--backend", "sim", "--supply", "9"], "exceeds the shoulder muscles' limit 6 bar"),
    (["--backend", "bag"], "--backend bag needs --bag PATH"),
    (["--backend", "sim", "--joint", "knee"], "--joint 'knee'"),
])
def test_cli_sweep_bad_input_exits_2_naming_the_problem(argv, message, tmp_path, capsys):
    assert main(["sysid", "sweep", *argv, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err


def test_cli_sweep_bag_without_topics_exits_2(tmp_path, capsys):
    bag = write_sweep_bag(tmp_path / "b", first_order_records([1.0]), skip=("/valve/shoulder/command",))
    assert main(["sysid", "sweep", "--backend", "bag", "--bag", str(bag), "--out", str(tmp_path / "o")]) == 2
    assert "not in the bag: /valve/shoulder/command" in capsys.readouterr().err
    shutil.rmtree(bag)


def test_cli_sweep_refuses_an_out_path_that_is_a_file_before_running(tmp_path, capsys):
    target = tmp_path / "results"
    target.write_text("")
    assert main(["sysid", "sweep", "--backend", "sim", "--freqs", "1", "--out", str(target)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err


def test_cli_sweep_reads_a_bag_recorded_under_other_topic_names(short, tmp_path, capsys):
    _, records, _ = short
    bag = write_sweep_bag(tmp_path / "sweep", records[1:3], command="/rig1/{joint}_valve",
                          state="/rig1/joints")
    argv = ["sysid", "sweep", "--backend", "bag", "--bag", str(bag), "--freqs", "1,3", "--cycles", "2",
            "--window", "2", "--bands", "1-3", "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    assert "not in the bag: /valve/shoulder/command" in capsys.readouterr().err
    assert main([*argv, "--command-topic", "/rig1/{joint}_valve", "--state-topic", "/rig1/joints"]) == 0
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert doc["source"]["command_topic"] == "/rig1/{joint}_valve"
    assert doc["joints"]["shoulder"]["bands"]["1-3"]["ok"]
