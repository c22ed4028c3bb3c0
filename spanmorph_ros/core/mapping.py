"""Avian span mapping (paper eqs 18 and 19, docs/model.md §3): span % -> tip target.

With x the span in % of the maximum semi-span:

* eq 18 (a power law, printed as "exponential"): y(x) = c x^p + d, in % of the maximum
  chord-wise tip offset; defaults c = -4e-5, p = 3.386, d = 106.5;
* eq 19: theta(x) = A sin(w x + phi), A = 91 deg, w = 0.02175 rad/%, phi = 0.8365 rad;
* tip target: x3 = x/100 X_max, y3 = y(x)/100 Y_max, theta3 = theta(x), with the [A]
  scales X_max = 700 mm (straight-wing reach) and Y_max = 160 mm (a1 - a2 + a3).

Spans outside the operating domain (default 25-75 %) raise :class:`SpanDomainError` or,
with ``out_of_domain = "clamp"``, saturate to it with ``clamped`` set; :func:`domain_span` is
that check alone (span_command's setpoints). The mapping runs no IK: :func:`span_to_joints`
chains it to :func:`~spanmorph_ros.core.kinematics.inverse` for ``spanmorph map`` only. The domain must lie
within the hard bounds 14.5-79.0 % (general-IK feasibility at Y_max = 160 mm; eq 18 reaches
0 at 79.0 %). Worked example: 50 % -> y = 83.865 %, theta3 = 85.383 deg,
(x3, y3) = (350.000, 134.185) mm. The hot path uses scalar :mod:`math` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param
from spanmorph_ros.core.kinematics import IkSolution, KinematicsParams, inverse

__all__ = ["MappingParams", "SpanDomainError", "TipTarget", "chord_pct", "domain_span", "hand_angle",
           "span_from_x3", "span_to_joints", "span_to_mode_tip", "span_to_tip"]


class SpanDomainError(ValueError):
    """A span command is not finite or lies outside the operating domain."""

    def __init__(self, span_pct: float, lo: float, hi: float) -> None:
        self.span_pct = span_pct
        self.lo = lo
        self.hi = hi
        what = "is outside the operating domain" if math.isfinite(span_pct) else "is not a finite number"
        super().__init__(f"span {span_pct:.15g} % {what}; allowed [{lo:g}, {hi:g}] % of max span")


@dataclass(frozen=True)
class MappingParams:
    """Coefficients, scales and domain of the span mapping (YAML section ``span_map``)."""

    eq18_coeff: float = param(-4e-5, "eq 18 coefficient c in y = c x^p + d", unit="%/%^p", lo=-1.0, hi=1.0)
    eq18_exponent: float = param(3.386, "eq 18 exponent p", lo=0.1, hi=10.0)
    eq18_offset: float = param(106.5, "eq 18 offset d", unit="%", lo=-200.0, hi=200.0)
    eq19_amplitude: float = param(math.radians(91.0), "eq 19 amplitude A (91 deg)", unit="rad",
                                  lo=0.0, hi=math.pi)
    eq19_omega: float = param(0.02175, "eq 19 angular rate w per % of span", unit="rad/%", lo=0.0, hi=1.0)
    eq19_phase: float = param(0.8365, "eq 19 phase phi", unit="rad", lo=-2 * math.pi, hi=2 * math.pi)
    x_max: float = param(0.700, "span scale X_max: tip x3 at 100 % span", unit="m", lo=1e-3, hi=10.0)
    y_max: float = param(0.160, "chord-wise scale Y_max: tip y3 at y = 100 %", unit="m", lo=1e-3, hi=10.0)
    domain_lo: float = param(25.0, "operating domain minimum span", unit="%", lo=0.0, hi=100.0)
    domain_hi: float = param(75.0, "operating domain maximum span", unit="%", lo=0.0, hi=100.0)
    bound_lo: float = param(14.5, "hard lower bound for domain_lo", unit="%", lo=0.0, hi=100.0)
    bound_hi: float = param(79.0, "hard upper bound for domain_hi", unit="%", lo=0.0, hi=100.0)
    out_of_domain: str = param("error", "span outside the domain: raise, or saturate and flag",
                               choices=("error", "clamp"))
    theta3_max: float = param(math.pi / 2, "theta3 cap in the linked IK modes (Table 1: 90 deg)",
                              unit="rad", lo=0.0, hi=math.pi)

    def validate(self) -> None:
        """Check bound_lo <= domain_lo < domain_hi <= bound_hi."""
        if not self.bound_lo <= self.domain_lo < self.domain_hi <= self.bound_hi:
            raise ConfigError("domain_lo", "need bound_lo <= domain_lo < domain_hi <= bound_hi, got "
                              f"{self.bound_lo:g} <= {self.domain_lo:g} < {self.domain_hi:g} "
                              f"<= {self.bound_hi:g}")


@dataclass(frozen=True)
class TipTarget:
    """Tip target for a span command: position [m], hand angle [rad] and flags.

    ``span_pct`` is the span actually mapped (saturated when ``clamped``);
    ``theta3_limited`` tells that eq 19 exceeded ``theta3_max`` and was capped.
    """

    span_pct: float
    x3: float
    y3: float
    theta3: float
    clamped: bool
    theta3_limited: bool


def chord_pct(span_pct: float, params: MappingParams) -> float:
    """Eq 18: chord-wise tip offset y [% of max y] at span x [%, >= 0]."""
    return params.eq18_coeff * math.pow(span_pct, params.eq18_exponent) + params.eq18_offset


def hand_angle(span_pct: float, params: MappingParams) -> float:
    """Eq 19: hand angle theta [rad] at span x [%]."""
    return params.eq19_amplitude * math.sin(params.eq19_omega * span_pct + params.eq19_phase)


def domain_span(span_pct: float, params: MappingParams) -> float:
    """The span [% of max span] the mapping maps for a command ``span_pct`` [%]: the domain check alone.

    ``span_pct`` itself inside the operating domain; outside it, the nearest edge with policy
    ``clamp`` (a result that differs from ``span_pct`` tells the saturation).

    Raises:
        SpanDomainError: ``span_pct`` is NaN or infinite, or outside the domain with
            policy ``error``.
    """
    lo, hi = params.domain_lo, params.domain_hi
    if not math.isfinite(span_pct) or (params.out_of_domain == "error" and not lo <= span_pct <= hi):
        raise SpanDomainError(span_pct, lo, hi)
    return min(max(span_pct, lo), hi)


def span_to_tip(span_pct: float, params: MappingParams, *, limit_theta3: bool = False) -> TipTarget:
    """Tip target for a span command [% of max span].

    ``limit_theta3`` caps theta3 at ``params.theta3_max`` (used by the linked IK modes).

    Raises:
        SpanDomainError: see :func:`domain_span`.
    """
    x = domain_span(span_pct, params)
    theta3 = hand_angle(x, params)
    theta3_limited = limit_theta3 and theta3 > params.theta3_max
    return TipTarget(
        span_pct=x,
        x3=x / 100.0 * params.x_max,
        y3=chord_pct(x, params) / 100.0 * params.y_max,
        theta3=params.theta3_max if theta3_limited else theta3,
        clamped=x != span_pct,
        theta3_limited=theta3_limited,
    )


def span_to_mode_tip(span_pct: float, params: MappingParams, ik_mode: str) -> TipTarget:
    """Tip target for a span command [%] as IK mode ``ik_mode`` takes it: theta3 capped in the linked modes.

    Raises:
        SpanDomainError: see :func:`domain_span`.
    """
    return span_to_tip(span_pct, params, limit_theta3=ik_mode != "general_3r")


def span_from_x3(x3: float, params: MappingParams) -> float:
    """Measured span [% of max span] from the tip position x3 [m] (inverse of the x scale)."""
    return x3 / params.x_max * 100.0


def span_to_joints(span_pct: float, mapping: MappingParams,
                   kinematics: KinematicsParams) -> tuple[TipTarget, IkSolution]:
    """Span command [%] -> tip target (:func:`span_to_mode_tip`) -> joint angles (``spanmorph map``).

    Raises:
        SpanDomainError: see :func:`domain_span`.
        spanmorph_ros.core.kinematics.UnreachableError: see :func:`~spanmorph_ros.core.kinematics.inverse`.
    """
    target = span_to_mode_tip(span_pct, mapping, kinematics.ik_mode)
    return target, inverse(target.x3, target.y3, target.theta3, kinematics)
