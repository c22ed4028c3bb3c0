"""Time integration of one joint's state ``[q, q', P_A, P_B, u_v]`` over a held valve command.

Three steppers share one interface, ``advance(y, u_dac, dt) -> y`` (lists of floats), each bound to
one joint's model by :func:`make_stepper`:

* :class:`Rosenbrock2` (default): the two-stage, second-order, L-stable Rosenbrock method ROS2
  (Verwer, Spee, Blom & Hundsdorfer 1999, gamma = 1 + 1/sqrt 2), used as a W-method: the matrix
  W = I - gamma h J holds only the stiff, cheaply known part of the Jacobian, that is the
  velocity damping (friction, end stop, b), the end-stop stiffness and the spool lag. The
  pressures and the muscles' elastic stiffness are treated explicitly (they are not stiff with the
  calibrated line restriction; :func:`explicit_rate_limit` guards that). ROS2 keeps order 2
  for any W, so the approximation costs no order. Steps of at most ``solver.step`` fill ``dt``.
* :class:`RadauReference`: scipy ``solve_ivp(method="Radau")`` restarted on every held-command
  interval, at ``solver.rtol`` with absolute tolerances rtol * (1 rad, 1 rad/s, 1e5 Pa, 1 V).
  The accuracy reference for tests and the benchmark (0.5-3x real time for the rig).
* ``compiled``: ROS2 as above, compiled with numba
  (:class:`spanmorph_ros.core.plant.compiled.CompiledRosenbrock2`; the same equations, held equal
  to the Python model by test_plant_compiled): for calibration and long offline runs.

docs/plant.md records the measurements behind the choice: ROS2 at 1 ms stays below 0.05 deg RMS
against Radau in every case measured; classic RK4 at 2 ms is more accurate while the joint slides
but goes 0.4 deg wrong, silently, while it is held with both muscles pressurised.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from spanmorph_ros.core.config import param
from spanmorph_ros.core.plant.joint import JointModel

__all__ = ["METHODS", "IntegrationError", "PlantError", "RadauReference", "Rosenbrock2", "SolverParams",
           "Stepper", "explicit_rate_limit", "make_stepper"]

METHODS = ("rosenbrock2", "radau", "compiled")
"""Names of the steppers (``SolverParams.method``)."""

_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
_ATOL_SCALE = (1.0, 1.0, 1.0e5, 1.0e5, 1.0)


class PlantError(RuntimeError):
    """The simulation left the domain the model is valid in; the rig state is kept for inspection."""


class IntegrationError(PlantError):
    """The integrator failed or the state became non-finite."""


@dataclass(frozen=True)
class SolverParams:
    """Integrator choice (YAML section ``plant.solver``)."""

    method: str = param("rosenbrock2", "stepper: rosenbrock2 (fixed step), compiled (rosenbrock2 "
                        "compiled with numba, for calibration) or radau (reference)", choices=METHODS)
    step: float = param(0.001, "largest rosenbrock2 step; each interval is split into equal steps",
                        unit="s", lo=1e-6, hi=0.02)
    rtol: float = param(1e-9, "radau relative tolerance", lo=1e-13, hi=1e-2)


class Stepper(Protocol):
    """Advances one joint's state over an interval with the valve command held."""

    def advance(self, y: list[float], u_dac: float, dt: float) -> list[float]:
        """Return the state after ``dt`` [s] from ``y`` under the DAC voltage ``u_dac`` [V]."""
        ...

    def run(self, y: list[float], u_dac: np.ndarray, dt: float, supply: np.ndarray) -> np.ndarray:
        """States (n, 5) at the end of n periods of ``dt`` [s] from ``y``: period i holds ``u_dac[i]``
        [V] from the supply ``supply[i]`` [Pa gauge]. Rows after the first non-finite one are NaN."""
        ...


class _PythonStepper(ABC):
    """:meth:`Stepper.run` as a loop over :meth:`Stepper.advance` (the Python steppers)."""

    def __init__(self, model: JointModel) -> None:
        self._model = model
        self._rhs = model.rhs

    @abstractmethod
    def advance(self, y: list[float], u_dac: float, dt: float) -> list[float]:
        """See :class:`Stepper`."""

    def run(self, y: list[float], u_dac: np.ndarray, dt: float, supply: np.ndarray) -> np.ndarray:
        """See :class:`Stepper`."""
        out = np.full((len(u_dac), 5), np.nan)
        for i, (u, p_s) in enumerate(zip(u_dac.tolist(), supply.tolist(), strict=True)):
            self._model.set_supply(p_s)
            y = self.advance(y, u, dt)
            out[i] = y
            if not all(map(math.isfinite, y)):
                break
        return out


class Rosenbrock2(_PythonStepper):
    """ROS2 W-method on ``model`` with fixed steps of at most ``h_max`` [s] (see module doc)."""

    def __init__(self, model: JointModel, h_max: float) -> None:
        super().__init__(model)
        self.h_max = h_max
        self._inv_tau = 1.0 / model.params.valve.tau

    def advance(self, y: list[float], u_dac: float, dt: float) -> list[float]:
        """See :class:`Stepper`."""
        rhs = self._rhs
        n = max(1, math.ceil(dt / self.h_max - 1e-9))
        h = dt / n
        gh = _GAMMA * h
        w_spool = 1.0 / (1.0 + gh * self._inv_tau)
        q, qd, pa, pb, uv = y
        for _ in range(n):
            f0, f1, f2, f3, f4, jqq, jqd = rhs(q, qd, pa, pb, uv, u_dac)
            # W = I - gh J with J = [[0, 1], [jqq, jqd]] on (q, qd) and -1/tau on u_v.
            a22 = 1.0 - gh * jqd
            inv_det = 1.0 / (a22 - gh * gh * jqq)
            ghjqq = gh * jqq
            k0 = (a22 * f0 + gh * f1) * inv_det
            k1 = (f1 + ghjqq * f0) * inv_det
            k4 = f4 * w_spool
            g0, g1, g2, g3, g4, _, _ = rhs(q + h * k0, qd + h * k1, pa + h * f2, pb + h * f3,
                                           uv + h * k4, u_dac)
            g0 -= 2.0 * k0
            g1 -= 2.0 * k1
            q += h * (1.5 * k0 + 0.5 * (a22 * g0 + gh * g1) * inv_det)
            qd += h * (1.5 * k1 + 0.5 * (g1 + ghjqq * g0) * inv_det)
            pa += h * (1.5 * f2 + 0.5 * (g2 - 2.0 * f2))
            pb += h * (1.5 * f3 + 0.5 * (g3 - 2.0 * f3))
            uv += h * (1.5 * k4 + 0.5 * (g4 - 2.0 * k4) * w_spool)
        return [q, qd, pa, pb, uv]


class RadauReference(_PythonStepper):
    """scipy Radau IIA (order 5) restarted per interval: the accuracy reference (slow)."""

    def __init__(self, model: JointModel, rtol: float) -> None:
        from scipy.integrate import solve_ivp  # 0.5 s to import: only when the reference is used

        super().__init__(model)
        self._solve_ivp = solve_ivp
        self.rtol = rtol
        self.atol = [rtol * s for s in _ATOL_SCALE]

    def advance(self, y: list[float], u_dac: float, dt: float) -> list[float]:
        """See :class:`Stepper`."""
        rhs = self._rhs

        def fun(_t: float, x: np.ndarray) -> list[float]:
            q, qd, pa, pb, uv = x.tolist()
            return list(rhs(q, qd, pa, pb, uv, u_dac)[:5])

        sol = self._solve_ivp(fun, (0.0, dt), y, method="Radau", rtol=self.rtol, atol=self.atol)
        if not sol.success:
            raise IntegrationError(f"Radau failed: {sol.message}")
        return sol.y[:, -1].tolist()


def make_stepper(params: SolverParams, model: JointModel) -> Stepper:
    """The stepper named by ``params.method``, bound to the joint ``model``.

    Raises:
        ConfigError: ``compiled`` with a flow model other than iso6358 (key ``valve.flow_model``).
    """
    if params.method == "radau":
        return RadauReference(model, params.rtol)
    if params.method == "compiled":
        from spanmorph_ros.core.plant.compiled import CompiledRosenbrock2  # imports numba (0.4 s)

        return CompiledRosenbrock2(model, params.step)
    return Rosenbrock2(model, params.step)


def explicit_rate_limit(h: float) -> float:
    """Largest decay rate [1/s] ROS2 may treat explicitly at step ``h`` [s] (h * rate <= 1).

    Heun's method (ROS2 with W = I) is stable to h * rate = 2; the factor 2 margin keeps it
    monotone and accurate.
    """
    return 1.0 / h
