"""The single-joint bench of paper §II (a DMSP-20 pair on the shoulder joint), in numbers.

Each test states the paper's qualitative finding it checks. Runs use the compiled ROS2 stepper
(1 ms; the Python one's equal to rounding, test_plant_compiled) and a 10-20 ms control period.
"""

import dataclasses
import math

import numpy as np
import pytest

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.plant.joint import JointModel, sizing_rule
from spanmorph_ros.core.plant.rig import PlantParams, Rig

BENCH = ("shoulder",)
RANGE_DEG = 90.0


def bench(supply_bar: float, **shoulder: object) -> Rig:
    params = PlantParams(supply_pressure=supply_bar * 1e5)
    if shoulder:
        params = dataclasses.replace(params, shoulder=dataclasses.replace(params.shoulder, **shoulder))
    return Rig(params.compiled(), joints=BENCH)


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
    # (negative) limit as far as the muscle can pull against its stretched antagonist; the deflection
    # rises with every bar (by at least 5 % of the 6 bar deflection) and never reaches the stops:
    # "the defections indicated during the development were not applicable" (test_paper_findings:
    # in proportion to the pressure).
    deflections = []
    for bar in range(1, 7):
        _, theta, _, _ = sine_run(bench(bar), 0.1, 5.0, 0.5, 0.02)
        deflections.append(theta.max() - theta[0])
    assert np.all(np.diff(deflections) > 0.05 * deflections[-1]), deflections
    assert deflections[0] > 2.0 and deflections[-1] < 0.5 * RANGE_DEG


@pytest.mark.parametrize("bar", [3, 6])
def test_voltage_beyond_two_volts_from_centre_has_no_effect(bar):
    # Fig 6 / §II.A.1: inputs outside 3-7 V have negligible effect. Two periods of 5 + 5 sin(0.1 t)
    # against the same sine clipped to 3-7 V: the valve is fully open at 3 V / 7 V, so the joint
    # moves the same.
    t, theta, u, _ = sine_run(bench(bar), 0.1, 5.0, 2.0, 0.02)
    clipped = bench(bar).run(lambda t: (min(7.0, max(3.0, 5.0 + 5.0 * math.sin(0.1 * t))),), 0.02, t[-1])
    assert np.max(np.abs(np.degrees(clipped.theta[:, 0]) - theta)) < 0.1
    assert np.ptp(theta) > 10.0  # while the joint does travel inside 3-7 V (11.7 deg at 3 bar)


@pytest.mark.parametrize(("bar", "most"), [(3, 0.05), (6, 0.05)])
def test_the_joint_settles_soon_after_the_command_leaves_3_to_7_volts(bar, most):
    # Second period of 5 + 5 sin(0.1 t): the joint hardly moves while |u - 5| > 2 V, at any supply
    # (the stretched antagonist stops it soon; test_paper_findings holds it to 5 % of the swing).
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
    assert min(areas) / np.ptp(theta[t > 2 * math.pi / omega]) > 0.5  # V: a loop over 0.5 V wide, not a curve
    assert max(areas) - min(areas) < 0.03 * min(areas)
    lows = [th.min() for th, _ in loops]
    highs = [th.max() for th, _ in loops]
    assert np.ptp(lows) < 0.5 and np.ptp(highs) < 0.5
    # the switching voltage (mid-travel on the rising branch) repeats within two DAC steps
    mid = 0.5 * (np.mean(lows) + np.mean(highs))
    switch = [uu[np.argmax(th > mid)] for th, uu in loops]
    assert np.ptp(switch) < 2 * 10.0 / 255


def amplitudes_at_3_bar(omegas: tuple[float, ...]) -> list[float]:
    """u = 5 + 2 sin(w t) at 3 bar: half the peak-to-peak angle over the last period [deg], per w."""
    out = []
    for omega in omegas:
        periods = max(2.0, 8.0 * omega / (2 * math.pi))
        t, theta, _, _ = sine_run(bench(3), omega, 2.0, periods, 0.01)
        out.append(np.ptp(theta[t > t[-1] - 2 * math.pi / omega]) / 2)
    return out


def test_sine_amplitude_falls_with_frequency():
    # Fig 8 at 3 bar, u = 5 + 2 sin(w t): the amplitude falls monotonically with w; beyond 15 rad/s
    # it is too small to use ("Frequencies greater than 15 rad/s were not viable").
    amplitudes = amplitudes_at_3_bar((0.1, 1.0, 3.0, 10.0, 25.0))
    assert np.all(np.diff(amplitudes) < 0), amplitudes
    assert amplitudes[-1] < 0.05 * amplitudes[0]


@pytest.mark.xfail(strict=True, reason="the calibrated shoulder gives 0.6 deg at 10 rad/s (1.7 deg at 5): "
                   "the stiff pre-tensioned pair that gives Figs 5 and 15 lowers the high-frequency gain, "
                   "and the exhaust restriction that keeps Fig 9's over-prediction slows it (docs/plant.md)")
def test_the_amplitude_at_10_rad_s_is_1_to_5_degrees():
    # §II.A.2: "the joint actuation amplitude is between 5 and 1 degrees" at the high frequencies
    assert 1.0 < amplitudes_at_3_bar((10.0,))[0] < 5.0


def test_closed_valve_brings_the_joint_to_rest():
    # Energy balance: with the spool centred nothing drives the joint; the leaks equalise the
    # pressures and friction and damping dissipate the motion.
    rig = bench(6)
    traj = rig.run(lambda t: (5.0,), 0.02, 60.0)
    theta = np.degrees(traj.theta[:, 0])
    assert np.ptp(theta) > 5.0  # it did move (the initial pressures are unequal)
    tail = traj.t > 55.0
    assert np.max(np.abs(traj.qdot[tail, 0])) < 1e-4
    assert np.ptp(theta[tail]) < 0.01
    p_a, p_b = traj.pressure[-1]
    assert p_a == pytest.approx(p_b, rel=1e-3)


@pytest.mark.parametrize("limit", ["min", "max"])
def test_initial_state_follows_the_paper(limit):
    # "the negative angled PAM is retracted resulting in the joint being initially at its limit"
    # At rest at that end: the filled muscle balanced by the stretched antagonist, 9.4 deg from the
    # mounting angle (59.4 deg) and far from the stops (0, 90 deg)
    rig = bench(6, initial_limit=limit)
    state = rig.state.joint("shoulder")
    at_min = limit == "min"
    assert math.degrees(state.theta) == pytest.approx(50.05 if at_min else 68.75, abs=0.01)
    model = JointModel("shoulder", rig.params.shoulder, rig.params.pam.dmsp20, rig.params.gas, 6e5)
    assert model.static_torque(state.q, state.p_a, state.p_b) == pytest.approx(0.0, abs=1e-6)
    assert (state.p_b, state.p_a) == pytest.approx((6e5, 0.0) if at_min else (0.0, 6e5))
    assert state.qdot == 0.0


def test_bell_crank_changes_the_lever_arm():
    params = PlantParams()
    joint = dataclasses.replace(params.shoulder, bell_crank=True, radius=0.06)
    model = JointModel("shoulder", joint, params.pam.dmsp20, params.gas, params.supply_pressure)
    la, lb = model.lengths(joint.neutral_offset + 0.5)
    assert (model.L_mount[0] - la, lb - model.L_mount[1]) == pytest.approx((0.06 * math.sin(0.5),) * 2)
    traj = Rig(dataclasses.replace(params, shoulder=joint), joints=BENCH).run(lambda t: (7.0,), 0.02, 5.0)
    assert math.degrees(traj.theta[-1, 0]) > 45.0


def test_a_radius_that_overstrains_the_muscles_is_rejected():
    params = PlantParams()
    with pytest.raises(ConfigError, match=r"shoulder\.radius: shoulder: muscle contraction"):
        # muscle A mounted 40 mm shorter: contracted 41 % at the upper stop, beyond its 36.6 % maximum
        dataclasses.replace(params, shoulder=dataclasses.replace(params.shoulder,
                                                                 mounted_lengths=(0.218, 0.258))).validate()


def model_of(**shoulder: object) -> JointModel:
    params = PlantParams()
    joint = dataclasses.replace(params.shoulder, **shoulder)
    return JointModel("shoulder", joint, params.pam.dmsp20, params.gas, params.supply_pressure)


def test_the_sizing_rule_gives_the_designed_geometry():
    # the rule the defaults come from: stroke 0.28 of L0 = 300 mm over 90 deg (shoulder) and 110 deg
    assert sizing_rule(0.3, math.radians(90.0)) == pytest.approx((0.0535, 0.258), abs=5e-5)
    assert sizing_rule(0.3, math.radians(110.0))[0] == pytest.approx(0.0438, abs=5e-5)
    assert PlantParams().shoulder.radius == pytest.approx(sizing_rule(0.3, math.radians(90.0))[0], abs=5e-5)


def test_a_taut_pair_meets_its_braid_lock_before_the_end_stops():
    # Mounted at L0, a 53.5 mm crank would stretch the antagonist 14 % at the stops: the braid locks at
    # stretch_limit (5 %) first, 15 mm of travel each way, 16.1 deg
    model = model_of(mounted_lengths=(0.3, 0.3), neutral_offset=0.0)
    lock = math.degrees(0.3 * 0.05 / 0.0535)
    assert (math.degrees(model.q_lo), math.degrees(model.q_hi)) == pytest.approx((-lock, lock))
    assert model.lengths(model.q_lo)[0] == pytest.approx(0.315)
    assert model.lengths(model.q_hi)[1] == pytest.approx(0.315)
    loose = model_of(mounted_lengths=(0.258, 0.258), neutral_offset=0.0)
    assert (loose.q_lo, loose.q_hi) == (-math.pi / 4, math.pi / 4)  # the sizing rule: the stops
    with pytest.raises(ConfigError, match="stretched beyond its stretch_limit"):
        model_of(mounted_lengths=(0.316, 0.3), neutral_offset=0.0)


def test_the_mounting_angle_moves_where_the_muscles_have_their_mounted_lengths():
    model = model_of(mounted_lengths=(0.3, 0.3), neutral_offset=0.2)
    assert model.lengths(0.2) == pytest.approx((0.3, 0.3))
    assert model.static_torque(0.2, 0.0, 0.0) == pytest.approx(0.0, abs=1e-9)  # vented, balanced there
    assert model.static_torque(0.25, 0.0, 0.0) < 0.0 < model.static_torque(0.15, 0.0, 0.0)  # and stable
    lock = 0.3 * 0.05 / 0.0535
    assert (model.q_lo, model.q_hi) == pytest.approx((0.2 - lock, 0.2 + lock))


def test_a_pretensioned_joint_starts_at_rest_short_of_its_limit():
    # paper: "the negative angled PAM is retracted resulting in the joint being initially at its limit";
    # with a taut pair the filled muscle B is balanced by the stretched A before the lock
    model = model_of(mounted_lengths=(0.305, 0.305), neutral_offset=0.0)
    q, qd, p_a, p_b, _ = model.initial_state()
    p_atm = model.gas.p_atm
    assert (qd, p_a - p_atm, p_b - p_atm) == (0.0, 0.0, pytest.approx(6e5))
    assert model.q_lo < q < 0.0
    assert model.static_torque(q, 0.0, 6e5) == pytest.approx(0.0, abs=1e-6)


def test_a_spring_load_pulls_toward_its_neutral_angle():
    free, loaded = model_of(), model_of(load_stiffness=2.0, load_neutral=math.radians(30.0))
    q = math.radians(10.0)  # theta = 55 deg: 25 deg beyond the spring's neutral
    state = (q, 0.0, 3e5, 3e5, 5.0, 5.0)
    extra = (loaded.rhs(*state)[1] - free.rhs(*state)[1]) * loaded.params.inertia  # torque [N m]
    assert extra == pytest.approx(-2.0 * math.radians(25.0))
    assert loaded.rhs(*state)[5] == pytest.approx(-2.0 / loaded.params.inertia)  # in the W-method's Jacobian


@pytest.mark.parametrize(("residual", "settled"), [(0.0, (0.46e5, 0.50e5)), (0.6e5, (0.6e5, 1.0e5))])
def test_a_vented_muscle_keeps_the_residual_pressure(residual, settled):
    # At 7 V muscle B vents. Without a residual pressure it settles where the valve's closed-path
    # leak from the supply balances the restricted exhaust (0.48 bar through an exhaust Cd*A of
    # 4e-7 m^2); with one it never vents below it.
    params = PlantParams()
    valve = dataclasses.replace(params.shoulder.valve, exhaust_cda=4.0e-7, residual_pressure=residual)
    rig = Rig(dataclasses.replace(params, shoulder=dataclasses.replace(params.shoulder, valve=valve)),
              joints=BENCH)
    p_b = rig.run(lambda t: (7.0,), 0.02, 30.0).pressure[:, 1]
    assert settled[0] <= p_b[-1] <= settled[1]
    assert np.ptp(p_b[-250:]) < 100.0  # settled: under 1 mbar over the last 5 s
    assert p_b.min() >= settled[0] - 100.0
