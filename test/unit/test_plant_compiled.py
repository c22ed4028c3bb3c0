"""The compiled plant (solver.method compiled) against the pure-Python reference model and stepper.

Contract: the same equations and the same W-method, so the two agree to rounding (1e-9 rad and
1e-3 Pa over tens of seconds) on every branch of the model, and raise the same errors.
"""

import dataclasses
import math
import random
from pathlib import Path

import numpy as np
import pytest

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.plant import compiled
from spanmorph_ros.core.plant.rig import PlantParams, PressureLimitError, Rig, RippleParams, load_plant_params

CONFIG = Path(__file__).resolve().parents[2] / "config"


def _joint(params: PlantParams, name: str, **changes: object) -> PlantParams:
    return dataclasses.replace(params, **{name: dataclasses.replace(getattr(params, name), **changes)})


def _valve(params: PlantParams, **changes: object) -> PlantParams:
    return _joint(params, "shoulder", valve=dataclasses.replace(params.shoulder.valve, **changes))


def _pam(params: PlantParams, **changes: object) -> PlantParams:
    return dataclasses.replace(params, pam=dataclasses.replace(
        params.pam, dmsp20=dataclasses.replace(params.pam.dmsp20, **changes)))


def _sweep(t: float) -> tuple[float, float]:
    """Full-range commands: both joints reach their stops, vent and refill."""
    return 5.0 + 3.5 * math.sin(1.3 * t), 5.0 + 3.0 * math.sin(2.1 * t + 1.0)


BASE = PlantParams()
VARIANTS = {
    "default": BASE,
    "8 bar rig": load_plant_params(CONFIG / "rig_8bar_10_10.yaml"),
    "bell crank, spring load, torque": _joint(BASE, "shoulder", bell_crank=True, load_stiffness=0.5,
                                              load_neutral=0.5, tau_ext=0.3),
    "residual pressure": _valve(BASE, residual_pressure=0.3e5),
    "unrestricted exhaust, m 0.6, reversed": _valve(BASE, exhaust_cda=0.0, m=0.6, polarity="reversed"),
    "sleeve, C01, stretch stiffness, k_e": _pam(BASE, sleeve=True, C01=0.05e6, stretch_stiffness=400.0,
                                                k_e=1.1),
    "no bladder": _pam(BASE, bladder=False),
    "supply ripple": dataclasses.replace(BASE, supply_ripple=RippleParams(std=0.05, tau=0.5)),
}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_compiled_run_equals_the_python_model(name):
    params = VARIANTS[name]
    reference = Rig(params, seed=2).run(_sweep, 0.01, 20.0)
    fast = Rig(params.compiled(), seed=2).run(_sweep, 0.01, 20.0)
    assert (np.ptp(reference.theta, axis=0) > 0.2).all()  # it travels: stops, vents, refills
    assert np.abs(fast.theta - reference.theta).max() < 1e-9
    assert np.abs(fast.qdot - reference.qdot).max() < 1e-7
    assert np.abs(fast.pressure - reference.pressure).max() < 1e-3
    assert np.abs(fast.spool_v - reference.spool_v).max() < 1e-12
    assert fast.pot_counts.tolist() == reference.pot_counts.tolist()


def test_compiled_step_equals_the_python_step():
    python, fast = Rig(BASE, seed=1), Rig(BASE.compiled(), seed=1)
    for k in range(300):
        u = _sweep(0.01 * k)
        assert fast.step(*u, dt=0.01) == python.step(*u, dt=0.01)
    for a, b in zip(fast.state.joints, python.state.joints, strict=True):
        assert a.theta == pytest.approx(b.theta, abs=1e-12)
        assert a.p_a == pytest.approx(b.p_a, abs=1e-6)


def test_compiled_rhs_equals_the_python_rhs_at_random_states():
    rig = Rig(BASE.compiled())
    rng = random.Random(7)
    for model, stepper in zip(rig._models, rig._steppers, strict=True):
        p_atm, supply = model.gas.p_atm, model.supply
        for _ in range(2000):
            q = rng.uniform(model.q_lo - 0.02, model.q_hi + 0.02)  # also inside the stop springs
            state = (q, rng.uniform(-5.0, 5.0), rng.uniform(p_atm, supply), rng.uniform(p_atm, supply),
                     rng.uniform(0.0, 10.0), rng.uniform(0.0, 10.0))
            expected = model.rhs(*state)
            got = compiled._rhs(stepper.constants, *state, supply)
            assert got == pytest.approx(expected, rel=1e-12, abs=1e-9), state


def test_compiled_run_stops_at_the_same_pressure_limit_as_python():
    """Rig.run checks a whole batch at once: the error names the first period over the limit, and
    the rig keeps that period's state, as the Python stepper's period-by-period check does."""
    raised = []
    for params in (BASE, BASE.compiled()):
        rig = Rig(params, seed=0)
        rig._p_limit = [3.0e5] * len(ACTIVE_JOINTS)  # a limit the filling muscles cross
        with pytest.raises(PressureLimitError) as info:
            rig.run(_sweep, 0.01, 10.0)
        raised.append((info.value.muscle, info.value.t, rig.t, rig.state.joint("shoulder").theta))
    assert 0.0 < raised[0][1] < 10.0
    assert raised[0][:3] == raised[1][:3]
    assert raised[0][3] == pytest.approx(raised[1][3], abs=1e-12)


def test_compiled_refuses_the_orifice_flow_model():
    with pytest.raises(ConfigError, match="orifice"):
        Rig(_valve(BASE, flow_model="orifice").compiled())


def test_packed_constants_are_one_vector_per_joint():
    rig = Rig(BASE.compiled())
    vectors = [s.constants for s in rig._steppers]
    assert [v.shape for v in vectors] == [(compiled._SIZE,)] * len(ACTIVE_JOINTS)
    assert not np.array_equal(vectors[0], vectors[1])
