"""The two-joint rig: public API, commands, sensors, limits, integrator accuracy and configuration."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spanmorph_ros.core.calibration import Potentiometer, PressureSensor
from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.dac import Dac, DacParams, load_dac_params
from spanmorph_ros.core.joints import ACTIVE_JOINTS, WRIST
from spanmorph_ros.core.plant.integrate import SolverParams
from spanmorph_ros.core.plant.rig import (
    PlantParams,
    PressureLimitError,
    Rig,
    RippleParams,
    SupplyRipple,
    load_plant_params,
)
from spanmorph_ros.core.plant.valve import InvalidCommand

CONFIG = Path(__file__).resolve().parents[2] / "config"
RIG_FILES = ("rig_6bar_20_10.yaml", "rig_8bar_10_10.yaml")
QUIET = dataclasses.replace(PlantParams().sensors, pot_noise=0.0, pressure_noise=0.0)


def quiet_rig(params: PlantParams | None = None, seed: int = 0) -> Rig:
    params = params or PlantParams()
    return Rig(dataclasses.replace(params, sensors=QUIET), seed=seed)


def test_step_returns_a_raw_sample_in_counts():
    rig = Rig.from_params(PlantParams(), seed=1)
    sample = rig.step(6.0, 4.0, dt=0.01)
    assert sample.t == pytest.approx(0.01)
    assert sample.joints == ACTIVE_JOINTS == ("shoulder", "elbow")
    assert sample.muscles == ("shoulder_A", "shoulder_B", "elbow_A", "elbow_B")
    assert len(sample.pot_counts) == 2 and len(sample.pressure_counts) == 4
    assert all(isinstance(c, int) and 0 <= c <= 1023 for c in sample.pot_counts + sample.pressure_counts)
    assert sample.applied_v == pytest.approx((6.0, 4.0), abs=0.5 * 10 / 255)
    assert sample.rejected == ()


def test_true_state_and_angles():
    rig = Rig(PlantParams())
    rig.step(7.0, 7.0, dt=0.5)
    angles = rig.true_angles()
    assert set(angles) == {"shoulder", "elbow", WRIST}
    assert angles[WRIST] == angles["elbow"]  # the wrist is linked to the elbow
    elbow = rig.state.joint("elbow")
    assert elbow.theta == angles["elbow"] and elbow.q == pytest.approx(elbow.theta - math.radians(115))
    assert elbow.p_a > elbow.p_b  # 7 V feeds muscle A
    assert rig.state.t == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.5, 10.5])
def test_step_refuses_a_bad_command_and_holds_the_last_good_one(bad):
    rig = Rig(PlantParams())
    first = rig.step(6.0, 6.0, dt=0.01)
    sample = rig.step(bad, 4.0, dt=0.01)
    assert sample.rejected == ("shoulder",)
    assert sample.applied_v[0] == first.applied_v[0]  # held
    assert sample.applied_v[1] == pytest.approx(4.0, abs=0.05)  # the good one is applied
    assert rig.last_commands == (6.0, 4.0)
    assert sample.t == pytest.approx(0.02)  # time still advances


def test_run_raises_on_a_bad_command_and_step_checks_its_arguments():
    rig = Rig(PlantParams())
    with pytest.raises(InvalidCommand, match="elbow"):
        rig.run(lambda t: (5.0, math.nan), 0.01, 0.1)
    with pytest.raises(TypeError, match="one command per joint"):
        rig.step(5.0, dt=0.01)
    for dt in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt"):
            rig.step(5.0, 5.0, dt=dt)


def test_step_and_run_agree_and_runs_are_deterministic():
    commands = [(5.0 + 2 * math.sin(0.7 * k), 5.0 - 1.5 * math.sin(0.3 * k)) for k in range(80)]
    stepped = Rig(PlantParams(), seed=3)
    samples = [stepped.step(*u, dt=0.01) for u in commands]
    traj = Rig(PlantParams(), seed=3).run(commands, 0.01)
    assert traj.t == pytest.approx([s.t for s in samples])
    assert traj.pot_counts.tolist() == [list(s.pot_counts) for s in samples]
    assert traj.pressure_counts.tolist() == [list(s.pressure_counts) for s in samples]
    assert traj.theta[-1] == pytest.approx([stepped.state.joint(j).theta for j in ACTIVE_JOINTS], abs=0)
    other = Rig(PlantParams(), seed=4).run(commands, 0.01)
    assert other.theta == pytest.approx(traj.theta, abs=0)  # noise never touches the physics
    assert other.pot_counts.tolist() != traj.pot_counts.tolist()


def test_reset_restores_the_initial_state_and_noise():
    rig = Rig(PlantParams(), seed=5)
    first = [rig.step(6.5, 3.5, dt=0.01) for _ in range(20)]
    rig.reset()
    assert rig.t == 0.0 and rig.state.joint("shoulder").qdot == 0.0
    assert [rig.step(6.5, 3.5, dt=0.01) for _ in range(20)] == first


def test_sensor_counts_decode_to_the_true_values():
    params = PlantParams()
    rig = quiet_rig(params)
    rig.run(lambda t: (6.2, 3.9), 0.01, 1.0)
    sample = rig.read()
    pots = [Potentiometer(j, getattr(params.sensors.pot, j), params.sensors.pot) for j in ACTIVE_JOINTS]
    for pot, counts, joint in zip(pots, sample.pot_counts, ACTIVE_JOINTS, strict=True):
        assert pot.angle(counts) == pytest.approx(rig.true_angles()[joint], abs=0.51 / 325.6)
    sensor = PressureSensor("p", params.sensors.pressure)
    truth = [p for j in rig.state.joints for p in (j.p_a, j.p_b)]
    decoded = [sensor.pressure(c) - params.sensors.pressure.p_atm for c in sample.pressure_counts]
    assert decoded == pytest.approx(truth, abs=0.51 * 1e6 / 1023)


def test_noise_has_the_configured_spread():
    rig = Rig(dataclasses.replace(PlantParams(), sensors=dataclasses.replace(QUIET, pot_noise=0.01)), seed=7)
    counts = np.array([rig.read().pot_counts[1] for _ in range(2000)])  # the elbow: off the ADC rails
    gain = PlantParams().sensors.pot.elbow.counts_per_rad
    assert np.std(counts) == pytest.approx(0.01 * gain, rel=0.1)


@pytest.mark.parametrize("name", RIG_FILES)
def test_pressure_never_exceeds_supply_nor_the_muscle_limit(name):
    params = load_plant_params(CONFIG / name)
    traj = Rig(params).run(lambda t: (5 + 2 * math.sin(2.0 * t), 5 + 2 * math.sin(3.1 * t + 1)), 0.01, 12.0)
    assert traj.pressure.max() <= params.supply_pressure
    limits = [params.pam.get(getattr(params, j).pam_type).p_max for j in ACTIVE_JOINTS for _ in "AB"]
    assert np.all(traj.pressure.max(axis=0) <= limits)
    assert traj.pressure.min() > -0.2e5  # no deep vacuum either
    assert np.ptp(np.degrees(traj.theta), axis=0).min() > 10.0  # both joints did work (reach +-9, +-13 deg)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=10.0), min_size=1, max_size=6))
def test_pressure_stays_within_supply_for_any_command_sequence(levels):
    # A muscle that the moving joint lengthens is compressed faster than the line and the exhaust
    # restriction vent it: the elbow's may pass the supply by 0.002 % (the shoulder's, with its
    # larger muscles, 0.15 %: worst of all 3-step sequences of 0, 3, 5, 7, 10 V), never by 0.1 %,
    # well inside the 1 % margin above each muscle's limit at which the plant raises PressureLimitError.
    rig = Rig(PlantParams(), joints=("elbow",))
    traj = rig.run([[u] for u in levels for _ in range(15)], 0.02)
    assert traj.pressure.max() <= rig.params.supply_pressure * (1 + 1e-3)


def test_a_pressure_above_the_muscle_limit_is_reported():
    # An external torque stretches the fed muscle A while the valve is closed: the trapped gas is
    # compressed above the supply (6 bar = the DMSP-20 limit) and the plant refuses to go on.
    params = PlantParams()
    shoulder = dataclasses.replace(params.shoulder, initial_limit="max", tau_ext=40.0)
    rig = Rig(dataclasses.replace(params, shoulder=shoulder), joints=("shoulder",))
    with pytest.raises(PressureLimitError, match="shoulder_A") as info:
        for _ in range(100):
            rig.step(5.0, dt=0.01)
    assert info.value.p_gauge > 6e5 * 1.01 and info.value.limit == 6e5


def test_the_default_integrator_matches_radau():
    # Guards the integrator choice (docs/plant.md): a move, then a hold with both muscles
    # pressurised (where friction makes the problem stiff and RK4 at 2 ms goes wrong).
    def command(t: float) -> tuple[float, float]:
        return (6.0, 4.0) if t < 1.5 else (5.0, 5.0)

    params = PlantParams()
    fast = Rig(params).run(command, 0.01, 3.0)
    radau = dataclasses.replace(params, solver=SolverParams(method="radau", rtol=1e-9))
    ref = Rig(radau).run(command, 0.01, 3.0)
    err = np.degrees(fast.theta - ref.theta)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.max(np.abs(err)) < 0.15
    assert np.max(np.abs(fast.pressure - ref.pressure)) < 0.02e5


@pytest.mark.parametrize("name", RIG_FILES)
def test_rig_files_load(name):
    params = load_plant_params(CONFIG / name)
    pam_types = {"rig_6bar_20_10.yaml": ("dmsp20", "dmsp10"), "rig_8bar_10_10.yaml": ("dmsp10", "dmsp10")}
    assert (params.shoulder.pam_type, params.elbow.pam_type) == pam_types[name]
    assert params.supply_pressure == {"rig_6bar_20_10.yaml": 6e5, "rig_8bar_10_10.yaml": 8e5}[name]
    assert Rig.from_yaml(CONFIG / name).step(5.0, 5.0, dt=0.01).joints == ACTIVE_JOINTS


def _write(tmp_path: Path, plant_yaml: str) -> Path:
    path = tmp_path / "rig.yaml"
    path.write_text("/**:\n  ros__parameters:\n    plant:\n" + plant_yaml)
    return path


@pytest.mark.parametrize(("plant_yaml", "key", "allowed"), [
    ("      pam:\n        dmsp20: {L0: -0.3}\n", "plant.pam.dmsp20.L0", "allowed [0.01, 3] m"),
    ("      shoulder:\n        line: {dead_volume_a: -1.0e-6}\n", "plant.shoulder.line.dead_volume_a",
     "allowed [0, 0.001] m^3"),
    ("      pam:\n        dmsp10: {alpha0: 1.0}\n", "plant.pam.dmsp10.alpha0",
     "allowed [0.01, 0.955317] rad"),
    ("      supply_pressure: 7.0e+5\n", "plant.supply_pressure", "allowed [0, 600000] Pa"),
    ("      supply_pressure: 9.0e+5\n      shoulder: {pam_type: dmsp10}\n", "plant.supply_pressure",
     "allowed [0, 800000] Pa"),
])
def test_invalid_rig_yaml_names_file_key_and_range(tmp_path, plant_yaml, key, allowed):
    path = _write(tmp_path, plant_yaml)
    with pytest.raises(ConfigError) as info:
        load_plant_params(path)
    assert info.value.key == key
    assert str(path) in str(info.value) and allowed in str(info.value)


def test_solver_settings_that_would_be_inaccurate_are_rejected(tmp_path):
    path = _write(tmp_path, "      solver: {step: 0.003}\n      elbow:\n        line: {cda_a: 3.0e-6}\n")
    with pytest.raises(ConfigError, match=r"plant\.solver\.step: elbow: the pressure dynamics"):
        load_plant_params(path)
    path = _write(tmp_path, "      shoulder:\n        valve: {flow_model: orifice}\n")
    with pytest.raises(ConfigError, match=r"plant\.solver\.method"):
        load_plant_params(path)
    radau = _write(tmp_path, "      shoulder:\n        valve: {flow_model: orifice}\n"
                             "      solver: {method: radau}\n")
    assert load_plant_params(radau).shoulder.valve.flow_model == "orifice"


@pytest.mark.parametrize("name", RIG_FILES)
def test_the_plant_dac_is_the_rig_wide_dac_section(name):
    params = load_plant_params(CONFIG / name)
    assert params.dac == load_dac_params(CONFIG / name)
    assert params.dac == DacParams(bits=8, u_lo=3.0, u_hi=7.0, valve_centre=5.0)
    assert Rig(params).dac.params == params.dac


def test_the_plant_dac_comes_from_the_dac_section_and_plant_has_none(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text("/**:\n  ros__parameters:\n    dac: {bits: 6, u_lo: 2.0, u_hi: 8.0, valve_centre: 5.5}\n")
    assert load_plant_params(path).dac == DacParams(bits=6, u_lo=2.0, u_hi=8.0, valve_centre=5.5)
    path = _write(tmp_path, "      shoulder:\n        valve:\n          dac: {u_lo: 3.0}\n")
    with pytest.raises(ConfigError, match="unknown key") as info:
        load_plant_params(path)
    assert info.value.key == "plant.shoulder.valve.dac"


def test_step_codes_applies_the_code_as_it_is_and_step_quantises_once():
    params = dataclasses.replace(PlantParams(), dac=DacParams(u_lo=3.0, u_hi=7.0))
    dac = Dac(params.dac)
    by_code, by_volts = quiet_rig(params), quiet_rig(params)
    tie = dac.volts(150) + dac.step / 2  # step() rounds this up to code 151
    assert by_code.step_codes(150, 100, dt=0.01).applied_v == (dac.volts(150), dac.volts(100))
    assert by_volts.step(tie, dac.volts(100), dt=0.01).applied_v == (dac.volts(151), dac.volts(100))
    by_code.reset()
    by_volts.reset()
    for _ in range(20):
        a = by_code.step_codes(150, 100, dt=0.01)
        b = by_volts.step(dac.volts(150), dac.volts(100), dt=0.01)  # on the grid: the same code
        assert a == b
    raw = by_code.step_codes(256, 101, dt=0.01)
    assert raw.rejected == ("shoulder",) and raw.applied_v == (dac.volts(150), dac.volts(101))


def test_the_supply_ripple_is_an_ornstein_uhlenbeck_process_of_its_parameters():
    ripple = SupplyRipple(RippleParams(std=0.02, tau=0.5), seed=3)
    x = np.array([ripple.advance(0.05) for _ in range(40000)])  # 2000 s, 2000 correlation times
    assert x.std() == pytest.approx(0.02, rel=0.05)
    lag = round(0.5 / 0.05)  # one correlation time: autocorrelation 1/e
    assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(math.exp(-1.0), abs=0.05)
    again = SupplyRipple(RippleParams(std=0.02, tau=0.5), seed=3)
    assert [again.advance(0.05) for _ in range(100)] == x[:100].tolist()


def test_a_drooping_supply_reaches_the_fed_muscle_reproducibly_and_never_exceeds_its_set_pressure():
    params = dataclasses.replace(PlantParams(), supply_ripple=RippleParams(std=0.033, tau=1.0))  # 0.2 bar
    runs = []
    for seed in (1, 1, 2):
        rig = quiet_rig(params, seed=seed)
        supply, fed = [], []
        for _ in range(1000):  # 10 s at 7 V: shoulder A is fed from the supply
            rig.step(7.0, 5.0, dt=0.01)
            supply.append(rig.supply)
            fed.append(rig.state.joint("shoulder").p_a)
        runs.append((np.array(supply), np.array(fed)))
    (s1, f1), (s1b, f1b), (s2, f2) = runs
    assert np.array_equal(s1, s1b) and np.array_equal(f1, f1b)  # the seed fixes it
    assert not np.array_equal(s1, s2)
    assert s1.max() <= 6.0e5 and np.ptp(s1) > 0.2e5  # it droops below the set pressure, never above
    late = slice(500, None)  # filled: the muscle follows the supply, behind it by its fill lag
    assert np.ptp(f1[late]) > 0.1e5 and np.corrcoef(f1[late], s1[late])[0, 1] > 0.8
    assert f1.max() <= 6.0e5
    steady = quiet_rig(seed=1)
    steady.step(7.0, 5.0, dt=0.01)
    assert steady.supply == 6.0e5
