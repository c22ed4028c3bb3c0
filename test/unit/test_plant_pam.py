"""DMSP muscle kinematics and force terms (docs/model.md §2.2, §4 worked numbers)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.plant.pam import Dmsp10Params, Muscle, PamParams

GAYLORD_25 = Muscle(PamParams(alpha0=math.radians(25.0), bladder=False))
DMSP20 = Muscle(PamParams())


def test_worked_numbers_of_model_md():
    m = GAYLORD_25
    assert m.B == pytest.approx(0.33101, abs=5e-6)
    assert m.N == pytest.approx(2.2265, abs=5e-5)
    assert m.volume(0.3) + m.V_wall == pytest.approx(94.25e-6, abs=0.005e-6)
    assert m.static_force(0.3, 3e5) == pytest.approx(772.6, abs=0.05)
    assert m.static_force(0.3, 6e5) == pytest.approx(1545.3, abs=0.05)
    assert m.free_contraction(3e5) == pytest.approx(0.363, abs=5e-4)


def test_gaylord_term_is_minus_pressure_times_volume_slope():
    m = GAYLORD_25
    for L in (0.22, 0.26, 0.3):
        h = 1e-7
        dv = (m.volume(L + h) - m.volume(L - h)) / (2 * h)
        assert m.static_force(L, 4e5) == pytest.approx(-4e5 * dv, rel=1e-7)


def test_dmsp20_fit_reproduces_the_free_contraction_of_model_md():
    # docs/model.md 2.2: 3.8, 11.1, 18.0, 22.3, 25.0, 26.9 % at 1-6 bar (eq 9 + eq 10 fit)
    expected = [3.8, 11.1, 18.0, 22.3, 25.0, 26.9]
    got = [100 * DMSP20.free_contraction(bar * 1e5) for bar in range(1, 7)]
    assert got == pytest.approx(expected, abs=0.06)


def test_dmsp10_calibration_matches_dmsp20_at_its_maximum_pressure():
    dmsp10 = Muscle(Dmsp10Params())
    assert dmsp10.free_contraction(8e5) == pytest.approx(DMSP20.free_contraction(6e5), abs=1e-3)
    # Festo: 630 N at 8 bar for DMSP-10 (pure Gaylord at rest)
    assert dmsp10.static_force(0.3, 8e5) == pytest.approx(630.0, rel=0.01)


def test_bladder_term_has_the_corrected_sign():
    assert DMSP20.bladder_force(0.3) == pytest.approx(0.0, abs=1e-9)
    assert DMSP20.bladder_force(0.25) > 0.0  # resists contraction: subtracted in eq 8
    assert DMSP20.bladder_force(0.305) < 0.0  # a stretched bladder pulls back
    assert DMSP20.static_force(0.25, 3e5) < Muscle(PamParams(bladder=False)).static_force(0.25, 3e5)


def test_sleeve_term_is_switchable_and_small():
    with_sleeve = Muscle(PamParams(sleeve=True))
    loss = 1 - with_sleeve.static_force(0.3, 6e5) / DMSP20.static_force(0.3, 6e5)
    assert 0.005 < loss < 0.03  # docs/model.md 2.2: about 1.8 % of F_G at 6 bar, illustrative aramid values


def test_friction_opposes_the_motion_and_its_damping_is_the_derivative():
    L, p = 0.26, 4e5
    f0 = DMSP20.evaluate(L, 0.0, p)[0]
    shortening = DMSP20.evaluate(L, -0.01, p)[0]
    lengthening = DMSP20.evaluate(L, 0.01, p)[0]
    assert shortening < f0 < lengthening
    assert lengthening == pytest.approx(f0 * 1.05, rel=1e-3)  # k_f = 0.05, |Ldot| >> v_eps
    h = 1e-7
    numeric = (DMSP20.evaluate(L, 2e-4 + h, p)[0] - DMSP20.evaluate(L, 2e-4 - h, p)[0]) / (2 * h)
    assert DMSP20.evaluate(L, 2e-4, p)[1] == pytest.approx(numeric, rel=1e-5)


def test_volume_rate_is_eq7():
    m = DMSP20
    for L in (0.22, 0.27):
        h = 1e-7
        assert m.evaluate(L, 0.0, 0.0)[3] == pytest.approx((m.volume(L + h) - m.volume(L - h)) / (2 * h),
                                                          rel=1e-6)


@given(st.floats(min_value=0.216, max_value=0.3), st.floats(min_value=-1.0, max_value=1.0),
       st.floats(min_value=0.0, max_value=6e5))
def test_a_muscle_only_pulls(L, Ldot, p):
    force, damping, volume, _ = DMSP20.evaluate(L, Ldot, p)
    assert force >= 0.0 and damping >= 0.0 and volume > 0.0


def test_bladder_wall_must_fit_inside_the_braid():
    with pytest.raises(ConfigError, match="t_b0"):
        build(PamParams, {"t_b0": 0.011})


def test_stretch_stiffness_pulls_only_beyond_the_rest_length():
    stiff = Muscle(PamParams(stretch_stiffness=1.0e4))
    for strain, extra in ((0.02, 200.0), (0.01, 100.0), (0.0, 0.0), (-0.05, 0.0)):
        L = 0.3 * (1.0 + strain)
        assert stiff.static_force(L, 0.0) - DMSP20.static_force(L, 0.0) == pytest.approx(extra, abs=1e-9)
    # it adds to the pressure force of a stretched muscle too, not only of a vented one
    assert stiff.static_force(0.306, 3e5) - DMSP20.static_force(0.306, 3e5) == pytest.approx(200.0, abs=1e-9)
