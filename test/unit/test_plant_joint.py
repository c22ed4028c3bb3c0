"""The single-joint bench of paper §II (a DMSP-20 pair on the shoulder joint), in numbers.

Each test states the paper's qualitative finding it checks. Runs use the plant's own default
integrator (ROS2, 1 ms) and a 10-20 ms control period; the whole file takes a few seconds.
"""

import dataclasses
import math

import numpy as np
import pytest

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.plant.joint import JointModel
from spanmorph_ros.core.plant.rig import PlantParams, Rig

BENCH = ("shoulder",)
RANGE_DEG = 90.0


def bench(supply_bar: float, **shoulder: object) -> Rig:
    params = PlantParams(supply_pressure=supply_bar * 1e5)
    if shoulder:
        params = dataclasses.replace(params, shoulder=dataclasses.replace(params.shoulder, **shoulder))
    return Rig(params, joints=BENCH)


def sine_run(rig: Rig, omega: float, amplitude: float, periods: float, dt: float):
    n = round(periods * 2 * math.pi / omega / dt)
    traj = rig.run(lambda t: (5.0 + amplitude * math.sin(omega * t),), dt, n * dt)
    return traj.t, np.degrees(traj.theta[:, 0]), traj.command_v[:, 0], traj


def cycles(values: np.ndarray, t: np.ndarray, omega: float) -> list[np.ndarray]:
    """Split samples into whole command periods (by time)."""
    index = np.floor(t * omega / (2 * math.pi) - 1e-9).astype(int)
    return [values[index == k] for k in range(index.max()) if np.any(index == k)]


def test_deflection_grows_with_supply_pressure():
    # Fig 5: u = 5 + 5 sin(0.1 t), 1..6 bar. Half a period (31 s) moves the joint from its initial
    # (negative) stop as far as the muscle can pull; the deflection rises with every bar.
    deflections = []
    for bar in range(1, 7):
        _, theta, _, _ = sine_run(bench(bar), 0.1, 5.0, 0.5, 0.02)
        deflections.append(theta.max() - theta[0])
    assert np.all(np.diff(deflections) > 2.0), deflections
    assert deflections[0] > 5.0 and deflections[-1] < RANGE_DEG


@pytest.mark.parametrize("bar", [3, 6])
def test_voltage_beyond_two_volts_from_centre_has_no_effect(bar):
    # Fig 6 / §II.A.1: inputs outside 3-7 V have negligible effect. Two periods of 5 + 5 sin(0.1 t)
    # against the same sine clipped to 3-7 V: the valve is fully open at 3 V / 7 V, so the joint
    # moves the same.
    t, theta, u, _ = sine_run(bench(bar), 0.1, 5.0, 2.0, 0.02)
    clipped = bench(bar).run(lambda t: (min(7.0, max(3.0, 5.0 + 5.0 * math.sin(0.1 * t))),), 0.02, t[-1])
    assert np.max(np.abs(np.degrees(clipped.theta[:, 0]) - theta)) < 0.1
    assert np.ptp(theta) > 0.3 * RANGE_DEG  # while the joint does travel inside 3-7 V


@pytest.mark.parametrize(("bar", "most"), [(3, 0.05), (6, 0.3)])
def test_the_joint_settles_soon_after_the_command_leaves_3_to_7_volts(bar, most):
    # Second period of 5 + 5 sin(0.1 t): at 3 bar the joint hardly moves while |u - 5| > 2 V; at 6 bar
    # it is still travelling for a while (venting through the exhaust restriction; docs/plant.md).
    t, theta, u, _ = sine_run(bench(bar), 0.1, 5.0, 2.0, 0.02)
    second = t > 2 * math.pi / 0.1
    theta, outside = theta[second], np.abs(u[second] - 5.0) > 2.0
    edges = np.flatnonzero(np.diff(outside.astype(int)))
    moves = [np.ptp(theta[a:b + 2]) for a, b in zip(edges[::2], edges[1::2], strict=False)]
    assert len(moves) == 2  # one stretch above 7 V, one below 3 V
    assert max(moves) < most * RANGE_DEG, moves


def test_angle_voltage_loop_has_repeatable_hysteresis():
    # Figs 6-7 at 5 bar: a hysteresis loop in theta(u), consistent to +-0.5 deg between cycles.
    omega = 0.1
    t, theta, u, _ = sine_run(bench(5), omega, 5.0, 4.0, 0.02)
    loops = list(zip(cycles(theta, t, omega), cycles(u, t, omega), strict=True))[1:]  # skip the start
    areas = [abs(np.sum((uu[1:] - uu[:-1]) * (th[1:] + th[:-1]) / 2)) for th, uu in loops]
    assert min(areas) > 50.0  # deg V: far from a single-valued curve
    assert max(areas) - min(areas) < 0.03 * min(areas)
    lows = [th.min() for th, _ in loops]
    highs = [th.max() for th, _ in loops]
    assert np.ptp(lows) < 0.5 and np.ptp(highs) < 0.5
    # the switching voltage (mid-travel on the rising branch) repeats within two DAC steps
    mid = 0.5 * (np.mean(lows) + np.mean(highs))
    switch = [uu[np.argmax(th > mid)] for th, uu in loops]
    assert np.ptp(switch) < 2 * 10.0 / 255


def test_sine_amplitude_falls_with_frequency():
    # Fig 8 at 3 bar, u = 5 + 2 sin(w t): the amplitude (half peak-to-peak over the last period)
    # falls monotonically with w and is a few degrees at 10-25 rad/s.
    amplitudes = []
    for omega in (0.1, 1.0, 3.0, 10.0, 25.0):
        periods = max(2.0, 8.0 * omega / (2 * math.pi))
        t, theta, _, _ = sine_run(bench(3), omega, 2.0, periods, 0.01)
        last = t > t[-1] - 2 * math.pi / omega
        amplitudes.append(np.ptp(theta[last]) / 2)
    assert np.all(np.diff(amplitudes) < 0), amplitudes
    assert 0.5 < amplitudes[-1] < 5.0 and amplitudes[0] > 10.0


def test_closed_valve_brings_the_joint_to_rest():
    # Energy balance: with the spool centred nothing drives the joint; the leaks equalise the
    # pressures and friction and damping dissipate the motion.
    rig = bench(6)
    traj = rig.run(lambda t: (5.0,), 0.02, 60.0)
    theta = np.degrees(traj.theta[:, 0])
    assert np.ptp(theta) > 10.0  # it did move (the initial pressures are unequal)
    tail = traj.t > 55.0
    assert np.max(np.abs(traj.qdot[tail, 0])) < 1e-4
    assert np.ptp(theta[tail]) < 0.01
    p_a, p_b = traj.pressure[-1]
    assert p_a == pytest.approx(p_b, rel=1e-3)


@pytest.mark.parametrize("limit", ["min", "max"])
def test_initial_state_follows_the_paper(limit):
    # "the negative angled PAM is retracted resulting in the joint being initially at its limit"
    state = bench(6, initial_limit=limit).state.joint("shoulder")
    at_min = limit == "min"
    assert math.degrees(state.theta) == pytest.approx(0.0 if at_min else 90.0, abs=1e-9)
    assert (state.p_b, state.p_a) == pytest.approx((6e5, 0.0) if at_min else (0.0, 6e5))
    assert state.qdot == 0.0


def test_bell_crank_changes_the_lever_arm():
    params = PlantParams()
    joint = dataclasses.replace(params.shoulder, bell_crank=True, radius=0.06)
    model = JointModel("shoulder", joint, params.pam.dmsp20, params.gas, params.supply_pressure)
    la, lb = model.lengths(0.5)
    assert (model.L_n - la, lb - model.L_n) == pytest.approx((0.06 * math.sin(0.5),) * 2)
    traj = Rig(dataclasses.replace(params, shoulder=joint), joints=BENCH).run(lambda t: (7.0,), 0.02, 5.0)
    assert math.degrees(traj.theta[-1, 0]) > 45.0


def test_a_radius_that_overstrains_the_muscles_is_rejected():
    params = PlantParams()
    with pytest.raises(ConfigError, match=r"shoulder\.radius: shoulder: muscle contraction"):
        dataclasses.replace(params, shoulder=dataclasses.replace(params.shoulder, radius=0.1)).validate()
