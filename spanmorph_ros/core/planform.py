"""Wing planform: the semi-span's area [m^2] of a wing pose, and the span [%] that gives an area.

The paper presents the "desired wing area" as a second input but gives no planform; both models
here are assumptions [A], chosen in the rig YAML (section ``wing_area``, read by span_command and
inverse_kinematics):

``members`` (the default). Each member (humerus, forearm, hand: ``geometry.a1`` .. ``a3``) carries
a strip of chord ``chords[i]`` on its trailing side (perpendicular to the member, toward +y0, aft),
and the articulated skin between two members is the triangle between their joint and the two
trailing corners there. The area is that of the union of these five convex pieces outboard of the
root (x0 >= 0): pieces that overlap in a folded pose count once. It is integrated span-wise: between
two consecutive events (a corner of a piece, or a crossing of two edges) the union's chord-wise
extent is linear in x0, so the midpoint rule on each such interval is exact. Default chords 0.22,
0.22 and 0.16 m: the straight wing then has 0.1426 m^2 and the aspect ratio
(2 * 0.7 m)^2 / (2 * 0.1426 m^2) = 6.9 of a broad soaring wing such as the buzzard's or the Harris
hawk's (5-7).

``table``. A measured area(span) table, ``table_span`` [%] against ``table_area`` [m^2],
interpolated linearly (the span domain must lie inside the table).

The span of an area inverts ``area_of_span`` (the pose the span maps to, eqs 18-19 and the IK):
the area must rise strictly with the span over the operating domain, which :class:`Planform`
checks at 1 % steps on the inverse's first use, and an area outside what the domain reaches, NaN or inf
raises :class:`AreaRangeError`. Areas given in percent are of ``full_area``: the straight wing
(``members``), or the table's last area (``table``: give the fully extended wing there).
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param
from spanmorph_ros.core.kinematics import KinematicsParams, forward
from spanmorph_ros.core.mapping import MappingParams, span_from_x3, span_to_joints

__all__ = ["AreaRangeError", "Planform", "PlanformParams", "pieces", "planform", "union_area"]

Point = tuple[float, float]


@dataclass(frozen=True)
class PlanformParams:
    """The planform model (YAML section ``wing_area``) [A]."""

    model: str = param("members", "members: chord strips on the members and skin between them; table: "
                       "measured area against span", choices=("members", "table"))
    chords: tuple[float, float, float] = param(
        (0.22, 0.22, 0.16), "chord of the humerus, forearm and hand strips (aspect ratio 6.9 straight)",
        unit="m", lo=0.0, hi=10.0)
    table_span: tuple[float, ...] = param((25.0, 75.0), "model table: spans of the measured areas, rising "
                                          "(placeholders: measure the rig's)", unit="%", lo=0.0, hi=100.0)
    table_area: tuple[float, ...] = param((0.09, 0.125), "model table: the areas at table_span",
                                          unit="m^2", lo=0.0, hi=100.0)

    def validate(self) -> None:
        """Check the table: as many areas as spans (at least two), spans rising."""
        if len(self.table_span) != len(self.table_area) or len(self.table_span) < 2:
            raise ConfigError("table_area", f"need as many areas as spans, at least 2; got "
                              f"{len(self.table_area)} areas for {len(self.table_span)} spans")
        if any(b <= a for a, b in zip(self.table_span, self.table_span[1:], strict=False)):
            raise ConfigError("table_span", f"must rise, got {list(self.table_span)}")


class AreaRangeError(ValueError):
    """An area command is not finite or lies outside what the wing reaches over the span domain."""

    def __init__(self, area: float, lo: float, hi: float, domain: tuple[float, float]) -> None:
        self.area, self.lo, self.hi = area, lo, hi
        what = "is outside what the wing reaches" if math.isfinite(area) else "is not a finite number"
        super().__init__(f"area {area:.6g} m^2 {what}; allowed [{lo:.4f}, {hi:.4f}] m^2 (spans "
                         f"{domain[0]:g}-{domain[1]:g} %)")


def pieces(angles: Sequence[float], lengths: Sequence[float], chords: Sequence[float]) -> list[list[Point]]:
    """The members model's convex pieces for joint angles (theta0, theta1, theta2) [rad]: a strip per
    member, then a skin triangle per inner joint (corners in frame 0 [m], docs/model.md conventions)."""
    shoulder, elbow, wrist = angles
    phis = (shoulder, shoulder - elbow, shoulder - elbow + wrist)
    joints: list[Point] = [(0.0, 0.0)]
    for phi, length in zip(phis, lengths, strict=True):
        x, y = joints[-1]
        joints.append((x + length * math.cos(phi), y + length * math.sin(phi)))
    strips: list[list[Point]] = []
    for i, (phi, chord) in enumerate(zip(phis, chords, strict=True)):
        nx, ny = -math.sin(phi) * chord, math.cos(phi) * chord
        (ax, ay), (bx, by) = joints[i], joints[i + 1]
        strips.append([(ax, ay), (bx, by), (bx + nx, by + ny), (ax + nx, ay + ny)])
    skins = [[joints[i + 1], strips[i][2], strips[i + 1][3]] for i in range(len(strips) - 1)]
    return strips + skins


def _extent(poly: Sequence[Point], x: float) -> tuple[float, float] | None:
    """The chord-wise interval [y_lo, y_hi] of convex polygon ``poly`` at station x (None: misses it)."""
    lo, hi = math.inf, -math.inf
    n = len(poly)
    for k in range(n):
        (x0, y0), (x1, y1) = poly[k], poly[(k + 1) % n]
        if x0 == x1 or (x0 - x) * (x1 - x) > 0.0:
            continue
        y = y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        lo, hi = min(lo, y), max(hi, y)
    return (lo, hi) if lo <= hi else None


def _union_length(intervals: list[tuple[float, float]]) -> float:
    total, end = 0.0, -math.inf
    for lo, hi in sorted(intervals):
        if hi <= end:
            continue
        total += hi - max(lo, end)
        end = hi
    return total


def _crossings(polys: Sequence[Sequence[Point]]) -> set[float]:
    """The stations x where an edge of one polygon crosses an edge of another."""
    edges = [(i, poly[k], poly[(k + 1) % len(poly)])
             for i, poly in enumerate(polys) for k in range(len(poly))]
    found = set()
    for n, (i, (ax, ay), (bx, by)) in enumerate(edges):
        for j, (cx, cy), (dx, dy) in edges[n + 1:]:
            if i == j:
                continue
            rx, ry, sx, sy = bx - ax, by - ay, dx - cx, dy - cy
            det = rx * sy - ry * sx
            if det == 0.0:
                continue
            t = ((cx - ax) * sy - (cy - ay) * sx) / det
            u = ((cx - ax) * ry - (cy - ay) * rx) / det
            if 0.0 < t < 1.0 and 0.0 < u < 1.0:
                found.add(ax + t * rx)
    return found


def union_area(polys: Sequence[Sequence[Point]]) -> float:
    """Area [m^2] of the union of convex polygons outboard of x = 0, exact (see the module)."""
    events = {x for poly in polys for x, _ in poly} | _crossings(polys)
    stations = sorted({x for x in events if x > 0.0} | {0.0})
    area = 0.0
    for a, b in zip(stations, stations[1:], strict=False):
        x = 0.5 * (a + b)
        area += (b - a) * _union_length([e for p in polys if (e := _extent(p, x)) is not None])
    return area


class Planform:
    """The planform model of a rig: area of a pose or a span, span of an area.

    The inverse (:attr:`reach`, :meth:`span_of_area`) is checked on first use, not here: a pose's
    area is defined in every IK mode, the inverse only where the area rises with the span (the
    default planform in ``coupled_xy``; in ``general_3r`` and ``paper_literal`` it does not).

    Raises:
        ConfigError: (``table``) the table does not cover the span domain.
    """

    def __init__(self, params: PlanformParams, kinematics: KinematicsParams, mapping: MappingParams) -> None:
        self.params, self._kinematics, self._mapping = params, kinematics, mapping
        self._lengths = (kinematics.a1, kinematics.a2, kinematics.a3)
        lo, hi = mapping.domain_lo, mapping.domain_hi
        if params.model == "table" and not params.table_span[0] <= lo < hi <= params.table_span[-1]:
            raise ConfigError("table_span", f"must cover the span domain {lo:g}-{hi:g} %, got "
                              f"{params.table_span[0]:g}-{params.table_span[-1]:g} %")
        self.full_area = (self.area((0.0, 0.0, 0.0)) if params.model == "members"
                          else params.table_area[-1])
        """The reference of areas in percent [m^2]: the straight wing, or the table's last area."""
        self._reach: tuple[float, float] | None = None

    @property
    def reach(self) -> tuple[float, float]:
        """The lowest and highest area [m^2] over the span domain, once the area is checked to rise
        strictly with the span there (at 1 % steps).

        Raises:
            ConfigError: it does not rise, so an area has no single span.
            SpanDomainError, UnreachableError: a span of the domain cannot be mapped.
        """
        if self._reach is None:
            lo, hi = self._mapping.domain_lo, self._mapping.domain_hi
            steps = max(2, math.ceil(hi - lo))
            spans = [lo + (hi - lo) * k / steps for k in range(steps + 1)]
            areas = [self.area_of_span(s) for s in spans]
            for s, a, b in zip(spans[1:], areas, areas[1:], strict=False):
                if b <= a:
                    raise ConfigError("model", f"the wing area does not rise with the span at {s:.0f} % "
                                      f"({a:.5f} -> {b:.5f} m^2, ik_mode {self._kinematics.ik_mode}): no "
                                      "single span for an area")
            self._reach = (areas[0], areas[-1])
        return self._reach

    def area(self, angles: Sequence[float]) -> float:
        """Area [m^2] of the pose (theta0, theta1, theta2) [rad]; ``table``: of the pose's span (tip x)."""
        if self.params.model == "table":
            shoulder, elbow, wrist = angles
            tip = forward(shoulder, elbow, wrist, self._kinematics)
            return self._table(span_from_x3(tip.x3, self._mapping))
        return union_area(pieces(angles, self._lengths, self.params.chords))

    def area_of_span(self, span_pct: float) -> float:
        """Area [m^2] of the pose span ``span_pct`` [%] maps to (eqs 18-19 and the IK).

        Raises:
            SpanDomainError, UnreachableError: as :func:`~spanmorph_ros.core.mapping.span_to_joints`.
        """
        if self.params.model == "table":
            return self._table(span_pct)
        _target, solution = span_to_joints(span_pct, self._mapping, self._kinematics)
        return self.area(solution.angles)

    def span_of_area(self, area: float) -> float:
        """The span [%] whose pose has ``area`` [m^2] (bisection to 1e-9 %).

        Raises:
            AreaRangeError: ``area`` is NaN, inf, or outside :attr:`reach`.
            ConfigError: as :attr:`reach`.
        """
        lo_area, hi_area = self.reach
        domain = (self._mapping.domain_lo, self._mapping.domain_hi)
        if not (math.isfinite(area) and lo_area <= area <= hi_area):
            raise AreaRangeError(area, lo_area, hi_area, domain)
        lo, hi = domain
        while hi - lo > 1e-9:
            mid = 0.5 * (lo + hi)
            if self.area_of_span(mid) < area:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def area_of_pct(self, pct: float) -> float:
        """Area [m^2] for ``pct`` % of :attr:`full_area` (NaN stays NaN)."""
        return pct / 100.0 * self.full_area

    def _table(self, span_pct: float) -> float:
        spans, areas = self.params.table_span, self.params.table_area
        i = min(max(bisect.bisect_right(spans, span_pct), 1), len(spans) - 1)
        s0, s1, a0, a1 = spans[i - 1], spans[i], areas[i - 1], areas[i]
        return a0 + (a1 - a0) * (span_pct - s0) / (s1 - s0)


@functools.lru_cache(maxsize=8)
def planform(params: PlanformParams, kinematics: KinematicsParams, mapping: MappingParams) -> Planform:
    """The :class:`Planform` of these parameters, built once (a node asks for it on every message).

    Raises:
        ConfigError: as :class:`Planform`.
    """
    return Planform(params, kinematics, mapping)
