"""Compressible flow through restrictions: ISO 6358 and the ideal-orifice law (docs/model.md §2.2).

All pressures are absolute [Pa]; mass flows are [kg/s]. A restriction is described by its sonic
conductance ``C`` [m^3/(s Pa)] (ISO 6358). The mass flow from port 1 to port 2 is

    mdot = C rho0 sqrt(T0 / T_up) P_up phi(P_dn / P_up)

with ``phi`` the flow function of the chosen model. When P2 > P1 the ports swap roles and the flow
is negative (reverse flow).

* ISO 6358 (:func:`iso6358_flow`): choked (r <= b), subsonic elliptic (b < r <= r_l) and a linear
  laminar branch (r > r_l) that ends at phi(1) = 0 with a finite slope, so the pressure ODE stays
  non-stiff as a muscle approaches the pressure feeding it.
* Ideal orifice (:func:`orifice_flow`, eq 2 corrected): choked below the critical ratio
  (2/(k+1))^(k/(k-1)) = 0.528, isentropic subsonic above; its slope is infinite at r -> 1.

A cross-section ``Cd A`` [m^2] converts to a conductance by the orifice link
``C = Cd A C1 / (rho0 sqrt(T0))`` (:func:`conductance_from_cda`), which makes both models carry
the same choked flow. Restrictions in series combine by ``C^-2 = sum C_i^-2``
(:func:`series_conductance`), exact for subsonic flow with a small pressure drop and within
13 % of the exact series solution of two ISO elements (b = 0.528) for any pressure ratio.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param

__all__ = ["FLOW_MODELS", "Flow", "GasParams", "Phi", "cda_from_conductance", "conductance_from_cda",
           "flow_scale", "iso6358_flow", "make_flow", "orifice_constants", "orifice_flow", "phi_of",
           "series_conductance"]

FLOW_MODELS = ("iso6358", "orifice")
"""Names of the flow functions (``ValveParams.flow_model``)."""

Phi = Callable[[float], float]
"""A flow function phi(r) of the pressure ratio r = P_dn / P_up in [0, 1]."""
Flow = Callable[[float, float, float], float]
"""``flow(C, P1, P2)``: signed mass flow [kg/s] from port 1 to port 2 through conductance C
[m^3/(s Pa)], absolute pressures [Pa]; negative when P2 > P1 (the ports swap roles)."""


@dataclass(frozen=True)
class GasParams:
    """Air properties, reference conditions and the pressure-dynamics coefficients (eq 3).

    YAML section ``plant.gas``.
    """

    R: float = param(287.0, "specific gas constant of air", unit="J/(kg K)", lo=100.0, hi=1000.0)
    k: float = param(1.4, "ratio of specific heats", lo=1.01, hi=1.67)
    T_supply: float = param(293.15, "supply (and muscle) gas temperature", unit="K", lo=200.0, hi=400.0)
    p_atm: float = param(101325.0, "atmospheric (exhaust) pressure, absolute", unit="Pa",
                         lo=5.0e4, hi=1.2e5)
    rho0: float = param(1.185, "ISO 6358 reference density (ANR)", unit="kg/m^3", lo=0.5, hi=2.0)
    T0: float = param(293.15, "ISO 6358 reference temperature (ANR)", unit="K", lo=200.0, hi=400.0)
    alpha_in: float = param(1.4, "eq 3 inflow coefficient (Richer-Hurmuzlu) [A]", lo=1.0, hi=1.67)
    alpha_out: float = param(1.0, "eq 3 outflow coefficient (Richer-Hurmuzlu) [A]", lo=1.0, hi=1.67)
    alpha: float = param(1.2, "eq 3 volume-change coefficient (Richer-Hurmuzlu) [A]", lo=1.0, hi=1.67)


def orifice_constants(gas: GasParams) -> tuple[float, float, float]:
    """Return ``(C1, C2, r_crit)`` of the ideal-orifice law for ``gas``.

    C1, C2 [s K^0.5 / m] as in docs/model.md eq 2 (0.04042 and 0.15617 for air); r_crit the critical
    pressure ratio (0.528 for k = 1.4).
    """
    k, r_gas = gas.k, gas.R
    c1 = math.sqrt(k / r_gas * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
    c2 = math.sqrt(2.0 * k / (r_gas * (k - 1.0)))
    r_crit = (2.0 / (k + 1.0)) ** (k / (k - 1.0))
    return c1, c2, r_crit


def conductance_from_cda(cda: float, gas: GasParams) -> float:
    """Sonic conductance [m^3/(s Pa)] equivalent to an orifice of effective area ``cda`` [m^2]."""
    c1, _, _ = orifice_constants(gas)
    return cda * c1 / (gas.rho0 * math.sqrt(gas.T0))


def cda_from_conductance(conductance: float, gas: GasParams) -> float:
    """Effective orifice area Cd*A [m^2] equivalent to a sonic conductance [m^3/(s Pa)]."""
    c1, _, _ = orifice_constants(gas)
    return conductance * gas.rho0 * math.sqrt(gas.T0) / c1


def series_conductance(c1: float, c2: float) -> float:
    """Conductance of two restrictions in series, ``(c1^-2 + c2^-2)^-1/2`` (0 if either is 0)."""
    if c1 <= 0.0 or c2 <= 0.0:
        return 0.0
    return c1 * c2 / math.sqrt(c1 * c1 + c2 * c2)


def _oriented(phi: Phi, scale: float) -> Flow:
    """The signed :data:`Flow` of ``phi``: the higher pressure is upstream, a reverse flow negative."""

    def flow(c: float, p1: float, p2: float) -> float:
        if p1 >= p2:
            return c * scale * p1 * phi(p2 / p1)
        return -c * scale * p2 * phi(p1 / p2)

    return flow


def iso6358_flow(b: float, m: float, r_l: float, scale: float) -> Flow:
    """ISO 6358 mass flow with critical ratio ``b``, exponent ``m`` and laminar ratio ``r_l``.

    phi(r) = 1 for r <= b; [1 - ((r - b)/(1 - b))^2]^m for b < r <= r_l; the linear laminar
    branch (1 - r)/(1 - r_l) phi(r_l) for r > r_l. ``scale`` is :func:`flow_scale`.
    """
    if not (0.0 <= b < r_l < 1.0):
        raise ConfigError("b", f"ISO 6358 needs 0 <= b < r_l < 1, got b={b:g}, r_l={r_l:g}")
    inv_span = 1.0 / (1.0 - b)
    lam = (1.0 - ((r_l - b) * inv_span) ** 2) ** m / (1.0 - r_l)
    root = m == 0.5  # the usual exponent: math.sqrt is faster than ** 0.5
    sqrt = math.sqrt

    def phi(r: float) -> float:
        if r <= b:
            return 1.0
        if r <= r_l:
            x = (r - b) * inv_span
            return sqrt(1.0 - x * x) if root else (1.0 - x * x) ** m
        return (1.0 - r) * lam

    return _oriented(phi, scale)


def orifice_flow(gas: GasParams, scale: float) -> Flow:
    """Ideal-orifice mass flow (eq 2), phi normalised to 1 when choked.

    phi(r) = 1 for r <= r_crit, else (C2/C1) r^(1/k) sqrt(1 - r^((k-1)/k)).
    """
    c1, c2, r_crit = orifice_constants(gas)
    ratio = c2 / c1
    inv_k = 1.0 / gas.k
    e = (gas.k - 1.0) / gas.k

    def phi(r: float) -> float:
        if r <= r_crit:
            return 1.0
        return ratio * r**inv_k * math.sqrt(max(0.0, 1.0 - r**e))

    return _oriented(phi, scale)


def make_flow(model: str, b: float, m: float, r_l: float, gas: GasParams) -> Flow:
    """The flow function ``model`` (one of :data:`FLOW_MODELS`) for ``gas`` at the supply temperature."""
    scale = flow_scale(gas)
    if model == "orifice":
        return orifice_flow(gas, scale)
    return iso6358_flow(b, m, r_l, scale)


def phi_of(flow: Flow, scale: float) -> Phi:
    """The flow function phi(r) of ``flow`` (built with ``scale``): phi(r) = flow(1/scale, 1, r)."""
    inv = 1.0 / scale
    return lambda r: flow(inv, 1.0, r)


def flow_scale(gas: GasParams) -> float:
    """The factor rho0 sqrt(T0 / T_supply) [kg/m^3] that turns C P phi into a mass flow."""
    return gas.rho0 * math.sqrt(gas.T0 / gas.T_supply)
