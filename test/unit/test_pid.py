"""Tests of spanmorph_ros.core.pid: the control law, anti-windup, retuning and fault handling."""

from __future__ import annotations

import math
from dataclasses import astuple, replace

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.dac import VALVE_CENTRE, DacParams
from spanmorph_ros.core.pid import ANTIWINDUP, Pid, PidParams, PidSnapshot, PidTimeStepError

DT = 0.01


def make(u_center: float = 5.0, **kw: object) -> Pid:
    """A controller with explicit gains (defaults otherwise) about valve centre ``u_center`` [V]."""
    return Pid(PidParams(**kw), u_center)


# --- parameters ---------------------------------------------------------------------------------

def test_params_defaults_build_and_are_centred():
    p = build(PidParams, {})
    assert p == PidParams()
    assert (p.u_min, p.u_max) == (3.0, 7.0)
    assert Pid(p).u_center == VALVE_CENTRE == DacParams().valve_centre == 5.0  # the rig's, by default
    assert Pid(p).update(0.0, 0.0, DT) == 5.0


@pytest.mark.parametrize(("values", "key", "words"), [
    ({"kp": -1.0}, "kp", "[0, 1000] V/rad"),
    ({"u_max": 10.5}, "u_max", "[0, 10] V"),
    ({"u_min": 7.0, "u_max": 7.0}, "u_min", "below u_max"),
    ({"antiwindup": "clamp"}, "antiwindup", "one of back_calculation, conditional_integration, none"),
    ({"tau_d": math.nan}, "tau_d", "NaN"),
])
def test_params_ranges_are_enforced(values, key, words):
    with pytest.raises(ConfigError) as exc:
        build(PidParams, values, prefix="controller.")
    assert exc.value.key == "controller." + key
    assert words in str(exc.value)


def test_pid_rejects_params_built_without_validation():
    with pytest.raises(ConfigError, match="kp"):
        Pid(PidParams(kp=-2.0))
    pid = make(kp=3.0)
    with pytest.raises(ConfigError, match="u_min"):
        pid.set_params(PidParams(u_min=8.0, u_max=7.0))
    assert pid.params.kp == 3.0


def test_the_centre_must_lie_in_the_output_range():
    with pytest.raises(ConfigError, match=r"valve centre 5 V \(dac.valve_centre\).*\[6, 8\]") as exc:
        Pid(PidParams(u_min=6.0, u_max=8.0))
    assert exc.value.key == "u_center"
    pid = make(u_center=4.0)
    with pytest.raises(ConfigError, match="u_center"):
        pid.set_params(pid.params, u_center=7.5)
    with pytest.raises(ConfigError, match="u_center"):
        pid.set_params(replace(pid.params, u_min=4.5))
    assert pid.u_center == 4.0 and pid.params.u_min == 3.0  # nothing changed
    pid.set_params(pid.params, u_center=6.0)
    assert pid.u_center == 6.0 and pid.update(0.0, 0.0, DT) == 6.0


# --- proportional, integral, feed-forward, limits -----------------------------------------------

def test_p_only_output():
    pid = make(kp=4.0, ki=0.0, kd=0.0)
    assert pid.update(0.5, 0.25, DT) == pytest.approx(6.0, abs=1e-12)
    assert pid.state == PidSnapshot(error=0.25, p=1.0, i=0.0, d=0.0, feedforward=0.0, output=6.0,
                                 saturated=False, held=False)
    assert pid.update(0.5, 0.25, DT, feedforward=-0.5) == pytest.approx(5.5, abs=1e-12)


def test_negative_polarity_reverses_the_feedback_but_not_the_feedforward():
    pid = make(kp=4.0, ki=0.0, polarity="negative")
    assert pid.update(0.5, 0.25, DT, feedforward=0.3) == pytest.approx(5.0 - 1.0 + 0.3, abs=1e-12)
    assert pid.state.error == 0.25
    assert pid.state.p == pytest.approx(-1.0)


def test_integral_accumulates_ki_times_error_dt():
    pid = make(kp=2.0, ki=3.0, antiwindup="none")
    outputs = [pid.update(0.1, 0.0, DT) for _ in range(10)]
    # step n uses the integral of the n previous steps: 5 + kp e + n ki e dt
    assert outputs == pytest.approx([5.2 + 0.003 * n for n in range(10)], abs=1e-12)
    assert pid.integral == pytest.approx(0.03, abs=1e-12)
    assert pid.state.i == pytest.approx(0.027, abs=1e-12)


def test_integral_with_varying_dt_and_error():
    pid = make(kp=0.0, ki=2.0)
    for err, dt in [(0.1, 0.01), (-0.05, 0.02), (0.2, 0.005), (0.3, 0.1)]:
        pid.update(err, 0.0, dt)
    assert pid.integral == pytest.approx(2.0 * (0.001 - 0.001 + 0.001 + 0.03), abs=1e-12)


def test_integral_term_is_bounded_by_i_max():
    pid = make(kp=0.0, ki=50.0, antiwindup="none", i_max=1.5, u_min=0.0, u_max=10.0)
    for _ in range(100):
        pid.update(1.0, 0.0, DT)
    assert pid.integral == 1.5
    assert pid.update(1.0, 0.0, DT) == 6.5


@pytest.mark.parametrize(("setpoint", "expected", "saturated"),
                         [(10.0, 7.0, True), (-10.0, 3.0, True), (0.01, 5.1, False)])
def test_output_limits(setpoint, expected, saturated):
    pid = make(kp=10.0, ki=0.0)
    assert pid.update(setpoint, 0.0, DT) == pytest.approx(expected, abs=1e-12)
    assert pid.state.saturated is saturated
    assert pid.state.p == pytest.approx(10.0 * setpoint)


def test_custom_output_limits():
    pid = make(kp=10.0, ki=0.0, u_min=1.0, u_max=9.5)
    assert pid.update(1.0, 0.0, DT) == 9.5
    assert pid.update(-1.0, 0.0, DT) == 1.0


# --- anti-windup --------------------------------------------------------------------------------

KP, KI, T_TRACK = 1.0, 1.0, 0.05
E_SAT, E_REV = 1.0, -0.5  # error while saturated and after the reversal [rad]


def _windup_then_reverse(strategy: str, direction: float) -> tuple[float, int]:
    """Saturate for 5 s with error E_SAT, then reverse the error to E_REV.

    Returns the integral term at the end of saturation and the number of reversed updates
    until the output leaves saturation (the first unsaturated one included).
    """
    pid = make(kp=KP, ki=KI, kd=0.0, i_max=10.0, antiwindup=strategy, t_track=T_TRACK)
    for _ in range(500):
        pid.update(direction * E_SAT, 0.0, DT)
    assert pid.state.saturated
    i_end = pid.integral
    for n in range(1, 2000):
        pid.update(direction * E_SAT, direction * (E_SAT - E_REV), DT)
        if not pid.state.saturated:
            return i_end, n
    raise AssertionError("output never left saturation")


def _expected_steps(i_end: float) -> int:
    """Updates until 5 + kp E_REV + I <= 7 while I falls by ki |E_REV| dt per saturated step."""
    excess = 5.0 + KP * E_REV + abs(i_end) - 7.0
    return max(0, math.ceil(excess / (KI * abs(E_REV) * DT))) + 1


# integral bound under saturation with P = kp E_SAT = 1 V, i.e. 1 V of headroom to u_max:
# back-calculation settles at 7 - 5 - P + ki e t_track; conditional stops after crossing 1 V.
BOUNDS = {
    "back_calculation": 1.0 + KI * E_SAT * T_TRACK,
    "conditional_integration": 1.0 + KI * E_SAT * DT,
    "none": 500 * KI * E_SAT * DT,
}


@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize("strategy", ANTIWINDUP)
def test_antiwindup_bounds_integral_and_recovery(strategy, direction):
    i_end, steps = _windup_then_reverse(strategy, direction)
    assert i_end * direction > 0.0
    assert abs(i_end) <= BOUNDS[strategy] + 1e-9
    assert abs(steps - _expected_steps(i_end)) <= 1
    if strategy == "back_calculation":
        assert abs(i_end) == pytest.approx(BOUNDS[strategy], abs=1e-9)  # converged
    if strategy != "none":
        assert steps == 1


def test_without_antiwindup_the_integral_winds_up_far_more():
    i_none, steps_none = _windup_then_reverse("none", 1.0)
    assert i_none == pytest.approx(5.0, abs=1e-9)
    assert steps_none == pytest.approx(501, abs=1)
    for strategy in ("back_calculation", "conditional_integration"):
        i_aw, steps_aw = _windup_then_reverse(strategy, 1.0)
        assert i_none > 4.0 * i_aw
        assert steps_none > 400 * steps_aw


def test_back_calculation_is_stable_when_t_track_is_below_dt():
    pid = make(kp=KP, ki=KI, i_max=10.0, t_track=0.001)  # dt / t_track = 10, gain clamped to 1
    integrals = []
    for _ in range(200):  # saturates after ~100 steps
        pid.update(E_SAT, 0.0, DT)
        integrals.append(pid.integral)
    # deadbeat: after one saturated step I sits at 7 - 5 - P + ki e dt and stays there
    assert integrals[-10:] == pytest.approx([1.0 + KI * E_SAT * DT] * 10, abs=1e-12)
    assert max(abs(i) for i in integrals) <= 1.0 + 2 * KI * E_SAT * DT


# --- bumpless retuning --------------------------------------------------------------------------

def _run_to_mid_range(pid: Pid) -> float:
    out = 0.0
    for _ in range(100):
        out = pid.update(0.3, 0.1, DT)  # e = 0.2 rad
    return out


def test_retune_kp_ki_is_bumpless():
    e = 0.2
    pid = make(kp=2.0, ki=4.0, u_min=0.0, u_max=10.0)
    before = _run_to_mid_range(pid)
    assert before == pytest.approx(5.0 + 2.0 * e + 99 * 4.0 * e * DT, abs=1e-9)
    pid.set_params(replace(pid.params, kp=3.0, ki=40.0))
    after = pid.update(0.3, 0.1, DT)
    normal_increment = 4.0 * e * DT  # the old-gain integration of the previous step
    assert after - before == pytest.approx((3.0 - 2.0) * e + normal_increment, abs=1e-9)
    # a summed-error integrator would have jumped by (40 - 4) * 100 * e * DT = 7.2 V
    assert abs(after - before) <= abs((3.0 - 2.0) * e) + normal_increment + 1e-9
    assert pid.update(0.3, 0.1, DT) - after == pytest.approx(40.0 * e * DT, abs=1e-9)


def test_retune_ki_only_changes_nothing_but_the_slope():
    pid = make(kp=2.0, ki=4.0, u_min=0.0, u_max=10.0)
    before = _run_to_mid_range(pid)
    pid.set_params(replace(pid.params, ki=0.5, tau_d=0.3))
    assert pid.update(0.3, 0.1, DT) - before == pytest.approx(4.0 * 0.2 * DT, abs=1e-12)


# --- derivative ---------------------------------------------------------------------------------

def test_setpoint_step_gives_no_derivative_kick():
    pid = make(kp=2.0, ki=0.0, kd=1.0, tau_d=0.0)
    for _ in range(3):
        pid.update(0.0, 0.1, DT)
    assert pid.update(0.5, 0.1, DT) == pytest.approx(5.0 + 2.0 * 0.4, abs=1e-12)
    assert pid.state.d == 0.0


def test_measurement_step_drives_the_derivative():
    pid = make(kp=0.0, ki=0.0, kd=0.01, tau_d=0.0)
    pid.update(0.0, 0.1, DT)
    assert pid.update(0.0, 0.2, DT) == pytest.approx(5.0 - 0.01 * 0.1 / DT, abs=1e-12)
    assert pid.state.d == pytest.approx(-0.1, abs=1e-12)


def test_first_update_has_no_derivative_kick():
    pid = make(kp=0.0, ki=0.0, kd=5.0, tau_d=0.0)
    assert pid.update(0.0, 1.0, DT) == 5.0
    pid.update(0.0, 1.0, DT)
    pid.reset()
    assert pid.update(0.0, -1.0, DT) == 5.0


@pytest.mark.parametrize("polarity", ["positive", "negative"])
def test_derivative_filter_follows_a_ramp_with_time_constant_tau_d(polarity):
    kd, tau_d, dt, slope = 0.5, 0.1, 0.001, 0.2
    pid = make(kp=0.0, ki=0.0, kd=kd, tau_d=tau_d, polarity=polarity)
    final = -kd * slope * (1.0 if polarity == "positive" else -1.0)
    a = tau_d / (tau_d + dt)
    d = []
    for k in range(2001):
        pid.update(0.0, slope * k * dt, dt)
        d.append(pid.state.d)
    assert d[0] == 0.0
    assert d[100] == pytest.approx(final * (1.0 - a**100), rel=1e-9)
    assert d[100] / final == pytest.approx(1.0 - math.exp(-1.0), abs=0.005)  # one tau_d: 63 %
    assert d[2000] == pytest.approx(final, rel=1e-6)


def test_unfiltered_derivative_is_the_raw_difference():
    pid = make(kp=0.0, ki=0.0, kd=0.5, tau_d=0.0)
    pid.update(0.0, 0.0, 0.02)
    pid.update(0.0, 0.01, 0.02)
    assert pid.state.d == pytest.approx(-0.5 * 0.01 / 0.02, abs=1e-12)


# --- time step ----------------------------------------------------------------------------------

def _drive(pid: Pid, steps: int = 20) -> None:
    for k in range(steps):
        pid.update(0.4, 0.01 * k, DT, feedforward=0.1)


def test_zero_dt_returns_previous_output_and_changes_nothing():
    pid, twin = make(kd=0.3), make(kd=0.3)
    _drive(pid)
    _drive(twin)
    before = pid.state
    assert pid.update(9.0, -9.0, 0.0, feedforward=2.0) == before.output
    assert pid.state == before
    assert pid.update(0.4, 0.25, DT) == twin.update(0.4, 0.25, DT)


def test_zero_dt_before_any_update_returns_the_centre():
    assert make(u_center=4.5, u_min=3.0).update(1.0, 0.0, 0.0) == 4.5


@pytest.mark.parametrize("dt", [-1e-9, -0.01, math.nan, math.inf, -math.inf])
def test_invalid_dt_raises(dt):
    pid = make()
    with pytest.raises(PidTimeStepError, match="dt=") as exc:
        pid.update(0.1, 0.0, dt)
    assert isinstance(exc.value, ValueError)
    assert pid.state.output == 5.0


# --- non-finite inputs --------------------------------------------------------------------------

@pytest.mark.parametrize(("setpoint", "measurement", "feedforward"), [
    (0.4, math.nan, 0.0), (math.nan, 0.1, 0.0), (0.4, math.inf, 0.0), (0.4, 0.1, -math.inf),
])
def test_non_finite_input_holds_the_previous_output(setpoint, measurement, feedforward):
    pid = make(kd=0.3)
    _drive(pid)
    before, integral = pid.state, pid.integral
    out = pid.update(setpoint, measurement, DT, feedforward)
    assert out == before.output
    assert pid.integral == integral
    assert pid.state == replace(before, held=True)
    assert all(math.isfinite(v) for v in astuple(pid.state)[:6])
    assert pid.fault_count == 1
    assert "non-finite" in (pid.last_fault or "")


def test_recovery_after_nan_has_no_derivative_kick():
    kd, slope = 0.4, 0.3
    pid = make(kp=0.0, ki=0.0, kd=kd, tau_d=0.02)
    for k in range(200):
        pid.update(0.0, slope * k * DT, DT)
    assert pid.state.d == pytest.approx(-kd * slope, rel=1e-9)
    pid.update(0.0, math.nan, DT)
    assert pid.state.held
    out = pid.update(0.0, slope * 201 * DT, DT)  # the derivative spans the 2-step gap
    assert not pid.state.held
    assert pid.state.d == pytest.approx(-kd * slope, rel=1e-9)
    assert out == pytest.approx(5.0 - kd * slope, rel=1e-9)
    assert pid.fault_count == 1


def test_recovery_resumes_integration():
    pid = make(kp=1.0, ki=2.0)
    pid.update(0.1, 0.0, DT)
    pid.update(math.nan, 0.0, DT)
    assert pid.update(0.1, 0.0, DT) == pytest.approx(5.0 + 0.1 + 2.0 * 0.1 * DT, abs=1e-12)
    assert not pid.state.held


def test_nan_on_first_update_holds_the_centre_then_starts_cleanly():
    pid = make(kp=1.0, ki=0.0, kd=5.0, tau_d=0.0)
    assert pid.update(0.0, math.nan, DT) == 5.0
    assert pid.update(0.2, 0.1, DT) == pytest.approx(5.1, abs=1e-12)  # no D kick: no prior sample


def test_overflowing_command_is_held_not_nan():
    pid = make(kp=1000.0, ki=0.0)
    pid.update(0.0, 0.0, DT)
    assert pid.update(1e308, -1e308, DT) == 5.0  # e overflows to inf
    assert pid.state.held
    assert pid.fault_count == 1


def test_reset_clears_integral_and_history_but_keeps_fault_count():
    pid = make(ki=5.0, kd=1.0)
    _drive(pid)
    pid.update(math.nan, 0.0, DT)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(0.0, 0.0, 0.0) == 5.0
    assert pid.state == PidSnapshot(0.0, 0.0, 0.0, 0.0, 0.0, 5.0, False, False)
    assert pid.update(0.0, 0.1, DT) == pytest.approx(5.0 - 10.0 * 0.1, abs=1e-12)  # P only: no I, no D
    assert (pid.state.i, pid.state.d) == (0.0, 0.0)
    assert pid.fault_count == 1


# --- property -----------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def pid_params(draw: st.DrawFn) -> tuple[PidParams, float]:
    """Parameters and a valve centre [V] within their output range."""
    lo, mid, hi = sorted(draw(st.floats(0.0, 10.0)) for _ in range(3))
    assume(lo < hi)
    return PidParams(
        kp=draw(st.floats(0.0, 1000.0)), ki=draw(st.floats(0.0, 1000.0)), kd=draw(st.floats(0.0, 100.0)),
        tau_d=draw(st.floats(0.0, 10.0)), u_min=lo, u_max=hi,
        i_max=draw(st.floats(0.0, 10.0)), antiwindup=draw(st.sampled_from(ANTIWINDUP)),
        t_track=draw(st.floats(1e-3, 100.0)), polarity=draw(st.sampled_from(("positive", "negative"))),
    ), mid


@settings(max_examples=200, deadline=None)
@given(drawn=pid_params(),
       steps=st.lists(st.tuples(finite, finite, finite, st.one_of(st.just(0.0), st.floats(1e-5, 10.0))),
                      min_size=1, max_size=30))
def test_output_is_finite_and_within_limits_for_any_finite_input(drawn, steps):
    params, centre = drawn
    pid = Pid(params, centre)
    for setpoint, measurement, feedforward, dt in steps:
        out = pid.update(setpoint, measurement, dt, feedforward)
        assert math.isfinite(out)
        assert params.u_min <= out <= params.u_max
        assert all(math.isfinite(v) for v in astuple(pid.state)[:6])
        assert abs(pid.integral) <= params.i_max
