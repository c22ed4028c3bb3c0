"""Tests of spanmorph_ros.analysis.avian_rate: the transition metrics, the ramps, the rate-limit search,
and `spanmorph experiment avian-rate` offline on the default rig."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from spanmorph_ros.analysis.avian_rate import (
    FollowCriteria,
    RampSpec,
    RateRun,
    ramp,
    ramp_table,
    rate_limit,
    transitions,
)
from spanmorph_ros.cli import main

DT = 0.01
T = np.arange(0.0, 12.0, DT)


def _ramp_demand(delay: float = 0.0) -> np.ndarray:
    """40 % held to 2 s, to 60 % at 10 %/s, held to 6 s, back at 10 %/s, held: delayed by ``delay`` s."""
    span, _ = ramp(RampSpec(rate=10.0, lo=40.0, hi=60.0, settle=2.0, hold=2.0))
    return np.array([span(t - delay) for t in T])


def test_sample_times_that_do_not_increase_are_refused_by_name():
    demand = _ramp_demand()
    t = T.copy()
    t[1] = t[0]  # a tick recorded twice
    with pytest.raises(ValueError, match=r"sample times must increase: t\[1\] - t\[0\] = 0 s"):
        transitions(t, demand, demand)


def test_a_delayed_copy_follows_at_the_demanded_rate_with_that_lag():
    demand = _ramp_demand()
    found = transitions(T, demand, _ramp_demand(delay=0.2))
    assert [tr.direction for tr in found] == ["extension", "retraction"]
    for tr in found:
        assert tr.demanded_mean == pytest.approx(10.0, rel=1e-9)
        assert tr.mean_rate == pytest.approx(10.0, rel=1e-6)
        assert tr.lag == pytest.approx(0.2, abs=1e-9)
        assert tr.overshoot == 0.0 and tr.amplitude_loss == 0.0 and tr.followed
    assert found[0].start == pytest.approx(2.0) and found[1].start == pytest.approx(6.0)


def test_half_the_excursion_is_an_amplitude_loss_of_50_and_not_followed():
    demand = _ramp_demand()
    found = transitions(T, demand, 40.0 + 0.5 * (demand - 40.0))
    assert found[0].amplitude_loss == pytest.approx(50.0)
    assert math.isnan(found[0].mean_rate) and not found[0].followed  # never 90 % of the way


def test_an_overshoot_is_the_excursion_past_the_end_in_percent_of_the_step():
    demand = _ramp_demand()
    measured = demand + np.where((T > 4.0) & (T < 4.5), 1.0, 0.0)  # 1 % of span past 60 %: 5 % of 20
    assert transitions(T, demand, measured)[0].overshoot == pytest.approx(5.0)


def test_a_slower_response_falls_short_of_the_rate():
    demand = _ramp_demand()
    slow = np.array([min(60.0, 40.0 + 8.0 * max(0.0, t - 2.0)) if t < 6.0 else 60.0 for t in T])
    tr = transitions(T[:600], demand[:600], slow[:600])[0]
    assert tr.mean_rate == pytest.approx(8.0, rel=1e-6)
    assert not tr.followed  # 20 % short, the default allows 10 %
    assert transitions(T[:600], demand[:600], slow[:600], FollowCriteria(max_shortfall=0.25))[0].followed


def test_the_ramp_table_and_its_demand():
    spec = RampSpec(rate=7.0, lo=42.0, hi=56.0, settle=10.0, hold=4.0)
    assert ramp_table(spec) == [(0.0, 42.0), (10.0, 42.0), (12.0, 56.0), (16.0, 56.0), (18.0, 42.0),
                                (22.0, 42.0)]
    span, duration = ramp(spec)
    assert duration == 22.0
    assert [span(t) for t in (5.0, 11.0, 14.0, 17.0, 20.0)] == pytest.approx([42.0, 49.0, 56.0, 49.0, 42.0])


def test_the_rate_limit_is_bisected_between_the_rates_tried():
    tried: list[float] = []

    def fake(rate: float) -> RateRun:  # follows below 12.3 %/s
        tried.append(rate)
        demand = _ramp_demand()
        return RateRun("", T, demand, demand if rate < 12.3 else 40.0 + 0.5 * (demand - 40.0),
                       tuple(transitions(T, demand, demand if rate < 12.3 else 40.0 + 0.5 * (demand - 40.0))))

    runs, best = rate_limit(fake, [20.0, 5.0, 10.0], refine=3)
    assert tried[:3] == [5.0, 10.0, 20.0]
    assert tried[3:] == pytest.approx([math.sqrt(200.0), math.sqrt(10.0 * math.sqrt(200.0)),
                                       math.sqrt(math.sqrt(10.0 * math.sqrt(200.0)) * math.sqrt(200.0))])
    assert best == pytest.approx(tried[4]) and 10.0 < best < 12.3 and len(runs) == 6
    assert rate_limit(fake, [20.0, 30.0])[1] is None


def test_the_cli_finds_the_default_rig_follows_slow_ramps_and_not_fast_ones(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["experiment", "avian-rate", "--rates", "2,40", "--refine", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ramp 2 %/s: followed" in text and "ramp 40 %/s: not followed" in text
    limit = float(text.split("rate limit: ")[1].split(" %/s")[0])
    assert 2.0 <= limit < 40.0
    with open(out / "rates.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and {r["direction"] for r in rows} == {"extension", "retraction"}
    assert (out / "avian_rate.png").stat().st_size > 0
