"""Forward and inverse kinematics of the planar 3-link wing (paper Table 1, eqs 13-17).

Conventions (docs/model.md §3): x0 points span-wise outboard, y0 chord-wise toward the folded
tip; angles are measured from +x0 toward +y0. The absolute link angles are
phi1 = theta0, phi2 = theta0 - theta1 and phi3 = theta0 - theta1 + theta2 = theta3, where
theta1 (elbow) and theta2 (wrist) are flexion angles (0 = straight, pi = folded).
Lengths are in m and angles in rad.

Inverse kinematics modes (``KinematicsParams.ik_mode``):

* ``general_3r``: exact pose (x3, y3, theta3) for a rig with an independent wrist.
* ``coupled_xy`` (default): the rig's wrist is linked to the elbow (theta2 = theta1), so
  the chain is a 2R arm with links a1 + a3 and a2; the tip position is exact and
  theta3 = theta0 follows (the requested theta3 is ignored).
* ``paper_literal``: eqs 16-17 as printed (theta0 = theta3, theta1 = 180 deg - Z1,
  theta2 = theta1), which reproduces Fig 15c but misses the tip (246 mm at 50 % span).

Reachable span range of the eq 18/19 targets (``mapping.span_to_joints``) under the
Table 1 limits, X_max = 700 mm, Y_max = 160 mm: ``coupled_xy`` reaches 10.51-94.36 %
(theta0 reaches 90 deg below, 0 deg above), so the whole hard-bounded domain 14.5-79.0 % is
reachable; there theta3 = theta0 is 86.5/78.6/59.4/33.8/28.5 deg at 14.5/25/50/75/79 %,
against eq 19's 83.1/89.4/85.4/56.8/50.4 deg. ``general_3r`` reaches 14.34-84.97 % (theta0
again the binding limit at both ends). ``paper_literal`` stays within the limits over 0-90.9 %
but misses the tip by 52.6-315.7 mm over 25-75 % (246.1 mm at 50 %).

Unreachable targets raise :class:`UnreachableError` unless :func:`inverse` is called with
``clamp=True`` (inverse_kinematics' ``unreachable_policy: clamp``): then the wrist (the tip, in
``coupled_xy``) is projected radially onto the reachable annulus, keeping theta3, the joints are
saturated to their limits and ``clamped`` is set.
The hot path uses scalar :mod:`math` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param

__all__ = ["ANGLE_TOL", "IK_MODES", "IkSolution", "KinematicsParams", "TipPose", "UnreachableError",
           "datum_angles", "forward", "inverse"]

IK_MODES = ("coupled_xy", "general_3r", "paper_literal")
"""Names of the inverse kinematics modes; ``coupled_xy`` is the rig's default."""

_RADIUS_TOL = 1e-12
"""Rounding slack [m] on the annulus test, so FK outputs on its rim stay reachable."""
ANGLE_TOL = 1e-6
"""Slack [rad] on joint limits, 5x the IK angle error seen at the straight and folded
singularities; a joint within it of a limit is returned as computed and not flagged."""

_TWO_PI = 2.0 * math.pi


class UnreachableError(ValueError):
    """A tip target is outside the workspace or needs a joint beyond its limit."""

    def __init__(self, target: tuple[float, float, float], mode: str, problem: str) -> None:
        self.target = target
        self.mode = mode
        self.problem = problem
        x3, y3, theta3 = target
        super().__init__(
            f"tip target (x3={x3 * 1e3:.3f} mm, y3={y3 * 1e3:.3f} mm, theta3={math.degrees(theta3):.3f} deg)"
            f" is unreachable in {mode}: {problem}"
        )


@dataclass(frozen=True)
class KinematicsParams:
    """Geometry of the wing chain and IK options (YAML section ``geometry``)."""

    a1: float = param(0.240, "humerus length a1 (Table 1)", unit="m", lo=1e-3, hi=10.0)
    a2: float = param(0.270, "forearm length a2 (Table 1)", unit="m", lo=1e-3, hi=10.0)
    a3: float = param(0.190, "hand length a3 (Table 1)", unit="m", lo=1e-3, hi=10.0)
    shoulder_range: tuple[float, float] = param(
        (0.0, math.pi / 2), "shoulder theta0 limits [min, max] (Table 1: 0-90 deg)", unit="rad",
        lo=-math.pi, hi=math.pi)
    elbow_range: tuple[float, float] = param(
        (0.0, math.pi), "elbow flexion theta1 limits [min, max] (Table 1: 0-180 deg)", unit="rad",
        lo=-math.pi, hi=math.pi)
    wrist_range: tuple[float, float] = param(
        (0.0, math.pi), "wrist flexion theta2 limits [min, max] (Table 1: 0-180 deg)", unit="rad",
        lo=-math.pi, hi=math.pi)
    ik_mode: str = param("coupled_xy", "inverse kinematics mode", choices=IK_MODES)
    elbow_branch: str = param(
        "positive", "sign of the elbow flexion solution; only 'positive' fits Table 1 limits",
        choices=("positive", "negative"))
    datum_sign: tuple[float, float, float] = param(
        (-1.0, 1.0, 1.0), "muscle datum sign sigma per joint (shoulder, elbow, wrist)", lo=-1.0, hi=1.0)
    datum_offset: tuple[float, float, float] = param(
        (math.pi / 4, math.pi / 2, math.pi / 2),
        "muscle datum offset theta_c per joint (shoulder, elbow, wrist)", unit="rad",
        lo=-math.pi, hi=math.pi)

    def validate(self) -> None:
        """Check the orderings and values that per-field ranges cannot express."""
        for name in ("shoulder_range", "elbow_range", "wrist_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ConfigError(name, f"expected [min, max] with min < max, got {[lo, hi]}")
        if self.ik_mode != "general_3r":
            _linked_range(self)
        if any(s not in (-1.0, 1.0) for s in self.datum_sign):
            raise ConfigError("datum_sign", f"expected -1 or 1 per joint, got {list(self.datum_sign)}")


@dataclass(frozen=True)
class TipPose:
    """Tip pose in frame 0: position [m] and absolute hand angle theta3 [rad] in [-pi, pi]."""

    x3: float
    y3: float
    theta3: float


@dataclass(frozen=True)
class IkSolution:
    """Joint angles [rad] from :func:`inverse`, with the mode used and the clamp flag."""

    shoulder: float
    elbow: float
    wrist: float
    clamped: bool
    mode: str

    @property
    def angles(self) -> tuple[float, float, float]:
        """(theta0, theta1, theta2) [rad], ready for ``forward(*sol.angles, params)``."""
        return (self.shoulder, self.elbow, self.wrist)


def forward(shoulder: float, elbow: float, wrist: float, params: KinematicsParams) -> TipPose:
    """Tip pose for joint angles theta0, theta1, theta2 [rad]."""
    phi1 = shoulder
    phi2 = phi1 - elbow
    phi3 = phi2 + wrist
    return TipPose(
        x3=params.a1 * math.cos(phi1) + params.a2 * math.cos(phi2) + params.a3 * math.cos(phi3),
        y3=params.a1 * math.sin(phi1) + params.a2 * math.sin(phi2) + params.a3 * math.sin(phi3),
        theta3=math.remainder(phi3, _TWO_PI),
    )


def inverse(x3: float, y3: float, theta3: float, params: KinematicsParams, *,
            clamp: bool = False) -> IkSolution:
    """Joint angles placing the tip at (x3, y3) [m] with hand angle theta3 [rad].

    The mode and elbow branch come from ``params`` (see module doc); ``clamp`` projects an
    unreachable target onto the workspace and the joint limits and sets ``clamped``.

    Raises:
        UnreachableError: the target is outside the workspace or violates a joint limit
            (without ``clamp``), or is not finite (either way).
    """
    mode = params.ik_mode
    target = (x3, y3, theta3)
    if not all(map(math.isfinite, target)):
        raise UnreachableError(target, mode, "the target is not finite")
    if mode == "coupled_xy":
        l1, l2, px, py, point = params.a1 + params.a3, params.a2, x3, y3, "tip"
    else:  # eq 13: wrist position from the tip pose
        l1, l2, point = params.a1, params.a2, "wrist"
        px, py = x3 - params.a3 * math.cos(theta3), y3 - params.a3 * math.sin(theta3)
    r = math.hypot(px, py)
    r_lo, r_hi = abs(l1 - l2), l1 + l2
    clamped = not r_lo - _RADIUS_TOL <= r <= r_hi + _RADIUS_TOL
    if clamped:
        if not clamp:
            raise UnreachableError(target, mode, f"{point} radius {r * 1e3:.3f} mm is outside "
                                   f"[{r_lo * 1e3:.3f}, {r_hi * 1e3:.3f}] mm")
        r_new = min(max(r, r_lo), r_hi)
        px, py = (px * r_new / r, py * r_new / r) if r > 0.0 else (r_new, 0.0)  # origin: point outboard
        r = r_new
    cos_flex = (r * r - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)  # eqs 14-15, 17: theta1 = 180 deg - Z1
    flex = math.acos(min(max(cos_flex, -1.0), 1.0))
    if params.elbow_branch == "negative":
        flex = -flex
    phi1 = math.atan2(py, px) + math.atan2(l2 * math.sin(flex), l1 + l2 * math.cos(flex))
    joints: list[tuple[str, float, tuple[float, float]]]
    if mode == "general_3r":
        joints = [("shoulder theta0", phi1, params.shoulder_range),
                  ("elbow theta1", flex, params.elbow_range),
                  ("wrist theta2", theta3 - phi1 + flex, params.wrist_range)]
    else:  # linked wrist: theta2 = theta1 must respect both ranges
        shoulder = phi1 if mode == "coupled_xy" else theta3  # eq 16 in paper_literal
        joints = [("shoulder theta0", shoulder, params.shoulder_range),
                  ("elbow theta1 = wrist theta2 (linked)", flex, _linked_range(params))]
    limited: list[float] = []
    for name, value, (lo, hi) in joints:
        value = (lo + hi) / 2.0 + math.remainder(value - (lo + hi) / 2.0, _TWO_PI)
        if not lo - ANGLE_TOL <= value <= hi + ANGLE_TOL:
            if not clamp:
                raise UnreachableError(target, mode, f"{name} = {math.degrees(value):.3f} deg is outside "
                                       f"[{math.degrees(lo):.3f}, {math.degrees(hi):.3f}] deg")
            clamped = True
            value = min(max(value, lo), hi)
        limited.append(value)
    wrist = limited[2] if mode == "general_3r" else limited[1]
    return IkSolution(limited[0], limited[1], wrist, clamped=clamped, mode=mode)


def datum_angles(solution: IkSolution, params: KinematicsParams) -> tuple[float, float, float]:
    """Joint angles in the muscle datum q = sigma (theta - theta_c) [rad] (Fig 15c's phase change)."""
    (s0, s1, s2), (c0, c1, c2) = params.datum_sign, params.datum_offset
    return (s0 * (solution.shoulder - c0), s1 * (solution.elbow - c1), s2 * (solution.wrist - c2))


def _linked_range(params: KinematicsParams) -> tuple[float, float]:
    """[min, max] [rad] that theta1 must respect when theta2 = theta1: the overlap of both ranges.

    Raises:
        ConfigError: ``elbow_range`` and ``wrist_range`` do not overlap.
    """
    lo = max(params.elbow_range[0], params.wrist_range[0])
    hi = min(params.elbow_range[1], params.wrist_range[1])
    if lo > hi:
        raise ConfigError("wrist_range", f"{params.ik_mode} links theta2 = theta1, so elbow_range and "
                          "wrist_range must overlap")
    return lo, hi
