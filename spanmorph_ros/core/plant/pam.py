"""Festo DMSP pneumatic artificial muscle: braid kinematics and force (docs/model.md §2.2, corrected).

Geometry of a braid of rest length L0, rest diameter D0 and rest braid angle alpha0:
fibre length B = L0 / cos(alpha0), turns N = L0 tan(alpha0) / (pi D0), braid radius
r(L) = sqrt(B^2 - L^2) / (2 pi N), enclosed volume (eq 5 corrected)
V_tot = L (B^2 - L^2) / (4 pi N^2), dV/dL = (B^2 - 3 L^2) / (4 pi N^2) (eq 7); the fluid volume
subtracts the constant bladder wall volume V_b = pi [r0^2 - (r0 - t_b0)^2] L0 (eq 4).

Force, with contraction eps = (L0 - L) / L0 and gauge pressure P_g:

* Gaylord / Tondu-Lopez (eq 9): F_G = (pi D0^2 / 4) P_g [3 (1 - k_e eps)^2 / tan^2 alpha0
  - 1 / sin^2 alpha0];
* bladder (eq 10, corrected sign): F_B = -V_b dW/dL, Mooney-Rivlin W = C10 (I1 - 3) + C01 (I2 - 3)
  with stretches lambda1 = L/L0, lambda2 = (r - t_b/2)/(r0 - t_b0/2), lambda3 = t_b/t_b0 and the
  wall thickness t_b from rubber incompressibility (lambda1 lambda2 lambda3 = 1 exactly);
* sleeve (eq 12, with the missing factor L): F_S = V_s P_g^2 B^2 L / (4 pi^2 N^4 n^2 E_s A_s^2),
  off by default;
* stretch: F_X = k_x (L - L0) / L0 for L > L0, the braid and sleeve elasticity of a muscle pulled
  beyond its rest length that the bladder term does not carry (a calibrated stiffness k_x [N per
  unit strain], 0 by default); a muscle is never stretched beyond ``stretch_limit`` (the joint
  meets a braid-lock stop there, :mod:`spanmorph_ros.core.plant.joint`);
* smooth Coulomb friction (eq 11): F_C = k_f (F_G - F_B - F_S) tanh(Ldot / v_eps);
* total (eq 8): F = max(0, F_G + F_X + F_C - F_B - F_S) = max(0, F_G + F_X - F_B - F_S) (1 + k_f tanh(...)).
  A muscle can only pull.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param, section

__all__ = ["MAGIC_ANGLE", "PAM_TYPES", "Dmsp10Params", "Muscle", "PamParams", "PamTypes"]

PAM_TYPES = ("dmsp10", "dmsp20")
"""Muscle types the plant models (YAML sections ``plant.pam.<type>``)."""

MAGIC_ANGLE = math.atan(math.sqrt(2.0))
"""Braid angle (54.7 deg) at which a braided muscle produces no force at rest."""


@dataclass(frozen=True)
class PamParams:
    """One DMSP muscle type. Defaults: DMSP-20-300 (YAML section ``plant.pam.dmsp20``).

    alpha0, C10 (with C01 = 0, t_b0 = 1 mm) are the docs/model.md §2.2 fit to the Martens & Boblan
    (2017) DMSP-20-300 force map [X]; friction and sleeve values are [A].
    """

    D0: float = param(0.020, "rest diameter of the braid (nominal inside diameter)", unit="m",
                      lo=1e-3, hi=0.2)
    L0: float = param(0.300, "rest (nominal) length", unit="m", lo=0.01, hi=3.0)
    alpha0: float = param(math.radians(24.45), "rest braid angle (fit to a DMSP-20 force map) [X]",
                          unit="rad", lo=0.01, hi=MAGIC_ANGLE)
    k_e: float = param(1.0, "Tondu-Lopez end-effect factor (1 = pure Gaylord) [A]", lo=0.5, hi=3.0)
    p_max: float = param(6.0e5, "maximum working pressure, gauge (DMSP-20: 6 bar)", unit="Pa",
                         lo=1.0e4, hi=2.0e6)
    bladder: bool = param(True, "include the bladder elasticity term (eq 10)")
    t_b0: float = param(0.001, "rest bladder wall thickness [A]", unit="m", lo=1e-5, hi=0.02)
    C10: float = param(0.94e6, "Mooney-Rivlin C10 of the bladder (fit) [X]", unit="Pa", lo=0.0, hi=1e8)
    C01: float = param(0.0, "Mooney-Rivlin C01 of the bladder [A]", unit="Pa", lo=0.0, hi=1e8)
    k_f: float = param(0.05, "Coulomb friction factor k_f (eq 11) [A]", lo=0.0, hi=0.5)
    v_eps: float = param(0.001, "friction smoothing speed v_eps (eq 11) [A]", unit="m/s",
                         lo=1e-5, hi=1.0)
    sleeve: bool = param(False, "include the sleeve (fibre strain) term (eq 12) [A]")
    sleeve_volume: float = param(9.7e-6, "sleeve material volume V_s (illustrative aramid) [A]",
                                 unit="m^3", lo=0.0, hi=1e-3)
    fibres: float = param(100.0, "number of braid fibres n [A]", lo=1.0, hi=1e5)
    fibre_area: float = param(8.0e-8, "cross-section of one fibre A_s [A]", unit="m^2", lo=1e-12, hi=1e-4)
    fibre_modulus: float = param(7.0e10, "Young's modulus of the fibres E_s [A]", unit="Pa",
                                 lo=1e6, hi=1e12)
    stretch_stiffness: float = param(0.0, "braid and sleeve stiffness k_x of a muscle stretched beyond "
                                     "L0, force per unit strain (calibrated) [A]", unit="N", lo=0.0, hi=1e7)
    stretch_limit: float = param(0.05, "largest stretch beyond L0, as a strain: the braid locks there "
                                 "(the joint's braid-lock stop) [A]", lo=0.0, hi=0.07)

    def validate(self) -> None:
        """Check that the bladder wall fits inside the braid."""
        if not self.t_b0 < self.D0 / 2:
            raise ConfigError("t_b0", f"must be below the rest radius D0/2 = {self.D0 / 2:g} m, "
                              f"got {self.t_b0:g} m")


@dataclass(frozen=True)
class Dmsp10Params(PamParams):
    """DMSP-10 defaults (YAML section ``plant.pam.dmsp10``).

    alpha0 from Festo's 630 N at 8 bar in pure Gaylord [X]; t_b0 chosen so the free contraction at
    8 bar matches the DMSP-20 fit at 6 bar (26.9 %) with the same rubber [A]; length [A].
    """

    D0: float = param(0.010, "rest diameter of the braid (nominal inside diameter)", unit="m",
                      lo=1e-3, hi=0.2)
    alpha0: float = param(math.radians(23.1), "rest braid angle (Festo 630 N at 8 bar) [X]",
                          unit="rad", lo=0.01, hi=MAGIC_ANGLE)
    p_max: float = param(8.0e5, "maximum working pressure, gauge (DMSP-10: 8 bar)", unit="Pa",
                         lo=1.0e4, hi=2.0e6)
    t_b0: float = param(0.00069, "rest bladder wall thickness (calibrated, see class doc) [A]",
                        unit="m", lo=1e-5, hi=0.02)
    sleeve_volume: float = param(2.5e-6, "sleeve material volume V_s (illustrative aramid) [A]",
                                 unit="m^3", lo=0.0, hi=1e-3)


@dataclass(frozen=True)
class PamTypes:
    """The muscle types available to the joints (YAML section ``plant.pam``)."""

    dmsp10: Dmsp10Params = section(Dmsp10Params, "DMSP-10 muscles")
    dmsp20: PamParams = section(PamParams, "DMSP-20 muscles")

    def get(self, name: str) -> PamParams:
        """The parameters of muscle type ``name`` (one of :data:`PAM_TYPES`)."""
        return getattr(self, name)


class Muscle:
    """Force and volume of one muscle as functions of length, rate and pressure (plain floats).

    Lengths [m], rates [m/s], gauge pressure [Pa], forces [N], volumes [m^3]. The hot functions
    :attr:`evaluate` and :attr:`bladder_force` are closures over precomputed constants: the
    integrator calls them about 10^6 times per simulated minute.
    """

    evaluate: Callable[[float, float, float], tuple[float, float, float, float]]
    """``evaluate(L, Ldot, p_g) -> (F, dF/dLdot, V, dV/dL)``: total pulling force [N] (eq 8), its
    friction damping [N s/m], fluid volume (no dead volume) [m^3] and dV/dL [m^2]."""
    bladder_force: Callable[[float], float]
    """``bladder_force(L)``: F_B = -V_b dW/dL [N] (> 0 for L < L0; 0 if the term is off).
    Raises ValueError where the wall no longer fits inside the braid."""

    def __init__(self, params: PamParams) -> None:
        p = params
        self.params = p
        self.L0 = L0 = p.L0
        self.B = p.L0 / math.cos(p.alpha0)
        self.N = p.L0 * math.tan(p.alpha0) / (math.pi * p.D0)
        b2 = self.B * self.B
        k_vol = 1.0 / (4.0 * math.pi * self.N**2)
        k_r2 = 1.0 / (2.0 * math.pi * self.N) ** 2
        r0 = p.D0 / 2.0
        wall = r0 * r0 - (r0 - p.t_b0) ** 2
        self.V_wall = v_wall = math.pi * wall * L0
        l0_wall = L0 * wall
        inv_l0 = 1.0 / L0
        inv_l0_2 = inv_l0 * inv_l0  # a1 = lambda1 dlambda1/dL = L / L0^2
        sqrt = math.sqrt
        inv_rm = 1.0 / (r0 - p.t_b0 / 2.0)
        inv_tb0 = 1.0 / p.t_b0
        c10x2, c01x2 = 2.0 * p.C10, 2.0 * p.C01
        bladder = p.bladder and (p.C10 > 0.0 or p.C01 > 0.0)

        def bladder_force(L: float) -> float:
            if not bladder:
                return 0.0
            r2 = (b2 - L * L) * k_r2
            if r2 <= 0.0:
                raise ValueError(f"muscle length {L:g} m exceeds the fibre length {b2**0.5:g} m")
            r = sqrt(r2)
            lk = L * k_r2
            dr = -lk / r
            wl = l0_wall / L
            g = r2 - wl
            if g <= 0.0:
                raise ValueError(f"muscle length {L:g} m leaves no room for the bladder wall")
            sg = sqrt(g)
            tb = r - sg
            dtb = dr - (wl / L - 2.0 * lk) / (2.0 * sg)  # d(r2)/dL = 2 r dr = -2 L k_r2
            l2 = (r - 0.5 * tb) * inv_rm
            l3 = tb * inv_tb0
            a1 = L * inv_l0_2
            a2 = l2 * (dr - 0.5 * dtb) * inv_rm
            a3 = l3 * dtb * inv_tb0
            dw = c10x2 * (a1 + a2 + a3)
            if c01x2:
                l1 = L * inv_l0
                s1, s2, s3 = l1 * l1, l2 * l2, l3 * l3
                dw += c01x2 * (a1 * (s2 + s3) + a2 * (s1 + s3) + a3 * (s1 + s2))
            return -v_wall * dw

        area = math.pi * p.D0**2 / 4.0
        g1 = 3.0 / math.tan(p.alpha0) ** 2
        g0 = 1.0 / math.sin(p.alpha0) ** 2
        ke_l0 = p.k_e / L0
        k_sleeve = (p.sleeve_volume * b2 / (4.0 * math.pi**2 * self.N**4 * p.fibres**2
                                            * p.fibre_modulus * p.fibre_area**2) if p.sleeve else 0.0)
        k_f = p.k_f
        inv_v_eps = 1.0 / p.v_eps
        k_stretch = p.stretch_stiffness * inv_l0

        def evaluate(L: float, Ldot: float, p_g: float) -> tuple[float, float, float, float]:
            L2 = L * L
            x = 1.0 - ke_l0 * (L0 - L)
            base = p_g * area * (g1 * x * x - g0)
            if bladder:
                base -= bladder_force(L)
            if k_sleeve:
                base -= k_sleeve * p_g * p_g * L
            if k_stretch and L > L0:
                base += k_stretch * (L - L0)
            volume = L * (b2 - L2) * k_vol - v_wall
            dvdl = (b2 - 3.0 * L2) * k_vol
            if base <= 0.0:
                return 0.0, 0.0, volume, dvdl
            th = math.tanh(Ldot * inv_v_eps)
            kb = k_f * base
            return base + kb * th, kb * (1.0 - th * th) * inv_v_eps, volume, dvdl

        self.bladder_force = bladder_force
        self.evaluate = evaluate

    def volume(self, L: float) -> float:
        """Fluid volume V_tot - V_b [m^3] at length ``L`` [m] (no dead volume)."""
        return self.evaluate(L, 0.0, 0.0)[2]

    def static_force(self, L: float, p_g: float) -> float:
        """Force [N] at rest (no friction) at length ``L`` [m] and gauge pressure ``p_g`` [Pa]."""
        return self.evaluate(L, 0.0, p_g)[0]

    def free_contraction(self, p_g: float) -> float:
        """Contraction at which the static force vanishes at gauge pressure ``p_g`` [Pa] (bisection)."""
        if self.static_force(self.L0, p_g) <= 0.0:
            return 0.0
        lo, hi = 0.0, (1.0 - 1.0 / (math.sqrt(3.0) * math.cos(self.params.alpha0))) / self.params.k_e
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            try:
                positive = self.static_force(self.L0 * (1.0 - mid), p_g) > 0.0
            except ValueError:
                positive = False
            lo, hi = (mid, hi) if positive else (lo, mid)
        return lo
