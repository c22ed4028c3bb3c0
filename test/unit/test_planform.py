"""Tests of spanmorph_ros.core.planform: the wing area of a pose and of a span, and its inverse."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, span_to_joints
from spanmorph_ros.core.planform import AreaRangeError, Planform, PlanformParams, pieces, union_area

KIN = KinematicsParams()
MAP = MappingParams()
LENGTHS = (KIN.a1, KIN.a2, KIN.a3)
PLANFORM = Planform(PlanformParams(), KIN, MAP)


def _sampled(polys, stations: int = 100_000) -> float:
    """The union's area by brute force: the covered chord at many span-wise stations."""
    right = max(x for p in polys for x, _ in p)
    dx = right / stations
    total = 0.0
    for k in range(stations):
        x = (k + 0.5) * dx
        covered = []
        for p in polys:
            edges = zip(p, p[1:] + p[:1], strict=True)
            ys = [y0 + (y1 - y0) * (x - x0) / (x1 - x0) for (x0, y0), (x1, y1) in edges
                  if x0 != x1 and (x0 - x) * (x1 - x) <= 0]
            if ys:
                covered.append((min(ys), max(ys)))
        end = -math.inf
        for lo, hi in sorted(covered):
            if hi > end:
                total += (hi - max(lo, end)) * dx
                end = hi
    return total


def test_the_straight_wing_is_the_sum_of_the_strips():
    # no overlap and no skin (the trailing corners meet): 0.22 * 0.24 + 0.22 * 0.27 + 0.16 * 0.19
    assert PLANFORM.area((0.0, 0.0, 0.0)) == pytest.approx(0.1426, abs=1e-12)
    assert PLANFORM.full_area == pytest.approx(0.1426, abs=1e-12)


def test_a_rectangle_and_a_square_that_overlap_count_once():
    rect = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0)]
    square = [(1.0, 0.5), (3.0, 0.5), (3.0, 2.5), (1.0, 2.5)]
    assert union_area([rect, square]) == pytest.approx(2.0 + 4.0 - 0.5, abs=1e-12)
    inboard = [(-1.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-1.0, 1.0)]
    assert union_area([inboard]) == pytest.approx(1.0)  # x >= 0 only


@pytest.mark.parametrize("span", [25.0, 40.0, 50.0, 60.0, 75.0])
def test_the_union_is_exact_against_a_brute_force_sum(span):
    _target, sol = span_to_joints(span, MAP, KIN)
    polys = pieces(sol.angles, LENGTHS, PlanformParams().chords)
    assert union_area(polys) == pytest.approx(_sampled(polys), rel=1e-6)


def test_folding_overlaps_pieces_and_the_union_is_less_than_their_sum():
    angles = (math.radians(80.0), math.radians(160.0), math.radians(160.0))  # folded Z
    polys = pieces(angles, LENGTHS, PlanformParams().chords)
    assert union_area(polys) == pytest.approx(_sampled(polys), rel=1e-6)
    assert union_area(polys) < sum(union_area([p]) for p in polys) - 0.01


def test_the_area_rises_with_the_span_over_the_domain():
    areas = [PLANFORM.area_of_span(s / 2) for s in range(50, 151)]
    assert all(b > a for a, b in zip(areas, areas[1:], strict=False))
    assert PLANFORM.reach == (areas[0], areas[-1])
    assert PLANFORM.reach == pytest.approx((0.0893, 0.1216), abs=1e-4)


@settings(max_examples=200, deadline=None)
@given(st.floats(25.0, 75.0))
def test_the_span_of_an_area_inverts_the_area_of_a_span(span):
    area = PLANFORM.area_of_span(span)
    assert PLANFORM.span_of_area(area) == pytest.approx(span, abs=1e-7)


@pytest.mark.parametrize("area", [math.nan, math.inf, -math.inf, 0.0, 0.0892, 0.1217, 1.0])
def test_an_area_outside_the_reach_or_not_finite_is_refused(area):
    with pytest.raises(AreaRangeError, match=r"allowed \[0\.0893, 0\.1216\] m\^2 \(spans 25-75 %\)"):
        PLANFORM.span_of_area(area)


def test_the_table_model_interpolates_and_inverts():
    table = PlanformParams(model="table", table_span=(20.0, 50.0, 80.0), table_area=(0.08, 0.10, 0.13))
    planform = Planform(table, KIN, MAP)
    assert planform.area_of_span(35.0) == pytest.approx(0.09)
    assert planform.area_of_span(65.0) == pytest.approx(0.115)
    assert planform.span_of_area(0.115) == pytest.approx(65.0, abs=1e-7)
    assert planform.full_area == 0.13
    _target, sol = span_to_joints(50.0, MAP, KIN)
    assert planform.area(sol.angles) == pytest.approx(0.10, abs=1e-9)  # the pose's tip at 50 %


def test_a_table_that_does_not_cover_the_domain_or_does_not_rise_is_refused():
    with pytest.raises(ConfigError, match="table_span: must cover the span domain 25-75 %"):
        Planform(PlanformParams(model="table", table_span=(30.0, 75.0), table_area=(0.1, 0.12)), KIN, MAP)
    falling = Planform(PlanformParams(model="table", table_area=(0.12, 0.1)), KIN, MAP)
    assert falling.area_of_span(50.0) == pytest.approx(0.11)  # the forward model stands
    with pytest.raises(ConfigError, match="model: the wing area does not rise with the span"):
        falling.span_of_area(0.11)
    with pytest.raises(ConfigError, match=r"wing_area\.table_span: must rise"):
        build(PlanformParams, {"table_span": [25.0, 25.0]}, prefix="wing_area.")
    with pytest.raises(ConfigError, match=r"wing_area\.table_area: need as many areas as spans"):
        build(PlanformParams, {"table_area": [0.1]}, prefix="wing_area.")



@pytest.mark.parametrize("mode", ["general_3r", "paper_literal"])
def test_in_the_other_ik_modes_a_pose_has_an_area_but_an_area_has_no_single_span(mode):
    kinematics = KinematicsParams(ik_mode=mode)
    wing = Planform(PlanformParams(), kinematics, MAP)
    _target, sol = span_to_joints(50.0, MAP, kinematics)
    assert wing.area(sol.angles) == pytest.approx(union_area(pieces(sol.angles, LENGTHS, (0.22, 0.22, 0.16))))
    with pytest.raises(ConfigError, match=f"does not rise with the span .* ik_mode {mode}"):
        wing.span_of_area(0.1)
