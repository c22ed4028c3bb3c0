"""ISO 6358 and orifice flow functions, conductance conversions and the series law."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.plant.gas import (
    GasParams,
    cda_from_conductance,
    conductance_from_cda,
    flow_scale,
    iso6358_flow,
    make_flow,
    orifice_constants,
    orifice_flow,
    phi_of,
    series_conductance,
)

GAS = GasParams()
SCALE = flow_scale(GAS)
B, M, R_L = 0.3, 0.5, 0.999
ISO = iso6358_flow(B, M, R_L, SCALE)
PHI = phi_of(ISO, SCALE)

pressures = st.floats(min_value=5e4, max_value=1e6)


def test_orifice_constants_match_model_md():
    c1, c2, r_crit = orifice_constants(GAS)
    assert c1 == pytest.approx(0.04042, abs=5e-5)
    assert c2 == pytest.approx(0.15617, abs=5e-5)
    assert r_crit == pytest.approx(0.5283, abs=1e-4)


def test_iso_branches_values():
    assert PHI(0.0) == pytest.approx(1.0)
    assert PHI(B) == pytest.approx(1.0)
    x = (0.8 - B) / (1 - B)
    assert PHI(0.8) == pytest.approx(math.sqrt(1 - x * x), rel=1e-12)
    assert PHI(1.0) == 0.0


@pytest.mark.parametrize("edge", [B, R_L])
def test_iso_is_continuous_at_branch_edges(edge):
    eps = 1e-12
    assert PHI(edge - eps) == pytest.approx(PHI(edge + eps), abs=1e-9)


def test_laminar_branch_has_finite_slope_ending_at_zero():
    phi_l = PHI(R_L)
    slope = phi_l / (1 - R_L)
    for r in (R_L + 1e-4, 0.9995, 1 - 1e-6):
        assert PHI(r) == pytest.approx(slope * (1 - r), rel=1e-9)
    assert slope < 100.0


def test_iso_phi_is_non_increasing():
    values = [PHI(i / 10000) for i in range(10001)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))


@given(pressures, pressures, st.floats(min_value=1e-10, max_value=1e-7))
def test_reverse_flow_swaps_ports(p1, p2, c):
    for flow in (ISO, orifice_flow(GAS, SCALE)):
        assert flow(c, p1, p2) == pytest.approx(-flow(c, p2, p1), rel=1e-12, abs=1e-18)
        assert flow(c, p1, p2) * (p1 - p2) >= 0.0  # never against the pressure difference
        if abs(p1 - p2) > 1e-6 * p1:
            assert flow(c, p1, p2) != 0.0


def test_choked_flow_is_linear_in_upstream_pressure_and_models_agree():
    c = 2.3e-8
    orifice = make_flow("orifice", B, M, R_L, GAS)
    for p_up in (3e5, 7e5):
        assert ISO(c, p_up, 0.2 * p_up) == pytest.approx(c * SCALE * p_up)
        assert orifice(c, p_up, 0.5 * p_up) == pytest.approx(ISO(c, p_up, 0.2 * p_up))


def test_orifice_is_continuous_at_critical_ratio():
    phi = phi_of(orifice_flow(GAS, SCALE), SCALE)
    r_crit = orifice_constants(GAS)[2]
    assert phi(r_crit - 1e-9) == pytest.approx(phi(r_crit + 1e-9), abs=1e-6)
    assert phi(1.0) == 0.0


def test_cda_conversion_round_trips_and_matches_model_md():
    # docs/model.md 2.3: Cd*A_max = 11.6 mm^2 <-> C ~ 2.3e-8 m^3/(s Pa)
    assert conductance_from_cda(11.6e-6, GAS) == pytest.approx(2.3e-8, rel=0.01)
    assert cda_from_conductance(conductance_from_cda(3e-7, GAS), GAS) == pytest.approx(3e-7)


def test_series_conductance():
    assert series_conductance(3.0, 4.0) == pytest.approx(12.0 / 5.0)
    assert series_conductance(1.0, 1e9) == pytest.approx(1.0)
    assert series_conductance(0.0, 1.0) == 0.0


def test_iso_rejects_inconsistent_ratios():
    with pytest.raises(ConfigError, match="b < r_l"):
        iso6358_flow(0.6, 0.5, 0.5, SCALE)
