"""`spanmorph experiment`: CSV and figures written, numbers sane, bad input refused in one line."""

import csv
from types import SimpleNamespace

import pytest

from spanmorph_ros.cli import main


def test_sine_voltage_writes_csv_and_figures(tmp_path, capsys):
    out = tmp_path / "exp"
    code = main(["experiment", "sine-voltage", "--joint", "shoulder", "--pressures", "2,4", "--omega", "1",
                 "--cycles", "1", "--workers", "1", "--out", str(out)])
    assert code == 0
    for name in ("runs.csv", "angle_time.png", "angle_voltage.png", "pressures.png"):
        assert (out / name).stat().st_size > 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    periods = round(2 * 3.141592653589793 / 1.0 / 0.01)
    assert len(rows) == 2 * periods
    by_supply = {s: [r for r in rows if r["supply_bar"] == s] for s in ("2", "4")}
    swing = {s: max(float(r["theta_deg"]) for r in v) - min(float(r["theta_deg"]) for r in v)
             for s, v in by_supply.items()}
    assert swing["4"] > swing["2"] > 1.0  # deflection grows with supply pressure
    assert max(float(r["p_A_bar"]) for r in by_supply["2"]) <= 2.0 * 1.001
    assert max(float(r["deflection_pct"]) for r in rows) == pytest.approx(100.0)
    assert "4 bar: joint first stroke" in capsys.readouterr().out  # one cycle: no repeating swing yet


def test_the_elbow_bench_runs_at_its_own_limit_and_reports_the_repeating_swing(tmp_path, capsys):
    # Only the elbow's DMSP-10 pair (8 bar) is fed; the shoulder's 6 bar limit does not apply.
    out = tmp_path / "exp"
    code = main(["experiment", "sine-voltage", "--joint", "elbow", "--pressures", "8", "--omega", "2",
                 "--cycles", "3", "--workers", "1", "--out", str(out)])
    assert code == 0
    rows = [r for r in csv.DictReader((out / "runs.csv").open())]
    theta = [float(r["theta_deg"]) for r in rows]
    last = theta[-round(2 * 3.141592653589793 / 2 / 0.01):]  # the last input period
    printed = capsys.readouterr().out
    assert f"8 bar: joint repeating swing {max(last) - min(last):.1f} deg" in printed
    assert max(float(r["p_A_bar"]) for r in rows) > 6.0


def test_the_pressure_plot_shows_the_5_bar_run():
    from spanmorph_ros.analysis.experiments import pressure_run

    runs = [SimpleNamespace(supply=bar * 1e5) for bar in (1, 2, 3, 4, 5, 6)]
    assert pressure_run(runs).supply == 5e5
    assert pressure_run(runs[:3]).supply == 3e5 and pressure_run(runs[5:]).supply == 6e5


@pytest.mark.parametrize(("args", "message"), [
    (["--pressures", "7"], "exceeds the shoulder muscles' limit 6 bar"),
    (["--pressures", "abc"], "expected comma-separated numbers"),
    (["--offset", "8", "--amplitude", "3"], "u = 8 +/- 3 V leaves the valve's 0-10 V range"),
    (["--omega", "0"], "argument --omega: 0 is not in the allowed range [0.001, 100] rad/s"),
    (["--cycles", "1e9"], "argument --cycles: 1e9 is not in the allowed range [0.01, 1000] cycles"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    code = main(["experiment", "sine-voltage", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_a_plant_error_in_a_worker_process_reaches_the_caller_intact():
    import pickle

    from spanmorph_ros.analysis.experiments import SineSpec, run_many
    from spanmorph_ros.core.config import ConfigError
    from spanmorph_ros.core.plant.rig import PlantParams, PressureLimitError
    from spanmorph_ros.core.plant.valve import InvalidCommand

    for exc in (PressureLimitError("shoulder_A", 6.2e5, 6e5, 1.5), InvalidCommand("elbow", float("inf")),
                ConfigError("plant.supply_pressure", "too high", "rig.yaml")):
        copy = pickle.loads(pickle.dumps(exc))
        assert type(copy) is type(exc) and str(copy) == str(exc)
    specs = [SineSpec("shoulder", 9e5, 5.0, 2.0, 1.0, 1, 0.02, 0)] * 2  # above the DMSP-20's 6 bar
    with pytest.raises(ConfigError, match="supply_pressure"):
        run_many(PlantParams(), specs, workers=2)


def test_closed_loop_writes_the_run_and_prints_the_fig15_tracking(tmp_path, capsys):
    out = tmp_path / "loop"
    assert main(["experiment", "closed-loop", "--omega", "1", "--cycles", "2", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "loop.csv").open()))
    assert len(rows) == round(2 * 2 * 3.141592653589793 / 1.0 / 0.01)
    assert {"span_pct", "shoulder_target_deg", "elbow_measured_deg", "elbow_command_V"} <= set(rows[0])
    spans = [float(r["span_pct"]) for r in rows]
    assert min(spans) == pytest.approx(25.0, abs=0.01) and max(spans) == pytest.approx(75.0, abs=0.01)
    text = capsys.readouterr().out
    assert "tracking (span command sine fit: w = 1 rad/s)" in text
    assert text.count("sine fit") == 3  # the header and one row per joint


def test_closed_loop_refuses_a_span_outside_the_domain_in_one_line(tmp_path, capsys):
    code = main(["experiment", "closed-loop", "--offset", "50", "--amplitude", "40",
                 "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "span 50 +/- 40 %" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
