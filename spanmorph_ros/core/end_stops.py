"""Joint potentiometer calibration from the end stops (``spanmorph calibrate pots``).

Driven fully toward one end (every valve of the pair at ``dac.u_lo`` or ``dac.u_hi``), a joint
comes to rest at its end stop, or short of it where the driving muscle at supply pressure balances
the stretched antagonist (the twin's joints stall there, docs/plant.md). The rig YAML gives the
angle of each rest, ``end_stops.<joint>: [lower, upper]`` of potentiometer_publisher [rad]. The
counts read at rest at both ends, ``c_lo`` and ``c_hi``, give the calibration of
:mod:`spanmorph_ros.core.calibration`::

    sign           = +1 if c_hi > c_lo else -1
    counts_per_rad = |c_hi - c_lo| / (upper - lower)
    offset_counts  = c_lo - sign * counts_per_rad * lower

Before anything is derived the readings are checked, and each failure is a
:class:`PotCheckError` naming the joint: a reading at an ADC rail (the potentiometer's travel ends
inside the joint's, or, at both stops, a disconnected one), noise at rest, too few counts between
the stops (a disconnected potentiometer or a joint that did not move), travel that is not monotonic
(a track that wraps or breaks inside the travel), and counts that fall as the joint is driven to
its upper stop while the calibration's ``sign`` says they rise (a reversed potentiometer, or the
muscle lines swapped: the valve then drives the joint the other way, which the counts alone cannot
tell apart, so the sign is not silently flipped).

Where the YAML gives no ``end_stops`` for a joint the defaults are the joint limits of Table 1
(``geometry.*_range``): an assumption that :func:`spanmorph_ros.analysis.pot_calibration` states.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

from spanmorph_ros.core.calibration import PotentiometerParams, PotParams
from spanmorph_ros.core.config import ConfigError, param
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.kinematics import KinematicsParams

__all__ = ["EndStopParams", "PotCheckError", "StopChecks", "StopReading", "derive", "reading"]

_TABLE1 = KinematicsParams()


@dataclass(frozen=True)
class EndStopParams:
    """The angles where the joints rest when fully driven (YAML section ``end_stops``) [A]."""

    shoulder: tuple[float, float] = param(
        _TABLE1.shoulder_range, "shoulder angle [lower, upper] at rest when fully driven to each end: the "
        "end stops, or where the muscles stall short of them (default: Table 1's joint limits)",
        unit="rad", lo=-math.pi, hi=math.pi)
    elbow: tuple[float, float] = param(
        _TABLE1.elbow_range, "elbow angle [lower, upper] at rest when fully driven to each end (default: "
        "Table 1's joint limits)", unit="rad", lo=-math.pi, hi=math.pi)
    margin: float = param(math.radians(3.0), "a calibrated reading further than this beyond an end stop "
                          "is reported (WARN: a slipped or mis-set potentiometer); 0: no check",
                          unit="rad", lo=0.0, hi=math.pi)

    def validate(self) -> None:
        """Check that each joint's lower stop is below its upper one."""
        for joint in ACTIVE_JOINTS:
            lo, hi = getattr(self, joint)
            if not lo < hi:
                raise ConfigError(joint, f"the lower stop must be below the upper one, got [{lo:g}, {hi:g}] "
                                  "rad")

    def beyond(self, joint: str, angle: float) -> float:
        """How far [rad] ``angle`` lies beyond ``joint``'s stops plus ``margin`` (0 inside; NaN: 0)."""
        if not self.margin or not math.isfinite(angle):
            return 0.0
        lo, hi = getattr(self, joint)
        return max(lo - self.margin - angle, angle - hi - self.margin, 0.0)


@dataclass(frozen=True)
class StopChecks:
    """What the readings at the stops must show for a calibration to be derived [A]."""

    noise_max: float = param(3.0, "largest standard deviation of the counts at rest", unit="counts",
                             lo=0.0, hi=1e4)
    min_span: float = param(20.0, "fewest counts between the two stops", unit="counts", lo=1.0, hi=1e5)
    travel_tolerance: float = param(8.0, "largest step back of the counts on the way from the lower to "
                                    "the upper stop (noise and the joint's overshoot at the stop)",
                                    unit="counts", lo=0.0, hi=1e5)


@dataclass(frozen=True)
class StopReading:
    """The counts of one joint at rest at one stop."""

    mean: float
    """Mean count [counts]."""
    std: float
    """Standard deviation [counts]."""
    low: int
    high: int
    """Lowest and highest count."""
    samples: int


def reading(counts: Sequence[int]) -> StopReading:
    """The reading of raw counts taken at rest.

    Raises:
        ValueError: fewer than two counts.
    """
    if len(counts) < 2:
        raise ValueError(f"a stop reading needs at least 2 counts, got {len(counts)}")
    return StopReading(statistics.fmean(counts), statistics.stdev(counts), min(counts), max(counts),
                       len(counts))


class PotCheckError(ValueError):
    """The readings of one joint's potentiometer admit no calibration (message names the joint)."""

    def __init__(self, joint: str, problem: str) -> None:
        self.joint = joint
        self.problem = problem
        super().__init__(f"{joint}: {problem}")


def derive(joint: str, lower: StopReading, upper: StopReading, travel: Sequence[int],
           stops: tuple[float, float], adc: PotentiometerParams, expected_sign: int,
           checks: StopChecks | None = None) -> PotParams:
    """The calibration of ``joint`` from its readings at rest at the ``lower`` and ``upper`` stops.

    Args:
        travel: the counts on the way from the lower stop to rest at the upper one, in order.
        stops: the joint's angles [rad] at the lower and upper stop (``end_stops.<joint>``).
        adc: the potentiometer ADC (its bits; a reading at 0 or the top code is at a rail).
        expected_sign: ``calibration.<joint>.sign``, how the potentiometer is mounted.

    Raises:
        PotCheckError: a reading at an ADC rail, noise, too small a span, non-monotonic travel or a
            sign against ``expected_sign`` (see the module).
    """
    checks = checks or StopChecks()
    top = (1 << adc.adc_bits) - 1
    railed = {name: r for name, r in (("lower", lower), ("upper", upper)) if r.low <= 0 or r.high >= top}
    if len(railed) == 2:
        raise PotCheckError(joint, f"reads {lower.mean:.0f} at the lower stop and {upper.mean:.0f} at the "
                            f"upper one, at the ADC rails (0, {top}): a disconnected potentiometer")
    for name, r in railed.items():
        rail = 0 if r.low <= 0 else top
        raise PotCheckError(joint, f"reads {rail} at the {name} stop, the ADC rail: the potentiometer's "
                            "travel ends inside the joint's (turn it on its shaft, or check the ADC range)")
    for name, r in (("lower", lower), ("upper", upper)):
        if r.std > checks.noise_max:
            raise PotCheckError(joint, f"noise {r.std:.1f} counts RMS at rest at the {name} stop (at most "
                                f"{checks.noise_max:g}): a loose wiper or an open (floating) input")
    span = upper.mean - lower.mean
    if abs(span) < checks.min_span:
        raise PotCheckError(joint, f"moved {abs(span):.1f} counts between the stops (at least "
                            f"{checks.min_span:g}): a disconnected potentiometer, or the joint did not move "
                            "(supply, valve, muscle lines)")
    sign = 1 if span > 0 else -1
    back = _largest_step_back(travel, sign)
    if back > checks.travel_tolerance:
        raise PotCheckError(joint, f"the counts went back by {back:.0f} on the way from the lower to the "
                            f"upper stop (at most {checks.travel_tolerance:g}): a track that wraps or "
                            "breaks inside the joint's travel")
    if sign != expected_sign:
        way = "fall" if sign < 0 else "rise"
        raise PotCheckError(joint, f"the counts {way} from {lower.mean:.0f} to {upper.mean:.0f} as the joint "
                            f"is driven to its upper stop, against calibration.{joint}.sign = "
                            f"{expected_sign:+d}: a reversed potentiometer or swapped muscle lines; check "
                            "the wiring (if the potentiometer is mounted reversed, set "
                            f"calibration.{joint}.sign to {sign:+d})")
    lo, hi = stops
    gain = abs(span) / (hi - lo)
    return PotParams(offset_counts=lower.mean - sign * gain * lo, counts_per_rad=gain, sign=sign)


def _largest_step_back(travel: Sequence[int], sign: int) -> float:
    """The largest drop [counts] of ``sign * travel`` below its running maximum."""
    best, back = -math.inf, 0.0
    for c in travel:
        v = sign * c
        best = max(best, v)
        back = max(back, best - v)
    return back
