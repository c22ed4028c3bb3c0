"""Antagonistic joint: one MPYE valve, two lines, two muscles and a rigid link (docs/model.md §2.4).

Joint coordinate q = theta - theta_c, theta_c the middle of the end stops ``range``. Muscle A pulls
toward the upper stop, B toward the lower one:

    L_A = L_n - r q,  L_B = L_n + r q,  L_n = L0 (1 - eps_n)      (bell crank: r sin q, arm r cos q)
    J q'' + b q' = arm (F_A - F_B) - tau_ext + tau_stop(q, q')
    P' = (R T_s / V) (alpha_in mdot_in - alpha_out mdot_out) - alpha P V' / V     (eq 3, per muscle)
    u_v' = (u_dac - u_v) / tau_v                                                   (spool lag)

with V = V_fluid + V_dead. Each muscle's line joins the valve at one port, where the valve's
feed path (supply->port) and vent path (port->exhaust) meet. The line is in series with their
parallel combination: both paths are scaled by kappa = series(C_feed + C_vent, C_line) /
(C_feed + C_vent) (:func:`gas.series_conductance`). This keeps the port's total conductance exact
under the series law and keeps the split the valve sets, so the leak of a closed path drains the
port rather than the muscle (a muscle fed through an open path still reaches the supply).
tau_stop is a unilateral spring-damper beyond each stop (it pushes, never pulls). The state is
``(q, q', P_A, P_B, u_v)``, pressures absolute [Pa].

The joints of the rig are mechanically independent (docs/model.md: PAM torques dwarf inertial ones;
J lumps the outboard links) and share an ideal supply, so each joint integrates on its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param, section
from spanmorph_ros.core.plant.gas import GasParams, conductance_from_cda, make_flow, series_conductance
from spanmorph_ros.core.plant.pam import PAM_TYPES, Muscle, PamParams
from spanmorph_ros.core.plant.valve import LineParams, Valve, ValveParams

__all__ = ["LIMITS", "ElbowParams", "JointModel", "JointParams", "JointRhs"]

LIMITS = ("min", "max")
"""Which end stop a joint starts at (``JointParams.initial_limit``)."""

JointRhs = Callable[[float, float, float, float, float, float],
                    tuple[float, float, float, float, float, float, float]]
"""``rhs(q, qd, p_a, p_b, u_v, u_dac) -> (q', qd', p_a', p_b', u_v', dqdd/dq, dqdd/dqd)``.

The last two entries are the stiff parts of the Jacobian: end-stop stiffness and the damping of
the friction, the end stop and b (all [1/s^2] and [1/s]); the spool lag -1/tau_v is constant.
"""


@dataclass(frozen=True)
class JointParams:
    """One actuated joint. Defaults: the shoulder (YAML section ``plant.shoulder``).

    Sizing [A]: r = s L0 / range and eps_n = s / 2 with stroke s = 0.28, so each muscle works over
    eps in [0, 0.28] (never stretched beyond L0) and the stops lie just beyond the free
    contraction at p_max (26.9 %): the muscles, not the stops, limit the travel, which is why the
    deflection grows with the supply pressure (paper Fig 5). Shoulder: 53.5 mm for 90 deg.
    J, b are placeholders [A].
    """

    pam_type: str = param("dmsp20", "muscle type of the pair", choices=PAM_TYPES)
    range: tuple[float, ...] = param((0.0, math.pi / 2), "end stops [min, max] of theta (Table 1: "
                                     "shoulder 0-90 deg)", unit="rad", lo=-math.pi, hi=2 * math.pi)
    radius: float = param(0.0535, "pulley radius r (bell crank: crank length)", unit="m", lo=1e-3, hi=1.0)
    bell_crank: bool = param(False, "bell crank: muscle travel r sin q, moment arm r cos q [A]")
    eps_n: float = param(0.14, "muscle contraction at mid-range eps_n (half the stroke)", lo=-0.05, hi=0.3)
    inertia: float = param(0.02, "moment of inertia J about the joint (placeholder) [A]",
                           unit="kg m^2", lo=1e-6, hi=100.0)
    damping: float = param(0.05, "viscous joint damping b (placeholder) [A]", unit="N m s/rad",
                           lo=0.0, hi=1000.0)
    stop_stiffness: float = param(2000.0, "end-stop spring stiffness [A]", unit="N m/rad", lo=1.0, hi=1e6)
    stop_damping: float = param(10.0, "end-stop damping [A]", unit="N m s/rad", lo=0.0, hi=1e4)
    tau_ext: float = param(0.0, "constant external torque (positive opposes muscle A)", unit="N m",
                           lo=-1000.0, hi=1000.0)
    initial_limit: str = param("min", "end stop the joint starts at; the muscle pulling toward it is "
                               "retracted (paper: negative-side PAM retracted)", choices=LIMITS)
    initial_fill: float = param(1.0, "gauge pressure of the retracted muscle at start, as a fraction "
                                "of the supply [A]", lo=0.0, hi=1.0)
    valve: ValveParams = section(ValveParams, "MPYE valve of this pair")
    line: LineParams = section(LineParams, "lines from the valve to muscles A and B")

    def validate(self) -> None:
        """Check the end stops."""
        if len(self.range) != 2 or not self.range[0] < self.range[1]:
            raise ConfigError("range", f"expected [min, max] with min < max, got {list(self.range)}")
        if self.bell_crank and not self.range[1] - self.range[0] < math.pi:
            raise ConfigError("range", "a bell crank needs a range below 180 deg (pi rad)")


@dataclass(frozen=True)
class ElbowParams(JointParams):
    """Elbow defaults (YAML section ``plant.elbow``): DMSP-10 pair, 110 deg actuated range.

    The window 60-170 deg (inside Table 1's 0-180) covers the elbow flexion the coupled IK needs
    over the hard span bounds 14.5-79 % (about 78-160 deg) with margin [A]; r = 43.8 mm (stroke
    0.28 over 110 deg, as for the shoulder).
    """

    pam_type: str = param("dmsp10", "muscle type of the pair", choices=PAM_TYPES)
    range: tuple[float, ...] = param((math.radians(60.0), math.radians(170.0)),
                                     "end stops [min, max] of theta (110 deg actuated) [A]", unit="rad",
                                     lo=-math.pi, hi=2 * math.pi)
    radius: float = param(0.0438, "pulley radius r (bell crank: crank length)", unit="m", lo=1e-3, hi=1.0)
    inertia: float = param(0.005, "moment of inertia J about the joint (placeholder) [A]",
                           unit="kg m^2", lo=1e-6, hi=100.0)


class JointModel:
    """The right-hand side and initial state of one joint, built from validated parameters."""

    def __init__(self, name: str, params: JointParams, pam: PamParams, gas: GasParams,
                 supply_gauge: float) -> None:
        """Build the joint ``name``; ``supply_gauge`` [Pa] is the supply pressure above atmosphere.

        Raises:
            ConfigError: the muscles would leave their modelled range over the joint's travel.
        """
        self.name = name
        self.params = params
        self.pam = pam
        self.gas = gas
        self.supply_gauge = supply_gauge
        self.theta_c = 0.5 * (params.range[0] + params.range[1])
        self.q_lo = params.range[0] - self.theta_c
        self.q_hi = params.range[1] - self.theta_c
        self.muscle = Muscle(pam)
        self.valve = Valve(params.valve)
        self.L_n = pam.L0 * (1.0 - params.eps_n)
        self._check_travel()
        self.rhs: JointRhs = self._make_rhs()

    def lengths(self, q: float) -> tuple[float, float]:
        """Muscle lengths (L_A, L_B) [m] at joint coordinate ``q`` [rad]."""
        x = self.params.radius * (math.sin(q) if self.params.bell_crank else q)
        return self.L_n - x, self.L_n + x

    def _check_travel(self) -> None:
        L0 = self.pam.L0
        eps_max = (1.0 - 1.0 / (math.sqrt(3.0) * math.cos(self.pam.alpha0))) / self.pam.k_e
        for q in (self.q_lo, self.q_hi):
            for L in self.lengths(q):
                eps = (L0 - L) / L0
                if not -0.05 <= eps < eps_max:
                    raise ConfigError("radius", f"{self.name}: muscle contraction {eps:.3f} at the "
                                      f"end stop q={q:+.3f} rad leaves the modelled range "
                                      f"[-0.05, {eps_max:.3f}); reduce radius or range, or adjust eps_n")
                try:
                    self.muscle.bladder_force(L)
                except ValueError as exc:
                    raise ConfigError("radius", f"{self.name}: {exc}") from None
                if self.muscle.volume(L) <= 0.0:
                    raise ConfigError("radius", f"{self.name}: muscle volume vanishes at q={q:+.3f} rad")

    def pressure_rate_bound(self) -> float:
        """Upper bound [1/s] of |dP'/dP| of either muscle: fully open valve, smallest volume.

        The slope of the flow function is probed numerically on a grid of r in [0, 1], so the bound
        holds for ISO 6358 with any (b, m, r_l); the orifice law's slope is unbounded as r -> 1,
        which the grid cannot show (PlantParams.validate rejects it for rosenbrock2).
        """
        v, line, gas = self.params.valve, self.params.line, self.gas
        flow = make_flow(v.flow_model, v.b, v.m, v.r_l, gas)
        n = 4000
        slope = max(flow(1.0, 1.0, i / n) - flow(1.0, 1.0, (i + 1) / n) for i in range(n)) * n
        c_path = series_conductance(v.conductance, conductance_from_cda(max(line.cda_a, line.cda_b), gas))
        lengths = [L for q in (self.q_lo, self.q_hi) for L in self.lengths(q)]
        v_min = min(self.muscle.volume(L) for L in lengths) + min(line.dead_volume_a, line.dead_volume_b)
        return gas.alpha_in * gas.R * gas.T_supply * c_path * slope / v_min

    def initial_state(self) -> list[float]:
        """Initial ``[q, q', P_A, P_B, u_v]``: at the ``initial_limit`` stop, that side's muscle filled."""
        p = self.params
        p_atm = self.gas.p_atm
        p_fill = p_atm + p.initial_fill * self.supply_gauge
        if p.initial_limit == "min":
            return [self.q_lo, 0.0, p_atm, p_fill, p.valve.u_initial]
        return [self.q_hi, 0.0, p_fill, p_atm, p.valve.u_initial]

    def _make_rhs(self) -> JointRhs:
        # Everything is bound to closure variables: this function runs ~10^5 times per simulated
        # minute, and attribute lookups would cost more than the arithmetic.
        p, gas = self.params, self.gas
        evaluate = self.muscle.evaluate
        conductances = self.valve.conductances
        v = p.valve
        flow = make_flow(v.flow_model, v.b, v.m, v.r_l, gas)
        c_line_a = conductance_from_cda(p.line.cda_a, gas)
        c_line_b = conductance_from_cda(p.line.cda_b, gas)
        c_line_a2, c_line_b2 = c_line_a * c_line_a, c_line_b * c_line_b
        v_dead_a, v_dead_b = p.line.dead_volume_a, p.line.dead_volume_b
        p_atm = gas.p_atm
        p_s = p_atm + self.supply_gauge
        rt = gas.R * gas.T_supply
        a_in, a_out, a_vol = gas.alpha_in, gas.alpha_out, gas.alpha
        r, L_n, bell = p.radius, self.L_n, p.bell_crank
        inv_j, b, tau_ext = 1.0 / p.inertia, p.damping, p.tau_ext
        k_stop, c_stop = p.stop_stiffness, p.stop_damping
        q_lo, q_hi = self.q_lo, self.q_hi
        inv_tau = 1.0 / v.tau
        c_ex = conductance_from_cda(v.exhaust_cda, gas) if v.exhaust_cda > 0.0 else math.inf
        c_ex2 = c_ex * c_ex

        def rhs(q: float, qd: float, pa: float, pb: float, uv: float, ud: float
                ) -> tuple[float, float, float, float, float, float, float]:
            if bell:
                x = r * math.sin(q)
                arm = r * math.cos(q)
            else:
                x = r * q
                arm = r
            ld = arm * qd
            fa, dfa, va, dva = evaluate(L_n - x, -ld, pa - p_atm)
            fb, dfb, vb, dvb = evaluate(L_n + x, ld, pb - p_atm)
            c_sa, c_ae, c_sb, c_be = conductances(uv)
            if c_ex < math.inf:
                c_ae = c_ae * c_ex / math.sqrt(c_ae * c_ae + c_ex2)
                c_be = c_be * c_ex / math.sqrt(c_be * c_be + c_ex2)
            port = c_sa + c_ae
            ka = c_line_a / math.sqrt(port * port + c_line_a2)
            port = c_sb + c_be
            kb = c_line_b / math.sqrt(port * port + c_line_b2)
            m_sa = flow(c_sa * ka, p_s, pa)
            m_ae = flow(c_ae * ka, pa, p_atm)
            m_sb = flow(c_sb * kb, p_s, pb)
            m_be = flow(c_be * kb, pb, p_atm)
            wa = (a_in if m_sa > 0.0 else a_out) * m_sa - (a_out if m_ae > 0.0 else a_in) * m_ae
            wb = (a_in if m_sb > 0.0 else a_out) * m_sb - (a_out if m_be > 0.0 else a_in) * m_be
            va += v_dead_a
            vb += v_dead_b
            dpa = (rt * wa + a_vol * pa * dva * ld) / va
            dpb = (rt * wb - a_vol * pb * dvb * ld) / vb
            tau = arm * (fa - fb) - b * qd - tau_ext
            damp = b + arm * arm * (dfa + dfb)
            stiff = 0.0
            if q < q_lo:
                t_stop = k_stop * (q_lo - q) - c_stop * qd
                if t_stop > 0.0:
                    tau += t_stop
                    stiff = k_stop
                    damp += c_stop
            elif q > q_hi:
                t_stop = k_stop * (q - q_hi) + c_stop * qd
                if t_stop > 0.0:
                    tau -= t_stop
                    stiff = k_stop
                    damp += c_stop
            return qd, tau * inv_j, dpa, dpb, (ud - uv) * inv_tau, -stiff * inv_j, -damp * inv_j

        return rhs
