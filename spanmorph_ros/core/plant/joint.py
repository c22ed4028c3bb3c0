"""Antagonistic joint: one MPYE valve, two lines, two muscles and a rigid link (docs/model.md §2.4).

Joint coordinate q = theta - theta_c, theta_c the middle of the end stops ``range``. Muscle A pulls
toward the upper stop, B toward the lower one; ``mounted_lengths`` (L_mA, L_mB) are their lengths
at the mounting angle q_n = ``neutral_offset``, as measured on the rig (a muscle mounted longer than
L0 is pre-tensioned):

    L_A = L_mA - r d,  L_B = L_mB + r d,  d = q - q_n      (bell crank: r sin d, arm r cos d)
    J q'' + b q' = arm (F_A - F_B) - tau_ext - k_l (theta - theta_l) + tau_stop(q, q')
    P' = (R T_s / V) (alpha_in mdot_in - alpha_out mdot_out) - alpha P V' / V     (eq 3, per muscle)
    u_v' = (u_dac - u_v) / tau_v                                                   (spool lag)

with V = V_fluid + V_dead and k_l, theta_l an optional spring load. Each muscle's line joins the
valve at one port, where the valve's feed path (supply->port) and vent path (port->exhaust) meet.
The line is in series with their parallel combination: both paths are scaled by kappa =
series(C_feed + C_vent, C_line) / (C_feed + C_vent) (:func:`gas.series_conductance`). This keeps
the port's total conductance exact under the series law and keeps the split the valve sets, so
the leak of a closed path drains the port rather than the muscle (a muscle fed through an open
path still reaches the supply). A vented muscle empties down to the valve's
``residual_pressure``.

tau_stop is a unilateral spring-damper beyond each limit of travel (it pushes, never pulls). A limit
is the end stop, or the braid lock where it comes first: the angle at which the antagonist is
stretched to its muscle type's ``stretch_limit``. The state is ``(q, q', P_A, P_B, u_v)``,
pressures absolute [Pa].

The joints of the rig are mechanically independent (docs/model.md: PAM torques dwarf inertial ones;
J lumps the outboard links) and share a supply (:mod:`spanmorph_ros.core.plant.rig` sets its
pressure, :meth:`JointModel.set_supply`), so each joint integrates on its own.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param, section
from spanmorph_ros.core.plant.gas import GasParams, conductance_from_cda, make_flow, series_conductance
from spanmorph_ros.core.plant.pam import PAM_TYPES, Muscle, PamParams
from spanmorph_ros.core.plant.valve import LineParams, Valve, ValveParams

__all__ = ["LIMITS", "STROKE", "ElbowParams", "JointModel", "JointParams", "JointRhs", "sizing_rule"]

LIMITS = ("min", "max")
"""Which end stop a joint starts at (``JointParams.initial_limit``)."""
STROKE = 0.28
"""Contraction each muscle was sized to work over (:func:`sizing_rule`)."""


def sizing_rule(L0: float, travel: float, stroke: float = STROKE) -> tuple[float, float]:
    """The design rule the joints were sized by: ``(radius [m], mounted length [m])``.

    Each muscle of rest length ``L0`` [m] is to contract over [0, ``stroke``] across ``travel``
    [rad]: r = stroke L0 / travel, mounted at L0 (1 - stroke / 2). It assumes the antagonist does
    not resist; the built rig's radius and mounted lengths are measurements (JointParams).
    """
    return stroke * L0 / travel, L0 * (1.0 - stroke / 2.0)


@functools.lru_cache(maxsize=64)
def _flow_slope(model: str, b: float, m: float, r_l: float, gas: GasParams) -> float:
    """Largest slope of the flow function at unit conductance and pressure, probed on 4000 ratios
    (cached: a calibration builds the rig hundreds of times with the same valve law)."""
    flow = make_flow(model, b, m, r_l, gas)
    n = 4000
    return max(flow(1.0, 1.0, i / n) - flow(1.0, 1.0, (i + 1) / n) for i in range(n)) * n


JointRhs = Callable[[float, float, float, float, float, float],
                    tuple[float, float, float, float, float, float, float]]
"""``rhs(q, qd, p_a, p_b, u_v, u_dac) -> (q', qd', p_a', p_b', u_v', dqdd/dq, dqdd/dqd)``.

The last two entries are the stiff parts of the Jacobian: the stiffness of the stops and the load
spring, and the damping of the friction, the stop and b (all [1/s^2] and [1/s]); the spool lag
-1/tau_v is constant.
"""


@dataclass(frozen=True)
class JointParams:
    """One actuated joint. Defaults: the shoulder (YAML section ``plant.shoulder``).

    Defaults: the 6 bar rig as calibrated to the paper (docs/plant.md, "Calibration to the paper"):
    the designed 53.5 mm crank (:func:`sizing_rule`'s radius for 90 deg), both DMSP-20 muscles
    mounted 4.5 mm pre-stretched at 59.4 deg, the coupled IK's shoulder angle at 50 % span [A].
    J, b are placeholders [A].
    """

    pam_type: str = param("dmsp20", "muscle type of the pair", choices=PAM_TYPES)
    range: tuple[float, ...] = param((0.0, math.pi / 2), "end stops [min, max] of theta (Table 1: "
                                     "shoulder 0-90 deg)", unit="rad", lo=-math.pi, hi=2 * math.pi)
    radius: float = param(0.0535, "pulley radius r (bell crank: crank length), measured", unit="m",
                          lo=1e-3, hi=1.0)
    bell_crank: bool = param(False, "bell crank: muscle travel r sin q, moment arm r cos q [A]")
    mounted_lengths: tuple[float, ...] = param((0.3045, 0.3045), "lengths [L_A, L_B] of the two muscles "
                                               "at the mounting angle, measured (longer than L0: "
                                               "pre-tensioned)", unit="m", lo=0.01, hi=3.0)
    neutral_offset: float = param(0.2513, "mounting angle q_n: the joint angle, from mid-range theta_c, "
                                  "at which the muscles have their mounted lengths", unit="rad",
                                  lo=-math.pi / 2, hi=math.pi / 2)
    inertia: float = param(0.02, "moment of inertia J about the joint (placeholder) [A]",
                           unit="kg m^2", lo=1e-6, hi=100.0)
    damping: float = param(0.05, "viscous joint damping b (placeholder) [A]", unit="N m s/rad",
                           lo=0.0, hi=1000.0)
    stop_stiffness: float = param(2000.0, "end-stop spring stiffness [A]", unit="N m/rad", lo=1.0, hi=1e6)
    stop_damping: float = param(10.0, "end-stop damping [A]", unit="N m s/rad", lo=0.0, hi=1e4)
    tau_ext: float = param(0.0, "constant external torque (positive opposes muscle A)", unit="N m",
                           lo=-1000.0, hi=1000.0)
    load_stiffness: float = param(0.0, "stiffness k_l of a spring load on the joint [A]", unit="N m/rad",
                                  lo=0.0, hi=1e4)
    load_neutral: float = param(0.0, "angle theta_l at which the spring load is relaxed", unit="rad",
                                lo=-math.pi, hi=2 * math.pi)
    initial_limit: str = param("min", "end stop the joint starts at; the muscle pulling toward it is "
                               "retracted (paper: negative-side PAM retracted)", choices=LIMITS)
    initial_fill: float = param(1.0, "gauge pressure of the retracted muscle at start, as a fraction "
                                "of the supply [A]", lo=0.0, hi=1.0)
    valve: ValveParams = section(ValveParams, "MPYE valve of this pair")
    line: LineParams = section(LineParams, "lines from the valve to muscles A and B")

    def validate(self) -> None:
        """Check the end stops and that both mounted lengths are given."""
        if len(self.mounted_lengths) != 2:
            raise ConfigError("mounted_lengths", f"expected [L_A, L_B], got {list(self.mounted_lengths)}")
        if len(self.range) != 2 or not self.range[0] < self.range[1]:
            raise ConfigError("range", f"expected [min, max] with min < max, got {list(self.range)}")
        if self.bell_crank and not self.range[1] - self.range[0] < math.pi:
            raise ConfigError("range", "a bell crank needs a range below 180 deg (pi rad)")


@dataclass(frozen=True)
class ElbowParams(JointParams):
    """Elbow defaults (YAML section ``plant.elbow``): DMSP-10 pair, 110 deg actuated range.

    The window 60-170 deg (inside Table 1's 0-180) covers the elbow flexion the coupled IK needs
    over the hard span bounds 14.5-79 % (about 78-160 deg) with margin [A]. Calibrated (docs/plant.md):
    a 37.2 mm crank, the DMSP-10 muscles mounted taut (at L0) at 120.3 deg, the coupled IK's elbow
    angle at 50 % span [A].
    """

    pam_type: str = param("dmsp10", "muscle type of the pair", choices=PAM_TYPES)
    range: tuple[float, ...] = param((math.radians(60.0), math.radians(170.0)),
                                     "end stops [min, max] of theta (110 deg actuated) [A]", unit="rad",
                                     lo=-math.pi, hi=2 * math.pi)
    radius: float = param(0.0372, "pulley radius r (bell crank: crank length), measured", unit="m",
                          lo=1e-3, hi=1.0)
    mounted_lengths: tuple[float, ...] = param((0.300, 0.300), "lengths [L_A, L_B] of the two muscles "
                                               "at the mounting angle, measured (longer than L0: "
                                               "pre-tensioned)", unit="m", lo=0.01, hi=3.0)
    neutral_offset: float = param(0.0925, "mounting angle q_n: the joint angle, from mid-range theta_c, "
                                  "at which the muscles have their mounted lengths", unit="rad",
                                  lo=-math.pi / 2, hi=math.pi / 2)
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
        self.muscle = Muscle(pam)
        self.valve = Valve(params.valve)
        self.L_mount = (params.mounted_lengths[0], params.mounted_lengths[1])
        self.q_lo, self.q_hi = self._limits()
        self._check_travel()
        self._supply = [gas.p_atm + supply_gauge]  # read by rhs; set_supply changes it
        self.rhs: JointRhs = self._make_rhs()

    def lengths(self, q: float) -> tuple[float, float]:
        """Muscle lengths (L_A, L_B) [m] at joint coordinate ``q`` [rad]."""
        d = q - self.params.neutral_offset
        x = self.params.radius * (math.sin(d) if self.params.bell_crank else d)
        return self.L_mount[0] - x, self.L_mount[1] + x

    def _limits(self) -> tuple[float, float]:
        """The limits of travel (q_lo, q_hi) [rad]: the end stops, or the braid lock where it comes first.

        Raises:
            ConfigError: the mounting stretches a muscle beyond its ``stretch_limit`` at the mounting angle.
        """
        p = self.params
        lock = self.pam.L0 * (1.0 + self.pam.stretch_limit)
        x_lo, x_hi = self.L_mount[0] - lock, lock - self.L_mount[1]  # A (B) at the lock
        if not x_lo < 0.0 < x_hi:
            raise ConfigError("mounted_lengths", f"{self.name}: a muscle mounted at {max(self.L_mount):g} m "
                              f"is stretched beyond its stretch_limit ({lock:g} m) at the mounting angle")

        def angle(x: float) -> float:
            s = x / p.radius
            if not p.bell_crank:
                return s
            return math.copysign(math.pi, s) if abs(s) >= 1.0 else math.asin(s)

        q_n = p.neutral_offset
        lo = max(p.range[0] - self.theta_c, q_n + angle(x_lo))
        hi = min(p.range[1] - self.theta_c, q_n + angle(x_hi))
        if not lo < hi:
            raise ConfigError("neutral_offset", f"{self.name}: the mounting angle leaves no travel inside "
                              "the end stops")
        return lo, hi

    def _check_travel(self) -> None:
        L0 = self.pam.L0
        eps_max = (1.0 - 1.0 / (math.sqrt(3.0) * math.cos(self.pam.alpha0))) / self.pam.k_e
        eps_min = -self.pam.stretch_limit - 1e-9
        for q in (self.q_lo, self.q_hi):
            for L in self.lengths(q):
                eps = (L0 - L) / L0
                if not eps_min <= eps < eps_max:
                    raise ConfigError("radius", f"{self.name}: muscle contraction {eps:.3f} at the "
                                      f"limit q={q:+.3f} rad leaves the modelled range "
                                      f"[{eps_min:.3f}, {eps_max:.3f}); reduce radius or range, or "
                                      "adjust mounted_lengths")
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
        slope = _flow_slope(v.flow_model, v.b, v.m, v.r_l, gas)
        c_path = series_conductance(v.conductance, conductance_from_cda(max(line.cda_a, line.cda_b), gas))
        lengths = [L for q in (self.q_lo, self.q_hi) for L in self.lengths(q)]
        v_min = min(self.muscle.volume(L) for L in lengths) + min(line.dead_volume_a, line.dead_volume_b)
        return gas.alpha_in * gas.R * gas.T_supply * c_path * slope / v_min

    @property
    def supply(self) -> float:
        """The absolute pressure [Pa] the valve feeds from now."""
        return self._supply[0]

    def set_supply(self, supply_gauge: float) -> None:
        """Set the supply pressure [Pa gauge] the valve feeds from, from the next evaluation on."""
        self._supply[0] = self.gas.p_atm + supply_gauge

    def static_torque(self, q: float, p_a: float, p_b: float) -> float:
        """Torque [N m] of the two muscles on the joint at rest at ``q`` [rad], gauge pressures [Pa]."""
        p = self.params
        arm = p.radius * math.cos(q - p.neutral_offset) if p.bell_crank else p.radius
        la, lb = self.lengths(q)
        return arm * (self.muscle.static_force(la, p_a) - self.muscle.static_force(lb, p_b))

    def initial_state(self) -> list[float]:
        """Initial ``[q, q', P_A, P_B, u_v]``: at rest at the ``initial_limit`` end, its muscle filled.

        The joint rests on that limit, or short of it where the stretched antagonist balances the
        filled muscle first (a pre-tensioned pair; found by bisection). It is the rest of the muscles:
        a load (``tau_ext``, the spring) acts from t = 0.
        """
        p = self.params
        p_atm = self.gas.p_atm
        fill = p.initial_fill * self.supply_gauge
        at_min = p.initial_limit == "min"
        pressures = (0.0, fill) if at_min else (fill, 0.0)
        sign = 1.0 if at_min else -1.0  # the torque pointing away from the starting limit
        lo, hi = (self.q_lo, self.q_hi) if at_min else (self.q_hi, self.q_lo)
        if sign * self.static_torque(lo, *pressures) > 0.0:
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if sign * self.static_torque(mid, *pressures) > 0.0 else (lo, mid)
        return [lo, 0.0, p_atm + pressures[0], p_atm + pressures[1], p.valve.u_initial]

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
        supply = self._supply
        rt = gas.R * gas.T_supply
        a_in, a_out, a_vol = gas.alpha_in, gas.alpha_out, gas.alpha
        r, (l_ma, l_mb), bell, q_n = p.radius, self.L_mount, p.bell_crank, p.neutral_offset
        inv_j, b, tau_ext = 1.0 / p.inertia, p.damping, p.tau_ext
        k_load, q_load = p.load_stiffness, p.load_neutral - self.theta_c
        k_stop, c_stop = p.stop_stiffness, p.stop_damping
        q_lo, q_hi = self.q_lo, self.q_hi
        inv_tau = 1.0 / v.tau
        c_ex = conductance_from_cda(v.exhaust_cda, gas) if v.exhaust_cda > 0.0 else math.inf
        c_ex2 = c_ex * c_ex
        p_vent = p_atm + v.residual_pressure
        check = v.residual_pressure > 0.0

        def rhs(q: float, qd: float, pa: float, pb: float, uv: float, ud: float
                ) -> tuple[float, float, float, float, float, float, float]:
            if bell:
                x = r * math.sin(q - q_n)
                arm = r * math.cos(q - q_n)
            else:
                x = r * (q - q_n)
                arm = r
            ld = arm * qd
            fa, dfa, va, dva = evaluate(l_ma - x, -ld, pa - p_atm)
            fb, dfb, vb, dvb = evaluate(l_mb + x, ld, pb - p_atm)
            p_s = supply[0]
            c_sa, c_ae, c_sb, c_be = conductances(uv)
            if c_ex < math.inf:
                c_ae = c_ae * c_ex / math.sqrt(c_ae * c_ae + c_ex2)
                c_be = c_be * c_ex / math.sqrt(c_be * c_be + c_ex2)
            port = c_sa + c_ae
            ka = c_line_a / math.sqrt(port * port + c_line_a2)
            port = c_sb + c_be
            kb = c_line_b / math.sqrt(port * port + c_line_b2)
            m_sa = flow(c_sa * ka, p_s, pa)
            m_ae = flow(c_ae * ka, pa, p_vent)
            m_sb = flow(c_sb * kb, p_s, pb)
            m_be = flow(c_be * kb, pb, p_vent)
            if check:
                m_ae = m_ae if m_ae > 0.0 else 0.0
                m_be = m_be if m_be > 0.0 else 0.0
            wa = (a_in if m_sa > 0.0 else a_out) * m_sa - (a_out if m_ae > 0.0 else a_in) * m_ae
            wb = (a_in if m_sb > 0.0 else a_out) * m_sb - (a_out if m_be > 0.0 else a_in) * m_be
            va += v_dead_a
            vb += v_dead_b
            dpa = (rt * wa + a_vol * pa * dva * ld) / va
            dpb = (rt * wb - a_vol * pb * dvb * ld) / vb
            tau = arm * (fa - fb) - b * qd - tau_ext - k_load * (q - q_load)
            damp = b + arm * arm * (dfa + dfb)
            stiff = k_load
            if q < q_lo:
                t_stop = k_stop * (q_lo - q) - c_stop * qd
                if t_stop > 0.0:
                    tau += t_stop
                    stiff += k_stop
                    damp += c_stop
            elif q > q_hi:
                t_stop = k_stop * (q - q_hi) + c_stop * qd
                if t_stop > 0.0:
                    tau -= t_stop
                    stiff += k_stop
                    damp += c_stop
            return qd, tau * inv_j, dpa, dpb, (ud - uv) * inv_tau, -stiff * inv_j, -damp * inv_j

        return rhs
