"""Calibrating the simulated rig from a bag of the rig: ``spanmorph calibrate plant``.

The bag's valve commands are replayed, open loop, through the compiled plant
(:mod:`spanmorph_ros.core.plant.compiled`), and the chosen physical parameters are fitted by bounded
least squares (scipy ``least_squares``, trust-region reflective) to the recorded joint angles and,
where the bag has them, muscle pressures. Closed-loop bags work the same way: what the controller
commanded is replayed, the loop is not.

Residuals are per sample after ``settle`` [s] (the twin starts from its own rest state, the rig from
wherever it was): angle error / ``angle_scale`` and gauge-pressure error / ``pressure_scale``. The
confidence interval of each parameter is 1.96 standard errors from the Jacobian at the optimum,
with the residual variance estimated from the fit. Residuals of a time series are correlated, so
the intervals are optimistic (a lower bound of the uncertainty); a pair of parameters correlated
beyond ``CORRELATED`` cannot be told apart from that bag.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spanmorph_ros.core.config import ConfigError, build, iter_specs, to_flat, unflatten
from spanmorph_ros.core.joints import ACTIVE_JOINTS, muscle_names
from spanmorph_ros.core.plant.rig import PlantError, PlantParams, Rig
from spanmorph_ros.recording.errors import UnknownTopicError
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros.topics import JOINTS_STATE, RIG_PRESSURE, RIG_SUPPLY, VALVE_COMMAND

__all__ = ["CORRELATED", "DEFAULT_PARAMETERS", "PARAMETERS", "FitError", "FitOptions", "FitParameter",
           "FitResult", "PlantRecording", "apply", "check_recording", "fit_plant", "joints_of", "parameters",
           "read_plant_bag", "simulate", "unit_of", "value_of"]

MAX_DROOP = 0.2
"""Largest fitted supply droop, a fraction of the nominal supply (as plant.supply_ripple allows)."""
CORRELATED = 0.95
"""|correlation| beyond which two fitted parameters are reported as not identifiable apart."""


class FitError(ValueError):
    """The bag cannot be fitted (missing topics, too short, saturated, no motion): one line, naming why."""


@dataclass(frozen=True, eq=False)
class PlantRecording:
    """A bag on a uniform grid: period k holds ``volts[k]`` [V]; the angles [rad] and gauge pressures
    [Pa] are at its end, ``t[k]`` [s] from the start (NaN pressures: not in the bag); ``supply`` the
    gauge supply [Pa] of each period where the bag has /rig/supply."""

    joints: tuple[str, ...]
    t: np.ndarray
    volts: np.ndarray
    theta: np.ndarray
    pressure: np.ndarray
    dt: float
    source: str
    supply: np.ndarray | None = None

    @property
    def has_pressure(self) -> bool:
        """Whether the bag had every muscle's pressure."""
        return bool(np.isfinite(self.pressure).all())


def _stamp(msg: Any) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def read_plant_bag(path: str | Path, joints: Sequence[str], dt: float = 0.01, p_atm: float = 101325.0
                   ) -> PlantRecording:
    """Read the valve commands, joint angles and (if recorded) muscle and supply pressures of ``joints``.

    Times are the header stamps; the command in effect at the start of each ``dt`` [s] period is held
    over it, angles and pressures are interpolated at its end. ``p_atm`` [Pa] turns the recorded
    absolute pressures into gauge ones.

    Raises:
        UnknownTopicError: a command topic or the joint states are missing, or a joint is not in them.
        FitError: the topics overlap for less than two periods.
        spanmorph_ros.recording.errors.BagError: the bag cannot be read.
    """
    commands = {VALVE_COMMAND.format(joint=j): j for j in joints}
    muscles = muscle_names(tuple(joints))
    pressures = {RIG_PRESSURE.format(muscle=m): m for m in muscles}
    series: dict[str, tuple[list[int], list[float]]] = {n: ([], []) for n in (*joints, *muscles, "supply")}
    pressures[RIG_SUPPLY] = "supply"
    cmd: dict[str, tuple[list[int], list[float]]] = {j: ([], []) for j in joints}
    with Bag(path) as bag:
        bag.check_topics([*commands, JOINTS_STATE])
        have = [n for n in pressures if n in bag.topics]
        for topic, _log, msg in bag.decoded([*commands, JOINTS_STATE, *have]):
            if topic in commands:
                cmd[commands[topic]][0].append(_stamp(msg))
                cmd[commands[topic]][1].append(float(msg.volts))
            elif topic == JOINTS_STATE:
                names = list(msg.name)
                for j in joints:
                    if j in names:
                        series[j][0].append(_stamp(msg))
                        series[j][1].append(float(msg.position[names.index(j)]))
            else:
                series[pressures[topic]][0].append(_stamp(msg))
                series[pressures[topic]][1].append(float(msg.fluid_pressure) - p_atm)
        source = str(bag.path)
    for j in joints:
        if not series[j][1]:
            raise UnknownTopicError(f"{source}: {JOINTS_STATE} has no position for joint {j!r}")
    step = round(dt * 1e9)
    arrays = {k: (np.array(ts, dtype=np.int64), np.array(vs)) for k, (ts, vs) in (*cmd.items(),)}
    t0 = max(max(a[0][0] for a in arrays.values()), min(np.array(series[j][0]).min() for j in joints) - step)
    t_end = min(min(a[0][-1] for a in arrays.values()) + step, min(max(series[j][0]) for j in joints))
    n = int((t_end - t0) // step)
    if n < 2:
        raise FitError(f"{source}: the valve commands and the joint states overlap for less than two "
                       f"periods of {dt:g} s")
    starts = t0 + np.arange(n, dtype=np.int64) * step
    ends = starts + step

    def at_ends(ts: list[int], vs: list[float]) -> np.ndarray:
        order = np.argsort(np.array(ts, dtype=np.int64), kind="stable")
        return np.interp((ends - t0) * 1e-9, (np.array(ts, dtype=np.int64)[order] - t0) * 1e-9,
                         np.array(vs)[order])

    volts = np.stack([vc[np.searchsorted(tc, starts, side="right") - 1] for tc, vc
                      in (arrays[j] for j in joints)], axis=1)
    theta = np.stack([at_ends(*series[j]) for j in joints], axis=1)
    pressure = np.stack([at_ends(*series[m]) if series[m][1] else np.full(n, np.nan) for m in muscles],
                        axis=1)
    supply = at_ends(*series["supply"]) if series["supply"][1] else None
    return PlantRecording(tuple(joints), (ends - t0) * 1e-9, volts, theta, pressure, dt, source, supply)


@dataclass(frozen=True)
class FitParameter:
    """One fitted quantity: ``keys`` (dotted PlantParams keys, ``name.i`` an element of a pair) all
    take ``start + x`` (kind ``offset``) or ``start * x`` (``scale``), or the value ``x`` (``value``),
    with x in [lo, hi] (also clipped to every key's parameter range)."""

    name: str
    keys: tuple[str, ...]
    kind: str
    lo: float
    hi: float
    scale: float = 1.0
    """Typical size of x, for the optimiser's scaling."""


_TEMPLATES: dict[str, tuple[tuple[str, ...], str, float, float, float]] = {
    "radius": (("{j}.radius",), "scale", 0.5, 2.0, 1.0),
    "stretch_stiffness": (("pam.{t}.stretch_stiffness",), "value", 0.0, 2.0e4, 1000.0),
    "line_cda": (("{j}.line.cda_a", "{j}.line.cda_b"), "scale", 0.25, 4.0, 1.0),
    "exhaust_cda": (("{j}.valve.exhaust_cda",), "scale", 0.25, 4.0, 1.0),
    "L0": (("pam.{t}.L0",), "scale", 0.9, 1.1, 0.05),
    "mounted_lengths": (("{j}.mounted_lengths.0", "{j}.mounted_lengths.1"), "offset", -0.01, 0.01, 0.002),
}
PARAMETERS = tuple(_TEMPLATES)
"""The names ``--params`` takes: per joint (its muscle type's for stretch_stiffness and L0)."""
DEFAULT_PARAMETERS = PARAMETERS
"""The uncertain ones (issue: lever radius, antagonist stretch stiffness, line and exhaust
restrictions, muscle L0, pre-tension: mounted_lengths)."""


def parameters(names: Sequence[str], joints: Sequence[str], params: PlantParams) -> list[FitParameter]:
    """The fitted parameters ``names`` (of :data:`PARAMETERS`) for ``joints``; one per muscle type for
    the type's own (two joints of one type share it).

    Raises:
        FitError: an unknown name.
    """
    unknown = [n for n in names if n not in _TEMPLATES]
    if unknown:
        raise FitError(f"unknown parameter {', '.join(unknown)}; allowed {', '.join(PARAMETERS)}")
    out: dict[str, FitParameter] = {}
    for name in names:
        templates, kind, lo, hi, scale = _TEMPLATES[name]
        for j in joints:
            t = getattr(params, j).pam_type
            keys = tuple(k.format(j=j, t=t) for k in templates)
            label = f"pam.{t}.{name}" if "{t}" in templates[0] else f"{j}.{name}"
            out.setdefault(label, FitParameter(label, keys, kind, lo, hi, scale))
    return list(out.values())


def _get(flat: dict[str, Any], key: str) -> float:
    base, _, index = key.rpartition(".")
    if index.isdigit():
        return float(flat[base][int(index)])
    return float(flat[key])


def _set(flat: dict[str, Any], key: str, value: float) -> None:
    base, _, index = key.rpartition(".")
    if index.isdigit():
        pair = list(flat[base])
        pair[int(index)] = value
        flat[base] = tuple(pair)
    else:
        flat[key] = value


def _bounds(p: FitParameter, flat: dict[str, Any], specs: dict[str, Any]) -> tuple[float, float]:
    """[lo, hi] of x, narrowed so that every key stays inside its parameter range."""
    lo, hi = p.lo, p.hi
    for key in p.keys:
        base = key.rpartition(".")[0] if key.rpartition(".")[2].isdigit() else key
        spec, start = specs[base], _get(flat, key)
        for bound, side in ((spec.lo, "lo"), (spec.hi, "hi")):
            if bound is None:
                continue
            x = {"offset": bound - start, "value": bound}.get(p.kind, bound / start if start else math.inf)
            if side == "lo":
                lo = max(lo, x)
            else:
                hi = min(hi, x)
    return lo, hi


def _start(p: FitParameter, flat: dict[str, Any]) -> float:
    return {"offset": 0.0, "scale": 1.0}.get(p.kind, _get(flat, p.keys[0]))


def apply(params: PlantParams, fitted: Sequence[FitParameter], x: Sequence[float] | np.ndarray,
          base: dict[str, Any] | None = None) -> PlantParams:
    """``params`` with each fitted parameter set to its x (see :class:`FitParameter`).

    Raises:
        ConfigError: the values make an invalid rig (e.g. a muscle stretched beyond its limit).
    """
    flat = dict(base or to_flat(params))
    out = dict(flat)
    for p, xi in zip(fitted, x, strict=True):
        for key in p.keys:
            start = _get(flat, key)
            _set(out, key, {"offset": start + xi, "scale": start * xi}.get(p.kind, xi))
    return build(PlantParams, unflatten(out), prefix="plant.")


def value_of(p: FitParameter, x: float, flat: dict[str, Any]) -> float:
    """The parameter's first key's value [SI] at x."""
    start = _get(flat, p.keys[0])
    return {"offset": start + x, "scale": start * x}.get(p.kind, x)


def simulate(params: PlantParams, recording: PlantRecording, supply: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Angles (n, joints) [rad] and gauge pressures (n, muscles) [Pa] of the twin ``params`` under the
    recording's commands, from the twin's rest state, without sensors. ``supply`` [Pa gauge] per
    period; none: the recorded one, else the nominal ``params.supply_pressure`` throughout.

    Raises:
        PlantError: the run left the model's domain.
    """
    fast = params.compiled()
    if supply is None:
        supply = (recording.supply if recording.supply is not None
                  else np.full(len(recording.t), params.supply_pressure))
    traj = Rig(fast, joints=recording.joints).run(recording.volts, recording.dt, sensors=False, supply=supply)
    return traj.theta, traj.pressure


@dataclass(frozen=True)
class FitOptions:
    """Settings of a fit."""

    settle: float = 2.0
    """Leading time [s] left out of the residuals (the twin starts from its own rest state)."""
    angle_scale: float = math.radians(1.0)
    """Angle error [rad] that counts as one unit of residual."""
    pressure_scale: float = 0.1e5
    """Pressure error [Pa] that counts as one unit of residual."""
    max_evaluations: int = 400
    """The optimiser's evaluation limit (scipy ``max_nfev``; the simulations of the finite-difference
    Jacobian come on top)."""
    droop_spacing: float = 5.0
    """Spacing [s] of the knots of the fitted supply droop, for a bag without /rig/supply (0: the
    nominal supply throughout). The regulator's droop under varying flow (plant.supply_ripple) then
    is not in the bag; a piecewise-linear droop of 0-20 % is fitted beside the parameters, as a
    nuisance signal."""


@dataclass
class FitResult:
    """What :func:`fit_plant` found."""

    parameters: list[FitParameter]
    start: list[float]
    """Each parameter's value [SI] before the fit."""
    fitted: list[float]
    """... and after."""
    ci95: list[float]
    """Half-width of each fitted value's 95 % confidence interval [SI] (NaN: not identifiable)."""
    correlation: np.ndarray
    rms_before: dict[str, float]
    """RMS error per channel: ``<joint>`` [deg], ``<muscle>`` [bar]."""
    rms_after: dict[str, float]
    params: PlantParams
    """The calibrated twin."""
    evaluations: int
    wall: float
    """Wall time [s]."""
    interrupted: bool = False
    droop: tuple[np.ndarray, np.ndarray] = field(default=(np.empty(0), np.empty(0)), repr=False)
    """The fitted supply droop: knot times [s] and fractions."""
    simulated_before: tuple[np.ndarray, np.ndarray] = field(default=(np.empty(0), np.empty(0)), repr=False)
    simulated_after: tuple[np.ndarray, np.ndarray] = field(default=(np.empty(0), np.empty(0)), repr=False)

    def unidentifiable(self) -> list[tuple[str, str, float]]:
        """Pairs of parameters correlated beyond :data:`CORRELATED`, with the correlation."""
        n = len(self.parameters)
        return [(self.parameters[i].name, self.parameters[j].name, float(self.correlation[i, j]))
                for i in range(n) for j in range(i + 1, n) if abs(self.correlation[i, j]) > CORRELATED]

    def report(self) -> dict[str, Any]:
        """The JSON report."""
        return {
            "parameters": [{"name": p.name, "unit": unit_of(p), "start": s, "fitted": f,
                            "ci95": None if math.isnan(c) else c}
                           for p, s, f, c in zip(self.parameters, self.start, self.fitted, self.ci95,
                                                 strict=True)],
            "rms_before": self.rms_before, "rms_after": self.rms_after,
            "rms_units": {"joints": "deg", "muscles": "bar"},
            "correlation": self.correlation.tolist(),
            "unidentifiable": [{"a": a, "b": b, "correlation": r} for a, b, r in self.unidentifiable()],
            "evaluations": self.evaluations, "wall_s": self.wall, "interrupted": self.interrupted,
            "supply_droop": {"t_s": self.droop[0].tolist(), "fraction": self.droop[1].tolist()},
        }


_UNITS = {"radius": "m", "cda": "m^2", "L0": "m", "mounted_lengths": "m", "stretch_stiffness": "N"}


def unit_of(p: FitParameter) -> str:
    """The SI unit of the parameter's values."""
    return next((u for k, u in _UNITS.items() if k in p.keys[0]), "")


def _rms(recording: PlantRecording, theta: np.ndarray, pressure: np.ndarray, keep: np.ndarray
         ) -> dict[str, float]:
    out = {j: float(np.degrees(np.sqrt(np.mean((theta[keep, i] - recording.theta[keep, i]) ** 2))))
           for i, j in enumerate(recording.joints)}
    if recording.has_pressure:
        for i, m in enumerate(muscle_names(recording.joints)):
            out[m] = float(np.sqrt(np.mean((pressure[keep, i] - recording.pressure[keep, i]) ** 2)) / 1e5)
    return out


def check_recording(recording: PlantRecording, params: PlantParams, options: FitOptions) -> np.ndarray:
    """The samples the residuals use (after ``settle``).

    Raises:
        FitError: too short, no motion of a joint, or every command beyond the valve's proportional band.
    """
    keep = recording.t > options.settle
    if keep.sum() < 200:
        raise FitError(f"{recording.source}: too short: {recording.t[-1]:.1f} s of overlapping commands and "
                       f"angles; need at least {options.settle + 200 * recording.dt:g} s "
                       f"({options.settle:g} s settle + 200 periods)")
    for i, j in enumerate(recording.joints):
        valve = getattr(params, j).valve
        band = valve.s_sat * valve.u_half_span
        inside = np.abs(recording.volts[keep, i] - valve.u_centre) < band
        if inside.mean() < 0.05:
            raise FitError(f"{recording.source}: joint {j}'s valve is saturated throughout (only "
                           f"{inside.mean():.0%} of the commands inside {valve.u_centre - band:g}-"
                           f"{valve.u_centre + band:g} V): nothing to fit")
        travel = math.degrees(float(np.ptp(recording.theta[keep, i])))
        if travel < 0.5:
            raise FitError(f"{recording.source}: joint {j} does not move ({travel:.2f} deg over the bag): "
                           "nothing to fit")
    return keep


def _covariance(jac: np.ndarray, scale: np.ndarray, variance: float) -> tuple[np.ndarray, np.ndarray]:
    """The covariance of x from the Jacobian at the optimum, and which x lie in a direction the data
    does not determine (a singular value below 1e-8 of the largest, after scaling the columns by
    ``scale``; their variance is then meaningless)."""
    _, sv, vt = np.linalg.svd(jac * scale, full_matrices=False)
    good = sv > sv[0] * 1e-8
    cov_z = (vt[good].T / sv[good] ** 2) @ vt[good]
    singular = (np.abs(vt[~good]) > 0.1).any(axis=0)
    return cov_z * np.outer(scale, scale) * variance, singular


def fit_plant(recording: PlantRecording, params: PlantParams, names: Sequence[str] = DEFAULT_PARAMETERS,
              options: FitOptions | None = None, progress: Callable[[int, float], None] | None = None
              ) -> FitResult:
    """Fit ``names`` (see :func:`parameters`) of the twin ``params`` to ``recording``.

    ``progress(evaluations, cost)`` is called after each simulation. Ctrl-C (KeyboardInterrupt)
    stops the fit with the best parameters so far (``interrupted``).

    Raises:
        FitError: the recording cannot be fitted (:func:`check_recording`), or the starting twin
            leaves the model's domain on it.
    """
    from scipy.optimize import least_squares

    options = options or FitOptions()
    keep = check_recording(recording, params, options)
    fitted = parameters(names, recording.joints, params)
    flat = to_flat(params)
    specs = {name: spec for name, _, _, spec in iter_specs(PlantParams)}
    bounds = [_bounds(p, flat, specs) for p in fitted]
    x0 = np.clip([_start(p, flat) for p in fitted], [b[0] for b in bounds], [b[1] for b in bounds])
    k = len(fitted)
    knots = (np.linspace(0.0, recording.t[-1], max(2, round(recording.t[-1] / options.droop_spacing) + 1))
             if options.droop_spacing > 0 and recording.supply is None else np.empty(0))
    lo = [b[0] for b in bounds] + [0.0] * len(knots)
    hi = [b[1] for b in bounds] + [MAX_DROOP] * len(knots)
    x0 = np.concatenate([x0, np.zeros(len(knots))])
    x_scale = np.array([p.scale for p in fitted] + [0.01] * len(knots))
    use_p = recording.has_pressure
    best: dict[str, Any] = {"cost": math.inf, "x": x0.copy()}
    evaluations = 0
    size = int(keep.sum()) * (len(recording.joints) * (3 if use_p else 1))

    def supply(x: np.ndarray) -> np.ndarray | None:
        """The fitted supply [Pa gauge] (none: the recorded or nominal one)."""
        if not len(knots):
            return None
        return params.supply_pressure * (1.0 - np.interp(recording.t, knots, x[k:]))

    def residuals(x: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        evaluations += 1
        try:
            theta, pressure = simulate(apply(params, fitted, x[:k], flat), recording, supply(x))
        except (ConfigError, PlantError):
            return np.full(size, 1e3)  # outside the model's domain: far from any fit
        parts = [((theta[keep] - recording.theta[keep]) / options.angle_scale).ravel()]
        if use_p:
            parts.append(((pressure[keep] - recording.pressure[keep]) / options.pressure_scale).ravel())
        r = np.concatenate(parts)
        cost = 0.5 * float(r @ r)
        if cost < best["cost"]:
            best.update(cost=cost, x=np.array(x))
        if progress:
            progress(evaluations, cost)
        return r

    began = time.perf_counter()
    try:
        before = simulate(params, recording)
    except PlantError as exc:
        raise FitError(f"{recording.source}: the starting twin leaves the model's domain on this bag: "
                       f"{exc}") from None
    interrupted = False
    jac = None
    try:
        sol = least_squares(residuals, x0, bounds=(lo, hi), diff_step=1e-4, method="trf", x_scale=x_scale,
                            max_nfev=options.max_evaluations)
        x, jac = sol.x, sol.jac
        cost = float(sol.cost)
    except KeyboardInterrupt:
        interrupted, x, cost = True, best["x"], best["cost"]
    calibrated = apply(params, fitted, x[:k], flat)
    after = simulate(calibrated, recording, supply(x))
    m, nx = size, len(x)
    ci, corr = [math.nan] * k, np.full((k, k), np.nan)
    if jac is not None and m > nx:
        cov, singular = _covariance(jac, x_scale, 2.0 * cost / (m - nx))
        sd = np.sqrt(np.diag(cov)[:k])
        with np.errstate(invalid="ignore", divide="ignore"):  # sd 0: a parameter the bag does not move
            corr = cov[:k, :k] / np.outer(sd, sd)
        ci = [math.nan if bad else 1.96 * abs(value_of(p, xi + s, flat) - value_of(p, xi, flat))
              for p, xi, s, bad in zip(fitted, x[:k], sd, singular[:k], strict=True)]
    return FitResult(
        parameters=fitted, start=[value_of(p, xi, flat) for p, xi in zip(fitted, x0[:k], strict=True)],
        fitted=[value_of(p, xi, flat) for p, xi in zip(fitted, x[:k], strict=True)], ci95=ci,
        correlation=corr,
        rms_before=_rms(recording, *before, keep), rms_after=_rms(recording, *after, keep), params=calibrated,
        evaluations=evaluations, wall=time.perf_counter() - began, interrupted=interrupted,
        droop=(knots, x[k:].copy()), simulated_before=before, simulated_after=after)


def joints_of(joint: str | None) -> tuple[str, ...]:
    """The joints to fit: ``joint`` or all active ones."""
    return ACTIVE_JOINTS if joint is None else (joint,)

