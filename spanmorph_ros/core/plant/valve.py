"""Festo MPYE 5/3 proportional valve, one per antagonistic pair, and the lines to its muscles.

Signal path (docs/model.md §2.3):

1. The command u_c [V] must be finite and within the MPYE's 0-10 V input [P]; otherwise it is
   refused (:class:`InvalidCommand`) and the caller keeps its last good command.
2. The DAC (:class:`spanmorph_ros.core.dac.Dac`, the rig-wide ``dac`` section, one for every
   valve: :attr:`spanmorph_ros.core.plant.rig.PlantParams.dac`) clips it to [u_lo, u_hi] and
   quantises it (8 bits: 255 steps, 39.2 mV over 10 V, 15.7 mV over 4 V), once: the plant applies
   a code it is given as is (:meth:`~spanmorph_ros.core.plant.rig.Rig.step_codes`).
3. The spool follows the quantised voltage with a first-order lag tau_v (the integrator carries
   the spool voltage u_v as a state).
4. Spool position s = sigma (u_v - u_centre) / u_half_span in [-1, 1] (sigma = +1 for polarity
   ``normal``, -1 for ``reversed``); opening a = clip((|s| - s_db)/(s_sat - s_db), 0, 1): a dead
   band (overlap) near the centre and full opening from |s| = s_sat (3 V / 7 V by default), so a
   command beyond that changes nothing.
5. For s > 0 the paths supply->A and B->exhaust have conductance C (leak + (1 - leak) a) while
   supply->B and A->exhaust stay at the leak C leak; s < 0 swaps the roles. The two muscles are
   therefore never both fed nor both vented (:meth:`Valve.conductances`).

Muscle A pulls the joint toward its upper limit, so with polarity ``normal`` a command above the
centre drives the joint toward its upper limit.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param
from spanmorph_ros.core.plant.gas import FLOW_MODELS

__all__ = ["POLARITIES", "U_MAX", "U_MIN", "InvalidCommand", "LineParams", "Valve", "ValveParams",
           "check_command"]

U_MIN = 0.0
"""Lowest command the MPYE accepts [V] (0-10 V input [P])."""
U_MAX = 10.0
"""Highest command the MPYE accepts [V]."""
POLARITIES = ("normal", "reversed")
"""``normal``: u above the centre feeds muscle A; ``reversed``: it feeds muscle B."""


class InvalidCommand(ValueError):
    """A valve command is NaN, infinite or outside 0-10 V, or (``reason``) its DAC code does not fit
    it; the last good command stays applied."""

    def __init__(self, joint: str, value: float, reason: str | None = None) -> None:
        self.joint = joint
        self.value = value
        self.reason = reason
        why = reason or f"must be finite and within [{U_MIN:g}, {U_MAX:g}] V"
        super().__init__(f"{joint} valve command {value!r} V refused: {why}; the last good command is held")

    def __reduce__(self) -> tuple[type, tuple[str, float, str | None]]:
        """Pickle by the constructor's arguments (the error crosses process pools)."""
        return type(self), (self.joint, self.value, self.reason)


@dataclass(frozen=True)
class ValveParams:
    """One MPYE-5-1/8-HF-010-B (YAML section ``plant.<joint>.valve``; its DAC is the rig-wide ``dac``)."""

    flow_model: str = param("iso6358", "flow function of the valve and line restrictions",
                            choices=FLOW_MODELS)
    conductance: float = param(2.3e-8, "sonic conductance C of a fully open path (700 l/min "
                               "nominal flow, docs/model.md 2.3) [A]", unit="m^3/(s Pa)", lo=1e-12, hi=1e-6)
    b: float = param(0.528, "ISO 6358 critical pressure ratio b [A]", lo=0.0, hi=0.95)
    m: float = param(0.5, "ISO 6358 subsonic exponent m [A]", lo=0.3, hi=1.0)
    r_l: float = param(0.999, "ISO 6358 laminar-branch pressure ratio r_l [A]", lo=0.9, hi=0.99999)
    s_db: float = param(0.02, "spool dead band (overlap) as a fraction of the stroke [A]", lo=0.0, hi=0.5)
    s_sat: float = param(0.4, "spool position of full opening, fraction of stroke (0.4: 3 V / 7 V) [A]",
                         lo=0.01, hi=1.0)
    leak: float = param(0.005, "leakage conductance of a closed path as a fraction of C [A]",
                        lo=0.0, hi=0.2)
    exhaust_cda: float = param(3.7e-7, "series restriction Cd*A of the exhaust ports (silencers); 0 = "
                               "unrestricted [A]", unit="m^2", lo=0.0, hi=1e-4)
    residual_pressure: float = param(0.0, "gauge pressure a vented muscle keeps: its exhaust path opens "
                                     "only above it (the cracking pressure of the exhaust silencer path; "
                                     "0 = none, and then reverse flow from the exhaust is allowed) [A]",
                                     unit="Pa", lo=0.0, hi=3.0e5)
    tau: float = param(0.003, "spool first-order time constant tau_v [A]", unit="s", lo=1e-4, hi=1.0)
    u_centre: float = param(5.0, "the simulated spool's physical null: the voltage at which this valve's "
                            "spool is centred (both ports closed), a model parameter of the real valve, "
                            "not the centre the host commands (dac.valve_centre)", unit="V",
                            lo=U_MIN, hi=U_MAX)
    u_half_span: float = param(5.0, "command change from the centre to full spool stroke", unit="V",
                               lo=0.1, hi=10.0)
    polarity: str = param("normal", "normal: u above the centre feeds muscle A", choices=POLARITIES)
    u_initial: float = param(5.0, "command held before the first valid command (centre) [A]",
                             unit="V", lo=U_MIN, hi=U_MAX)

    def validate(self) -> None:
        """Check orderings the per-field ranges cannot express."""
        if not self.s_db < self.s_sat:
            raise ConfigError("s_db", f"must be below s_sat = {self.s_sat:g}, got {self.s_db:g}")
        if not self.b < self.r_l:
            raise ConfigError("b", f"must be below r_l = {self.r_l:g}, got {self.b:g}")


@dataclass(frozen=True)
class LineParams:
    """Tubing between the valve and each muscle (YAML section ``plant.<joint>.line``).

    The series restriction models tubing, fittings and regulator losses; calibrated so the joint
    responds over about 3-7 V (docs/plant.md). Unequal values make the two muscles fill and vent
    at different rates (measured: this does not shift the high-frequency midpoint).
    """

    cda_a: float = param(5.0e-7, "series restriction Cd*A of the line to muscle A (calibrated)",
                         unit="m^2", lo=1e-10, hi=1e-4)
    cda_b: float = param(5.0e-7, "series restriction Cd*A of the line to muscle B (calibrated)",
                         unit="m^2", lo=1e-10, hi=1e-4)
    dead_volume_a: float = param(5e-6, "dead volume of line and fittings of muscle A [A]", unit="m^3",
                                 lo=0.0, hi=1e-3)
    dead_volume_b: float = param(5e-6, "dead volume of line and fittings of muscle B [A]", unit="m^3",
                                 lo=0.0, hi=1e-3)


def check_command(u: float, joint: str) -> float:
    """Return ``u`` as a float if it is a valid valve command, else raise :class:`InvalidCommand`."""
    if isinstance(u, bool) or not isinstance(u, numbers.Real):
        raise InvalidCommand(joint, u)
    value = float(u)
    if not (U_MIN <= value <= U_MAX):  # also false for NaN
        raise InvalidCommand(joint, value)
    return value


class Valve:
    """Port conductances of one MPYE as a function of its spool voltage (plain floats, fast)."""

    def __init__(self, params: ValveParams) -> None:
        self.params = params
        self._sigma = (1.0 if params.polarity == "normal" else -1.0) / params.u_half_span
        self._u_centre = params.u_centre
        self._s_db = params.s_db
        self._inv_width = 1.0 / (params.s_sat - params.s_db)
        self._c_leak = params.conductance * params.leak
        self._c_gain = params.conductance * (1.0 - params.leak)

    def spool_position(self, u_v: float) -> float:
        """Signed spool position s in [-1, 1] for spool voltage ``u_v`` [V] (polarity applied)."""
        s = (u_v - self._u_centre) * self._sigma
        return -1.0 if s < -1.0 else 1.0 if s > 1.0 else s

    def opening(self, u_v: float) -> float:
        """Opening fraction a in [0, 1] of the active paths at spool voltage ``u_v`` [V]."""
        sa, _, sb, _ = self.conductances(u_v)
        return (max(sa, sb) - self._c_leak) / self._c_gain

    def conductances(self, u_v: float) -> tuple[float, float, float, float]:
        """Conductances [m^3/(s Pa)] of supply->A, A->exhaust, supply->B, B->exhaust."""
        s = (u_v - self._u_centre) * self._sigma
        a = ((s if s >= 0.0 else -s) - self._s_db) * self._inv_width
        c_leak = self._c_leak
        if a <= 0.0:
            return c_leak, c_leak, c_leak, c_leak
        c_open = c_leak + self._c_gain * (a if a < 1.0 else 1.0)
        if s > 0.0:
            return c_open, c_leak, c_leak, c_open
        return c_leak, c_open, c_open, c_leak
