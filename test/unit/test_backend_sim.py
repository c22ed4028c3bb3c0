"""The sim backend and the backend interface, without ROS: stepping, command hold, refusals, faults."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spanmorph_ros.backends.base import (
    BACKENDS,
    Level,
    UnknownValveError,
)
from spanmorph_ros.backends.sim import SimBackend, SimParams, create
from spanmorph_ros.core.config import build
from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.plant.rig import PlantModelParams, PressureLimitError, Rig, load_plant_params
from spanmorph_ros.core.plant.valve import InvalidCommand

CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig_6bar_20_10.yaml"
PLANT = load_plant_params(CONFIG)
DAC = Dac(PLANT.dac)  # the rig-wide dac section: 8 bits over 3-7 V
CENTRE_V = PLANT.dac.valve_centre


def make(rate: int = 100, seed: int = 3) -> SimBackend:
    backend = SimBackend(Rig(PLANT, seed=seed), rate)
    backend.start(lambda: None)
    return backend


def run(backend: SimBackend, ticks: int) -> list:
    out = []
    for _ in range(ticks):
        backend.tick()
        out += backend.poll()
    return out


def test_each_tick_is_one_period_and_one_sample_in_rig_order():
    backend = make()
    assert backend.joints == ("shoulder", "elbow")
    assert backend.muscles == ("shoulder_A", "shoulder_B", "elbow_A", "elbow_B")
    assert backend.period_ns == 10_000_000
    assert backend.poll() == []
    samples = run(backend, 3)
    assert [s.seq for s in samples] == [1, 2, 3]
    assert [s.time_us for s in samples] == [10_000, 20_000, 30_000]
    assert all(len(s.pot_counts) == 2 and len(s.pressure_counts) == 4 for s in samples)
    assert backend.rig.t == pytest.approx(0.03, abs=1e-12)
    assert backend.poll() == []  # drained


def test_time_stays_exact_for_a_period_that_is_not_whole_microseconds():
    backend = make(rate=300)
    assert backend.period_ns == 3_333_333
    samples = run(backend, 300)
    assert samples[-1].time_us == 999_999  # 300 x 3 333 333 ns, floored to us
    assert backend.rig.t == pytest.approx(300 * 3_333_333e-9, rel=1e-12)


def test_commands_are_held_between_ticks_exactly_as_stepping_the_rig():
    backend = make(seed=5)
    reference = Rig(PLANT, seed=5)
    schedule = {0: ("shoulder", 6.5), 20: ("elbow", 3.5), 35: ("shoulder", 4.0)}
    held = [5.0, 5.0]
    for k in range(60):
        if k in schedule:
            joint, volts = schedule[k]
            backend.command(joint, *DAC.encode(volts))
            held[backend.joints.index(joint)] = volts
        backend.tick()
        (sample,) = backend.poll()
        expected = reference.step(*held, dt=0.01)
        assert sample.pot_counts == expected.pot_counts
        assert sample.pressure_counts == expected.pressure_counts
        assert sample.applied_v == expected.applied_v
    assert backend.held == (DAC.encode(4.0)[0], DAC.encode(3.5)[0])


def test_a_command_above_centre_drives_the_shoulder_up_and_below_down():
    backend = make()
    theta0 = backend.rig.state.joint("shoulder").theta
    backend.command("shoulder", *DAC.encode(7.0))
    run(backend, 50)
    theta_up = backend.rig.state.joint("shoulder").theta
    assert theta_up > theta0 + 0.05
    assert backend.rig.state.joint("shoulder").applied_v == 7.0  # top of the 3-7 V DAC span
    backend.command("shoulder", *DAC.encode(3.0))
    run(backend, 200)  # venting is slower than filling (the exhaust restriction)
    assert backend.rig.state.joint("shoulder").theta < theta_up - 0.05


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not 0.0 <= v <= 10.0),
                 st.just(math.nan)))
def test_invalid_commands_are_refused_and_the_last_good_one_is_held(volts):
    backend = SimBackend(Rig(PLANT), 100)
    backend.command("elbow", *DAC.encode(6.0))
    with pytest.raises(InvalidCommand, match="refused"):
        backend.command("elbow", volts, DAC.code(6.0))
    assert backend.held == (5.0, DAC.encode(6.0)[0])


def test_the_plant_gets_exactly_the_commands_code():
    backend = make()
    code = DAC.code(6.0)
    volts = DAC.volts(code) + 0.45 * DAC.step  # within half a step: the code is what counts
    backend.command("shoulder", volts, code)
    assert backend.held_codes == (code, DAC.code(5.0)) and backend.held == (volts, 5.0)
    (sample,) = run(backend, 1)
    assert sample.applied_v[0] == DAC.volts(code) == backend.rig.state.joint("shoulder").applied_v


@pytest.mark.parametrize(("volts", "code", "words"), [
    (6.0, 200, "dac_counts 200 is 6.1373 V on the DAC (8 bits over 3-7 V), not 6.0000 V"),
    (6.0, 256, "DAC code 256 outside 0..255"),
    (6.0, -1, "DAC code -1 outside 0..255"),
    (9.0, 255, "not 9.0000 V"),  # beyond the DAC span: its code does not give 9 V
])
def test_a_code_that_does_not_fit_its_volts_is_refused_and_the_valve_holds(volts, code, words):
    backend = make(seed=1)
    twin = make(seed=1)
    for b in (backend, twin):
        b.command("shoulder", *DAC.encode(6.5))
    with pytest.raises(InvalidCommand, match="refused") as exc:
        backend.command("shoulder", volts, code)
    assert words in str(exc.value) and "the last good command is held" in str(exc.value)
    assert backend.held == twin.held and backend.held_codes == twin.held_codes
    assert [s.pot_counts for s in run(backend, 10)] == [s.pot_counts for s in run(twin, 10)]


def test_refused_command_changes_nothing_downstream():
    good, refused = make(seed=1), make(seed=1)
    for b in (good, refused):
        b.command("shoulder", *DAC.encode(6.0))
    with pytest.raises(InvalidCommand):
        refused.command("shoulder", 12.0, DAC.top)
    assert [s.pot_counts for s in run(good, 20)] == [s.pot_counts for s in run(refused, 20)]


def test_unknown_valve_is_named():
    backend = make()
    with pytest.raises(UnknownValveError, match="no valve 'wrist'; this backend drives shoulder, elbow"):
        backend.command("wrist", *DAC.encode(5.0))
    with pytest.raises(UnknownValveError):
        backend.centre("wrist")


def test_centre_one_valve_or_all():
    backend = make()
    backend.command("shoulder", *DAC.encode(7.0))
    backend.command("elbow", *DAC.encode(3.0))
    backend.centre("elbow")
    assert backend.held == (7.0, CENTRE_V)
    assert backend.held_codes == (DAC.top, DAC.code(CENTRE_V))
    backend.centre()
    assert backend.held == (CENTRE_V, CENTRE_V)


class FaultyRig(Rig):
    """Reports a pressure beyond the limit from simulated time ``fail_at`` [s] on."""

    fail_at = 0.025

    def step_codes(self, *codes: int, dt: float):
        if self.t + dt > self.fail_at:
            raise PressureLimitError("shoulder_A", 6.1e5, 6.0e5, self.t + dt)
        return super().step_codes(*codes, dt=dt)


def test_plant_error_centres_the_valves_latches_error_and_stops_sampling():
    backend = SimBackend(FaultyRig(PLANT), 100)
    notified = []
    backend.start(lambda: notified.append(True))
    backend.command("shoulder", *DAC.encode(7.0))
    backend.command("elbow", *DAC.encode(6.0))
    assert len(run(backend, 2)) == 2
    assert backend.health().level is Level.OK and not notified
    assert run(backend, 5) == []
    assert notified == [True]  # once, when the fault latched
    assert backend.held == (CENTRE_V, CENTRE_V)
    backend.command("shoulder", *DAC.encode(6.0))  # ignored while the fault is latched
    assert backend.held == (CENTRE_V, CENTRE_V) and backend.fault is not None
    with pytest.raises(InvalidCommand):
        backend.command("shoulder", math.nan, 0)  # still validated
    health = backend.health()
    assert health.level is Level.ERROR
    assert "plant fault" in health.message and "shoulder_A at 6.1000 bar gauge" in health.message
    assert health.values["samples"] == 2 and health.values["plant_time_s"] == "0.020"


def test_health_reports_plant_time_and_step_cost_since_the_previous_call():
    backend = make(seed=9)
    run(backend, 10)
    h = backend.health()
    assert (h.level, h.message) == (Level.OK, "simulating")
    assert h.values["plant_time_s"] == "0.100" and h.values["samples"] == 10 and h.values["seed"] == 9
    assert float(h.values["step_cost_mean_us"]) > 0.0
    assert h.values["solver"] == "rosenbrock2 0.001 s"
    assert backend.health().values["step_cost_mean_us"] == "-"  # no step since


def test_close_drops_queued_samples():
    backend = make()
    backend.tick()
    backend.close()
    assert backend.poll() == []


def test_create_declares_the_plant_its_dac_and_seed_and_builds_the_rig():
    declared = []
    dac = DacParams(u_lo=2.0, u_hi=8.0, valve_centre=5.5)
    values = {"plant.": PLANT, "dac.": dac, "sim.": build(SimParams, {"seed": 42})}

    def declare(cls, prefix):
        declared.append((cls, prefix))
        return values[prefix]

    backend = create(declare, 50)
    assert declared == [(PlantModelParams, "plant."), (DacParams, "dac."), (SimParams, "sim.")]
    assert backend.rig.params == dataclasses.replace(PLANT, dac=dac) and backend.rig.seed == 42
    assert backend.dac.params == dac == backend.rig.dac.params  # the plant's DAC is the rig-wide dac.*
    backend.centre()
    assert backend.held == (5.5,) * 2 and backend.held_codes == (Dac(dac).code(5.5),) * 2
    assert backend.period_ns == 20_000_000
    assert BACKENDS["sim"] == "spanmorph_ros.backends.sim"


def test_backends_never_import_ros():
    code = ("import sys, spanmorph_ros.backends.base, spanmorph_ros.backends.sim\n"
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'std_msgs', 'sensor_msgs', 'spanmorph_msgs', 'rosgraph_msgs'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

