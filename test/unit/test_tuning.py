"""core.tuning (IMC, SIMC, predicted loop figures) and ``spanmorph tune``."""

import json
import math

import numpy as np
import pytest
import yaml
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from spanmorph_ros.analysis import sweep
from spanmorph_ros.cli import main
from spanmorph_ros.core.config import build, read_ros_params
from spanmorph_ros.core.pid import PidParams
from spanmorph_ros.core.sysid import Dataset, Model, simulate
from spanmorph_ros.core.tuning import TuneOptions, TuningError, imc, predict, simc, tune

PLANT = Model(1, 0.25, tau=0.8, delay=0.05)  # theta = 0.05 + 0.015 loop delay = 0.065 s


def test_simc_numbers():
    g = simc(PLANT, 0.3)
    assert (g.kp, g.ti, g.ki, g.kd, g.theta) == (pytest.approx(0.8 / (0.25 * 0.365)), pytest.approx(0.8),
                                                 pytest.approx(0.8 / (0.25 * 0.365) / 0.8), 0.0,
                                                 pytest.approx(0.065))
    assert simc(PLANT, 0.1).ti == pytest.approx(4 * 0.165)  # integrating rule: 4 (tau_c + theta) < tau


def test_imc_pi_and_pid_numbers():
    pi = imc(PLANT, 0.3)
    assert (pi.kp, pi.ti, pi.kd) == (pytest.approx(1.665 / 0.15), pytest.approx(0.8325), 0.0)
    pid = imc(PLANT, 0.3, TuneOptions(form="pid"))
    td = 0.8 * 0.065 / 1.665
    assert (pid.kp, pid.ti, pid.td) == (pytest.approx(1.665 / (0.25 * 0.665)), pytest.approx(0.8325),
                                        pytest.approx(td))
    assert (pid.kd, pid.tau_d) == (pytest.approx(pid.kp * td), pytest.approx(0.1 * td))


@settings(max_examples=20, deadline=None)
@given(gain=st.floats(0.05, 2.0), tau=st.floats(0.05, 5.0), lam=st.floats(0.05, 2.0),
       method=st.sampled_from(["imc", "skogestad"]))
def test_without_dead_time_the_loop_is_the_designed_first_order_one(gain, tau, lam, method):
    assume(method == "imc" or 4 * lam >= tau)  # else SIMC's integrating rule shortens Ti
    model = Model(1, gain, tau=tau)
    gains = tune(model, TuneOptions(method=method, closed_loop_tau=lam, loop_delay=0.0))
    assert (gains.kp, gains.ti) == (pytest.approx(tau / (gain * lam)), pytest.approx(tau))
    pred = predict(model, gains)  # L = 1/(lam s): T = 1/(lam s + 1)
    assert pred.stable and pred.bandwidth == pytest.approx(1 / lam, rel=5e-3)
    assert pred.crossover == pytest.approx(1 / lam, rel=1e-3)
    assert pred.phase_margin == pytest.approx(90.0, abs=0.1) and math.isinf(pred.gain_margin)


def test_tighter_closed_loop_costs_margin_with_dead_time():
    preds = [predict(PLANT, simc(PLANT, tau_c)) for tau_c in (1.0, 0.3, 0.1, 0.03)]
    assert all(p.stable for p in preds)
    pms = [p.phase_margin for p in preds]
    gms = [p.gain_margin for p in preds]
    assert all(a > b for a, b in zip(pms, pms[1:], strict=False))
    assert all(a > b for a, b in zip(gms, gms[1:], strict=False))
    assert all(a < b for a, b in zip([p.bandwidth for p in preds], [p.bandwidth for p in preds][1:],
                                     strict=False))
    # SIMC's tau_c = theta point: about 3 in gain, over 45 deg of phase (Skogestad 2003)
    tight = predict(PLANT, simc(PLANT, 0.065))
    assert tight.gain_margin == pytest.approx(3.1, abs=0.4) and tight.phase_margin > 45


def test_negative_gain_turns_the_polarity():
    g = simc(Model(1, -0.25, tau=0.8), 0.3)
    assert g.polarity == "negative" and g.kp > 0
    assert g.pid_params().polarity == "negative"


def test_models_that_cannot_be_tuned_are_refused():
    with pytest.raises(TuningError, match="first-order model"):
        simc(Model(2, 0.2, wn=3.0, zeta=0.5), 0.3)
    with pytest.raises(TuningError, match="cannot be inverted"):
        imc(Model(1, 0.0, tau=1.0), 0.3)
    with pytest.raises(TuningError, match="pid.kp"):
        simc(Model(1, 1e-5, tau=1.0), 0.3).pid_params()  # kp 1e5 V/rad is beyond PidParams' range


# --- the CLI ---------------------------------------------------------------------------------------


def results_file(tmp_path, min_model_r2=0.7, noise=0.0):
    """results.json of a noise-free sweep of 0.2/(0.5 s + 1) at 1 and 3 rad/s (band 1-3)."""
    model = Model(1, 0.2, tau=0.5)
    rng = np.random.default_rng(0)
    records = []
    for w in (1.0, 3.0):
        n = round(20.0 / 0.02)
        u = 2.0 * np.sin(w * np.arange(n) * 0.02)
        y = simulate(model, u, 0.02)
        records.append(Dataset(u, y + noise * np.std(y) * rng.standard_normal(n), 0.02, omega=w, start=250))
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0], "bands": ["1-3"], "min_model_r2": min_model_r2})
    doc = sweep.to_json({"shoulder": sweep.analyse("shoulder", records, options)}, options, {})
    return sweep.write_results(tmp_path / "results.json", doc)


def test_cli_tune_writes_joint_pid_parameters_and_prints_the_prediction(tmp_path, capsys):
    out = tmp_path / "gains.yaml"
    out.write_text(yaml.safe_dump({"joint_pid_elbow": {"ros__parameters": {"pid": {"kp": 3.0}}},
                                   "joint_pid_shoulder": {"ros__parameters": {"pid": {"u_min": 3.5},
                                                                              "watchdog_timeout": 0.2}}}))
    argv = ["tune", "--model", str(results_file(tmp_path)), "--band", "1-3", "--method", "skogestad",
            "--closed-loop-tau", "0.2", "-o", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    kp = 0.5 / (0.2 * (0.2 + 0.015))
    assert f"kp {kp:.4g} V/rad" in text and "predicted: bandwidth" in text and "phase margin" in text
    tree = read_ros_params(out, "joint_pid_shoulder")
    pid = build(PidParams, tree["pid"])
    assert (pid.kp, pid.ki) == (pytest.approx(kp, rel=1e-3), pytest.approx(kp / 0.5, rel=1e-3))
    assert (pid.kd, pid.u_min) == (0.0, 3.5)
    assert tree["watchdog_timeout"] == 0.2
    assert read_ros_params(out, "joint_pid_elbow")["pid"] == {"kp": 3.0}


def test_cli_tune_refuses_a_flagged_band_unless_forced(tmp_path, capsys):
    path = results_file(tmp_path, min_model_r2=0.9999, noise=0.05)
    argv = ["tune", "--model", str(path), "--band", "1-3", "--method", "imc", "--closed-loop-tau", "0.3",
            "-o", str(tmp_path / "g.yaml")]
    assert main(argv) == 2
    assert "band 1-3 is flagged: fit R^2" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0


@pytest.mark.parametrize(("extra", "message"), [
    (["--band", "3-5"], "no band '3-5' (has 1-3)"),
    (["--band", "1-3", "--closed-loop-tau", "-1"], "closed_loop_tau"),
    (["--band", "1-3", "--joint", "elbow"], "no joint 'elbow'"),
])
def test_cli_tune_bad_input_exits_2(extra, message, tmp_path, capsys):
    argv = ["tune", "--model", str(results_file(tmp_path)), "--method", "imc", "--closed-loop-tau", "0.3",
            "-o", str(tmp_path / "g.yaml"), *extra]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_cli_tune_refuses_a_directory_output_and_a_results_file_without_joints(tmp_path, capsys):
    argv = ["tune", "--band", "1-3", "--method", "imc", "--closed-loop-tau", "0.3"]
    assert main([*argv, "--model", str(results_file(tmp_path)), "-o", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"format": sweep.FORMAT}))
    assert main([*argv, "--model", str(empty), "-o", str(tmp_path / "g.yaml")]) == 2
    assert "no joints in this results file" in capsys.readouterr().err


def test_cli_tune_warns_that_imc_hardly_integrates_an_integrator_like_band(tmp_path, capsys):
    path = results_file(tmp_path)
    doc = json.loads(path.read_text())
    doc["joints"]["shoulder"]["bands"]["1-3"]["notes"] = ["integrator-like: tau reached the search bound"]
    path.write_text(json.dumps(doc))
    argv = ["tune", "--model", str(path), "--band", "1-3", "--closed-loop-tau", "0.3",
            "-o", str(tmp_path / "g")]
    assert main([*argv, "--method", "imc"]) == 0
    assert "integrator-like" in capsys.readouterr().err
    assert main([*argv, "--method", "skogestad"]) == 0
    assert "integrator-like" not in capsys.readouterr().err
