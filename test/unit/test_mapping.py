"""Span mapping (eqs 18, 19, docs/model.md §3-4)."""

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.kinematics import IK_MODES, KinematicsParams, forward
from spanmorph_ros.core.mapping import (
    MappingParams,
    SpanDomainError,
    chord_pct,
    domain_span,
    hand_angle,
    span_from_x3,
    span_to_joints,
    span_to_mode_tip,
    span_to_tip,
)

P = MappingParams()
CLAMP = replace(P, out_of_domain="clamp")
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("x", "y"), [(0.0, 106.5), (34.6, 100.0), (75.0, 17.2), (79.0, 0.0),
                                      (100.0, -130.1)])
def test_eq18_values(x, y):
    assert chord_pct(x, P) == pytest.approx(y, abs=0.05)


@pytest.mark.parametrize(("x", "deg"), [(0.0, 67.55), (33.76, 91.0), (75.0, 56.78), (100.0, 11.81)])
def test_eq19_values(x, deg):
    assert math.degrees(hand_angle(x, P)) == pytest.approx(deg, abs=0.005)


def test_eq19_peak_is_91_deg_at_33_8_pct():
    grid = [i / 100 for i in range(10001)]
    peak = max(grid, key=lambda x: hand_angle(x, P))
    assert peak == pytest.approx(33.76, abs=0.01)
    assert math.degrees(hand_angle(peak, P)) == pytest.approx(91.0, abs=1e-6)


def test_worked_example_at_50_pct():
    tip = span_to_tip(50.0, P)
    assert chord_pct(50.0, P) == pytest.approx(83.865, abs=5e-4)
    assert math.degrees(tip.theta3) == pytest.approx(85.383, abs=5e-4)
    assert (tip.x3, tip.y3) == pytest.approx((0.350, 0.134185), abs=5e-7)
    assert not tip.clamped and not tip.theta3_limited and tip.span_pct == 50.0


@pytest.mark.parametrize("x", [25.0, 75.0])
def test_domain_edges_pass(x):
    assert span_to_tip(x, P).span_pct == x


@pytest.mark.parametrize(("x", "edge"), [(25.0 - 1e-9, 25.0), (75.0 + 1e-9, 75.0), (-5.0, 25.0),
                                         (250.0, 75.0)])
def test_outside_domain_raises_or_clamps(x, edge):
    with pytest.raises(SpanDomainError, match=r"allowed \[25, 75\] %") as info:
        span_to_tip(x, P)
    assert isinstance(info.value, ValueError) and info.value.span_pct == x
    tip = span_to_tip(x, CLAMP)
    assert tip.clamped and tip.span_pct == edge
    assert tip.x3 == pytest.approx(edge / 100 * 0.7, abs=1e-15)
    assert tip == replace(span_to_tip(edge, CLAMP), clamped=True)


@pytest.mark.parametrize("x", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("params", [P, CLAMP])
def test_non_finite_always_raises(x, params):
    with pytest.raises(SpanDomainError, match="not a finite number"):
        span_to_tip(x, params)
    with pytest.raises(SpanDomainError, match="not a finite number"):
        domain_span(x, params)


@pytest.mark.parametrize(("x", "error", "clamp"), [(25.0, 25.0, 25.0), (50.0, 50.0, 50.0), (75.0, 75.0, 75.0),
                                                   (25.0 - 1e-9, None, 25.0), (250.0, None, 75.0)])
def test_domain_span_is_the_mapping_s_domain_check_alone(x, error, clamp):
    # span_command and `spanmorph setpoint` check setpoints with it, computing no tip target
    if error is None:
        with pytest.raises(SpanDomainError, match=r"allowed \[25, 75\] %"):
            domain_span(x, P)
    else:
        assert domain_span(x, P) == error == span_to_tip(x, P).span_pct
    assert domain_span(x, CLAMP) == clamp == span_to_tip(x, CLAMP).span_pct


def test_theta3_cap_only_when_asked():
    assert math.degrees(span_to_tip(33.8, P).theta3) == pytest.approx(91.0, abs=1e-3)
    capped = span_to_tip(33.8, P, limit_theta3=True)
    assert capped.theta3 == math.pi / 2 and capped.theta3_limited and not capped.clamped
    assert not span_to_tip(50.0, P, limit_theta3=True).theta3_limited


@given(st.floats(25.0, 75.0))
def test_span_from_x3_inverts_the_x_scale(x):
    assert span_from_x3(span_to_tip(x, P).x3, P) == pytest.approx(x, rel=1e-14)


@pytest.mark.parametrize(("mode", "capped"), [("coupled_xy", True), ("paper_literal", True),
                                              ("general_3r", False)])
def test_span_to_mode_tip_caps_theta3_in_linked_modes_only(mode, capped):
    assert span_to_mode_tip(33.8, P, mode) == span_to_tip(33.8, P, limit_theta3=capped)
    assert span_to_mode_tip(33.8, P, mode).theta3_limited is capped


def test_span_to_joints_caps_theta3_in_linked_modes_only():
    target, sol = span_to_joints(33.8, P, KinematicsParams(ik_mode="paper_literal"))
    assert target.theta3_limited and sol.shoulder == pytest.approx(math.pi / 2, abs=1e-15)
    target, sol = span_to_joints(33.8, P, KinematicsParams(ik_mode="general_3r"))
    assert not target.theta3_limited and target.theta3 > math.pi / 2
    assert forward(*sol.angles, KinematicsParams()).theta3 == pytest.approx(target.theta3, abs=1e-12)


@given(st.floats(14.5, 79.0), st.sampled_from([m for m in IK_MODES if m != "paper_literal"]))
def test_whole_hard_bounded_domain_is_reachable(x, mode):
    wide = replace(P, domain_lo=14.5, domain_hi=79.0)
    kin = KinematicsParams(ik_mode=mode)
    target, sol = span_to_joints(x, wide, kin)
    tip = forward(*sol.angles, kin)
    assert not sol.clamped
    assert math.hypot(tip.x3 - target.x3, tip.y3 - target.y3) < 1e-9


@pytest.mark.parametrize("values", [{"domain_lo": 10.0}, {"domain_hi": 80.0},
                                    {"domain_lo": 60.0, "domain_hi": 50.0}])
def test_domain_must_lie_within_hard_bounds(values):
    with pytest.raises(ConfigError, match="span_map.domain_lo: need bound_lo <= domain_lo"):
        build(MappingParams, values, prefix="span_map.")


def test_build_accepts_a_wider_domain_within_bounds():
    assert build(MappingParams, {"domain_lo": 14.5, "domain_hi": 79.0}).domain_hi == 79.0


def test_core_imports_do_not_load_rclpy():
    code = ("import sys, spanmorph_ros.core.mapping, spanmorph_ros.core.kinematics; "
            "print('rclpy' in sys.modules, 'spanmorph_ros.core.mapping' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT)})
    assert out.stdout.split() == ["False", "True"]
