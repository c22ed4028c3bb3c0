"""Per-joint PID controller: joint angle [rad] in, proportional-valve command [V] out.

Modelled on ros-controls ``control_toolbox::Pid``; one instance per actuated joint. The law is

    e = s (r - y)                         r setpoint, y measurement [rad]; s = +1 or -1 (polarity)
    v = u_center + u_ff + P + I + D       unsaturated command [V]
    u = clamp(v, u_min, u_max)            returned command [V]

with ``u_center`` the valve centre (the rig-wide ``dac.valve_centre``, given to :class:`Pid`; not
a gain), ``P = kp e``, ``D = -s kd dy_f/dt`` (y_f the filtered measurement) and ``I`` the stored
integral *term* [V]:

* **Derivative on the measurement**, not the error, so a setpoint step gives no D kick. The
  measured rate dy/dt [rad/s] goes through a first-order low-pass filter with time constant ``tau_d``,
  discretised by backward Euler (stable for any dt; ``tau_d = 0`` is the raw difference):
  ``rate += (dt / (tau_d + dt)) (dy/dt - rate)``. The first update after construction or
  :meth:`Pid.reset` has no previous measurement and gives D = 0.
* **Integral term** ``I = ki ∫ e dt`` is stored already multiplied by ki, so changing ki with
  :meth:`Pid.set_params` leaves the output unchanged (bumpless retuning); a kp change moves
  the output by (Δkp) e only. Forward Euler: the output of a step uses I from the previous
  steps, then I integrates this step's error. |I| is bounded by ``i_max``.
* **Anti-windup** (``antiwindup``): ``back_calculation`` adds ``min(1, dt / t_track) (u - v)``
  to I after each step, so under saturation I settles at
  ``u_max - u_center - u_ff - P - D + ki e t_track`` instead of growing;
  ``conditional_integration`` skips integration in a step whose output is saturated with the
  error pushing further into saturation; ``none`` always integrates (I bounded by i_max only).
  With ki = 0 the integral term is frozen (it keeps any value from earlier gains).
* **Robustness**: dt = 0 returns the last output and changes nothing; dt < 0 or a non-finite dt
  raises :class:`PidTimeStepError`. A non-finite setpoint, measurement or feed-forward (or an
  overflowing command) holds the last output, sets ``state.held``, counts in
  :attr:`Pid.fault_count` and names the cause in :attr:`Pid.last_fault`; no state changes
  except that the elapsed time is remembered, so the first derivative after the fault spans
  the whole gap (no kick on recovery). The output is never NaN.

:meth:`Pid.update` uses Python floats only (no numpy): it runs at 100-500 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, build, param, to_flat, unflatten
from spanmorph_ros.core.dac import VALVE_CENTRE

__all__ = ["ANTIWINDUP", "POLARITY", "Pid", "PidParams", "PidSnapshot", "PidTimeStepError", "check_centre"]

ANTIWINDUP = ("back_calculation", "conditional_integration", "none")
"""Names of the anti-windup strategies (``PidParams.antiwindup``)."""

POLARITY = ("positive", "negative")
"""``positive``: a setpoint above the measurement raises the command above ``u_center``."""

_BACK_CALCULATION, _CONDITIONAL = 0, 1  # indices into ANTIWINDUP


class PidTimeStepError(ValueError):
    """``Pid.update`` was given a negative or non-finite time step."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        super().__init__(f"PID time step must be finite and >= 0 s, got dt={dt!r}")


@dataclass(frozen=True)
class PidParams:
    """Gains, limits and anti-windup of one joint controller (YAML section ``pid`` of ``joint_pid_<joint>``).

    Defaults are placeholders [A] (the paper gives no controller gains); tune per rig. The centre
    the output is taken about is not one of them: it is the rig's valve centre (:class:`Pid`).
    """

    kp: float = param(10.0, "proportional gain", unit="V/rad", lo=0.0, hi=1000.0)
    ki: float = param(5.0, "integral gain", unit="V/(rad s)", lo=0.0, hi=1000.0)
    kd: float = param(0.0, "derivative gain, on the measurement", unit="V s/rad", lo=0.0, hi=100.0)
    tau_d: float = param(0.02, "time constant of the derivative's first-order filter (0: unfiltered)",
                         unit="s", lo=0.0, hi=10.0)
    u_min: float = param(3.0, "lower output saturation", unit="V", lo=0.0, hi=10.0)
    u_max: float = param(7.0, "upper output saturation", unit="V", lo=0.0, hi=10.0)
    i_max: float = param(5.0, "bound on the magnitude of the integral term", unit="V", lo=0.0, hi=10.0)
    antiwindup: str = param("back_calculation", "integrator anti-windup strategy", choices=ANTIWINDUP)
    t_track: float = param(0.2, "back-calculation tracking time constant", unit="s", lo=1e-3, hi=100.0)
    polarity: str = param("positive", "sign of the command's response to a positive error (setpoint "
                          "above measurement)", choices=POLARITY)

    def validate(self) -> None:
        """Check the ordering per-field ranges cannot express: u_min < u_max."""
        if not self.u_min < self.u_max:
            raise ConfigError("u_min", f"must be below u_max = {self.u_max:g} V, got {self.u_min:g} V")


def check_centre(u_center: float, u_min: float, u_max: float) -> None:
    """Check that the valve centre ``u_center`` [V] lies in the output range [``u_min``, ``u_max``] [V].

    Raises:
        ConfigError: key ``u_center``, naming the range.
    """
    if not u_min <= u_center <= u_max:
        raise ConfigError("u_center", f"the valve centre {u_center:g} V (dac.valve_centre) must lie in "
                          f"[u_min, u_max] = [{u_min:g}, {u_max:g}] V")


@dataclass(frozen=True)
class PidSnapshot:
    """Snapshot of the last update (published as a spanmorph_msgs/PidState message).

    ``error`` = setpoint - measurement [rad] (before polarity); ``p``, ``i``, ``d``,
    ``feedforward`` and ``output`` in V, ``i`` being the integral term the output used;
    ``saturated``: the unsaturated command was outside [u_min, u_max]; ``held``: the last
    update was rejected (non-finite input) and returned the previous output, the other
    fields being those of the last accepted update.
    """

    error: float
    p: float
    i: float
    d: float
    feedforward: float
    output: float
    saturated: bool
    held: bool


class Pid:
    """Single-joint PID controller; see the module docstring for the law and its guarantees."""

    __slots__ = (
        "_params", "_kp", "_ki", "_kd", "_tau_d", "_u_center", "_u_min", "_u_max", "_i_max",
        "_strategy", "_inv_t_track", "_sign",
        "_i", "_rate", "_y_prev", "_gap", "_output",
        "_error", "_p", "_i_used", "_d", "_ff", "_saturated", "_held",
        "_fault_count", "_last_fault",
    )

    def __init__(self, params: PidParams, u_center: float = VALVE_CENTRE) -> None:
        """Create a controller in the reset state (output ``u_center``, the valve centre [V]).

        Raises:
            ConfigError: ``params`` violates a range of :class:`PidParams`, or ``u_center`` is
                outside [u_min, u_max].
        """
        self._fault_count = 0
        self._last_fault: str | None = None
        self._i = 0.0
        self._u_center = u_center
        self.set_params(params)
        self.reset()

    @property
    def params(self) -> PidParams:
        """The parameters in use."""
        return self._params

    @property
    def u_center(self) -> float:
        """The valve centre the output is taken about [V]."""
        return self._u_center

    def set_params(self, params: PidParams, u_center: float | None = None) -> None:
        """Retune (and move the centre to ``u_center`` [V], if given) without resetting; bumpless.

        The integral term is clamped to the new ``i_max`` at once; new output limits apply
        from the next :meth:`update`.

        Raises:
            ConfigError: ``params`` violates a range of :class:`PidParams`, or the centre is outside
                [u_min, u_max] (nothing is changed).
        """
        params = build(PidParams, unflatten(to_flat(params)))
        centre = self._u_center if u_center is None else u_center
        check_centre(centre, params.u_min, params.u_max)
        self._params = params
        self._kp = params.kp
        self._ki = params.ki
        self._kd = params.kd
        self._tau_d = params.tau_d
        self._u_center = centre
        self._u_min = params.u_min
        self._u_max = params.u_max
        self._i_max = params.i_max
        self._strategy = ANTIWINDUP.index(params.antiwindup)
        self._inv_t_track = 1.0 / params.t_track
        self._sign = 1.0 if params.polarity == "positive" else -1.0
        self._i = min(max(self._i, -self._i_max), self._i_max)

    def reset(self) -> None:
        """Clear the integral, the derivative filter and the measurement history.

        The output returns to ``u_center``. :attr:`fault_count` and :attr:`last_fault` are
        diagnostics and are kept.
        """
        self._i = 0.0
        self._rate = 0.0
        self._y_prev: float | None = None
        self._gap = 0.0
        self._output = self._u_center
        self._error = self._p = self._i_used = self._d = self._ff = 0.0
        self._saturated = False
        self._held = False

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float = 0.0) -> float:
        """Advance the controller by ``dt`` and return the valve command [V].

        Args:
            setpoint: joint angle demand [rad].
            measurement: measured joint angle [rad].
            dt: time since the previous update [s]; 0 returns the previous output unchanged.
            feedforward: command added before saturation [V] (not affected by polarity).

        Raises:
            PidTimeStepError: ``dt`` is negative, infinite or NaN.
        """
        if not 0.0 < dt < math.inf:
            return self._idle(dt)
        sign = self._sign
        e = sign * (setpoint - measurement)
        p = self._kp * e
        y_prev = self._y_prev
        if y_prev is None:
            rate = 0.0
        else:
            span = dt + self._gap
            rate = self._rate + (span / (self._tau_d + span)) * ((measurement - y_prev) / span - self._rate)
        d = -sign * self._kd * rate
        i = self._i
        v = self._u_center + feedforward + p + i + d
        if not math.isfinite(v):  # a non-finite input always propagates to v (kp * nan and 0 * inf are nan)
            return self._hold(dt, setpoint, measurement, feedforward)
        u_min = self._u_min
        u_max = self._u_max
        if v < u_min:
            u = u_min
            winding = e < 0.0  # the error pushes further into saturation
        elif v > u_max:
            u = u_max
            winding = e > 0.0
        else:
            u = v
            winding = False

        ki = self._ki
        if ki > 0.0:
            strategy = self._strategy
            if strategy == _BACK_CALCULATION:
                gain = dt * self._inv_t_track
                i_next = i + ki * e * dt + (gain if gain < 1.0 else 1.0) * (u - v)
            elif strategy == _CONDITIONAL and winding:
                i_next = i  # saturated, and integrating would push further into saturation
            else:
                i_next = i + ki * e * dt
            i_max = self._i_max
            self._i = -i_max if i_next < -i_max else i_max if i_next > i_max else i_next

        self._rate = rate
        self._y_prev = measurement
        self._gap = 0.0
        self._output = u
        self._error = e
        self._p = p
        self._i_used = i
        self._d = d
        self._ff = feedforward
        self._saturated = v != u
        self._held = False
        return u

    def _idle(self, dt: float) -> float:
        """The last output [V] for ``dt = 0`` s (nothing changes); any other ``dt`` not in (0, inf) raises.

        Raises:
            PidTimeStepError: ``dt`` is negative, infinite or NaN.
        """
        if dt == 0.0:
            return self._output
        raise PidTimeStepError(dt)

    def _hold(self, dt: float, setpoint: float, measurement: float, feedforward: float) -> float:
        """Reject a non-finite update: add ``dt`` [s] to the gap, count the fault; the last output [V]."""
        self._gap += dt
        self._held = True
        self._fault_count += 1
        self._last_fault = (f"non-finite input or command (setpoint={setpoint!r}, "
                            f"measurement={measurement!r}, feedforward={feedforward!r}); output held")
        return self._output

    @property
    def state(self) -> PidSnapshot:
        """Snapshot of the last update (built on demand)."""
        return PidSnapshot(
            error=self._sign * self._error, p=self._p, i=self._i_used, d=self._d, feedforward=self._ff,
            output=self._output, saturated=self._saturated, held=self._held,
        )

    @property
    def integral(self) -> float:
        """The integral term [V] the next update will use."""
        return self._i

    @property
    def fault_count(self) -> int:
        """Number of held (rejected) updates since construction; not cleared by :meth:`reset`."""
        return self._fault_count

    @property
    def last_fault(self) -> str | None:
        """Description of the most recent held update, or None if there was none."""
        return self._last_fault
