"""Forward/inverse kinematics of the 3-link wing (Table 1, docs/model.md §3-4)."""

import cmath
import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.kinematics import (
    KinematicsParams,
    UnreachableError,
    datum_angles,
    forward,
    inverse,
)
from spanmorph_ros.core.mapping import MappingParams, span_to_tip

GENERAL = KinematicsParams(ik_mode="general_3r")
COUPLED = KinematicsParams()
PAPER = KinematicsParams(ik_mode="paper_literal")
deg = math.radians


def angle_gap(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


def test_forward_straight_and_folded():
    straight = forward(0.0, 0.0, 0.0, GENERAL)
    assert (straight.x3, straight.y3, straight.theta3) == (pytest.approx(0.7), 0.0, 0.0)
    folded = forward(0.0, math.pi, math.pi, GENERAL)  # Z posture: tip at a1 - a2 + a3
    assert (folded.x3, folded.y3) == pytest.approx((0.160, 0.0), abs=1e-15)
    up = forward(math.pi / 2, 0.0, 0.0, GENERAL)
    assert (up.x3, up.y3, up.theta3) == pytest.approx((0.0, 0.7, math.pi / 2), abs=1e-15)


def test_worked_example_general_3r():
    tip = span_to_tip(50.0, MappingParams())
    sol = inverse(tip.x3, tip.y3, tip.theta3, GENERAL)
    assert [math.degrees(a) for a in sol.angles] == pytest.approx([42.846, 96.836, 139.372], abs=5e-4)
    assert not sol.clamped and sol.mode == "general_3r"
    back = forward(*sol.angles, GENERAL)
    assert math.hypot(back.x3 - tip.x3, back.y3 - tip.y3) < 1e-15
    assert back.theta3 == pytest.approx(tip.theta3, abs=1e-15)


def coupled_by_bisection(x3, y3, kin):
    """coupled_xy (theta0, theta1) [rad] for the tip (x3, y3) [m], by another route than inverse's.

    With theta2 = theta1 the FK (module doc of core.kinematics) as complex numbers is
    tip = e^(i theta0) (a1 + a3 + a2 e^(-i theta1)): |tip| depends on theta1 alone and falls
    monotonically from a1 + a2 + a3 to |a1 + a3 - a2| over [0, pi], so theta1 is found by bisection
    on it (not by the law of cosines), then theta0 = arg(tip) - arg(a1 + a3 + a2 e^(-i theta1)).
    """
    def chain(t1):
        return kin.a1 + kin.a3 + kin.a2 * cmath.exp(-1j * t1)

    tip = complex(x3, y3)
    lo, hi = 0.0, math.pi
    for _ in range(100):  # halves [0, pi] down to one float
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if abs(chain(mid)) > abs(tip) else (lo, mid)
    t1 = (lo + hi) / 2
    return cmath.phase(tip) - cmath.phase(chain(t1)), t1


def test_coupled_xy_reference_angles_by_bisection():
    """The coupled_xy angles of the 50 % worked example, 59.413 and 120.341 deg, from geometry alone.

    test/unit/test_cli_map.py and test/graph/test_span_nodes.py use these values and cite this test.
    """
    tip = span_to_tip(50.0, MappingParams())
    t0, t1 = coupled_by_bisection(tip.x3, tip.y3, COUPLED)
    assert (math.degrees(t0), math.degrees(t1)) == pytest.approx((59.413, 120.341), abs=5e-4)
    chain = 0.240 + 0.190 + 0.270 * cmath.exp(-1j * t1)  # Table 1: a1 + a3, a2 [m]
    assert abs(complex(tip.x3, tip.y3) - cmath.exp(1j * t0) * chain) < 1e-12


def test_worked_example_coupled_and_paper_literal():
    tip = span_to_tip(50.0, MappingParams())
    sol = inverse(tip.x3, tip.y3, tip.theta3, COUPLED)
    t0, t1 = coupled_by_bisection(tip.x3, tip.y3, COUPLED)
    assert sol.angles == pytest.approx((t0, t1, t1), abs=1e-9)
    assert forward(*sol.angles, COUPLED).theta3 == pytest.approx(sol.shoulder, abs=1e-15)
    paper = inverse(tip.x3, tip.y3, tip.theta3, PAPER)
    assert paper.shoulder == tip.theta3 and paper.wrist == paper.elbow
    assert paper.elbow == pytest.approx(deg(96.836), abs=1e-5)  # same 180 - Z1 as general_3r
    miss = forward(*paper.angles, PAPER)
    assert math.hypot(miss.x3 - tip.x3, miss.y3 - tip.y3) == pytest.approx(0.246097, abs=1e-6)


shoulder = st.floats(0.0, math.pi / 2)
flexion = st.floats(0.0, math.pi)


@given(shoulder, flexion, flexion)
def test_general_3r_round_trip(t0, t1, t2):
    pose = forward(t0, t1, t2, GENERAL)
    sol = inverse(pose.x3, pose.y3, pose.theta3, GENERAL)
    back = forward(*sol.angles, GENERAL)
    assert math.hypot(back.x3 - pose.x3, back.y3 - pose.y3) < 1e-9
    assert angle_gap(back.theta3, pose.theta3) < 1e-9
    assert sol.angles == pytest.approx((t0, t1, t2), abs=1e-6)
    assert not sol.clamped


@given(shoulder, flexion, st.floats(-math.pi, math.pi))
def test_coupled_xy_round_trip_position(t0, t1, ignored_theta3):
    pose = forward(t0, t1, t1, COUPLED)
    sol = inverse(pose.x3, pose.y3, ignored_theta3, COUPLED)
    back = forward(*sol.angles, COUPLED)
    assert math.hypot(back.x3 - pose.x3, back.y3 - pose.y3) < 1e-9
    assert sol.wrist == sol.elbow and angle_gap(back.theta3, sol.shoulder) < 1e-12
    assert (sol.shoulder, sol.elbow) == pytest.approx((t0, t1), abs=1e-6)


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, 0.0), st.floats(-math.pi, math.pi))
def test_negative_elbow_branch_round_trip(t0, t1, t2):
    free = (-math.pi, math.pi)
    kin = KinematicsParams(ik_mode="general_3r", elbow_branch="negative",
                           shoulder_range=free, elbow_range=free, wrist_range=free)
    pose = forward(t0, t1, t2, kin)
    sol = inverse(pose.x3, pose.y3, pose.theta3, kin)
    back = forward(*sol.angles, kin)
    assert sol.elbow <= 0.0
    assert math.hypot(back.x3 - pose.x3, back.y3 - pose.y3) < 1e-9


def test_negative_branch_violates_table_1():
    pose = forward(deg(45), deg(-60), deg(30), GENERAL)
    with pytest.raises(UnreachableError, match="elbow theta1 = -60.000 deg is outside"):
        inverse(pose.x3, pose.y3, pose.theta3, replace(GENERAL, elbow_branch="negative"))


def test_clamp_example_straight_wing():
    with pytest.raises(UnreachableError, match=r"x3=800.000 mm.*wrist radius 610.000 mm is outside "
                                               r"\[30.000, 510.000\] mm") as info:
        inverse(0.8, 0.0, 0.0, GENERAL)
    assert isinstance(info.value, ValueError) and info.value.target == (0.8, 0.0, 0.0)
    sol = inverse(0.8, 0.0, 0.0, GENERAL, clamp=True)
    assert sol.angles == (0.0, 0.0, 0.0) and sol.clamped
    tip = forward(*sol.angles, GENERAL)
    assert (tip.x3, tip.y3, tip.theta3) == (pytest.approx(0.7), 0.0, 0.0)


def _wrist(tip):
    return tip.x3 - 0.19 * math.cos(tip.theta3), tip.y3 - 0.19 * math.sin(tip.theta3)


@pytest.mark.parametrize(("kin", "point", "rim", "annulus"), [
    (GENERAL, (-0.01, -0.01), 0.030, r"\[30.000, 510.000\]"),  # wrist in the hole, shoulder at 45 deg
    (COUPLED, (0.05, 0.05), 0.160, r"\[160.000, 700.000\]"),  # tip in the hole
])
def test_inner_annulus_projection_keeps_direction(kin, point, rim, annulus):
    target = (point[0], point[1], 0.0) if kin is COUPLED else (point[0] + 0.19, point[1], 0.0)
    radius = math.hypot(*point)
    with pytest.raises(UnreachableError, match=rf"radius {radius * 1e3:.3f} mm is outside {annulus}"):
        inverse(*target, kin)
    sol = inverse(*target, kin, clamp=True)
    assert sol.clamped and sol.elbow == pytest.approx(math.pi, abs=1e-7)  # fully folded at the inner rim
    tip = forward(*sol.angles, kin)
    reached = (tip.x3, tip.y3) if kin is COUPLED else _wrist(tip)
    assert reached == pytest.approx((point[0] * rim / radius, point[1] * rim / radius), abs=1e-9)
    if kin is GENERAL:
        assert tip.theta3 == pytest.approx(0.0, abs=1e-9)  # theta3 kept


def test_wrist_at_origin_clamps_into_limits():
    sol = inverse(0.19, 0.0, 0.0, GENERAL, clamp=True)
    assert sol.clamped and sol.shoulder == math.pi / 2  # outboard projection needs theta0 = 180 deg
    assert math.hypot(*_wrist(forward(*sol.angles, GENERAL))) == pytest.approx(0.030, abs=1e-12)


NARROW = KinematicsParams(ik_mode="general_3r", shoulder_range=(0.1, 1.4), elbow_range=(0.2, 2.8),
                          wrist_range=(0.3, 2.9))
MID = (0.75, 1.5, 1.6)
NAMES = ("shoulder theta0", "elbow theta1", "wrist theta2")


def with_joint(index, value):
    return tuple(value if i == index else m for i, m in enumerate(MID))


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("side", [0, 1])
def test_every_joint_limit_edge_general_3r(index, side):
    edge = (NARROW.shoulder_range, NARROW.elbow_range, NARROW.wrist_range)[index][side]
    outward = 1.0 if side else -1.0
    for offset in (-1e-6, 0.0, 5e-7):  # inside, on the edge, within the rounding slack
        pose = forward(*with_joint(index, edge + offset * outward), NARROW)
        sol = inverse(pose.x3, pose.y3, pose.theta3, NARROW)
        assert sol.angles[index] == pytest.approx(edge + offset * outward, abs=1e-9) and not sol.clamped
    outside = forward(*with_joint(index, edge + 1e-5 * outward), NARROW)
    with pytest.raises(UnreachableError, match=f"{NAMES[index]} = .* deg is outside"):
        inverse(outside.x3, outside.y3, outside.theta3, NARROW)
    sol = inverse(outside.x3, outside.y3, outside.theta3, NARROW, clamp=True)
    assert sol.clamped and sol.angles[index] == edge
    assert sol.angles == pytest.approx(with_joint(index, edge), abs=1e-9)


@pytest.mark.parametrize("angles", [(0.0, 1.5, 1.6), (math.pi / 2, 1.5, 1.6), (0.75, 0.0, 1.6),
                                    (0.75, math.pi, 1.6), (0.75, 1.5, 0.0), (0.75, 1.5, math.pi)])
def test_table_1_limit_edges_are_reachable(angles):
    pose = forward(*angles, GENERAL)
    sol = inverse(pose.x3, pose.y3, pose.theta3, GENERAL)
    assert sol.angles == pytest.approx(angles, abs=1e-6) and not sol.clamped


@pytest.mark.parametrize(("t0", "wrist_angle"), [(-1e-5, 1.6), (math.pi / 2 + 1e-5, 1.6),
                                                 (0.75, -1e-5), (0.75, math.pi + 1e-5)])
def test_just_outside_table_1_raises(t0, wrist_angle):
    pose = forward(t0, 1.5, wrist_angle, GENERAL)
    with pytest.raises(UnreachableError, match="is outside"):
        inverse(pose.x3, pose.y3, pose.theta3, GENERAL)


LINKED = replace(NARROW, ik_mode="coupled_xy")


@pytest.mark.parametrize(("angles", "flag"), [((0.75, 0.3 + 1e-6), False), ((0.75, 2.8 - 1e-6), False),
                                              ((0.75, 0.3 - 1e-5), True), ((0.75, 2.8 + 1e-5), True),
                                              ((0.1 - 1e-5, 1.5), True), ((1.4 + 1e-5, 1.5), True)])
def test_coupled_limits_use_the_elbow_wrist_overlap(angles, flag):
    t0, t1 = angles
    pose = forward(t0, t1, t1, LINKED)
    if flag:
        with pytest.raises(UnreachableError, match="is outside"):
            inverse(pose.x3, pose.y3, 0.0, LINKED)
    else:
        assert inverse(pose.x3, pose.y3, 0.0, LINKED).elbow == pytest.approx(t1, abs=1e-9)
    sol = inverse(pose.x3, pose.y3, 0.0, LINKED, clamp=True)
    assert sol.clamped is flag and sol.wrist == sol.elbow
    expected = (min(max(t0, 0.1), 1.4), min(max(t1, 0.3), 2.8))
    assert (sol.shoulder, sol.elbow) == pytest.approx(expected, abs=1e-9)


def test_paper_literal_shoulder_limit():
    with pytest.raises(UnreachableError, match=r"shoulder theta0 = 91.000 deg is outside \[0.000, 90.000\]"):
        inverse(0.3, 0.1, deg(91.0), PAPER)
    sol = inverse(0.3, 0.1, deg(91.0), PAPER, clamp=True)
    assert sol.clamped and sol.shoulder == math.pi / 2


@pytest.mark.parametrize("clamp", [False, True])
def test_non_finite_target_raises(clamp):
    with pytest.raises(UnreachableError, match="not finite"):
        inverse(math.nan, 0.1, 0.0, GENERAL, clamp=clamp)


def test_datum_angles():
    sol = inverse(*_pose(deg(60), deg(100), deg(90)), GENERAL)
    assert datum_angles(sol, GENERAL) == pytest.approx((deg(-15), deg(10), 0.0), abs=1e-9)


def _pose(*angles):
    pose = forward(*angles, GENERAL)
    return pose.x3, pose.y3, pose.theta3


def test_the_unreachable_policy_is_no_geometry_parameter():
    # one policy, one place: inverse_kinematics' unreachable_policy (inverse's clamp argument)
    with pytest.raises(ConfigError, match="geometry.unreachable: unknown key"):
        build(KinematicsParams, {"unreachable": "clamp"}, prefix="geometry.")


@pytest.mark.parametrize(("values", "key"), [
    ({"elbow_range": [1.0, 0.5]}, "geometry.elbow_range"),
    ({"shoulder_range": [0.0]}, "geometry.shoulder_range"),
    ({"elbow_range": [0.0, 1.0], "wrist_range": [1.5, 3.0]}, "geometry.wrist_range"),
    ({"datum_sign": [0.5, 1.0, 1.0]}, "geometry.datum_sign"),
    ({"datum_offset": [0.0, 0.0]}, "geometry.datum_offset"),
    ({"ik_mode": "inverse"}, "geometry.ik_mode"),
])
def test_invalid_geometry(values, key):
    with pytest.raises(ConfigError, match=key):
        build(KinematicsParams, values, prefix="geometry.")


def test_disjoint_ranges_are_fine_for_general_3r():
    values = {"ik_mode": "general_3r", "elbow_range": [0.0, 1.0], "wrist_range": [1.5, 3.0]}
    kin = build(KinematicsParams, values)
    assert kin.wrist_range == (1.5, 3.0)
