"""The joint model and its ROS2 stepper compiled with numba: the plant fast enough to calibrate.

The same equations as :meth:`spanmorph_ros.core.plant.joint.JointModel.rhs` (with
:class:`~spanmorph_ros.core.plant.pam.Muscle`, :class:`~spanmorph_ros.core.plant.valve.Valve` and the
ISO 6358 flow of :mod:`spanmorph_ros.core.plant.gas`) and the same W-method as
:class:`~spanmorph_ros.core.plant.integrate.Rosenbrock2`, over a flat vector of a joint's constants
(:func:`pack`) so that numba compiles them to machine code. The pure-Python model stays the
reference: test_plant_compiled holds the two equal. Only the ``iso6358`` flow model is compiled
(PlantParams.validate refuses the orifice law for both fixed-step methods).

* :func:`advance`: one held-command interval, as ``Rosenbrock2.advance`` (one call per joint per
  control period: :class:`CompiledRosenbrock2`);
* :func:`run_joint`: many periods of one joint in one call (``Rig.simulate``), n held commands
  [V] and the supply per period.

Compiled once per machine (a few seconds) and cached beside this file or in numba's user cache.
Where the Python model raises ValueError (a muscle length outside its geometry) the compiled one
returns NaN, which the rig reports as an IntegrationError.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

from spanmorph_ros.core.plant.gas import conductance_from_cda, flow_scale

if TYPE_CHECKING:
    from spanmorph_ros.core.plant.joint import JointModel

__all__ = ["CompiledRosenbrock2", "advance", "pack", "run_joint"]

# Indices into a joint's constants (pack). Muscle (both muscles of a pair are one type):
(_L0, _B2, _K_VOL, _K_R2, _V_WALL, _L0_WALL, _INV_L0_2, _INV_RM, _INV_TB0, _C10X2, _C01X2, _BLADDER,
 _AREA, _G1, _G0, _KE_L0, _K_SLEEVE, _K_F, _INV_V_EPS, _K_STRETCH, _INV_L0,
 # valve:
 _SIGMA, _U_CENTRE, _S_DB, _INV_WIDTH, _C_LEAK, _C_GAIN,
 # ISO 6358 flow:
 _FB, _FM, _FRL, _INV_SPAN, _LAM, _ROOT, _SCALE,
 # joint:
 _C_LA, _C_LB, _V_DEAD_A, _V_DEAD_B, _P_ATM, _RT, _A_IN, _A_OUT, _A_VOL, _R, _L_MA, _L_MB, _BELL,
 _Q_N, _INV_J, _DAMP, _TAU_EXT, _K_LOAD, _Q_LOAD, _K_STOP, _C_STOP, _Q_LO, _Q_HI, _INV_TAU, _C_EX,
 _P_VENT, _CHECK, _SIZE) = range(62)

_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


def pack(model: JointModel) -> np.ndarray:
    """The constants of the joint ``model`` as the vector the compiled functions read.

    The flow is ISO 6358's (PlantParams.validate refuses the orifice law for the fixed-step methods).
    """
    p, gas, pam, muscle = model.params, model.gas, model.pam, model.muscle
    v = p.valve
    k = np.zeros(_SIZE)
    r0 = pam.D0 / 2.0
    wall = r0 * r0 - (r0 - pam.t_b0) ** 2
    k[_L0], k[_B2] = pam.L0, muscle.B * muscle.B
    k[_K_VOL] = 1.0 / (4.0 * math.pi * muscle.N**2)
    k[_K_R2] = 1.0 / (2.0 * math.pi * muscle.N) ** 2
    k[_V_WALL], k[_L0_WALL] = muscle.V_wall, pam.L0 * wall
    k[_INV_L0_2], k[_INV_L0] = 1.0 / pam.L0**2, 1.0 / pam.L0
    k[_INV_RM], k[_INV_TB0] = 1.0 / (r0 - pam.t_b0 / 2.0), 1.0 / pam.t_b0
    k[_C10X2], k[_C01X2] = 2.0 * pam.C10, 2.0 * pam.C01
    k[_BLADDER] = float(pam.bladder and (pam.C10 > 0.0 or pam.C01 > 0.0))
    k[_AREA] = math.pi * pam.D0**2 / 4.0
    k[_G1], k[_G0] = 3.0 / math.tan(pam.alpha0) ** 2, 1.0 / math.sin(pam.alpha0) ** 2
    k[_KE_L0] = pam.k_e / pam.L0
    k[_K_SLEEVE] = (pam.sleeve_volume * k[_B2] / (4.0 * math.pi**2 * muscle.N**4 * pam.fibres**2
                                                  * pam.fibre_modulus * pam.fibre_area**2)
                    if pam.sleeve else 0.0)
    k[_K_F], k[_INV_V_EPS], k[_K_STRETCH] = pam.k_f, 1.0 / pam.v_eps, pam.stretch_stiffness / pam.L0
    valve = model.valve
    k[_SIGMA], k[_U_CENTRE], k[_S_DB] = valve._sigma, valve._u_centre, valve._s_db
    k[_INV_WIDTH], k[_C_LEAK], k[_C_GAIN] = valve._inv_width, valve._c_leak, valve._c_gain
    k[_FB], k[_FM], k[_FRL] = v.b, v.m, v.r_l
    k[_INV_SPAN] = 1.0 / (1.0 - v.b)
    k[_LAM] = (1.0 - ((v.r_l - v.b) * k[_INV_SPAN]) ** 2) ** v.m / (1.0 - v.r_l)
    k[_ROOT], k[_SCALE] = float(v.m == 0.5), flow_scale(gas)
    k[_C_LA], k[_C_LB] = conductance_from_cda(p.line.cda_a, gas), conductance_from_cda(p.line.cda_b, gas)
    k[_V_DEAD_A], k[_V_DEAD_B] = p.line.dead_volume_a, p.line.dead_volume_b
    k[_P_ATM], k[_RT] = gas.p_atm, gas.R * gas.T_supply
    k[_A_IN], k[_A_OUT], k[_A_VOL] = gas.alpha_in, gas.alpha_out, gas.alpha
    k[_R], k[_L_MA], k[_L_MB] = p.radius, model.L_mount[0], model.L_mount[1]
    k[_BELL], k[_Q_N] = float(p.bell_crank), p.neutral_offset
    k[_INV_J], k[_DAMP], k[_TAU_EXT] = 1.0 / p.inertia, p.damping, p.tau_ext
    k[_K_LOAD], k[_Q_LOAD] = p.load_stiffness, p.load_neutral - model.theta_c
    k[_K_STOP], k[_C_STOP], k[_Q_LO], k[_Q_HI] = p.stop_stiffness, p.stop_damping, model.q_lo, model.q_hi
    k[_INV_TAU] = 1.0 / v.tau
    k[_C_EX] = conductance_from_cda(v.exhaust_cda, gas) if v.exhaust_cda > 0.0 else math.inf
    k[_P_VENT], k[_CHECK] = gas.p_atm + v.residual_pressure, float(v.residual_pressure > 0.0)
    return k


@numba.njit(cache=True, error_model="numpy")
def _bladder_force(k: np.ndarray, L: float) -> float:
    """Pam.Muscle.bladder_force [N]; NaN outside the geometry."""
    if k[_BLADDER] == 0.0:
        return 0.0
    r2 = (k[_B2] - L * L) * k[_K_R2]
    if r2 <= 0.0:
        return math.nan
    r = math.sqrt(r2)
    lk = L * k[_K_R2]
    dr = -lk / r
    wl = k[_L0_WALL] / L
    g = r2 - wl
    if g <= 0.0:
        return math.nan
    sg = math.sqrt(g)
    tb = r - sg
    dtb = dr - (wl / L - 2.0 * lk) / (2.0 * sg)
    l2 = (r - 0.5 * tb) * k[_INV_RM]
    l3 = tb * k[_INV_TB0]
    a1 = L * k[_INV_L0_2]
    a2 = l2 * (dr - 0.5 * dtb) * k[_INV_RM]
    a3 = l3 * dtb * k[_INV_TB0]
    dw = k[_C10X2] * (a1 + a2 + a3)
    if k[_C01X2] != 0.0:
        l1 = L * k[_INV_L0]
        s1, s2, s3 = l1 * l1, l2 * l2, l3 * l3
        dw += k[_C01X2] * (a1 * (s2 + s3) + a2 * (s1 + s3) + a3 * (s1 + s2))
    return -k[_V_WALL] * dw


@numba.njit(cache=True, error_model="numpy")
def _muscle(k: np.ndarray, L: float, Ldot: float, p_g: float) -> tuple[float, float, float, float]:
    """Muscle.evaluate: (F [N], dF/dLdot [N s/m], V [m^3], dV/dL [m^2])."""
    L0 = k[_L0]
    L2 = L * L
    x = 1.0 - k[_KE_L0] * (L0 - L)
    base = p_g * k[_AREA] * (k[_G1] * x * x - k[_G0])
    if k[_BLADDER] != 0.0:
        base -= _bladder_force(k, L)
    if k[_K_SLEEVE] != 0.0:
        base -= k[_K_SLEEVE] * p_g * p_g * L
    if k[_K_STRETCH] != 0.0 and L > L0:
        base += k[_K_STRETCH] * (L - L0)
    volume = L * (k[_B2] - L2) * k[_K_VOL] - k[_V_WALL]
    dvdl = (k[_B2] - 3.0 * L2) * k[_K_VOL]
    if base <= 0.0:
        return 0.0, 0.0, volume, dvdl
    th = math.tanh(Ldot * k[_INV_V_EPS])
    kb = k[_K_F] * base
    return base + kb * th, kb * (1.0 - th * th) * k[_INV_V_EPS], volume, dvdl


@numba.njit(cache=True, error_model="numpy")
def _phi(k: np.ndarray, r: float) -> float:
    """ISO 6358 flow function of the pressure ratio ``r``."""
    b = k[_FB]
    if r <= b:
        return 1.0
    if r <= k[_FRL]:
        x = (r - b) * k[_INV_SPAN]
        return math.sqrt(1.0 - x * x) if k[_ROOT] != 0.0 else (1.0 - x * x) ** k[_FM]
    return (1.0 - r) * k[_LAM]


@numba.njit(cache=True, error_model="numpy")
def _flow(k: np.ndarray, c: float, p1: float, p2: float) -> float:
    """Signed mass flow [kg/s] from port 1 to port 2 (absolute pressures [Pa])."""
    if p1 >= p2:
        return c * k[_SCALE] * p1 * _phi(k, p2 / p1)
    return -c * k[_SCALE] * p2 * _phi(k, p1 / p2)


@numba.njit(cache=True, error_model="numpy")
def _rhs(k: np.ndarray, q: float, qd: float, pa: float, pb: float, uv: float, ud: float, p_s: float
         ) -> tuple[float, float, float, float, float, float, float]:
    """JointModel.rhs at absolute supply ``p_s`` [Pa]: the five rates and the two stiff Jacobian terms."""
    r = k[_R]
    if k[_BELL] != 0.0:
        x = r * math.sin(q - k[_Q_N])
        arm = r * math.cos(q - k[_Q_N])
    else:
        x = r * (q - k[_Q_N])
        arm = r
    ld = arm * qd
    p_atm = k[_P_ATM]
    fa, dfa, va, dva = _muscle(k, k[_L_MA] - x, -ld, pa - p_atm)
    fb, dfb, vb, dvb = _muscle(k, k[_L_MB] + x, ld, pb - p_atm)
    # Valve.conductances
    s = (uv - k[_U_CENTRE]) * k[_SIGMA]
    a = ((s if s >= 0.0 else -s) - k[_S_DB]) * k[_INV_WIDTH]
    c_leak = k[_C_LEAK]
    c_sa = c_ae = c_sb = c_be = c_leak
    if a > 0.0:
        c_open = c_leak + k[_C_GAIN] * (a if a < 1.0 else 1.0)
        if s > 0.0:
            c_sa, c_be = c_open, c_open
        else:
            c_ae, c_sb = c_open, c_open
    c_ex = k[_C_EX]
    if c_ex < math.inf:
        c_ex2 = c_ex * c_ex
        c_ae = c_ae * c_ex / math.sqrt(c_ae * c_ae + c_ex2)
        c_be = c_be * c_ex / math.sqrt(c_be * c_be + c_ex2)
    c_la, c_lb = k[_C_LA], k[_C_LB]
    port = c_sa + c_ae
    ka = c_la / math.sqrt(port * port + c_la * c_la)
    port = c_sb + c_be
    kb = c_lb / math.sqrt(port * port + c_lb * c_lb)
    p_vent = k[_P_VENT]
    m_sa = _flow(k, c_sa * ka, p_s, pa)
    m_ae = _flow(k, c_ae * ka, pa, p_vent)
    m_sb = _flow(k, c_sb * kb, p_s, pb)
    m_be = _flow(k, c_be * kb, pb, p_vent)
    if k[_CHECK] != 0.0:
        m_ae = m_ae if m_ae > 0.0 else 0.0
        m_be = m_be if m_be > 0.0 else 0.0
    a_in, a_out = k[_A_IN], k[_A_OUT]
    wa = (a_in if m_sa > 0.0 else a_out) * m_sa - (a_out if m_ae > 0.0 else a_in) * m_ae
    wb = (a_in if m_sb > 0.0 else a_out) * m_sb - (a_out if m_be > 0.0 else a_in) * m_be
    va += k[_V_DEAD_A]
    vb += k[_V_DEAD_B]
    rt, a_vol = k[_RT], k[_A_VOL]
    dpa = (rt * wa + a_vol * pa * dva * ld) / va
    dpb = (rt * wb - a_vol * pb * dvb * ld) / vb
    b = k[_DAMP]
    tau = arm * (fa - fb) - b * qd - k[_TAU_EXT] - k[_K_LOAD] * (q - k[_Q_LOAD])
    damp = b + arm * arm * (dfa + dfb)
    stiff = k[_K_LOAD]
    k_stop, c_stop, q_lo, q_hi = k[_K_STOP], k[_C_STOP], k[_Q_LO], k[_Q_HI]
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
    inv_j = k[_INV_J]
    return qd, tau * inv_j, dpa, dpb, (ud - uv) * k[_INV_TAU], -stiff * inv_j, -damp * inv_j


@numba.njit(cache=True, error_model="numpy")
def advance(k: np.ndarray, y: np.ndarray, ud: float, dt: float, h_max: float, p_s: float) -> np.ndarray:
    """The state ``[q, q', P_A, P_B, u_v]`` after ``dt`` [s] under DAC voltage ``ud`` [V] (see
    Rosenbrock2.advance); ``p_s`` is the absolute supply [Pa], ``h_max`` the largest step [s]."""
    n = max(1, math.ceil(dt / h_max - 1e-9))
    h = dt / n
    gh = _GAMMA * h
    w_spool = 1.0 / (1.0 + gh * k[_INV_TAU])
    q, qd, pa, pb, uv = y[0], y[1], y[2], y[3], y[4]
    for _ in range(n):
        f0, f1, f2, f3, f4, jqq, jqd = _rhs(k, q, qd, pa, pb, uv, ud, p_s)
        a22 = 1.0 - gh * jqd
        inv_det = 1.0 / (a22 - gh * gh * jqq)
        ghjqq = gh * jqq
        k0 = (a22 * f0 + gh * f1) * inv_det
        k1 = (f1 + ghjqq * f0) * inv_det
        k4 = f4 * w_spool
        g0, g1, g2, g3, g4, _, _ = _rhs(k, q + h * k0, qd + h * k1, pa + h * f2, pb + h * f3,
                                        uv + h * k4, ud, p_s)
        g0 -= 2.0 * k0
        g1 -= 2.0 * k1
        q += h * (1.5 * k0 + 0.5 * (a22 * g0 + gh * g1) * inv_det)
        qd += h * (1.5 * k1 + 0.5 * (g1 + ghjqq * g0) * inv_det)
        pa += h * (1.5 * f2 + 0.5 * (g2 - 2.0 * f2))
        pb += h * (1.5 * f3 + 0.5 * (g3 - 2.0 * f3))
        uv += h * (1.5 * k4 + 0.5 * (g4 - 2.0 * k4) * w_spool)
    out = np.empty(5)
    out[0], out[1], out[2], out[3], out[4] = q, qd, pa, pb, uv
    return out


@numba.njit(cache=True, error_model="numpy")
def run_joint(k: np.ndarray, y0: np.ndarray, ud: np.ndarray, dt: float, h_max: float,
              supply: np.ndarray) -> np.ndarray:
    """States (n, 5) at the end of each of n periods of ``dt`` [s]: period i holds ``ud[i]`` [V]
    from the absolute supply ``supply[i]`` [Pa]. Stops early (rows left NaN) once a state is not
    finite."""
    n = ud.shape[0]
    out = np.full((n, 5), np.nan)
    y = y0.copy()
    for i in range(n):
        y = advance(k, y, ud[i], dt, h_max, supply[i])
        out[i] = y
        if not np.all(np.isfinite(y)):
            break
    return out


class CompiledRosenbrock2:
    """The :class:`~spanmorph_ros.core.plant.integrate.Stepper` of method ``compiled``: ROS2 on
    ``model`` at steps of at most ``h_max`` [s], one compiled call per interval."""

    def __init__(self, model: JointModel, h_max: float) -> None:
        self.h_max = h_max
        self.constants = pack(model)
        """The joint's constants (:func:`pack`)."""
        self._model = model

    def advance(self, y: list[float], u_dac: float, dt: float) -> list[float]:
        """See :class:`~spanmorph_ros.core.plant.integrate.Stepper`."""
        return advance(self.constants, np.array(y), u_dac, dt, self.h_max, self._model.supply).tolist()

    def run(self, y: list[float], u_dac: np.ndarray, dt: float, supply: np.ndarray) -> np.ndarray:
        """See :class:`~spanmorph_ros.core.plant.integrate.Stepper`: one compiled call."""
        self._model.set_supply(float(supply[-1]))
        return run_joint(self.constants, np.array(y, dtype=float), np.ascontiguousarray(u_dac, dtype=float),
                         dt, self.h_max, np.ascontiguousarray(supply, dtype=float) + self.constants[_P_ATM])
