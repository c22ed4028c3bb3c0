"""Frequency-response system identification of one joint: valve voltage -> joint angle (paper §II.A.2).

Signals. The input ``u`` is the applied valve voltage minus the valve centre [V]; ``u[k]`` is held
(zero-order hold) during sample period k. The output ``y`` is the joint angle [rad] sampled at the
end of that period. Gains are therefore in rad/V. On a uniform grid with period ``dt``, ``u[k]``
starts at ``k dt`` and ``y[k]`` is taken at ``(k + 1) dt`` (the convention of ``Rig.run``).

Frequency response. :func:`frequency_point` fits ``a sin wt + b cos wt + c + d t`` to the input
(at its hold-start times) and to the output (at its sample times) over the analysed window and
returns their phasor ratio. That ratio is the *sampled-data* response: the ZOH equivalent of the
continuous plant, ``G_zoh(e^{jw dt})``, which includes the hold's half-sample lag and aliasing and
equals ``G(jw)`` only for ``w << pi/dt``. :meth:`Model.sampled_response` gives the same quantity
for a model, so data and models are compared like for like.

Models. :class:`Model` is ``K/(tau s + 1)`` (order 1) or ``K wn^2/(s^2 + 2 zeta wn s + wn^2)``
(order 2), optionally times ``e^{-delay s}``. :func:`fit_time_domain` fits one model to one or
more records by nonlinear least squares on the simulated output (``scipy.signal.lsim`` with a
zero-order hold, ``scipy.optimize.least_squares``), the paper's method (tfest-like): the gain,
each record's initial state, offset and linear trend enter linearly and are eliminated at every
step (variable projection), so the search runs over tau (or wn, zeta) and the delay only. It is
started from :func:`fit_frequency_response` (log-ratio least squares on the sine-fit points) and,
for order 1, refined by :func:`srivc` (Young's simplified refined instrumental variable method for
continuous-time models). :func:`validate` simulates a model against a record (the paper's Fig 9).

Pure numerics: numpy and scipy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

from spanmorph_ros.core.config import param

__all__ = ["MIN_SAMPLES", "Band", "Dataset", "FitError", "FitOptions", "FrequencyPoint",
           "InsufficientDataError", "Model", "NyquistError", "SineFit", "SysidError", "TimeFit", "Validation",
           "check_sampling", "fit_frequency_response", "fit_sine", "fit_time_domain", "frequency_point",
           "simulate", "srivc", "validate", "wrap_phase"]

MIN_SAMPLES = 8
"""Fewest samples a window may hold for any fit (4 sine-fit coefficients, with a margin)."""
WEIGHTINGS = ("equal", "samples")
"""How records of one fit are weighted: ``equal`` scales each record's residual by the inverse
root of its de-trended sum of squares, so every record counts as much (the fit then minimises the
sum of the records' 1 - R^2); ``samples`` leaves them raw, so long low-frequency records dominate."""


class SysidError(ValueError):
    """Base class of the identification errors."""


class NyquistError(SysidError):
    """A frequency is at or above half the sampling rate: it cannot be measured at this dt."""

    def __init__(self, omega: float, dt: float) -> None:
        self.omega, self.dt = omega, dt
        super().__init__(f"{omega:g} rad/s is at or above the Nyquist limit pi/dt = {math.pi / dt:.4g} rad/s "
                         f"for sampling at {1.0 / dt:g} Hz (dt = {dt:g} s)")


class InsufficientDataError(SysidError):
    """A window is too short to fit (too few samples or input cycles)."""


class FitError(SysidError):
    """A fit could not be made (no data, or the optimiser failed)."""


@dataclass(frozen=True)
class FitOptions:
    """Settings of the time-domain fits (``sysid.fit`` in a params file)."""

    weighting: str = param("equal", "weighting of the records of one fit", choices=WEIGHTINGS)
    max_nfev: int = param(200, "most residual evaluations of the nonlinear least-squares search", lo=10,
                          hi=100000)
    srivc_iterations: int = param(30, "most SRIVC iterations", lo=1, hi=1000)
    srivc_tol: float = param(1e-7, "SRIVC stops when the pole moves by less than this fraction", lo=1e-15,
                             hi=0.1)
    delay_max: float = param(0.5, "largest dead time the fits may find", unit="s", lo=0.0, hi=10.0)
    tau_min: float = param(1e-3, "smallest time constant (and 1/wn) the fits may find", unit="s",
                           lo=1e-6, hi=1.0)
    tau_max: float = param(1e3, "largest time constant (and 1/wn) the fits may find", unit="s", lo=1.0,
                           hi=1e6)


@dataclass(frozen=True)
class Band:
    """A frequency band ``[lo, hi]`` rad/s, both ends included (the paper's bands share their ends)."""

    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (0.0 < self.lo <= self.hi < math.inf):
            raise SysidError(f"a band needs 0 < lo <= hi, got {self.lo!r}-{self.hi!r} rad/s")

    @classmethod
    def parse(cls, text: str) -> Band:
        """Read ``"1-3"`` (rad/s)."""
        lo, sep, hi = text.strip().partition("-")
        try:
            if not sep:
                raise ValueError
            return cls(float(lo), float(hi))
        except ValueError:
            raise SysidError(f"band {text!r}: expected LO-HI in rad/s, e.g. 1-3") from None

    @property
    def name(self) -> str:
        """``"lo-hi"`` with the shortest number formatting, e.g. ``"0.1-1"``."""
        return f"{self.lo:g}-{self.hi:g}"

    def contains(self, omega: float) -> bool:
        """Whether ``omega`` [rad/s] lies in the band (ends included, to rounding)."""
        return self.lo * (1 - 1e-9) <= omega <= self.hi * (1 + 1e-9)


@dataclass(frozen=True, eq=False)
class Dataset:
    """One record on a uniform grid: ``u`` [V, centred], ``y`` [rad], period ``dt`` [s].

    ``start``: samples before it only warm the simulation up (their input drives the model, their
    output is not fitted), e.g. the settling cycles of a sweep run. ``omega``: the input's angular
    frequency [rad/s] if it is a sine (needed by :func:`frequency_point` and :func:`validate`).
    """

    u: np.ndarray
    y: np.ndarray
    dt: float
    omega: float | None = None
    start: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        u = np.asarray(self.u, dtype=float)
        y = np.asarray(self.y, dtype=float)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)
        where = f"{self.name}: " if self.name else ""
        if u.ndim != 1 or u.shape != y.shape:
            raise SysidError(f"{where}u and y must be 1-D of one length, got {u.shape} and {y.shape}")
        if not (isinstance(self.dt, (int, float)) and 0.0 < self.dt < math.inf):
            raise SysidError(f"{where}dt must be a positive number of seconds, got {self.dt!r}")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise SysidError(f"{where}u and y must be finite")
        if not 0 <= self.start <= len(u) - MIN_SAMPLES:
            raise InsufficientDataError(f"{where}{len(u) - max(self.start, 0)} samples in the window "
                                        f"(start {self.start} of {len(u)}); need at least {MIN_SAMPLES}")
        if self.omega is not None and not 0.0 < self.omega < math.inf:
            raise SysidError(f"{where}omega must be a positive number of rad/s, got {self.omega!r}")

    @property
    def t(self) -> np.ndarray:
        """Sample times of ``y`` [s]: the end of each period, ``(k + 1) dt``."""
        return (np.arange(len(self.y)) + 1.0) * self.dt

    @property
    def window(self) -> slice:
        """The analysed samples."""
        return slice(self.start, len(self.y))

    @property
    def cycles(self) -> float:
        """Input cycles in the analysed window (NaN if ``omega`` is unknown)."""
        n = len(self.y) - self.start
        return n * self.dt * self.omega / (2 * math.pi) if self.omega else math.nan


# --- sine fits and frequency-response points ------------------------------------------------------


@dataclass(frozen=True)
class SineFit:
    """``amplitude sin(omega t + phase) + offset + trend t`` fitted by least squares.

    ``r2``: fraction of the de-trended variance (after removing the best straight line) the sine
    explains; 1 for a clean sine, ~0 for noise.
    """

    omega: float
    amplitude: float
    phase: float
    offset: float
    trend: float
    r2: float

    @property
    def phasor(self) -> complex:
        """``amplitude e^{j phase}``."""
        return self.amplitude * complex(math.cos(self.phase), math.sin(self.phase))


def _detrended_ss(t: np.ndarray, v: np.ndarray) -> float:
    """Sum of squares of ``v`` about its best straight line; 0 when that is rounding noise."""
    line = np.polynomial.polynomial.polyfit(t, v, 1)
    r = v - np.polynomial.polynomial.polyval(t, line)
    ss = float(r @ r)
    return ss if ss > 1e-20 * float(v @ v) else 0.0


def _sine_fit(t: np.ndarray, v: np.ndarray, omega: float, extra: np.ndarray | None = None) -> SineFit:
    s = t - t[0]
    columns = [np.sin(omega * t), np.cos(omega * t), np.ones_like(t), s]
    if extra is not None:
        columns.extend(extra.T)
    design = np.column_stack(columns)
    coef = _lstsq(design, v)
    residual = v - design @ coef
    total = _detrended_ss(t, v)
    r2 = 1.0 - float(residual @ residual) / total if total > 0 else 0.0
    return SineFit(omega, math.hypot(coef[0], coef[1]), math.atan2(coef[1], coef[0]),
                   float(coef[2] - coef[3] * t[0]), float(coef[3]), r2)


def fit_sine(t: np.ndarray, v: np.ndarray, omega: float) -> SineFit:
    """Least-squares sine at a known ``omega`` [rad/s] with offset and linear trend (de-trended fit).

    Raises:
        InsufficientDataError: fewer than :data:`MIN_SAMPLES` samples.
    """
    t, v = np.asarray(t, dtype=float), np.asarray(v, dtype=float)
    if len(t) < MIN_SAMPLES or t.shape != v.shape:
        raise InsufficientDataError(f"a sine fit needs at least {MIN_SAMPLES} samples of t and v of one "
                                    f"length, got {t.shape} and {v.shape}")
    if not 0.0 < omega < math.inf:
        raise SysidError(f"omega must be a positive number of rad/s, got {omega!r}")
    return _sine_fit(t, v, omega)


def check_sampling(omega: float, dt: float) -> None:
    """Raise :class:`NyquistError` if ``omega`` [rad/s] is not below pi/dt."""
    if not omega * dt < math.pi:
        raise NyquistError(omega, dt)


def wrap_phase(angle: float) -> float:
    """``angle`` [rad] wrapped into (-pi, pi]."""
    return math.pi - (math.pi - angle) % (2 * math.pi)


@dataclass(frozen=True)
class FrequencyPoint:
    """The sampled-data response at one frequency, from sine fits of input and output.

    ``gain`` [rad/V], ``phase`` [rad, in (-pi, pi]; negative: the angle lags the voltage];
    ``u_amplitude`` [V], ``y_amplitude`` [rad]; ``r2`` / ``r2_input``: sine-fit quality of output /
    input; ``cycles``: input cycles analysed; ``dt``: the sampling period [s]; ``midpoint``: the mean
    angle over the window [rad], the centre the joint swings about (paper Fig 8: it drifts with w).
    """

    omega: float
    gain: float
    phase: float
    u_amplitude: float
    y_amplitude: float
    r2: float
    r2_input: float
    cycles: float
    dt: float
    midpoint: float

    @property
    def response(self) -> complex:
        """``gain e^{j phase}``."""
        return self.gain * complex(math.cos(self.phase), math.sin(self.phase))


def frequency_point(data: Dataset, min_cycles: float = 2.0) -> FrequencyPoint:
    """Gain and phase of ``data`` (a sine record) at its ``omega``, over its analysed window.

    Raises:
        NyquistError: ``omega`` is at or above pi/dt.
        InsufficientDataError: fewer than ``min_cycles`` input cycles in the window, or no input.
        SysidError: ``data.omega`` is unknown.
    """
    if data.omega is None:
        raise SysidError(f"{data.name or 'record'}: frequency_point needs the input's omega")
    check_sampling(data.omega, data.dt)
    if data.cycles + data.dt * data.omega / (2 * math.pi) < min_cycles:  # to within a sample
        raise InsufficientDataError(f"{data.name or 'record'}: {data.cycles:.2f} input cycles of "
                                    f"{data.omega:g} rad/s in the window; need at least {min_cycles:g}")
    w = data.window
    t_y = data.t[w]
    fu = fit_sine(t_y - data.dt, data.u[w], data.omega)
    fy = fit_sine(t_y, data.y[w], data.omega)
    if fu.amplitude <= 0.0:
        raise InsufficientDataError(f"{data.name or 'record'}: the input has no component at "
                                    f"{data.omega:g} rad/s")
    h = fy.phasor / fu.phasor
    return FrequencyPoint(data.omega, abs(h), wrap_phase(math.atan2(h.imag, h.real)), fu.amplitude,
                          fy.amplitude, fy.r2, fu.r2, data.cycles, data.dt, float(np.mean(data.y[w])))


# --- models and simulation -------------------------------------------------------------------------


@dataclass(frozen=True)
class Model:
    """A continuous model of angle [rad] against centred valve voltage [V].

    Order 1: ``gain / (tau s + 1)``; order 2: ``gain wn^2 / (s^2 + 2 zeta wn s + wn^2)``; both times
    ``e^{-delay s}``. ``gain`` [rad/V] (negative if the angle falls as the voltage rises), ``tau``
    [s], ``wn`` [rad/s], ``delay`` [s]. Unused fields are 0.
    """

    order: int
    gain: float
    tau: float = 0.0
    wn: float = 0.0
    zeta: float = 0.0
    delay: float = 0.0

    def __post_init__(self) -> None:
        ok = math.isfinite(self.gain) and math.isfinite(self.delay) and self.delay >= 0.0
        if self.order == 1:
            ok = ok and 0.0 < self.tau < math.inf
        elif self.order == 2:
            ok = ok and 0.0 < self.wn < math.inf and 0.0 < self.zeta < math.inf
        else:
            ok = False
        if not ok:
            raise SysidError(f"not a valid model: {self!r} (order 1 needs tau > 0, order 2 wn, zeta > 0; "
                             "delay >= 0)")

    @property
    def num(self) -> list[float]:
        """Numerator coefficients of the rational part, highest power first."""
        return [self.gain] if self.order == 1 else [self.gain * self.wn**2]

    @property
    def den(self) -> list[float]:
        """Denominator coefficients, highest power first."""
        if self.order == 1:
            return [self.tau, 1.0]
        return [1.0, 2.0 * self.zeta * self.wn, self.wn**2]

    def response(self, omega: np.ndarray | float) -> np.ndarray:
        """Continuous frequency response ``G(j omega) e^{-j omega delay}`` [rad/V]."""
        s = 1j * np.asarray(omega, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s) * np.exp(-s * self.delay)

    def sampled_response(self, omega: np.ndarray | float, dt: float) -> np.ndarray:
        """Sampled-data response at period ``dt`` [s]: what :func:`frequency_point` measures.

        The ZOH equivalent of the rational part times the sampled delay as :func:`simulate` applies
        it (whole samples, then a linear blend of the two neighbouring samples for the fraction).
        """
        z = np.exp(1j * np.asarray(omega, dtype=float) * dt)
        if self.order == 1:  # closed form of the ZOH equivalent
            pole = math.exp(-dt / self.tau)
            rational = self.gain * (1.0 - pole) / (z - pole)
        else:
            numd, dend, _ = signal.cont2discrete((self.num, self.den), dt, method="zoh")
            rational = np.polyval(np.ravel(numd), z) / np.polyval(dend, z)
        m, f = divmod(self.delay / dt, 1.0)
        return rational * z ** (-m) * ((1.0 - f) + f / z)

    def with_gain(self, gain: float) -> Model:
        """The same dynamics with another gain."""
        return Model(self.order, gain, self.tau, self.wn, self.zeta, self.delay)

    def describe(self) -> str:
        """The transfer function as text, e.g. ``0.41/(0.31 s + 1)`` (rad/V, s)."""
        if self.order == 1:
            text = f"{self.gain:.4g}/({self.tau:.4g} s + 1)"
        else:
            wn = f"{self.wn:.4g}"
            text = f"{self.gain:.4g}*{wn}^2/(s^2 + 2*{self.zeta:.4g}*{wn} s + {wn}^2)"
        return text + (f" e^(-{self.delay:.4g} s)" if self.delay > 0 else "")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields with units in the keys."""
        out: dict[str, Any] = {"order": self.order, "gain_rad_per_V": self.gain}
        if self.order == 1:
            out["tau_s"] = self.tau
        else:
            out.update(wn_rad_per_s=self.wn, zeta=self.zeta)
        out["delay_s"] = self.delay
        out["transfer_function"] = self.describe()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Model:
        """Inverse of :meth:`to_dict`.

        Raises:
            SysidError: a key is missing or a value is invalid.
        """
        try:
            order = int(d["order"])
            if order == 1:
                return cls(1, float(d["gain_rad_per_V"]), tau=float(d["tau_s"]), delay=float(d["delay_s"]))
            return cls(order, float(d["gain_rad_per_V"]), wn=float(d["wn_rad_per_s"]), zeta=float(d["zeta"]),
                       delay=float(d["delay_s"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise SysidError(f"not a model record: {d!r} ({exc})") from None


def _delayed(u: np.ndarray, delay: float, dt: float) -> np.ndarray:
    """``u`` delayed by ``delay`` [s]: whole samples, then a linear blend for the fraction.

    The blend keeps the centroid of each held pulse at the true delay and makes the fit cost smooth
    in the delay. Before the record, the input is taken as ``u[0]``.
    """
    if delay <= 0.0:
        return u
    m, f = divmod(delay / dt, 1.0)
    m = int(m)
    pad = np.concatenate([np.full(m + 1, u[0]), u])
    n = len(u)
    return (1.0 - f) * pad[1:n + 1] + f * pad[:n]


def simulate(model: Model, u: np.ndarray, dt: float) -> np.ndarray:
    """Output [rad] of ``model`` from rest for the held input ``u`` [V]; ``y[k]`` at the end of period k."""
    u = np.asarray(u, dtype=float)
    ud = _delayed(u, model.delay, dt)
    t = np.arange(len(u) + 1) * dt
    _, y, _ = signal.lsim((model.num, model.den), np.append(ud, ud[-1]), t, interp=False)
    return np.atleast_1d(y)[1:]


def _modes(model: Model, s: np.ndarray) -> np.ndarray:
    """Free-response basis of the rational part on window times ``s`` [s from the window start]."""
    if model.order == 1:
        return np.exp(-s / model.tau)[:, None]
    zeta, wn = model.zeta, model.wn
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        decay = np.exp(-zeta * wn * s)
        return np.column_stack([decay * np.cos(wd * s), decay * np.sin(wd * s) / wd])
    root = wn * math.sqrt(zeta * zeta - 1.0)
    p1, gap = -zeta * wn + root, -2.0 * root  # p2 = p1 + gap
    e1 = np.exp(p1 * s)
    second = e1 * np.expm1(gap * s) / gap if gap != 0.0 else s * e1
    return np.column_stack([e1, second])


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares with column scaling (the columns differ by orders of magnitude)."""
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0.0] = 1.0
    coef, *_ = np.linalg.lstsq(a / norms, b, rcond=None)
    return coef / norms


# --- time-domain fit (output error, variable projection) ------------------------------------------


@dataclass(frozen=True)
class TimeFit:
    """Result of :func:`fit_time_domain`.

    ``r2`` per record (1 - SSE / de-trended sum of squares, over its window), ``r2_total`` pooled,
    ``rmse`` [rad] pooled; ``initial`` the estimate the search started from (SRIVC for order 1,
    else the frequency-response fit); ``nfev`` residual evaluations.
    """

    model: Model
    r2: tuple[float, ...]
    r2_total: float
    rmse: float
    initial: Model
    nfev: int
    message: str


@dataclass
class _Problem:
    """Stacked records of one fit, with their weights and nuisance columns."""

    data: Sequence[Dataset]
    weighting: str
    y: list[np.ndarray] = field(default_factory=list)
    s: list[np.ndarray] = field(default_factory=list)
    ss: list[float] = field(default_factory=list)
    weights: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        for d in self.data:
            w = d.window
            t = d.t[w]
            self.y.append(d.y[w])
            self.s.append(t - t[0])
            ss = _detrended_ss(t, d.y[w])
            if ss == 0.0:
                raise InsufficientDataError(f"{d.name or 'record'}: the output does not vary in the window")
            self.ss.append(ss)
        self.weights = ([1.0 / math.sqrt(ss) for ss in self.ss] if self.weighting == "equal"
                        else [1.0] * len(self.ss))

    def solve(self, shape: Model) -> tuple[float, list[np.ndarray]]:
        """Best gain for the unit-gain ``shape`` and the residual of each record (unweighted)."""
        blocks = []
        forced = []
        for d, s in zip(self.data, self.s, strict=True):
            forced.append(simulate(shape, d.u, d.dt)[d.window])
            blocks.append(np.column_stack([_modes(shape, s), np.ones_like(s), s]))
        width = sum(b.shape[1] for b in blocks)
        rows = []
        col = 1
        for f, b, wt in zip(forced, blocks, self.weights, strict=True):
            row = np.zeros((len(f), 1 + width))
            row[:, 0] = f
            row[:, col:col + b.shape[1]] = b
            col += b.shape[1]
            rows.append(row * wt)
        design = np.vstack(rows)
        rhs = np.concatenate([y * wt for y, wt in zip(self.y, self.weights, strict=True)])
        coef = _lstsq(design, rhs)
        residual = rhs - design @ coef
        out, i = [], 0
        for y, wt in zip(self.y, self.weights, strict=True):
            out.append(residual[i:i + len(y)] / wt)
            i += len(y)
        return float(coef[0]), out

    def weighted(self, residuals: list[np.ndarray]) -> np.ndarray:
        """All residuals, weighted, in one vector."""
        return np.concatenate([r * w for r, w in zip(residuals, self.weights, strict=True)])


def _shape(order: int, x: np.ndarray, delay: bool) -> Model:
    """Unit-gain model from search variables (logs of tau or of wn, zeta; then the delay)."""
    d = float(x[-1]) if delay else 0.0
    if order == 1:
        return Model(1, 1.0, tau=math.exp(x[0]), delay=d)
    return Model(2, 1.0, wn=math.exp(x[0]), zeta=math.exp(x[1]), delay=d)


def _variables(model: Model, delay: bool) -> list[float]:
    x = [math.log(model.tau)] if model.order == 1 else [math.log(model.wn), math.log(model.zeta)]
    return x + ([model.delay] if delay else [])


def _check_records(data: Sequence[Dataset], what: str) -> None:
    if not data:
        raise FitError(f"{what}: no records to fit")


def fit_time_domain(data: Sequence[Dataset], order: int = 1, delay: bool = False, init: Model | None = None,
                    options: FitOptions | None = None) -> TimeFit:
    """Fit one model of ``order`` (1 or 2), with a dead time if ``delay``, to all records ``data``.

    Each record keeps its own initial state, offset and linear trend (nuisance, fitted linearly);
    the gain and dynamics are shared. ``init`` defaults to :func:`fit_frequency_response` on the
    records' sine-fit points (records need ``omega``) then, for order 1, :func:`srivc` from there
    (unless SRIVC fails, as it does when no first-order pole fits the phase).

    Raises:
        FitError: no records, or no starting point can be found.
        InsufficientDataError: a record's output is constant over its window.
    """
    options = options or FitOptions()
    _check_records(data, "fit_time_domain")
    if order not in (1, 2):
        raise FitError(f"order must be 1 or 2, got {order!r}")
    if init is None:
        if any(d.omega is None for d in data):
            raise FitError("fit_time_domain needs init when a record has no omega")
        init = fit_frequency_response([frequency_point(d, 0.0) for d in data], order, delay, options)
        if order == 1:
            try:
                init = srivc(data, init.tau, init.delay, options)
            except FitError:  # e.g. a phase beyond -90 deg that no first-order pole gives: start from the
                pass  # frequency-response fit, and let the R^2 of the result tell how poor the model is
    problem = _Problem(data, options.weighting)
    lo_t, hi_t = math.log(options.tau_min), math.log(options.tau_max)
    if order == 1:
        lower, upper = [lo_t], [hi_t]
    else:
        lower, upper = [-hi_t, math.log(0.02)], [-lo_t, math.log(50.0)]
    if delay:
        lower.append(0.0)
        upper.append(options.delay_max)
    x0 = np.clip(_variables(init, delay), np.array(lower) + 1e-9, np.array(upper) - 1e-9)

    def residual(x: np.ndarray) -> np.ndarray:
        return problem.weighted(problem.solve(_shape(order, x, delay))[1])

    sol = least_squares(residual, x0, bounds=(lower, upper), max_nfev=options.max_nfev, x_scale=1.0,
                        diff_step=1e-7)
    shape = _shape(order, sol.x, delay)
    gain, residuals = problem.solve(shape)
    sse = [float(r @ r) for r in residuals]
    r2 = tuple(1.0 - e / ss for e, ss in zip(sse, problem.ss, strict=True))
    n = sum(len(r) for r in residuals)
    return TimeFit(shape.with_gain(gain), r2, 1.0 - sum(sse) / sum(problem.ss), math.sqrt(sum(sse) / n), init,
                   int(sol.nfev), str(sol.message))


# --- SRIVC (first order) ---------------------------------------------------------------------------


def _filter_sampled(pole: float, v: np.ndarray, dt: float) -> np.ndarray:
    """``v`` (samples at k dt, linear between them) through ``1/(s + pole)`` from rest."""
    t = np.arange(len(v)) * dt
    _, out, _ = signal.lsim(([1.0], [1.0, pole]), v, t, interp=True)
    return np.atleast_1d(out)


def srivc(data: Sequence[Dataset], tau0: float, delay: float = 0.0, options: FitOptions | None = None
          ) -> Model:
    """First-order ``K/(tau s + 1)`` by the simplified refined instrumental variable method (Young).

    Starting from ``tau0`` [s], each iteration prefilters input and output with ``1/(s + a)`` (``a``
    = 1/tau, the current estimate), builds the instrument from the current model's noise-free output
    and solves the IV normal equations of ``y' + a y = b u + c + d t`` (with the offset, trend and
    filter start-up terms of each record as extra regressors); it stops when ``a`` moves by less
    than ``options.srivc_tol`` relatively. The input is delayed by ``delay`` [s] first.

    Raises:
        FitError: no records, or the estimate becomes unstable (a <= 0).
    """
    options = options or FitOptions()
    _check_records(data, "srivc")
    problem = _Problem(data, options.weighting)
    u_delayed = [_delayed(d.u, delay, d.dt) for d in data]
    a, b = 1.0 / tau0, 0.0
    for _ in range(options.srivc_iterations):
        model = Model(1, b / a if b else 1.0, tau=1.0 / a)
        rows_phi, rows_psi, rhs = [], [], []
        width = 3 * len(data)
        for j, (d, u, wt) in enumerate(zip(data, u_delayed, problem.weights, strict=True)):
            w = d.window
            n = len(d.y)
            t = np.arange(n) * d.dt
            y_f = _filter_sampled(a, d.y, d.dt)
            u_f = simulate(Model(1, 1.0 / a, tau=1.0 / a), u, d.dt)  # 1/(s + a) of the held input
            x_f = _filter_sampled(a, simulate(model, u, d.dt), d.dt)
            start = np.exp(-a * t)
            one_f = (1.0 - start) / a  # 1/(s + a) of 1 and of t, from rest at t = 0
            t_f = t / a - one_f / a
            nuisance = np.zeros((n, width))
            nuisance[:, 3 * j:3 * j + 3] = np.column_stack([one_f, t_f, start])
            rows_phi.append(np.column_stack([-y_f, u_f, nuisance])[w] * wt)
            rows_psi.append(np.column_stack([-x_f, u_f, nuisance])[w] * wt)
            rhs.append((d.y - a * y_f)[w] * wt)
        phi, psi, target = np.vstack(rows_phi), np.vstack(rows_psi), np.concatenate(rhs)
        norms = np.linalg.norm(phi, axis=0)
        norms[norms == 0.0] = 1.0
        try:
            theta = np.linalg.solve((psi / norms).T @ (phi / norms), (psi / norms).T @ target) / norms
        except np.linalg.LinAlgError:
            raise FitError(f"SRIVC: singular normal equations at tau = {1.0 / a:.4g} s (the records do "
                           "not determine a first-order model)") from None
        a_new, b = float(theta[0]), float(theta[1])
        if not a_new > 0.0:
            raise FitError(f"SRIVC diverged (pole {a_new:g} 1/s); the data are not first-order-like")
        moved = abs(a_new - a) / a
        a = a_new
        if moved < options.srivc_tol:
            break
    return Model(1, b / a, tau=1.0 / a, delay=delay)


# --- frequency-response fit ------------------------------------------------------------------------


def _fr_fit(omega: np.ndarray, dts: np.ndarray, data: np.ndarray, order: int, delay: bool,
            options: FitOptions) -> tuple[Model, float]:
    """Positive-gain model of ``order`` fitted to responses ``data``; returns it and its cost."""
    groups = [(float(dt), dts == dt) for dt in np.unique(dts)]
    lo_t, hi_t = math.log(options.tau_min), math.log(options.tau_max)
    taus = np.geomspace(0.3 / omega[-1], 3.0 / omega[0], 7)
    k0 = math.log(abs(data[0]))
    if order == 1:
        starts = [[k0, math.log(tau)] for tau in taus]
        lower, upper = [-50.0, lo_t], [50.0, hi_t]
    else:
        starts = [[k0, -math.log(tau), math.log(zeta)] for tau in taus for zeta in (0.3, 0.7, 1.5)]
        lower, upper = [-50.0, -hi_t, math.log(0.02)], [50.0, -lo_t, math.log(50.0)]

    def model_of(x: np.ndarray) -> Model:
        return _shape(order, x[1:], delay).with_gain(math.exp(x[0]))

    def residual(x: np.ndarray) -> np.ndarray:
        m = model_of(x)
        h = np.empty(len(omega), dtype=complex)
        for dt, mask in groups:
            h[mask] = m.sampled_response(omega[mask], dt)
        r = np.log(h / data)
        return np.concatenate([r.real, np.angle(np.exp(1j * r.imag))])

    def best_of(fun: Any, starts: list[list[float]], lower: list[float], upper: list[float]) -> Any:
        sols = [least_squares(fun, np.clip(x0, np.array(lower) + 1e-9, np.array(upper) - 1e-9),
                              bounds=(lower, upper), max_nfev=options.max_nfev) for x0 in starts]
        return min(sols, key=lambda sol: sol.cost)

    if delay:
        no_delay = best_of(lambda x: residual(np.append(x, 0.0)), starts, lower, upper).x
        delays = [0.0, 0.1 * math.pi / omega[-1], 0.5 * math.pi / omega[-1]]
        starts = [[*no_delay, min(d, options.delay_max)] for d in delays]
        lower, upper = [*lower, 0.0], [*upper, options.delay_max]
    sol = best_of(residual, starts, lower, upper)
    return model_of(sol.x), float(sol.cost)


def fit_frequency_response(points: Sequence[FrequencyPoint], order: int = 1, delay: bool = False,
                           options: FitOptions | None = None) -> Model:
    """Fit a model to sine-fit points by least squares on ``log(H_model / H_data)``.

    The real part of the log ratio is the log-magnitude error, the imaginary part the phase error
    (wrapped), so every point weighs the same whatever its gain. Models are compared through
    :meth:`Model.sampled_response` at each point's ``dt``. The gain's sign is the one with which a
    delay-free first-order model fits better. A grid of starting points guards against local
    minima; with a delay, the delay-free fit comes first and is refined from a few delays (the
    wrapped phase makes the cost multimodal in the delay).

    Raises:
        FitError: fewer data than parameters.
    """
    options = options or FitOptions()
    n_par = (2 if order == 1 else 3) + int(delay)
    if not points or len(points) * 2 < n_par:
        raise FitError(f"fit_frequency_response: {len(points)} points cannot fix {n_par} parameters")
    pts = sorted(points, key=lambda p: p.omega)
    omega = np.array([p.omega for p in pts])
    dts = np.array([p.dt for p in pts])
    data = np.array([p.response for p in pts])
    trials = {sign: _fr_fit(omega, dts, sign * data, 1, False, options) for sign in (1.0, -1.0)}
    sign = min(trials, key=lambda k: trials[k][1])
    model = trials[sign][0] if order == 1 and not delay else _fr_fit(omega, dts, sign * data, order, delay,
                                                                     options)[0]
    return model.with_gain(sign * model.gain)


# --- validation (Fig 9) ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Validation:
    """A model simulated against a sine record.

    ``amplitude_error``: 100 (model - measured)/measured amplitude at the record's omega [%];
    positive: the model over-predicts. ``phase_error``: model minus measured phase [rad].
    ``r2``: 1 - SSE / sum of squares of the de-trended measured angle, the model's steady output
    against the measurement (amplitude and phase together; may be negative). ``fit_r2``: the band
    fit's own criterion with the model's gain and dynamics fixed: only the record's initial state,
    offset and trend are fitted (for a band's own model on its own records, its ``TimeFit.r2``).
    ``t``, ``y``, ``y_model``: window times [s] and de-trended measured / simulated angle [rad]
    (offset, trend and, for the model, its start-up transient removed), for plotting.
    """

    omega: float
    amplitude_error: float
    phase_error: float
    r2: float
    fit_r2: float
    data_amplitude: float
    model_amplitude: float
    t: np.ndarray
    y: np.ndarray
    y_model: np.ndarray


def validate(model: Model, data: Dataset) -> Validation:
    """Simulate ``model`` on ``data``'s input (warm-up included) and compare sine amplitudes.

    Raises:
        SysidError: ``data.omega`` is unknown. NyquistError: as :func:`frequency_point`.
    """
    if data.omega is None:
        raise SysidError(f"{data.name or 'record'}: validate needs the input's omega")
    check_sampling(data.omega, data.dt)
    w = data.window
    t = data.t[w]
    y_sim = simulate(model, data.u, data.dt)[w]
    fd = fit_sine(t, data.y[w], data.omega)
    fm = _sine_fit(t, y_sim, data.omega, extra=_modes(model, t - t[0]))
    err = 100.0 * (fm.amplitude - fd.amplitude) / fd.amplitude if fd.amplitude > 0 else math.inf
    y = data.y[w] - (fd.offset + fd.trend * t)
    y_model = fm.amplitude * np.sin(fm.omega * t + fm.phase)
    total = _detrended_ss(t, data.y[w])
    r2 = 1.0 - float(np.sum((y - y_model) ** 2)) / total if total > 0 else -math.inf
    s = t - t[0]
    left = data.y[w] - y_sim
    nuisance = np.column_stack([_modes(model, s), np.ones_like(s), s])
    rest = left - nuisance @ _lstsq(nuisance, left)
    fit_r2 = 1.0 - float(rest @ rest) / total if total > 0 else -math.inf
    return Validation(data.omega, err, wrap_phase(fm.phase - fd.phase), r2, fit_r2, fd.amplitude,
                      fm.amplitude, t, y, y_model)
