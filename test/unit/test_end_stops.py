"""Tests of spanmorph_ros.core.end_stops: the potentiometer calibration from the end stops, and its checks.

Also holds the rig YAMLs' ``end_stops`` to the twin: each is where the simulated joint comes to
rest fully driven (both valves at dac.u_lo, then u_hi, 20 s each, the supply ripple off), within
0.05 deg (the YAML gives 4 decimals of a radian, 0.003 deg).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from spanmorph_ros.analysis.pot_calibration import range_error
from spanmorph_ros.config_files import config_dir
from spanmorph_ros.core.calibration import Potentiometer, PotentiometerParams, PotParams
from spanmorph_ros.core.config import ConfigError, build, read_ros_params
from spanmorph_ros.core.end_stops import EndStopParams, PotCheckError, StopChecks, derive, reading
from spanmorph_ros.core.plant.rig import Rig, load_plant_params

ADC = PotentiometerParams()
STOPS = (math.radians(50.0), math.radians(70.0))
TRUE = PotParams(offset_counts=160.0, counts_per_rad=351.7, sign=1)


def _counts(params: PotParams, angles: list[float]) -> list[int]:
    pot = Potentiometer("shoulder", params, ADC)
    return [pot.counts(a) for a in angles]


def _at(params: PotParams, angle: float, wobble: tuple[float, ...] = (0.0, 0.001, -0.001, 0.0)) -> list[int]:
    """Counts at rest at ``angle`` [rad], with a +-1 mrad wobble (about +-0.35 counts)."""
    return _counts(params, [angle + w for w in wobble * 25])


def _travel(params: PotParams, overshoot: float = 0.0) -> list[int]:
    lo, hi = STOPS
    path = [lo + (hi - lo) * k / 200 for k in range(201)]
    return _counts(params, [*path, hi + overshoot, hi])


def _derive(params: PotParams = TRUE, expected: int = 1, travel: list[int] | None = None,
            checks: StopChecks | None = None) -> PotParams:
    lo, hi = STOPS
    return derive("shoulder", reading(_at(params, lo)), reading(_at(params, hi)),
                  _travel(params) if travel is None else travel, STOPS, ADC, expected, checks)


def test_the_counts_at_both_stops_give_offset_gain_and_sign():
    found = _derive()
    assert found.sign == 1
    assert found.counts_per_rad == pytest.approx(TRUE.counts_per_rad, rel=5e-3)
    assert range_error(TRUE, found, STOPS) < math.radians(0.1)
    reversed_pot = replace(TRUE, offset_counts=1000.0, sign=-1)
    found = _derive(reversed_pot, expected=-1)
    assert found.sign == -1 and range_error(reversed_pot, found, STOPS) < math.radians(0.1)


def test_range_error_is_the_largest_angle_error_over_the_stops():
    off = replace(TRUE, offset_counts=TRUE.offset_counts + TRUE.counts_per_rad * 0.01)  # 0.01 rad everywhere
    assert range_error(TRUE, off, STOPS) == pytest.approx(0.01)
    steeper = replace(TRUE, counts_per_rad=TRUE.counts_per_rad * 1.1, offset_counts=0.0)
    at_zero = replace(TRUE, offset_counts=0.0)
    assert range_error(at_zero, steeper, STOPS) == pytest.approx(STOPS[1] * (1 - 1 / 1.1))


def test_counts_against_the_configured_sign_are_a_reversed_pot_or_swapped_lines():
    with pytest.raises(PotCheckError, match=r"^shoulder: the counts fall .* reversed potentiometer or "
                       r"swapped muscle lines.*calibration\.shoulder\.sign to -1"):
        _derive(replace(TRUE, offset_counts=1000.0, sign=-1), expected=1)


def test_a_pot_at_a_rail_at_both_stops_is_disconnected_and_at_one_travels_too_short():
    lo, hi = STOPS
    with pytest.raises(PotCheckError, match="^shoulder: .* at the ADC rails .*: a disconnected pot"):
        derive("shoulder", reading([0] * 50), reading([0] * 50), [0] * 50, STOPS, ADC, 1)
    clipped = replace(TRUE, offset_counts=700.0)  # 70 deg reads past 1023
    with pytest.raises(PotCheckError, match="^shoulder: reads 1023 at the upper stop, the ADC rail"):
        derive("shoulder", reading(_at(clipped, lo)), reading(_at(clipped, hi)), _travel(clipped), STOPS,
               ADC, 1)


def test_noise_at_rest_is_refused():
    lo, hi = STOPS
    noisy = [400, 410] * 50  # 5 counts RMS
    with pytest.raises(PotCheckError, match=r"^shoulder: noise 5\.0 counts RMS at rest at the lower stop"):
        derive("shoulder", reading(noisy), reading(_at(TRUE, hi)), _travel(TRUE), STOPS, ADC, 1)


def test_too_few_counts_between_the_stops_is_a_disconnected_pot_or_a_joint_that_did_not_move():
    still = [500, 501] * 50
    with pytest.raises(PotCheckError, match=r"^shoulder: moved 0\.0 counts between the stops \(at least "):
        derive("shoulder", reading(still), reading(still), still, STOPS, ADC, 1)


def test_travel_that_goes_back_is_a_wrapping_or_broken_track():
    travel = _travel(TRUE)
    broken = travel[:100] + [c - 40 for c in travel[100:110]] + travel[110:]
    with pytest.raises(PotCheckError, match=r"^shoulder: the counts went back by 40 .* wraps or breaks"):
        _derive(travel=broken)
    # the joint's overshoot at the stop (here 1.2 deg, 7 counts) is within the tolerance
    assert _derive(travel=_travel(TRUE, overshoot=math.radians(1.2))).sign == 1
    with pytest.raises(PotCheckError, match="went back by 7"):
        _derive(travel=_travel(TRUE, overshoot=math.radians(1.2)), checks=StopChecks(travel_tolerance=5.0))


def test_a_reading_needs_two_counts():
    with pytest.raises(ValueError, match="at least 2 counts"):
        reading([512])
    r = reading([1, 2, 3])
    assert (r.mean, r.std, r.low, r.high, r.samples) == (2.0, 1.0, 1, 3, 3)


def test_end_stops_default_to_table_1_and_must_be_ordered():
    stops = EndStopParams()
    assert stops.shoulder == (0.0, math.pi / 2) and stops.elbow == (0.0, math.pi)
    with pytest.raises(ConfigError, match=r"end_stops\.elbow: the lower stop must be below the upper one"):
        build(EndStopParams, {"elbow": [2.0, 1.0]}, prefix="end_stops.")


def test_beyond_is_the_excess_past_a_stop_and_its_margin():
    stops = EndStopParams(shoulder=(0.9, 1.2), margin=0.05)
    assert stops.beyond("shoulder", 1.0) == 0.0
    assert stops.beyond("shoulder", 1.26) == pytest.approx(0.01)
    assert stops.beyond("shoulder", 0.8) == pytest.approx(0.05)
    assert stops.beyond("shoulder", math.nan) == 0.0
    assert replace(stops, margin=0.0).beyond("shoulder", 3.0) == 0.0


@pytest.mark.parametrize("config", ["rig_6bar_20_10.yaml", "rig_8bar_10_10.yaml"])
def test_the_yaml_end_stops_are_where_the_twin_rests_fully_driven(config):
    path = config_dir() / config
    params = load_plant_params(path)
    rig = Rig(replace(params, supply_ripple=replace(params.supply_ripple, std=0.0)))
    rest = {}
    for end, u in (("lower", params.dac.u_lo), ("upper", params.dac.u_hi)):
        for _ in range(2000):
            rig.step(u, u, dt=0.01)
        rest[end] = rig.true_angles()
    stops = build(EndStopParams, read_ros_params(path, "potentiometer_publisher")["end_stops"],
                  prefix="end_stops.")
    for joint in ("shoulder", "elbow"):
        lo, hi = getattr(stops, joint)
        assert math.degrees(abs(rest["lower"][joint] - lo)) < 0.05, joint
        assert math.degrees(abs(rest["upper"][joint] - hi)) < 0.05, joint
