"""The calibrated twin (config/rig_6bar_20_10.yaml) against the paper's findings, at the paper's conditions.

Each test states one finding and its condition; docs/plant.md ("Calibration to the paper") has the
table of paper vs sim with the command behind each figure. Where the twin does not meet a finding
the test is a strict xfail naming by how much and why: it fails as soon as the model earns it.
"""

import dataclasses
import math

import numpy as np
import pytest

from spanmorph_ros.analysis.closed_loop import Chain, load_chain, loop_tracking, run_loop
from spanmorph_ros.analysis.experiments import SineSpec, run_sine
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.plant.rig import PlantParams, load_plant_params

FIG15_OMEGA = 0.2
"""Span sine [rad/s] of the Fig 15 tests: the paper calls its chain quasi-static and gives no rate;
0.2 rad/s (a 31 s period) is twice its slowest avian rate (0.1 rad/s, §II.A.2). docs/plant.md
gives 0.5 rad/s too."""


def compiled_chain(ik_mode: str = "coupled_xy") -> Chain:
    """The default chain, its plant integrated by the compiled stepper (the Python one's to rounding,
    test_plant_compiled; every run of this file is offline and long)."""
    chain = load_chain(default_config(), ik_mode)
    return dataclasses.replace(chain, plant=chain.plant.compiled())


def fig15(ik_mode: str) -> dict:
    """Tracking of a 25-75 % span sine at FIG15_OMEGA, default controller, third period."""
    chain = compiled_chain(ik_mode)
    period = 2 * math.pi / FIG15_OMEGA
    run = run_loop(chain, lambda t: 50.0 + 25.0 * math.sin(FIG15_OMEGA * t), 3 * period)
    return {r.joint: r for r in loop_tracking(run, FIG15_OMEGA, start=2 * period)}


def test_fig15_measured_amplitude_is_about_half_the_demand_and_in_phase():
    # "an approximate average of 55% reduction in actuation strain" with "each of the joint angles
    # match[ing] closely in phase": the antagonist's resistance limits the joint, not the controller
    for joint, r in fig15("coupled_xy").items():
        assert r.method == "sine fit"
        assert r.amplitude_ratio == pytest.approx(0.45, abs=0.10), joint
        assert abs(math.degrees(r.phase_lag)) < 15.0, joint


@pytest.mark.xfail(strict=True, reason="paper_literal's shoulder demand (57-90 deg, clamped at 90 deg for a "
                   "third of the cycle) lies above the band the coupled mounting centres: ratio 0.27 "
                   "shoulder, 0.34 elbow (docs/plant.md)")
def test_fig15_in_paper_literal_mode_too():
    for joint, r in fig15("paper_literal").items():
        assert r.amplitude_ratio == pytest.approx(0.45, abs=0.10), joint
        assert abs(math.degrees(r.phase_lag)) < 15.0, joint


def bench(supply_bar: float, full_dac: bool = False) -> PlantParams:
    """The single-joint bench of §II: the rig's shoulder (DMSP-20 pair); ``full_dac``: 0-10 V DAC.
    Compiled, as :func:`compiled_chain`."""
    rig = load_plant_params(default_config()).compiled()
    params = dataclasses.replace(rig, supply_pressure=supply_bar * 1e5)
    if full_dac:
        params = dataclasses.replace(params, dac=dataclasses.replace(params.dac, u_lo=0.0, u_hi=10.0))
    return params


def slow_sine(params: PlantParams, joint: str = "shoulder", cycles: float = 2.0, supply: float | None = None):
    """u = 5 + 5 sin(0.1 t) V (Figs 5-7); the second and later periods (the first starts from a limit)."""
    run = run_sine(params, SineSpec(joint, supply or params.supply_pressure, 5.0, 5.0, 0.1, cycles, 0.02))
    keep = run.t > 2 * math.pi / 0.1
    return run, keep


@pytest.mark.parametrize("joint", ["shoulder", "elbow"])
def test_fig5_the_swing_grows_in_proportion_to_the_supply_and_crosses_mid_range(joint):
    # "the angular deflection of the joint being directly proportional to the operating pressure"
    swings, centre = [], None
    for bar in range(1, 7):
        run, keep = slow_sine(bench(bar, full_dac=True), joint)
        theta = np.degrees(run.theta[keep])
        swings.append(np.ptp(theta))
        params = getattr(bench(bar), joint)
        centre = math.degrees(0.5 * sum(params.range) + params.neutral_offset)
        assert theta.min() < centre < theta.max(), bar  # it swings back across its mid-range each time
    bars = np.arange(1, 7)
    fit = np.polyval(np.polyfit(bars, swings, 1), bars)
    r2 = 1 - np.sum((swings - fit) ** 2) / np.sum((swings - np.mean(swings)) ** 2)
    assert r2 >= 0.97, (swings, r2)
    assert np.all(np.diff(swings) > 0)


def test_fig6_commands_outside_3_to_7_volts_hardly_move_the_joint():
    # "Input voltages outside a centralised voltage range 3V < Input < 7V have a negligible effect",
    # with the paper's first, full-range 8-bit 0-10 V DAC, at every supply
    for bar in (1, 3, 6):
        run, keep = slow_sine(bench(bar, full_dac=True))
        theta, outside = np.degrees(run.theta[keep]), np.abs(run.u[keep] - 5.0) > 2.0
        edges = np.flatnonzero(np.diff(outside.astype(int)))
        moves = [np.ptp(theta[a:b + 2]) for a, b in zip(edges[::2], edges[1::2], strict=False)]
        assert len(moves) == 2  # one stretch above 7 V, one below 3 V
        assert max(moves) < 0.05 * np.ptp(theta), (bar, moves)


def test_fig6_the_full_range_8_bit_dac_holds_a_joint_worse_than_the_restricted_one():
    # "[8 bits] across the full 10V range ... resulted in a voltage step resolution which was
    # detrimental"; the restricted 3-7 V span has 2.5 times finer steps. Span held at 58 % (shoulder
    # 53 deg, elbow 112 deg) by the default PIDs, steady supply: the limit cycles are wider.
    chain = compiled_chain()
    hold = {}
    for lo, hi in ((3.0, 7.0), (0.0, 10.0)):
        plant = dataclasses.replace(chain.plant, dac=dataclasses.replace(chain.plant.dac, u_lo=lo, u_hi=hi),
                                    supply_ripple=dataclasses.replace(chain.plant.supply_ripple, std=0.0))
        run = run_loop(dataclasses.replace(chain, plant=plant), lambda t: 58.0, 40.0)
        hold[hi - lo] = np.ptp(np.degrees(run.measured[run.t > 20.0]), axis=0)  # per joint [deg]
    assert np.all(hold[10.0] > 1.5 * hold[4.0]) and np.all(hold[4.0] > 0.0), hold


def test_fig7_the_muscle_pressures_vary_from_cycle_to_cycle_more_than_the_angle():
    # "an inconsistent behaviour ... The internal pressures in each PAM can be seen to increase and
    # decrease at a different rate over the cycles", while "the combined resultant force" keeps the
    # angle: at 5 bar, each signal's spread over cycles (RMS about its mean cycle) as % of its swing
    run, _ = slow_sine(bench(6), cycles=6.0, supply=5e5)
    cycle = np.floor(run.t * 0.1 / (2 * math.pi) - 1e-9).astype(int)
    spread = {}
    for name, x in (("theta", run.theta), ("p_a", run.p_a), ("p_b", run.p_b)):
        cycles = [x[cycle == k] for k in range(1, 6)]
        n = min(len(c) for c in cycles)
        m = np.array([c[:n] for c in cycles])
        spread[name] = np.sqrt(np.mean((m - m.mean(axis=0)) ** 2)) / np.ptp(m)
    assert min(spread["p_a"], spread["p_b"]) > 1.5 * spread["theta"], spread
    assert spread["theta"] < 0.01  # the angle stays consistent: under 1 % of its swing
