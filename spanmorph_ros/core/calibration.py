"""Sensor calibration: ADC counts <-> engineering units, and a filtered angle/velocity estimate.

Joint potentiometers (one per actuated joint, read by an n-bit ADC)::

    counts = offset_counts + sign * counts_per_rad * angle      angle [rad]
    angle  = sign * (counts - offset_counts) / counts_per_rad

The default (10-bit ADC, offset 0, 1023/pi counts/rad, sign +1) spreads 0..180 deg over the whole
ADC range: 1 count = 3.07 mrad = 0.176 deg [A].

SPAU pressure transducers measure gauge pressure, linear in counts from ``gauge_at_zero`` (code 0)
to ``gauge_at_full_scale`` (top code); :class:`PressureSensor` returns absolute pressure
(gauge + ``p_atm``), as sensor_msgs/FluidPressure carries it.

Both directions exist so that the simulated sensors encode with exactly the calibration the
live pipeline decodes with. Encoding rounds half up and clips to the ADC range, as an ADC does.
A decoded count outside 0 .. 2^bits - 1 cannot come from the ADC and raises
:class:`CountsOutOfRange`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param, section

__all__ = ["AngleFilter", "CountsOutOfRange", "FilterParams", "PotParams", "Potentiometer",
           "PotentiometerParams", "PressureParams", "PressureSensor"]


class CountsOutOfRange(ValueError):
    """An ADC reading lies outside 0 .. 2^bits - 1 (a corrupt sample or a wrong ``adc_bits``)."""

    def __init__(self, sensor: str, counts: int, top: int) -> None:
        self.sensor = sensor
        self.counts = counts
        self.top = top
        super().__init__(f"{sensor}: ADC reading {counts!r} outside 0..{top}")


def _adc_bits(doc: str) -> int:
    return param(10, doc, lo=1, hi=16)


@dataclass(frozen=True)
class PotParams:
    """Calibration of one joint potentiometer (YAML section ``calibration.<joint>``)."""

    offset_counts: float = param(0.0, "ADC reading at the joint's 0 rad", unit="counts",
                                 lo=-65535.0, hi=65535.0)
    counts_per_rad: float = param(1023.0 / math.pi, "potentiometer gain (default: 0..180 deg over a "
                                  "10-bit ADC) [A]", unit="counts/rad", lo=1.0, hi=1e6)
    sign: int = param(1, "+1: the reading rises with the joint angle; -1: it falls", lo=-1, hi=1)

    def validate(self) -> None:
        """Check that ``sign`` is +1 or -1."""
        if self.sign == 0:
            raise ConfigError("sign", "must be +1 or -1, got 0")


@dataclass(frozen=True)
class PotentiometerParams:
    """The joint potentiometers and their ADC (YAML section ``calibration``)."""

    adc_bits: int = _adc_bits("resolution of the potentiometer ADC")
    rail_margin_counts: int = param(0, "readings fewer than this many counts from 0 or from the top "
                                    "code are reported as at an ADC rail (0: no rail check) [A]",
                                    unit="counts", lo=0, hi=1000)
    shoulder: PotParams = section(PotParams, "shoulder potentiometer")
    elbow: PotParams = section(PotParams, "elbow potentiometer")

    def validate(self) -> None:
        """Check that the rail margins leave part of the ADC range."""
        top = (1 << self.adc_bits) - 1
        if 2 * self.rail_margin_counts >= top:
            raise ConfigError("rail_margin_counts", f"must be below half the ADC range ({top} counts "
                              f"for {self.adc_bits} bits), got {self.rail_margin_counts}")


@dataclass(frozen=True)
class PressureParams:
    """One SPAU pressure transducer and its ADC (SPAU-P10: 0-10 bar gauge) [A]."""

    adc_bits: int = _adc_bits("resolution of the pressure ADC")
    gauge_at_zero: float = param(0.0, "gauge pressure at code 0", unit="Pa", lo=-1e5, hi=2e6)
    gauge_at_full_scale: float = param(1e6, "gauge pressure at the top code", unit="Pa", lo=-1e5, hi=2e6)
    p_atm: float = param(101325.0, "ambient pressure added to the gauge reading", unit="Pa",
                         lo=5e4, hi=1.2e5)

    def validate(self) -> None:
        """Check that the transducer range is not empty."""
        if not self.gauge_at_zero < self.gauge_at_full_scale:
            raise ConfigError("gauge_at_zero", f"must be below gauge_at_full_scale = "
                              f"{self.gauge_at_full_scale:g} Pa, got {self.gauge_at_zero:g} Pa")


class _Linear:
    """A linear ADC channel: value = (counts - c0) / gain, counts clipped to 0 .. top on encoding."""

    __slots__ = ("name", "top", "_c0", "_gain")

    def __init__(self, name: str, bits: int, c0: float, gain: float) -> None:
        self.name = name
        self.top = (1 << bits) - 1
        self._c0 = c0
        self._gain = gain

    def _decode(self, counts: int) -> float:
        if not 0 <= counts <= self.top:
            raise CountsOutOfRange(self.name, counts, self.top)
        return (counts - self._c0) / self._gain

    def _encode(self, value: float) -> int:
        if not math.isfinite(value):
            raise ValueError(f"{self.name}: cannot encode a non-finite value {value!r}")
        code = math.floor(self._c0 + value * self._gain + 0.5)
        return 0 if code < 0 else self.top if code > self.top else code


class Potentiometer(_Linear):
    """Counts <-> angle [rad] of one joint potentiometer.

    Args:
        name: joint name, used in error messages.
        params: the joint's calibration.
        adc: the ADC settings (bits, rail margin).
    """

    __slots__ = ("_margin",)

    def __init__(self, name: str, params: PotParams, adc: PotentiometerParams) -> None:
        super().__init__(name, adc.adc_bits, params.offset_counts, params.sign * params.counts_per_rad)
        self._margin = adc.rail_margin_counts

    def angle(self, counts: int) -> float:
        """Joint angle [rad] of an ADC reading.

        Raises:
            CountsOutOfRange: ``counts`` is outside 0 .. 2^bits - 1.
        """
        return self._decode(counts)

    def counts(self, angle: float) -> int:
        """ADC reading of joint angle ``angle`` [rad] (rounded half up, clipped to the ADC range).

        Raises:
            ValueError: ``angle`` is NaN or infinite.
        """
        return self._encode(angle)

    def at_rail(self, counts: int) -> bool:
        """Whether a reading is fewer than ``rail_margin_counts`` counts from 0 or from the top code."""
        return counts < self._margin or counts > self.top - self._margin


class PressureSensor(_Linear):
    """Counts <-> absolute pressure [Pa] of one SPAU transducer."""

    __slots__ = ("_p_atm",)

    def __init__(self, name: str, params: PressureParams) -> None:
        top = (1 << params.adc_bits) - 1
        gain = top / (params.gauge_at_full_scale - params.gauge_at_zero)
        super().__init__(name, params.adc_bits, -params.gauge_at_zero * gain, gain)
        self._p_atm = params.p_atm

    def pressure(self, counts: int) -> float:
        """Absolute pressure [Pa] of an ADC reading.

        Raises:
            CountsOutOfRange: ``counts`` is outside 0 .. 2^bits - 1.
        """
        return self._decode(counts) + self._p_atm

    def counts(self, pressure: float) -> int:
        """ADC reading of absolute pressure ``pressure`` [Pa] (rounded half up, clipped).

        Raises:
            ValueError: ``pressure`` is NaN or infinite.
        """
        return self._encode(pressure - self._p_atm)


@dataclass(frozen=True)
class FilterParams:
    """Smoothing of the published joint angle and velocity (YAML section ``filter``) [A]."""

    position_tau: float = param(0.0, "time constant of the low-pass on the published angle (0: off; "
                                "any lag here is lag in the control loop)", unit="s", lo=0.0, hi=10.0)
    velocity_tau: float = param(0.05, "time constant of the low-pass on the velocity estimate "
                                "(0: raw difference, 0.31 rad/s per count at 100 Hz)", unit="s",
                                lo=0.0, hi=10.0)


class AngleFilter:
    """Filtered angle [rad] and angular velocity [rad/s] of one joint from timestamped samples.

    Both filters are first order, discretised by backward Euler (stable for any dt):
    ``y += (dt / (tau + dt)) (x - y)``; tau = 0 passes the input through. The velocity input is
    the difference quotient of the raw angle. The first sample (after construction, :meth:`reset`
    or a backward time step) initialises the angle and gives velocity 0. A sample at the same time
    as the previous one returns the previous outputs. A non-finite angle returns NaN for both and
    is otherwise ignored, so the next difference spans the gap. Pass ``t`` from an origin near
    the data (not seconds since 1970) so that float seconds keep nanosecond resolution.
    """

    __slots__ = ("_tau_p", "_tau_v", "_t", "_x", "_y", "_v")

    def __init__(self, params: FilterParams) -> None:
        self._tau_p = params.position_tau
        self._tau_v = params.velocity_tau
        self.reset()

    def reset(self) -> None:
        """Forget the history; the next sample starts afresh."""
        self._t: float | None = None
        self._x = self._y = self._v = 0.0

    def update(self, angle: float, t: float) -> tuple[float, float]:
        """Add the sample ``angle`` [rad] taken at time ``t`` [s]; return (angle, velocity)."""
        if not math.isfinite(angle):
            return math.nan, math.nan
        t_prev = self._t
        if t_prev is None or t < t_prev:
            self._t, self._x, self._y, self._v = t, angle, angle, 0.0
            return angle, 0.0
        dt = t - t_prev
        if dt == 0.0:
            return self._y, self._v
        self._y += (dt / (self._tau_p + dt)) * (angle - self._y)
        self._v += (dt / (self._tau_v + dt)) * ((angle - self._x) / dt - self._v)
        self._t, self._x = t, angle
        return self._y, self._v
