"""core.sysid against synthetic truth: sine fits, sampled-data responses, time- and frequency-domain fits."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from spanmorph_ros.core.sysid import (
    Band,
    Dataset,
    FitError,
    InsufficientDataError,
    Model,
    NyquistError,
    SysidError,
    fit_frequency_response,
    fit_sine,
    fit_time_domain,
    frequency_point,
    simulate,
    srivc,
    validate,
)

DT = 0.02  # 50 Hz, as the paper


def truth(num, den, delay, omegas, noise=0.01, seed=1, cycles=4, settle=2.0, fine=50, amplitude=2.0):
    """Sine records of a continuous system, simulated independently of core.sysid.

    A 50x finer lsim with the held input and the delay in whole fine steps, sampled at the end of
    every 50 Hz period; plus an offset, a drift and white noise of ``noise`` x the output's std.
    """
    rng = np.random.default_rng(seed)
    out = []
    for w in omegas:
        start = round(settle / DT)
        n = start + round(max(cycles * 2 * math.pi / w, 5.0) / DT)
        u = amplitude * np.sin(w * np.arange(n) * DT)
        h = DT / fine
        uf = np.repeat(u, fine)
        uf = np.concatenate([np.full(round(delay / h), u[0]), uf])[:len(uf)]
        _, yf, _ = signal.lsim((num, den), np.append(uf, uf[-1]), np.arange(len(uf) + 1) * h, interp=False)
        y = yf[fine::fine][:n] + 0.7 + 0.002 * np.arange(n) * DT
        y = y + noise * np.std(y[start:]) * rng.standard_normal(n)
        out.append(Dataset(u, y, DT, omega=w, start=start, name=f"{w:g} rad/s"))
    return out


def test_sine_fit_recovers_amplitude_phase_offset_and_trend():
    t = np.arange(500) * DT
    fit = fit_sine(t, 1.5 + 0.8 * np.sin(3.0 * t - 0.6) + 0.05 * t, 3.0)
    assert (fit.amplitude, fit.phase, fit.offset, fit.trend) == (
        pytest.approx(0.8, rel=1e-9), pytest.approx(-0.6, abs=1e-9), pytest.approx(1.5, abs=1e-9),
        pytest.approx(0.05, abs=1e-9))
    assert fit.r2 == pytest.approx(1.0)
    noise = np.random.default_rng(0).standard_normal(500)
    assert fit_sine(t, noise, 3.0).r2 < 0.05


def test_a_square_wave_scores_eight_over_pi_squared():
    t = np.arange(5000) * DT
    square = np.sign(np.sin(0.5 * t))
    fit = fit_sine(t, square, 0.5)
    assert fit.r2 == pytest.approx(8 / math.pi**2, abs=0.01)
    assert fit.amplitude == pytest.approx(4 / math.pi, rel=0.01)


def test_first_order_with_one_percent_noise_recovers_gain_and_tau_within_two_percent():
    records = truth([0.25], [0.4, 1.0], 0.0, [0.5, 2.0, 5.0])
    fit = fit_time_domain(records, order=1)
    assert fit.model.gain == pytest.approx(0.25, rel=0.02)
    assert fit.model.tau == pytest.approx(0.4, rel=0.02)
    assert min(fit.r2) > 0.99
    iv = srivc(records, tau0=1.0)  # the instrumental-variable estimate alone, from a poor start
    assert (iv.gain, iv.tau) == (pytest.approx(0.25, rel=0.02), pytest.approx(0.4, rel=0.02))


def test_second_order_with_dead_time_within_five_percent():
    k, wn, zeta, delay = 0.2, 4.0, 0.5, 0.15
    records = truth([k * wn**2], [1.0, 2 * zeta * wn, wn**2], delay, [0.5, 1.0, 2.0, 4.0, 8.0])
    fit = fit_time_domain(records, order=2, delay=True)
    m = fit.model
    assert (m.gain, m.wn, m.zeta, m.delay) == (pytest.approx(k, rel=0.05), pytest.approx(wn, rel=0.05),
                                               pytest.approx(zeta, rel=0.05), pytest.approx(delay, rel=0.05))


def test_negative_gain_is_identified_with_its_sign():
    records = truth([-0.3], [0.2, 1.0], 0.0, [1.0, 4.0], noise=0.0)
    fit = fit_time_domain(records, order=1)
    assert fit.model.gain == pytest.approx(-0.3, rel=1e-3)
    assert fit.model.tau == pytest.approx(0.2, rel=1e-3)


@settings(max_examples=12, deadline=None)
@given(tau=st.floats(0.05, 2.0), omega=st.floats(0.3, 120.0), delay=st.floats(0.0, 0.1))
def test_sampled_response_is_what_a_sine_fit_of_the_simulation_measures(tau, omega, delay):
    model = Model(1, 0.3, tau=tau, delay=delay)
    start = round((10 * tau + delay + 1) / DT)
    n = start + round(max(3 * 2 * math.pi / omega, 3.0) / DT)
    u = 2.0 * np.sin(omega * np.arange(n) * DT)
    point = frequency_point(Dataset(u, simulate(model, u, DT), DT, omega=omega, start=start))
    expected = model.sampled_response(omega, DT)
    assert point.response == pytest.approx(complex(expected), rel=1e-3, abs=1e-6)


def test_the_midpoint_is_the_mean_angle_over_the_window():
    """The centre the joint swings about [rad] (paper Fig 8): whole cycles of 0.7 + 0.2 sin after a start
    held at 0 (left out of the window)."""
    omega, start = 2.0, 100
    t = np.arange(start + round(3 * 2 * math.pi / omega / DT)) * DT
    u = np.sin(omega * t)
    y = np.where(np.arange(len(t)) < start, 0.0, 0.7 + 0.2 * np.sin(omega * t - 0.3))
    point = frequency_point(Dataset(u, y, DT, omega=omega, start=start))
    assert point.midpoint == pytest.approx(0.7, abs=1e-3)
    assert point.y_amplitude == pytest.approx(0.2, rel=1e-3)


def test_near_nyquist_the_sampled_response_differs_from_the_continuous_one():
    model = Model(1, 0.3, tau=0.3)
    records = truth(model.num, model.den, 0.0, [100.0], noise=0.0)
    measured = frequency_point(records[0]).response
    assert measured == pytest.approx(complex(model.sampled_response(100.0, DT)), rel=2e-3)
    # hold and aliasing: 50 Hz samples see 19 % more gain than G(j100) has
    assert abs(measured) / abs(complex(model.response(100.0))) == pytest.approx(1.19, abs=0.01)


def test_frequency_response_fit_recovers_a_model_from_its_points():
    true = Model(2, 0.5, wn=6.0, zeta=0.3, delay=0.04)
    records = truth(true.num, true.den, true.delay, [1.0, 3.0, 6.0, 10.0, 20.0], noise=0.0)
    fitted = fit_frequency_response([frequency_point(d) for d in records], order=2, delay=True)
    assert (fitted.gain, fitted.wn, fitted.zeta, fitted.delay) == (
        pytest.approx(0.5, rel=0.01), pytest.approx(6.0, rel=0.01), pytest.approx(0.3, rel=0.01),
        pytest.approx(0.04, rel=0.05))


def test_validation_measures_amplitude_error_in_percent():
    true = Model(1, 0.2, tau=0.5)
    record = truth(true.num, true.den, 0.0, [2.0], noise=0.0)[0]
    assert validate(true, record).amplitude_error == pytest.approx(0.0, abs=0.1)
    assert validate(true, record).r2 == pytest.approx(1.0, abs=1e-3)
    double = validate(true.with_gain(0.4), record)
    assert double.amplitude_error == pytest.approx(100.0, abs=0.3)
    assert double.r2 < 0.1
    slow = validate(Model(1, 0.2, tau=2.0), record)
    assert slow.amplitude_error < -50 and slow.phase_error < -0.3


def test_frequency_at_or_above_nyquist_is_refused():
    u = np.sin(160.0 * np.arange(400) * DT)
    with pytest.raises(NyquistError, match=r"160 rad/s .* Nyquist limit pi/dt = 157.1 rad/s"):
        frequency_point(Dataset(u, u, DT, omega=160.0))


def test_too_few_cycles_is_refused_with_the_count():
    u = np.sin(0.5 * np.arange(500) * DT)  # 10 s: 0.8 cycles
    with pytest.raises(InsufficientDataError, match=r"0.80 input cycles of 0.5 rad/s .* at least 2"):
        frequency_point(Dataset(u, u, DT, omega=0.5))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"u": np.zeros(20), "y": np.zeros(19)}, "one length"),
    ({"u": np.full(20, np.nan), "y": np.zeros(20)}, "finite"),
    ({"u": np.zeros(20), "y": np.zeros(20), "start": 15}, "need at least 8"),
    ({"u": np.zeros(20), "y": np.zeros(20), "dt": 0.0}, "dt must be"),
])
def test_bad_records_are_refused(kwargs, match):
    with pytest.raises(SysidError, match=match):
        Dataset(**{"dt": DT, **kwargs})


def test_a_fit_without_records_or_with_a_flat_output_is_refused():
    with pytest.raises(FitError, match="no records"):
        fit_time_domain([], init=Model(1, 1.0, tau=1.0))
    u = np.sin(np.arange(400) * DT)
    with pytest.raises(InsufficientDataError, match="does not vary"):
        fit_time_domain([Dataset(u, np.ones(400), DT, omega=1.0)], init=Model(1, 1.0, tau=1.0))


def test_bands_include_both_ends_and_parse_strictly():
    band = Band.parse("1-3")
    assert band.name == "1-3" and band.contains(1.0) and band.contains(3.0) and not band.contains(3.1)
    assert Band.parse("0.1-1").name == "0.1-1"
    for text in ("3", "a-b", "3-1", "0-1"):
        with pytest.raises(SysidError):
            Band.parse(text)


def test_model_records_round_trip_and_bad_ones_are_refused():
    for m in (Model(1, -0.2, tau=0.7, delay=0.01), Model(2, 0.1, wn=3.0, zeta=0.4)):
        assert Model.from_dict(m.to_dict()) == m
    with pytest.raises(SysidError, match="not a model record"):
        Model.from_dict({"order": 1, "gain_rad_per_V": 1.0})
    with pytest.raises(SysidError, match="not a valid model"):
        Model(1, 1.0, tau=-1.0)
