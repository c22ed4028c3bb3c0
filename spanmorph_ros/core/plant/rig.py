"""The simulated two-joint rig: shoulder and elbow pairs, passive wrist, sensors and stepping.

Public surface (the valve_driver's sim backend and the offline experiments use only this):

* :class:`PlantParams` (YAML section ``plant``, :class:`PlantModelParams`, and the rig-wide
  ``dac`` section the valves are driven through) and :func:`load_plant_params`;
* :class:`Rig`: ``Rig.from_params(params, seed)``; ``rig.step(u_shoulder, u_elbow, dt=...)`` ->
  :class:`BoardSample` (ADC counts, as the microcontroller sends them); ``rig.run(u, dt, duration)``
  -> :class:`Trajectory` (sampled arrays); ``rig.state`` / ``rig.true_angles()`` (true values).

Quantisation happens once on each path. :meth:`Rig.step` and :meth:`Rig.run` take command volts
and quantise them with the DAC (the standalone plant: benches, tests, the offline sweep);
:meth:`Rig.step_codes` takes DAC codes and applies them as they are (the valve_driver's sim
backend, which holds the codes joint_pid quantised, and the board emulator, which holds the
SET_VALVES counts).

The wrist is linked to the elbow (theta2 = theta1) and has no actuator or sensor. Joint angles are
the Table 1 angles theta [rad]; pressures in the public API are gauge [Pa].
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from spanmorph_ros.core.config import ConfigError, build, param, read_ros_params, section, to_flat, unflatten
from spanmorph_ros.core.dac import Dac, DacCodeError, DacParams, load_dac_params
from spanmorph_ros.core.joints import ACTIVE_JOINTS, MUSCLES, muscle_names, with_wrist
from spanmorph_ros.core.plant.gas import GasParams
from spanmorph_ros.core.plant.integrate import (
    IntegrationError,
    PlantError,
    SolverParams,
    explicit_rate_limit,
    make_stepper,
)
from spanmorph_ros.core.plant.joint import ElbowParams, JointModel, JointParams
from spanmorph_ros.core.plant.pam import PamTypes
from spanmorph_ros.core.plant.sensors import SensorParams, SimulatedSensors
from spanmorph_ros.core.plant.valve import U_MAX, U_MIN, InvalidCommand, check_command

__all__ = ["IntegrationError", "InvalidCommand", "JointTruth", "PlantError", "PlantModelParams",
           "PlantParams", "PressureLimitError", "BoardSample", "RippleParams", "Rig", "RigState",
           "SupplyRipple", "Trajectory", "load_plant_params"]


class PressureLimitError(PlantError):
    """A muscle pressure exceeded its type's maximum working pressure (beyond the margin)."""

    def __init__(self, muscle: str, p_gauge: float, limit: float, t: float) -> None:
        self.muscle = muscle
        self.p_gauge = p_gauge
        self.limit = limit
        self.t = t
        super().__init__(f"t={t:.4f} s: {muscle} at {p_gauge / 1e5:.4f} bar gauge exceeds its "
                         f"maximum working pressure {limit / 1e5:g} bar; the model is not valid there")

    def __reduce__(self) -> tuple[type, tuple[str, float, float, float]]:
        """Pickle by the constructor's arguments (the error crosses process pools)."""
        return type(self), (self.muscle, self.p_gauge, self.limit, self.t)


@dataclass(frozen=True)
class RippleParams:
    """Slow variation of the supply pressure (YAML section ``plant.supply_ripple``).

    The regulator's droop and recovery under the rig's varying flow, which makes the muscle pressures
    differ from cycle to cycle (paper Fig 7) [A]: the supply is its set pressure times (1 - |x|),
    x a seeded Ornstein-Uhlenbeck process of standard deviation ``std`` and correlation time
    ``tau``, drawn once per held command. A regulator droops below its set pressure, never above.
    """

    std: float = param(0.0, "standard deviation of the droop process, as a fraction of the set supply "
                       "(0: a steady supply) [A]", lo=0.0, hi=0.2)
    tau: float = param(5.0, "correlation time of the variation [A]", unit="s", lo=0.01, hi=1e4)


class SupplyRipple:
    """The seeded supply variation of :class:`RippleParams` (a fraction of the supply): an exact
    Ornstein-Uhlenbeck update per step."""

    def __init__(self, params: RippleParams, seed: int) -> None:
        self.params = params
        self._rng = random.Random(f"supply ripple {seed}")
        self.value = 0.0
        """The current variation, a fraction of the supply."""

    def advance(self, dt: float) -> float:
        """Move the variation on by ``dt`` [s]; returns it (a fraction of the supply)."""
        decay = math.exp(-dt / self.params.tau)
        self.value = (self.value * decay
                      + self.params.std * math.sqrt(1.0 - decay * decay) * self._rng.gauss(0.0, 1.0))
        return self.value


@dataclass(frozen=True)
class PlantModelParams:
    """The physics of the simulated rig (YAML section ``plant`` under ``/**: ros__parameters``).

    Defaults describe the 6 bar rig: a DMSP-20 pair at the shoulder and a DMSP-10 pair at the elbow.
    """

    supply_pressure: float = param(6.0e5, "supply pressure, gauge; at most each used muscle type's "
                                   "p_max", unit="Pa", lo=0.0, hi=2.0e6)
    pressure_margin: float = param(0.01, "fraction above p_max a transient may reach before the plant "
                                   "reports PressureLimitError", lo=0.0, hi=0.5)
    supply_ripple: RippleParams = section(RippleParams, "variation of the supply pressure")
    gas: GasParams = section(GasParams, "air and pressure dynamics")
    pam: PamTypes = section(PamTypes, "muscle types")
    shoulder: JointParams = section(JointParams, "shoulder joint (theta0)")
    elbow: ElbowParams = section(ElbowParams, "elbow joint (theta1; the wrist follows it)")
    sensors: SensorParams = section(SensorParams, "potentiometers and SPAU pressure transducers")
    solver: SolverParams = section(SolverParams, "integrator")

    def validate(self) -> None:
        """Build each joint once (its travel). The supply is checked against the muscles that are fed
        from it (:meth:`check_supply`): the single-joint bench feeds one pair only."""
        for name in ACTIVE_JOINTS:
            joint = getattr(self, name)
            pam = self.pam.get(joint.pam_type)
            try:
                model = JointModel(name, joint, pam, self.gas, self.supply_pressure)
            except ConfigError as exc:
                raise ConfigError(f"{name}.{exc.key}", exc.problem) from None
            if self.solver.method != "radau":
                self._check_explicit_rates(name, model)

    def check_supply(self, joints: Sequence[str] = ACTIVE_JOINTS) -> None:
        """Check the supply against the maximum working pressure of the muscles of ``joints``.

        Raises:
            ConfigError: key ``supply_pressure``, naming the joint and the allowed range.
        """
        for name in joints:
            pam_type = getattr(self, name).pam_type
            limit = self.pam.get(pam_type).p_max
            if self.supply_pressure > limit:
                raise ConfigError("supply_pressure", f"{self.supply_pressure:g} Pa "
                                  f"({self.supply_pressure / 1e5:g} bar) exceeds the {pam_type} limit "
                                  f"used by the {name}: allowed [0, {limit:g}] Pa")

    def _check_explicit_rates(self, name: str, model: JointModel) -> None:
        valve, line = model.params.valve, model.params.line
        if valve.flow_model == "orifice":
            raise ConfigError("solver.method", f"{name}: the orifice flow function has an infinite slope "
                              "as the pressures equalise, which rosenbrock2 treats explicitly; use "
                              "valve.flow_model iso6358 or solver.method radau")
        rate = model.pressure_rate_bound()
        if rate > explicit_rate_limit(self.solver.step):
            raise ConfigError("solver.step", f"{name}: the pressure dynamics reach {rate:.0f} 1/s with "
                              f"line Cd*A {max(line.cda_a, line.cda_b):g} m^2, too fast for "
                              f"rosenbrock2 at step {self.solver.step:g} s: use step <= "
                              f"{1.0 / rate:.2g} s or solver.method radau")


@dataclass(frozen=True)
class PlantParams(PlantModelParams):
    """Everything the simulated rig needs: the physics (``plant``) and the DAC of every valve.

    ``dac`` is the rig-wide ``dac`` section (``/**: ros__parameters: dac``), the one joint_pid and
    the serial backend use: the plant has no DAC setting of its own.
    """

    dac: DacParams = section(DacParams, "the valves' DAC: the rig-wide dac section")

    @classmethod
    def of(cls, model: PlantModelParams, dac: DacParams) -> PlantParams:
        """The plant ``model`` driven through ``dac``."""
        return cls(**{f.name: getattr(model, f.name) for f in fields(PlantModelParams)}, dac=dac)

    def compiled(self) -> PlantParams:
        """The same plant integrated by the compiled stepper (``solver.method: compiled``): the same
        equations and steps as rosenbrock2 to rounding (test_plant_compiled), about 20 times faster
        on a long offline run once numba has compiled it."""
        return replace(self, solver=replace(self.solver, method="compiled"))


def load_plant_params(path: str | Path) -> PlantParams:
    """Read the ``plant`` and the rig-wide ``dac`` sections of a ROS params YAML file (under ``/**``).

    Raises:
        ConfigError: naming the file, the dotted key (``plant....``, ``dac.*``) and the allowed range.
    """
    tree = read_ros_params(path)
    model = build(PlantModelParams, tree.get("plant", {}), prefix="plant.", source=path)
    try:
        model.check_supply()
    except ConfigError as exc:
        raise ConfigError(f"plant.{exc.key}", exc.problem, path) from None
    return PlantParams.of(model, load_dac_params(path))


@dataclass(frozen=True)
class BoardSample:
    """What the rig's microcontroller reports after a control period (ADC counts)."""

    t: float
    """Simulated time at the end of the period [s]."""
    joints: tuple[str, ...]
    pot_counts: tuple[int, ...]
    """Potentiometer counts, index-aligned with ``joints``."""
    muscles: tuple[str, ...]
    """Muscle names ``<joint>_<A|B>``, index-aligned with ``pressure_counts``."""
    pressure_counts: tuple[int, ...]
    applied_v: tuple[float, ...]
    """DAC voltage [V] applied to each valve during the period (quantised)."""
    rejected: tuple[str, ...] = ()
    """Joints whose command was refused (NaN or outside 0-10 V, or a code outside the DAC's range);
    their last good command was held."""


@dataclass(frozen=True)
class JointTruth:
    """True state of one joint (SI; pressures gauge)."""

    name: str
    theta: float
    """Joint angle [rad] (Table 1 convention)."""
    q: float
    """theta - theta_c, theta_c the middle of the stops [rad]."""
    qdot: float
    """Angular rate [rad/s]."""
    p_a: float
    """Gauge pressure of muscle A [Pa]."""
    p_b: float
    """Gauge pressure of muscle B [Pa]."""
    spool_v: float
    """Spool position expressed as the voltage it follows [V]."""
    applied_v: float
    """DAC voltage currently applied [V]."""


@dataclass(frozen=True)
class RigState:
    """True state of the rig at time ``t`` [s]."""

    t: float
    joints: tuple[JointTruth, ...]

    def joint(self, name: str) -> JointTruth:
        """The state of joint ``name``."""
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)


@dataclass(frozen=True)
class Trajectory:
    """Sampled output of :meth:`Rig.run`; row k is the end of control period k (t = (k+1) dt).

    Arrays: ``t`` (n,); per joint (n, joints): ``theta`` [rad], ``qdot`` [rad/s], ``command_v`` (DAC
    voltage applied during the period) [V], ``spool_v`` [V], ``pot_counts``; per muscle (n, muscles):
    ``pressure`` (gauge) [Pa], ``pressure_counts``; ``supply`` (n,) the supply of each period [Pa gauge].
    """

    joints: tuple[str, ...]
    muscles: tuple[str, ...]
    t: np.ndarray
    theta: np.ndarray
    qdot: np.ndarray
    command_v: np.ndarray
    spool_v: np.ndarray
    pressure: np.ndarray
    pot_counts: np.ndarray
    pressure_counts: np.ndarray
    supply: np.ndarray


Commands = Callable[[float], Sequence[float]] | Sequence[Sequence[float]] | np.ndarray
"""A command source for :meth:`Rig.run`: u(t) -> one voltage per joint, or an (n, joints) array."""


class Rig:
    """The simulated rig (or a subset of its joints, e.g. the single-joint bench of paper §II)."""

    def __init__(self, params: PlantParams, seed: int = 0, joints: Sequence[str] = ACTIVE_JOINTS) -> None:
        """Build from validated ``params``; ``seed`` seeds the sensor noise; ``joints`` some of ACTIVE_JOINTS.

        Raises:
            ConfigError: a value is out of range or the parameters are inconsistent (keys ``plant.*``).
            ValueError: an unknown or repeated joint name.
        """
        if not joints or len(set(joints)) != len(joints) or any(j not in ACTIVE_JOINTS for j in joints):
            raise ValueError(f"joints must be distinct names from {ACTIVE_JOINTS}, got {tuple(joints)!r}")
        # Rebuilding validates every field and section, also of params made in code with replace().
        params = build(PlantParams, unflatten(to_flat(params)), prefix="plant.")
        try:
            params.check_supply(joints)
        except ConfigError as exc:
            raise ConfigError(f"plant.{exc.key}", exc.problem) from None
        self.params = params
        self.seed = seed
        self.joint_names = tuple(joints)
        self.muscle_names = muscle_names(self.joint_names)
        self._models = []
        for name in self.joint_names:
            joint = getattr(params, name)
            self._models.append(JointModel(name, joint, params.pam.get(joint.pam_type), params.gas,
                                           params.supply_pressure))
        self._steppers = [make_stepper(params.solver, m) for m in self._models]
        self._p_atm = params.gas.p_atm
        self._p_limit = [m.pam.p_max * (1.0 + params.pressure_margin) for m in self._models]
        self.dac = Dac(params.dac)
        """The DAC of every valve (``params.dac``)."""
        self._sensors = SimulatedSensors(params.sensors, self.joint_names, seed)
        self.reset()

    @classmethod
    def from_params(cls, params: PlantParams, seed: int = 0, joints: Sequence[str] = ACTIVE_JOINTS) -> Rig:
        """Build a rig from ``params`` (same as the constructor)."""
        return cls(params, seed, joints)

    @classmethod
    def from_yaml(cls, path: str | Path, seed: int = 0, joints: Sequence[str] = ACTIVE_JOINTS) -> Rig:
        """Build a rig from the ``plant`` section of a ROS params file (see :func:`load_plant_params`)."""
        return cls(load_plant_params(path), seed, joints)

    def reset(self, seed: int | None = None) -> None:
        """Return to the initial state (time 0, initial valve command); reseed the noise if given."""
        if seed is not None:
            self.seed = seed
        self._sensors.reseed(self.seed)
        self._ripple = SupplyRipple(self.params.supply_ripple, self.seed)
        self._set_supply(self.params.supply_pressure)
        self.t = 0.0
        self._y = [m.initial_state() for m in self._models]
        self._command = [m.params.valve.u_initial for m in self._models]
        self._u_dac = [self.dac.quantise(u) for u in self._command]

    @property
    def last_commands(self) -> tuple[float, ...]:
        """The last accepted command per joint [V] (before quantisation; after :meth:`step_codes`, the
        output voltage of the code)."""
        return tuple(self._command)

    def step(self, *commands: float, dt: float) -> BoardSample:
        """Hold one command per joint [V], quantised by the DAC, for ``dt`` [s], then read the sensors.

        A command that is NaN, infinite or outside 0-10 V is refused: that valve keeps its last
        good command and the joint is named in ``BoardSample.rejected``. Time always advances.

        Raises:
            TypeError: not one command per joint.
            ValueError: ``dt`` is not a positive finite number.
            PlantError: the state left the model's domain (see :class:`PressureLimitError`).
        """
        return self._hold(commands, self._set_command, InvalidCommand, dt)

    def step_codes(self, *codes: int, dt: float) -> BoardSample:
        """Hold one DAC code per joint for ``dt`` [s] (its output, no further rounding), then read.

        A code outside 0 .. 2^bits - 1 is refused as :meth:`step` refuses a command: that valve
        keeps its last good code and the joint is named in ``BoardSample.rejected``.

        Raises:
            TypeError: not one code per joint.
            ValueError: ``dt`` is not a positive finite number.
            PlantError: the state left the model's domain (see :class:`PressureLimitError`).
        """
        return self._hold(codes, self._set_code, DacCodeError, dt)

    def _hold(self, values: Sequence[Any], accept: Callable[[int, Any], None], refused: type[Exception],
              dt: float) -> BoardSample:
        """Give each joint its value (``accept``; ``refused``: keeps its last), advance ``dt`` [s], read."""
        _check_dt(dt)
        rejected = []
        for i, value in enumerate(self._check_arity(values)):
            try:
                accept(i, value)
            except refused:
                rejected.append(self.joint_names[i])
        self._advance(dt)
        return self.read(tuple(rejected))

    def read(self, rejected: tuple[str, ...] = ()) -> BoardSample:
        """Sample the sensors now without advancing time (draws fresh noise)."""
        p_atm = self._p_atm
        return BoardSample(
            t=self.t, joints=self.joint_names,
            pot_counts=self._sensors.pot_counts([m.theta_c + y[0] for m, y in zip(self._models, self._y,
                                                                                   strict=True)]),
            muscles=self.muscle_names,
            pressure_counts=self._sensors.pressure_counts([p - p_atm for y in self._y for p in (y[2], y[3])]),
            applied_v=tuple(self._u_dac), rejected=rejected)

    def run(self, commands: Commands, dt: float, duration: float | None = None, *, sensors: bool = True,
            supply: np.ndarray | None = None) -> Trajectory:
        """Simulate from the current state with a zero-order-held command, faster than real time.

        ``commands`` is either u(t) -> one voltage per joint, evaluated at the start of each
        period t_k = t0 + k dt (``duration`` [s] required, a whole number of periods), or an
        (n, joints) array of voltages, one row per period. Unlike :meth:`step`, an invalid command
        raises :class:`InvalidCommand` (offline inputs are programming errors). ``sensors=False``
        skips the sensor model (no noise is drawn; ``pot_counts`` and ``pressure_counts`` are empty
        (n, 0) arrays): the physics alone, as a fit needs it. ``supply`` gives the supply [Pa gauge]
        of each period instead of the nominal one and its ripple (a recorded or fitted supply).
        """
        _check_dt(dt)
        volts = self._quantised_commands(commands, dt, duration)
        n, nj, p_atm = volts.shape[0], len(self.joint_names), self._p_atm
        given = supply is not None
        supply = np.array(supply, dtype=float) if supply is not None else np.empty(n)
        if supply.shape != (n,):
            raise ValueError(f"supply must have one value per period, shape ({n},), got {supply.shape}")
        times = np.empty(n)
        for k in range(n):
            if not given:
                supply[k] = self._next_supply(dt)
            self.t += dt
            times[k] = self.t
        states = np.stack([stepper.run(y, volts[:, i], dt, supply) for i, (stepper, y)
                           in enumerate(zip(self._steppers, self._y, strict=True))], axis=1)  # (n, nj, 5)
        limits = np.array(self._p_limit)[:, None]
        bad = ~np.isfinite(states).all(axis=(1, 2)) | (states[:, :, 2:4] - p_atm > limits).any(axis=(1, 2))
        last = int(np.argmax(bad)) if bad.any() else n - 1
        self.t = float(times[last])
        self._y = states[last].tolist()
        self._set_supply(float(supply[last]))
        self._check_state()
        theta = states[:, :, 0] + np.array([m.theta_c for m in self._models])
        pressure = states[:, :, 2:4].reshape(n, 2 * nj) - p_atm
        pot, counts = [], []
        for angles, gauges in zip(theta.tolist(), pressure.tolist(), strict=True) if sensors else ():
            pot.append(self._sensors.pot_counts(angles))  # the order read() draws in
            counts.append(self._sensors.pressure_counts(gauges))
        return Trajectory(
            joints=self.joint_names, muscles=self.muscle_names, t=times, theta=theta,
            qdot=states[:, :, 1].copy(), command_v=volts, spool_v=states[:, :, 4].copy(), pressure=pressure,
            pot_counts=np.array(pot, dtype=int).reshape(n, nj if sensors else 0),
            pressure_counts=np.array(counts, dtype=int).reshape(n, 2 * nj if sensors else 0), supply=supply)

    def _quantised_commands(self, commands: Commands, dt: float, duration: float | None) -> np.ndarray:
        """The DAC outputs (n, joints) [V] of :meth:`run`'s periods; the last becomes the held command.

        Raises:
            ValueError: ``duration`` [s] is missing or not a positive multiple of ``dt`` [s] (for a
                function of time), or the array is not (n, joints).
            TypeError: u(t) does not give one command per joint.
            InvalidCommand: a command is NaN, infinite or outside 0-10 V.
        """
        nj = len(self.joint_names)
        if callable(commands):
            if duration is None:
                raise ValueError("duration is required when commands is a function of time")
            n = round(duration / dt)
            if n < 1 or abs(n * dt - duration) > 1e-9 * max(1.0, duration):
                raise ValueError(f"duration {duration!r} s is not a positive multiple of dt {dt!r} s")
            t0 = self.t
            rows = np.array([self._check_arity(tuple(commands(t0 + k * dt))) for k in range(n)], dtype=float)
        else:
            rows = np.asarray(commands, dtype=float)
            if rows.ndim == 1 and nj == 1:
                rows = rows[:, None]
            if rows.ndim != 2 or rows.shape[1] != nj or rows.shape[0] < 1:
                raise ValueError(f"commands must have shape (n >= 1, {nj}), got {rows.shape}")
        for i, name in enumerate(self.joint_names):
            refused = ~((rows[:, i] >= U_MIN) & (rows[:, i] <= U_MAX))  # also NaN
            if refused.any():
                check_command(float(rows[np.argmax(refused), i]), name)  # raises InvalidCommand
        volts = self.dac.quantise_array(rows)
        self._command = rows[-1].tolist()
        self._u_dac = volts[-1].tolist()
        return volts

    @property
    def state(self) -> RigState:
        """The true state now (for tests and analysis; the hardware cannot see it)."""
        p_atm = self._p_atm
        return RigState(t=self.t, joints=tuple(
            JointTruth(name=m.name, theta=m.theta_c + y[0], q=y[0], qdot=y[1], p_a=y[2] - p_atm,
                       p_b=y[3] - p_atm, spool_v=y[4], applied_v=u)
            for m, y, u in zip(self._models, self._y, self._u_dac, strict=True)))

    def true_angles(self) -> dict[str, float]:
        """True joint angles theta [rad] by name, with the wrist (= elbow) when the elbow is simulated."""
        return with_wrist({m.name: m.theta_c + y[0] for m, y in zip(self._models, self._y, strict=True)})

    def _check_arity(self, commands: Sequence[float]) -> Sequence[float]:
        if len(commands) != len(self.joint_names):
            raise TypeError(f"expected one command per joint {self.joint_names}, got {len(commands)}")
        return commands

    def _set_command(self, i: int, u: float) -> None:
        value = check_command(u, self.joint_names[i])
        self._command[i] = value
        self._u_dac[i] = self.dac.quantise(value)

    def _set_code(self, i: int, code: int) -> None:
        volts = self.dac.volts(code)  # DacCodeError outside the range
        self._command[i] = volts
        self._u_dac[i] = volts

    @property
    def supply(self) -> float:
        """The supply pressure the valves feed from now [Pa gauge] (the nominal one plus the ripple)."""
        return self._supply

    def _set_supply(self, supply_gauge: float) -> None:
        self._supply = supply_gauge
        for m in self._models:
            m.set_supply(supply_gauge)

    def _next_supply(self, dt: float) -> float:
        """The supply [Pa gauge] of the next ``dt`` [s]: the nominal one, drooped by the ripple."""
        if self.params.supply_ripple.std:
            return self.params.supply_pressure * max(0.0, 1.0 - abs(self._ripple.advance(dt)))
        return self.params.supply_pressure

    def _advance(self, dt: float) -> None:
        self._set_supply(self._next_supply(dt))
        self._y = [stepper.advance(y, u, dt) for stepper, y, u
                   in zip(self._steppers, self._y, self._u_dac, strict=True)]
        self.t += dt
        self._check_state()

    def _check_state(self) -> None:
        """Raise if the state now left the model's domain (non-finite, or a pressure above its limit)."""
        for m, y, limit in zip(self._models, self._y, self._p_limit, strict=True):
            if not all(map(math.isfinite, y)):
                raise IntegrationError(f"t={self.t:.4f} s: {m.name} state became non-finite: {y}")
            for muscle, p in zip(MUSCLES, (y[2], y[3]), strict=True):
                if p - self._p_atm > limit:
                    raise PressureLimitError(f"{m.name}_{muscle}", p - self._p_atm, m.pam.p_max, self.t)


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, (int, float)) and 0.0 < dt < math.inf):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
