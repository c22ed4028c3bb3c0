"""Tests of spanmorph_ros.core.dac: volts <-> DAC codes, clipping and quantisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.dac import Dac, DacCodeError, DacParams, load_dac_params


def test_default_is_8_bits_over_0_to_10_volts():
    dac = Dac(DacParams())
    assert dac.top == 255
    assert dac.step == pytest.approx(0.0392, abs=5e-5)  # docs/model.md 2.3: 39.2 mV per step over 10 V
    assert dac.code(0.0) == 0 and dac.code(10.0) == 255
    assert dac.volts(0) == 0.0 and dac.volts(255) == 10.0


def test_centre_lies_between_two_codes_and_rounds_up():
    dac = Dac(DacParams())
    assert dac.code(5.0) == 128  # 127.5 rounds half up
    assert dac.volts(128) == pytest.approx(5.0196, abs=1e-4)
    assert dac.code(3.0) == 77 and dac.code(7.0) == 179


def test_four_volt_span_steps_15_7_mV():
    dac = Dac(DacParams(u_lo=3.0, u_hi=7.0))
    assert dac.step == pytest.approx(0.01569, abs=1e-5)
    assert dac.code(3.0) == 0 and dac.code(7.0) == 255
    assert dac.quantise(5.0) == pytest.approx(3.0 + 128 * 4.0 / 255)


def test_commands_outside_the_span_are_clipped():
    dac = Dac(DacParams(u_lo=3.0, u_hi=7.0))
    assert dac.code(0.0) == 0 and dac.code(10.0) == 255
    assert dac.quantise(-50.0) == 3.0 and dac.quantise(50.0) == 7.0


def test_fewer_bits():
    dac = Dac(DacParams(bits=4))
    assert dac.top == 15 and dac.code(5.0) == 8 and dac.volts(15) == 10.0


@pytest.mark.parametrize("u", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_refused(u):
    with pytest.raises(DacCodeError, match="non-finite"):
        Dac(DacParams()).code(u)


@pytest.mark.parametrize("code", [-1, 256])
def test_code_outside_range_is_refused(code):
    with pytest.raises(DacCodeError, match=r"outside 0\.\.255 \(8 bits\)"):
        Dac(DacParams()).volts(code)


@pytest.mark.parametrize(("values", "key", "words"), [
    ({"bits": 9}, "bits", "[1, 8]"),
    ({"bits": 0}, "bits", "[1, 8]"),
    ({"u_lo": 7.0, "u_hi": 7.0}, "u_lo", "below u_hi"),
    ({"u_hi": 12.0}, "u_hi", "[0, 10] V"),
])
def test_params_are_validated(values, key, words):
    with pytest.raises(ConfigError) as err:
        build(DacParams, values)
    assert err.value.key == key and words in str(err.value)


spans = st.tuples(st.floats(0.0, 9.0), st.floats(0.5, 10.0), st.integers(1, 8)).filter(
    lambda t: t[0] + 0.1 <= t[1] <= 10.0)


@given(spans, st.floats(-1.0, 11.0))
def test_quantisation_error_is_at_most_half_a_step_inside_the_span(span, u):
    lo, hi, bits = span
    dac = Dac(DacParams(bits=bits, u_lo=lo, u_hi=hi))
    q = dac.quantise(u)
    clipped = min(max(u, lo), hi)
    assert lo <= q <= hi
    assert abs(q - clipped) <= dac.step / 2 + 1e-9


@given(spans, st.lists(st.floats(0.0, 10.0), min_size=1, max_size=20))
def test_quantise_array_equals_quantise_value_by_value(span, values):
    lo, hi, bits = span
    dac = Dac(DacParams(bits=bits, u_lo=lo, u_hi=hi))
    assert dac.quantise_array(np.array(values)).tolist() == [dac.quantise(u) for u in values]


@given(spans, st.data())
def test_code_of_a_code_voltage_is_that_code(span, data):
    lo, hi, bits = span
    dac = Dac(DacParams(bits=bits, u_lo=lo, u_hi=hi))
    code = data.draw(st.integers(0, dac.top))
    assert dac.code(dac.volts(code)) == code


@given(spans, st.floats(-1.0, 11.0), st.floats(-1.0, 11.0))
def test_code_is_monotone(span, a, b):
    lo, hi, bits = span
    dac = Dac(DacParams(bits=bits, u_lo=lo, u_hi=hi))
    a, b = sorted((a, b))
    assert dac.code(a) <= dac.code(b)


def test_encode_gives_a_consistent_command_and_check_refuses_the_rest():
    dac = Dac(DacParams(u_lo=3.0, u_hi=7.0))
    assert dac.encode(5.0) == (5.0, 128) and dac.encode(9.0) == (7.0, 255) and dac.encode(1.0) == (3.0, 0)
    assert dac.centre == (5.0, 128)
    for volts in (3.0, 4.321, 5.0, 6.999, 7.0):
        assert dac.check(*dac.encode(volts)) == dac.code(volts)
    tie = dac.volts(150) + dac.step / 2
    assert dac.check(tie, 150) == 150 and dac.check(tie, 151) == 151  # a tie: both within half a step
    with pytest.raises(DacCodeError, match=r"dac_counts 152 is .* not 5.3529 V: they differ by more than "
                                           r"half a step \(7.84 mV\)"):
        dac.check(dac.volts(150), 152)
    with pytest.raises(DacCodeError, match="outside 0..255"):
        dac.check(5.0, 256)


def test_the_valve_centre_lies_in_the_dac_span_and_loads_from_the_rig_wide_section(tmp_path):
    assert DacParams().valve_centre == 5.0
    with pytest.raises(ConfigError, match=r"dac.valve_centre: must lie in the DAC span \[u_lo, u_hi\] = "
                                          r"\[3, 7\] V, got 7.5 V"):
        build(DacParams, {"u_lo": 3.0, "u_hi": 7.0, "valve_centre": 7.5}, prefix="dac.")
    path = tmp_path / "rig.yaml"
    path.write_text("/**:\n  ros__parameters:\n    dac: {u_lo: 3.0, u_hi: 7.0, valve_centre: 4.5}\n")
    assert load_dac_params(path) == DacParams(u_lo=3.0, u_hi=7.0, valve_centre=4.5)
    assert Dac(load_dac_params(path)).centre == (4.5, Dac(DacParams(u_lo=3.0, u_hi=7.0)).code(4.5))
