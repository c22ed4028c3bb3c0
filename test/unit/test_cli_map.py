"""``spanmorph map`` subcommand."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spanmorph_ros.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIELDS = {"span_pct", "x3_mm", "y3_mm", "theta3_deg", "joints_deg", "clamped", "mode", "fk_error_mm",
          "area_m2"}


def run_json(capsys, *argv):
    assert main(["map", *argv, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    return json.loads(out)


def test_json_default_mode_is_coupled(capsys):
    data = run_json(capsys, "50")
    assert set(data) == FIELDS and set(data["joints_deg"]) == {"shoulder", "elbow", "wrist"}
    assert (data["span_pct"], data["mode"], data["clamped"]) == (50.0, "coupled_xy", False)
    tip = (data["x3_mm"], data["y3_mm"], data["theta3_deg"])
    assert tip == pytest.approx((350.0, 134.185, 85.383), abs=5e-4)
    joints = data["joints_deg"]  # derived by bisection in test/unit/test_kinematics.py
    assert (joints["shoulder"], joints["elbow"]) == pytest.approx((59.413, 120.341), abs=5e-4)
    assert joints["wrist"] == joints["elbow"] and data["fk_error_mm"] < 1e-9


@pytest.mark.parametrize(("mode", "joints", "fk_error_mm"), [
    ("general_3r", (42.846, 96.836, 139.372), 0.0),
    ("paper_literal", (85.383, 96.836, 96.836), 246.097),
])
def test_json_modes(capsys, mode, joints, fk_error_mm):
    data = run_json(capsys, "50", "--mode", mode)
    assert data["mode"] == mode
    got = data["joints_deg"]
    assert (got["shoulder"], got["elbow"], got["wrist"]) == pytest.approx(joints, abs=5e-4)
    assert data["fk_error_mm"] == pytest.approx(fk_error_mm, abs=5e-4)


def test_text_output(capsys):
    assert main(["map", "50", "--mode", "general_3r"]) == 0
    out = capsys.readouterr().out
    assert "x3 = 350.000 mm, y3 = 134.185 mm, theta3 = 85.383 deg" in out
    assert "shoulder theta0 = 42.846 deg, elbow theta1 = 96.836 deg, wrist theta2 = 139.372 deg" in out
    assert "clamped     no" in out and "position error 0.000000 mm" in out


def test_text_output_reports_theta3_cap(capsys):
    assert main(["map", "33.8", "--mode", "paper_literal"]) == 0
    out = capsys.readouterr().out
    assert "theta3 = 90.000 deg (eq 19 capped at 90 deg)" in out and "shoulder theta0 = 90.000 deg" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["abc"], "SPAN 'abc' is not a number; allowed [25, 75] % of max span"),
    (["nan"], "span nan % is not a finite number; allowed [25, 75] % of max span"),
    (["-5"], "span -5 % is outside the operating domain; allowed [25, 75] % of max span"),
    (["250"], "span 250 % is outside the operating domain; allowed [25, 75] % of max span"),
    (["50", "--mode", "fast"],
     "--mode 'fast' is not allowed; allowed one of coupled_xy, general_3r, paper_literal"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, message):
    assert main(["map", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"spanmorph map: error: {message}\n"


def write_params(tmp_path, body):
    path = tmp_path / "params.yaml"
    path.write_text(body)
    return str(path)


def test_config_file_sections(capsys, tmp_path):
    path = write_params(tmp_path, """
/**:
  ros__parameters:
    geometry: {ik_mode: general_3r}
    span_map: {out_of_domain: clamp}
    valve: {tau_v: 0.003}
""")
    data = run_json(capsys, "20", "--config", path)
    assert (data["span_pct"], data["clamped"], data["mode"]) == (25.0, True, "general_3r")
    assert data["x3_mm"] == pytest.approx(175.0, abs=1e-9)
    assert run_json(capsys, "20", "--config", path, "--mode", "coupled_xy")["mode"] == "coupled_xy"


HEAD = "/**:\n  ros__parameters:\n    "


@pytest.mark.parametrize(("body", "message"), [
    (HEAD + "geometry: {a4: 0.1}\n", "geometry.a4: unknown key"),
    (HEAD + "geometry: {unreachable: clamp}\n", "geometry.unreachable: unknown key"),  # removed: one policy
    (HEAD + "span_map: {domain_hi: 120}\n", "span_map.domain_hi: 120.0 is out of range"),
    (HEAD + "span_map: {domain_hi: 90}\n", "span_map.domain_lo: need bound_lo"),
    (HEAD + "geometry: 3\n", "geometry: expected a mapping (section), got 3"),
])
def test_bad_config_is_one_line_exit_2(capsys, tmp_path, body, message):
    path = write_params(tmp_path, body)
    assert main(["map", "50", "--config", path]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: {message}" in err


def test_unreachable_with_config_is_one_line_exit_2(capsys, tmp_path):
    path = write_params(tmp_path, HEAD + "geometry: {shoulder_range: [0.0, 1.0]}\n")
    assert main(["map", "25", "--config", path]) == 2
    assert "shoulder theta0 = 78.594 deg is outside [0.000, 57.296] deg" in capsys.readouterr().err


def test_subprocess_entry_point():
    # python -m spanmorph_ros.cli needs a cli/__main__.py; this calls the console-script target instead.
    shim = "import sys; from spanmorph_ros.cli import main; sys.exit(main())"
    command = [sys.executable, "-c", shim, "map"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    ok = subprocess.run([*command, "50", "--json"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert ok.returncode == 0 and json.loads(ok.stdout)["x3_mm"] == pytest.approx(350.0)
    bad = subprocess.run([*command, "250"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stdout == "" and bad.stderr.count("\n") == 1
    assert "allowed [25, 75] %" in bad.stderr


def test_json_area_of_a_span_and_span_of_an_area(capsys):
    assert run_json(capsys, "50")["area_m2"] == pytest.approx(0.103494, abs=1e-6)  # docs/model.md §3.1
    data = run_json(capsys, "--area", "0.12")
    assert data["area_m2"] == pytest.approx(0.12, abs=1e-9)
    assert 50.0 < data["span_pct"] < 75.0 and set(data) == FIELDS
