"""valve_driver in the graph: sampling, pressures, commands, timeout, refusals, sim clock, faults.

Most tests run the node as a real process with the rig's params file, as bringup does; the
parameter and plant-fault tests run it in this process. Discovery is awaited by matched counts.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import rclpy
from harness import Probe, Status, stop
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure
from spanmorph_msgs.msg import RawSample, ValveCommand

from spanmorph_ros.core.calibration import Potentiometer, PressureSensor
from spanmorph_ros.core.dac import Dac
from spanmorph_ros.core.plant.rig import PressureLimitError, Rig, load_plant_params
from spanmorph_ros.nodes.valve_driver import STATUS_BACKEND, STATUS_VALVES, ValveDriver
from spanmorph_ros.ros import dds
from spanmorph_ros.ros.convert import stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN

CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig_6bar_20_10.yaml"
PLANT = load_plant_params(CONFIG)
DAC = Dac(PLANT.dac)  # the rig-wide dac section: 8 bits over 3-7 V
MUSCLES = ("shoulder_A", "shoulder_B", "elbow_A", "elbow_B")
NAME = "valve_driver"
WRONG_VALVES = ("elbow", "shoulder", "", "wrist", "SHOULDER")  # valve fields, each wrong on some topic


FEED_PERIOD = 0.02  # [s] between two commands of a feed


class ValveProbe(Probe):
    """The test's side of one valve_driver: commands the valves, records raw samples, pressures,
    /clock and (as every :class:`Probe`) diagnostics; the pressures unless ``pressures`` is False.

    Each subscription costs the test process a Python callback per message: at 5x real time the
    five pressure topics are 2500 a second, more than a loaded machine gives it time for (a reader
    queue then overflows and drops the oldest, a gap in what the test saw, not in what was sent).
    """

    def __init__(self, *nodes: Node, pressures: bool = True) -> None:
        super().__init__("valve_probe", *nodes, diagnostics=False, spin_timeout=0.002)
        self.cmd = {j: self.publisher(ValveCommand, f"/valve/{j}/command", 10) for j in ("shoulder", "elbow")}
        self.raw: list[RawSample] = []
        self.pressure: dict[str, list[FluidPressure]] = {m: [] for m in MUSCLES}
        self.clock: list[tuple[float, int]] = []  # (monotonic s, sim ns)
        self.subscribe(Clock, "/clock", self._on_clock, 1000)  # only in sim time
        subs = [self.subscribe(RawSample, "/rig/raw", self.raw.append, 500),
                self.watch_diagnostics()]  # after the samples: those a status covers are in before it
        self.supply: list[FluidPressure] = []
        if pressures:
            subs += [self.subscribe(FluidPressure, f"/rig/pressure/{m}", self.pressure[m].append, 500)
                     for m in MUSCLES]
            subs.append(self.subscribe(FluidPressure, "/rig/supply", self.supply.append, 500))
        self.created_ns = time.time_ns()  # every message received was published after this
        self.wait_matched(subscriptions=subs, timeout=60.0, what="valve_driver")  # with the start

    def _on_clock(self, msg: Clock) -> None:
        self.clock.append((time.monotonic(), stamp_ns(msg.clock)))

    def history(self, status: str) -> list[Status]:
        """The driver's statuses named ``status`` (e.g. ``STATUS_VALVES``), oldest first."""
        return self.reported(f"{NAME}: {status}")

    def status(self, status: str) -> Status | None:
        """The driver's latest status named ``status``; None before the first."""
        return self.latest(f"{NAME}: {status}")

    def level(self, status: str) -> int | None:
        s = self.status(status)
        return None if s is None else s.level

    def feeder(self, feed: dict[str, float], valves: dict[str, str] | None = None,
               counts: dict[str, int] | None = None, volts: dict[str, float] | None = None
               ) -> Callable[[], None]:
        """A feed for :meth:`spin_until`: each call publishes the ``feed`` commands [V] once.

        ``valves`` names another ``valve`` field than the topic's for some of the joints; ``counts``
        (with ``volts``) publishes besides, for some joints, ``volts`` [V] with the DAC code given.
        """
        names = valves or {}

        def publish() -> None:
            for j, v in feed.items():
                self.command(j, v, names.get(j))
            for j, c in (counts or {}).items():
                self.command(j, (volts or {})[j], counts=c)
        return publish

    def feed_until(self, done: Callable[[], bool], feed: dict[str, float], timeout: float = 20.0,
                   valves: dict[str, str] | None = None, counts: dict[str, int] | None = None,
                   volts: dict[str, float] | None = None) -> None:
        """Spin until ``done()``; meanwhile publish the :meth:`feeder` commands every 20 ms."""
        self.spin_until(done, timeout, self.feeder(feed, valves, counts, volts), FEED_PERIOD,
                        what="valve_driver state")

    def refused_while_held(self, joint: str, good: float, bad: dict[str, Any], attempts: int = 5
                           ) -> tuple[Status, int]:
        """Hold ``joint`` at ``good`` [V] (OK, the other valve fed 5 V), send it one bad command
        (``command(joint, **bad)``), and return the status after it that holds ``good`` (WARN), with
        the number of bad commands sent.

        A refused command is not fresh, so that WARN lasts one command_timeout (0.1 s), then the valve
        is centred (ERROR). A driver held up longer on a loaded machine centres it before it reads the
        bad command: right, but nothing is held to see, so that try is repeated.
        """
        other = {"shoulder": "elbow", "elbow": "shoulder"}[joint]
        held, key = f"{good:.4f}", f"{joint}.command_v"
        for sent in range(1, attempts + 1):
            self.feed_until(lambda: (self.level(STATUS_VALVES) == OK
                                     and self.status(STATUS_VALVES).values[key] == held),
                            feed={joint: good, other: 5.0})
            seen = len(self.history(STATUS_VALVES))
            self.command(joint, **bad)
            def new(after: int = seen) -> list[Status]:
                return self.history(STATUS_VALVES)[after:]

            def holding() -> list[Status]:
                return [s for s in new() if s.level == WARN and s.values[key] == held]

            self.feed_until(lambda: bool(holding()) or any(s.level == ERROR for s in new()),
                            feed={other: 5.0})
            if holding():
                return holding()[0], sent
        raise AssertionError(f"{joint}: centred before the bad command was read in {attempts} tries")

    def feed_for(self, seconds: float, feed: dict[str, float]) -> None:
        """Spin for ``seconds``; meanwhile publish the ``feed`` commands [V] every 20 ms."""
        self.spin_for(seconds, self.feeder(feed), FEED_PERIOD)

    def drive(self, feed: dict[str, float], seconds: float) -> tuple[RawSample, RawSample]:
        """Feed ``feed`` [V] for ``seconds`` of plant time (the raw samples' ``mcu_time_us``) from the
        first sample the driver stamped after the feed began; returns the window's first and last
        raw samples.

        A valve centred in the window (an ERROR valves status stamped in it: the feed reached the
        driver more than command_timeout apart, this process or the driver held up on a loaded
        machine) holds its joint meanwhile: the window then runs on until ``seconds`` after the
        centring, so the joints get ``seconds`` of commanded motion without the timeout's pause.
        """
        began, first = time.time_ns(), len(self.raw)  # the feed's first commands go out now
        self.feed_until(lambda: len(self.raw) > first and stamp_ns(self.raw[-1].header.stamp) >= began,
                        feed=feed)
        head = next(m for m in self.raw[first:] if stamp_ns(m.header.stamp) >= began)
        needed = head.mcu_time_us + round(seconds * 1e6)
        while (later := self._extend(feed, head, needed, seconds)) > needed:
            needed = later
        return head, self.raw[-1]

    def _extend(self, feed: dict[str, float], head: RawSample, needed: int, seconds: float) -> int:
        """Feed until the plant time ``needed`` [us]; the plant time the window must reach instead."""
        self.feed_until(lambda: self.raw[-1].mcu_time_us >= needed, feed=feed)
        begin, end = stamp_ns(head.header.stamp), stamp_ns(self.raw[-1].header.stamp)
        self.feed_until(lambda: (s := self.status(STATUS_VALVES)) is not None and s.stamp > end,
                        feed=feed)  # the statuses up to end
        centred = [s.stamp for s in self.history(STATUS_VALVES)
                   if s.level == ERROR and begin <= s.stamp <= end]
        if not centred:
            return needed
        after = next(m for m in self.raw if stamp_ns(m.header.stamp) >= max(centred))
        return max(needed, after.mcu_time_us + round(seconds * 1e6))

    def command(self, joint: str, volts: float, valve: str | None = None, counts: int | None = None) -> None:
        """Publish ``volts`` [V] on ``joint``'s topic, naming ``valve`` (default: the topic's), with DAC
        code ``counts`` (default: the rig DAC's code of ``volts``, as joint_pid sends; 0 if not finite)."""
        if counts is None:
            counts = DAC.code(volts) if math.isfinite(volts) else 0
        self.cmd[joint].publish(ValveCommand(valve=joint if valve is None else valve, volts=volts,
                                             dac_counts=counts))

    def angle(self, joint: str, sample: RawSample | None = None) -> float:
        """The joint angle [rad] of the latest (or given) raw sample, decoded with the rig's calibration."""
        msg = sample or self.raw[-1]
        pot = Potentiometer(joint, getattr(PLANT.sensors.pot, joint), PLANT.sensors.pot)
        return pot.angle(msg.pot_counts[list(msg.joints).index(joint)])


def driver_cmd(*params: str) -> list[str]:
    """The valve_driver process with the rig's params file and the ``name:=value`` ``params``."""
    return [sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args",
            "--params-file", str(CONFIG), *[a for p in params for a in ("-p", p)]]


@pytest.fixture(scope="class")
def probe():
    """One driver process (real time, default parameters) and its probe, for one test class."""
    dds.init()
    proc = subprocess.Popen(driver_cmd(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        probe = ValveProbe()
        probe.spin_until(lambda: len(probe.raw) >= 5)
        yield probe
        probe.close()
    finally:
        code = stop(proc, grace=5.0)
        rclpy.try_shutdown()
    assert code == 0, proc.stdout.read().decode()  # SIGINT: a clean exit


class TestRealTimeProcess:
    """The tests sharing one real-time driver process."""

    def test_before_any_command_each_valve_waits_at_its_centre_with_a_warning(self, probe):
        probe.spin_until(lambda: probe.status(STATUS_VALVES) is not None, timeout=3.0)  # the 1 Hz refresh
        s = probe.status(STATUS_VALVES)
        level, message, values = s.level, s.message, s.values
        assert level == WARN and values["shoulder.state"] == values["elbow.state"] == "waiting"
        assert message == ("shoulder: waiting for /valve/shoulder/command, holding 5.000 V; "
                           "elbow: waiting for /valve/elbow/command, holding 5.000 V")
        assert values["shoulder.command_age_s"] == "-"

    def test_raw_samples_arrive_at_the_sample_rate_with_device_time_and_sequence(self, probe):
        """100 Hz by the driver's stamps (its node clock when it published each sample), over 200
        periods: 50-150 Hz. The simulation steps on a steady-clock schedule and catches up after a
        late wake-up (at most core.pacer.MAX_CATCH_UP periods, beyond that it runs behind), so the
        bound covers a loaded machine; when this process reads the samples does not enter."""
        first = len(probe.raw)
        probe.spin_until(lambda: len(probe.raw) > first + 200)
        window = probe.raw[first:first + 201]
        span = (stamp_ns(window[-1].header.stamp) - stamp_ns(window[0].header.stamp)) * 1e-9
        assert 50 <= 200 / span <= 150, f"{200 / span:.1f} Hz"
        seqs = [m.seq for m in probe.raw]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost, in order
        assert all(m.mcu_time_us == 10_000 * m.seq for m in probe.raw)  # plant time, exact
        m = probe.raw[-1]
        assert list(m.joints) == ["shoulder", "elbow"] and list(m.muscles) == list(MUSCLES)
        assert len(m.pot_counts) == 2 and len(m.pressure_counts) == 4
        stamps = [stamp_ns(m.header.stamp) for m in window]
        assert stamps == sorted(stamps) and probe.created_ns <= stamps[0] and stamps[-1] <= time.time_ns()

    def test_pressures_are_the_raw_counts_decoded_as_absolute_pascals(self, probe):
        probe.spin_until(lambda: all(len(v) >= 20 for v in probe.pressure.values()))
        sensor = PressureSensor("spau", PLANT.sensors.pressure)
        by_stamp = {stamp_ns(m.header.stamp): m for m in probe.raw}
        checked = 0
        for i, muscle in enumerate(MUSCLES):
            for msg in probe.pressure[muscle]:
                raw = by_stamp.get(stamp_ns(msg.header.stamp))
                if raw is None:
                    continue
                assert msg.fluid_pressure == sensor.pressure(raw.pressure_counts[i])
                assert msg.variance == 0.0
                assert 0.9e5 < msg.fluid_pressure < 7.2e5  # absolute: atmosphere .. supply
                checked += 1
        assert checked >= 60

    def test_the_sim_publishes_its_supply_with_each_sample(self, probe):
        """/rig/supply: the plant's supply during each sample period (absolute Pa), the nominal 6 bar
        drooped by the rig's ripple (1.7 %: a sample never above the nominal, never 20 % below)."""
        probe.spin_until(lambda: len(probe.supply) >= 20)
        stamps = {stamp_ns(m.header.stamp) for m in probe.raw}
        nominal = PLANT.supply_pressure + PLANT.gas.p_atm
        assert sum(stamp_ns(m.header.stamp) in stamps for m in probe.supply) >= 10  # one per sample
        assert all(nominal - 0.2 * PLANT.supply_pressure <= m.fluid_pressure <= nominal for m in probe.supply)

    def test_commands_move_the_joints_the_commanded_way_and_timeout_centres_them(self, probe):
        """7 V / 3 V move the joints up / down, by more than 0.05 rad in 0.6 s of plant time; once the
        commands stop, each valve is centred when its own last command is older than command_timeout
        (the two last commands reach the driver at different moments, so the first ERROR can name one
        valve only: the test waits for both), and the centred valves hold the joints.

        Motion is judged over plant time (the raw samples' ``mcu_time_us``) in a window without a
        centring (:meth:`Probe.drive`), not over this process's wall time.
        """
        probe.feed_for(0.2, feed={"shoulder": 5.0, "elbow": 5.0})
        start, end = probe.drive({"shoulder": 7.0, "elbow": 3.0}, 0.6)
        assert probe.angle("shoulder", end) > probe.angle("shoulder", start) + 0.05  # above centre: up (A)
        assert probe.angle("elbow", end) < probe.angle("elbow", start) - 0.05  # below: toward the lower stop
        probe.feed_until(lambda: probe.level(STATUS_VALVES) == OK  # values refresh once a second
                         and probe.status(STATUS_VALVES).values["shoulder.command_v"] == "7.0000",
                         feed={"shoulder": 7.0, "elbow": 3.0})
        assert probe.status(STATUS_VALVES).values["elbow.command_v"] == "3.0000"
        start, end = probe.drive({"shoulder": 3.0, "elbow": 7.0}, 0.6)
        assert probe.angle("shoulder", end) < probe.angle("shoulder", start) - 0.05
        assert probe.angle("elbow", end) > probe.angle("elbow", start) + 0.05

        def both(state: str) -> bool:
            s = probe.status(STATUS_VALVES)
            return s is not None and all(s.values[f"{j}.state"] == state for j in ("shoulder", "elbow"))
        probe.spin_until(lambda: probe.level(STATUS_VALVES) == ERROR and both("centred"))  # commands stopped
        s = probe.status(STATUS_VALVES)
        message, values = s.message, s.values
        assert "shoulder: centred, no valid command for" in message and "(timeout 0.1 s)" in message
        assert "elbow: centred, no valid command for" in message
        assert values["shoulder.command_v"] == values["elbow.command_v"] == "5.0000"
        # the hold is judged from the first sample stamped after that status (the driver's clock, as
        # the samples' stamps): raw samples still queued to this process when the status came are
        # from before the centring
        after = lambda: next((i for i, m in enumerate(probe.raw) if stamp_ns(m.header.stamp) >= s.stamp),
                             None)
        probe.spin_until(lambda: after() is not None and len(probe.raw) > after() + 10
                         and probe.raw[-1].mcu_time_us - probe.raw[after()].mcu_time_us >= 500_000)
        held = [probe.angle("shoulder", m) for m in probe.raw[after() + 10:]]
        assert max(held) - min(held) < 0.02  # the centred valve holds the joint (both ports closed)
        probe.feed_until(lambda: probe.level(STATUS_VALVES) == OK, feed={"shoulder": 5.5, "elbow": 5.0})

    def test_invalid_commands_are_refused_with_a_warning_and_do_not_keep_the_valve_alive(self, probe):
        def shows(level: int, volts: str) -> Callable[[], bool]:
            return lambda: (probe.level(STATUS_VALVES) == level
                            and probe.status(STATUS_VALVES).values["shoulder.command_v"] == volts)

        s, sent = probe.refused_while_held("shoulder", 6.5, {"volts": math.nan})  # the last good one held
        message, values = s.message, s.values
        assert "shoulder valve command nan V refused" in message and values["shoulder.rejected"] == str(sent)
        assert values["shoulder.state"] == "active"
        probe.feed_until(shows(ERROR, "5.0000"), feed={"shoulder": 12.0, "elbow": 5.0})
        s = probe.status(STATUS_VALVES)  # refused commands are not fresh ones
        message, values = s.message, s.values
        assert "shoulder: centred" in message and "shoulder valve command 12.0 V refused" in message
        assert values["shoulder.state"] == "centred" and int(values["shoulder.rejected"]) >= 2
        probe.feed_until(shows(OK, "5.5000"), feed={"shoulder": 5.5, "elbow": 5.0})

    @pytest.mark.parametrize("joint", ["shoulder", "elbow"])
    @pytest.mark.parametrize("volts", [math.nan, math.inf, -math.inf, 1e9, -1e9, -0.001, 10.001])
    def test_each_invalid_volts_class_is_refused_and_does_not_refresh(self, probe, joint, volts):
        other = {"shoulder": "elbow", "elbow": "shoulder"}[joint]
        good = probe_state(probe, joint)
        seen = len(probe.history(STATUS_VALVES))
        s, _ = probe.refused_while_held(joint, 6.25, {"volts": volts})  # refused, the last good one held
        message, values = s.message, s.values
        assert f"{joint} valve command {volts!r} V refused" in message
        assert values[f"{joint}.state"] == "active"
        probe.feed_until(lambda: probe.level(STATUS_VALVES) == ERROR, feed={joint: volts, other: 5.0})
        assert probe.status(STATUS_VALVES).values[f"{joint}.state"] == "centred"
        assert len(probe.history(STATUS_VALVES)) > seen
        probe.feed_until(good(OK, "5.5000"), feed={joint: 5.5, other: 5.0})

    @pytest.mark.parametrize(("joint", "valve"), [(j, v) for j in ("shoulder", "elbow") for v in WRONG_VALVES
                                                  if v != j])
    def test_a_command_naming_another_valve_than_its_topic_is_refused_with_both_names(self, probe, joint,
                                                                                       valve):
        other = {"shoulder": "elbow", "elbow": "shoulder"}[joint]
        good = probe_state(probe, joint)
        s, _ = probe.refused_while_held(joint, 6.25, {"volts": 3.0, "valve": valve})  # not applied: held
        message, values = s.message, s.values
        assert (f"/valve/{joint}/command carried a command for valve {valve!r}, not {joint!r}: refused; "
                "the last good command is held") in message
        assert int(values[f"{joint}.rejected"]) >= 1
        probe.feed_until(lambda: probe.level(STATUS_VALVES) == ERROR, feed={joint: 3.0, other: 5.0},
                         valves={joint: valve})  # a stream of them is not fresh either
        assert probe.status(STATUS_VALVES).values[f"{joint}.command_v"] == "5.0000"  # centred, never 3 V
        probe.feed_until(good(OK, "5.5000"), feed={joint: 5.5, other: 5.0})


    @pytest.mark.parametrize("joint", ["shoulder", "elbow"])
    def test_a_code_that_does_not_fit_its_volts_is_refused_and_the_valve_stays_safe(self, probe, joint):
        other = {"shoulder": "elbow", "elbow": "shoulder"}[joint]
        good = probe_state(probe, joint)
        wrong = DAC.code(6.25) + 3  # 47 mV off on the 3-7 V DAC: more than half a step
        s, _ = probe.refused_while_held(joint, 6.25, {"volts": 6.25, "counts": wrong})  # last good one held
        message, values = s.message, s.values
        assert (f"{joint} valve command 6.25 V refused: dac_counts {wrong} is {DAC.volts(wrong):.4f} V on "
                "the DAC (8 bits over 3-7 V), not 6.2500 V") in message
        assert "the last good command is held" in message and values[f"{joint}.state"] == "active"
        probe.feed_until(lambda: probe.level(STATUS_VALVES) == ERROR, feed={other: 5.0},
                         counts={joint: wrong}, volts={joint: 6.25})  # a stream of them is not fresh
        assert probe.status(STATUS_VALVES).values[f"{joint}.state"] == "centred"
        assert probe.status(STATUS_VALVES).values[f"{joint}.command_v"] == "5.0000"
        probe.feed_until(good(OK, "5.5000"), feed={joint: 5.5, other: 5.0})


def probe_state(probe: ValveProbe, joint: str) -> Callable[[int, str], Callable[[], bool]]:
    """``shows(level, volts)``: a condition, the valves status has ``level`` and ``joint`` holds ``volts``."""
    def shows(level: int, volts: str) -> Callable[[], bool]:
        return lambda: (probe.level(STATUS_VALVES) == level
                        and probe.status(STATUS_VALVES).values[f"{joint}.command_v"] == volts)
    return shows


def test_sim_time_publishes_clock_at_the_real_time_factor_and_stamps_samples_with_it(ros, spawn, tmp_path):
    """Free-running at 5x real time: /clock never runs ahead of the asked factor, and every step is
    one 10 ms sample stamped with its sim time.

    How close to 5x it gets depends on the CPU it is given (beside two busy loops it made 2.25x
    once), so that is measured in bench/lockstep.py (asked 3x: 3.00-3.06x), not asserted here. Ahead
    of the factor is wrong on any machine: over a 2 s window, late receipt of the window's first
    /clock can make it look at most 1 + 0.1 s / 2 s faster, hence the 10 % allowed.
    """
    proc = spawn(driver_cmd("sim.publish_clock:=true", "sim.real_time_factor:=5.0", "use_sim_time:=true"),
                 NAME)
    try:
        probe = ValveProbe(pressures=False)  # /clock and /rig/raw only: 1000 messages a second to take
        probe.spin_until(lambda: len(probe.clock) >= 50)
        first = len(probe.clock)
        probe.spin_for(2.0)
        window = probe.clock[first:]
        rate = (window[-1][1] - window[0][1]) * 1e-9 / (window[-1][0] - window[0][0])
        assert 0.0 < rate <= 5.0 * 1.1  # sim time advances, never faster than asked
        raw = probe.raw[5:]
        newest = max(stamp_ns(m.header.stamp) for m in raw)
        probe.spin_until(lambda: probe.clock[-1][1] >= newest)  # a step publishes its samples, then /clock
        sim = [ns for _, ns in probe.clock]
        assert all(b - a == 10_000_000 for a, b in zip(sim, sim[1:], strict=False))  # one 10 ms step each
        assert raw and all(stamp_ns(m.header.stamp) == 1000 * m.mcu_time_us for m in raw)
        assert set(stamp_ns(m.header.stamp) for m in raw) <= set(sim)
        probe.spin_until(lambda: probe.status("sampling") is not None
                         and "real_time_factor" in probe.status("sampling").values)
        probe.close()
    finally:
        code = stop(proc, grace=5.0)
    assert code == 0, (tmp_path / f"{NAME}.log").read_text()


def test_at_sim_end_time_the_plant_holds_and_a_late_subscriber_still_gets_the_end_time(ros, spawn, tmp_path):
    # bringup --duration watches /clock for the end; at 3x-5x real time a short run can end before
    # its subscription matches: the held plant repeats its time, so the end cannot be missed
    proc = spawn(driver_cmd("sim.publish_clock:=true", "sim.real_time_factor:=5.0", "use_sim_time:=true",
                            "sim.end_time:=0.5"), NAME)
    try:
        first = ValveProbe()
        first.spin_until(lambda: bool(first.clock) and first.clock[-1][1] == 500_000_000)
        first.close()
        late = ValveProbe()  # subscribes while the plant holds
        late.spin_until(lambda: len(late.clock) >= 2)
        assert {ns for _, ns in late.clock} == {500_000_000}
        assert all(m.mcu_time_us <= 500_000 for m in late.raw)  # no step after the end
        late.close()
    finally:
        code = stop(proc, grace=5.0)
    assert code == 0, (tmp_path / f"{NAME}.log").read_text()


def test_invalid_plant_parameters_fail_the_process_with_one_line(spawn, tmp_path):
    proc = spawn(driver_cmd("plant.supply_pressure:=9.0e5"), NAME)
    assert proc.wait(timeout=20) == 2
    out = (tmp_path / f"{NAME}.log").read_text()
    assert "plant.supply_pressure: 900000 Pa (9 bar) exceeds the dmsp20 limit" in out


def make_driver(**params: object) -> ValveDriver:
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ValveDriver(parameter_overrides=overrides, cli_args=["--ros-args", "--params-file", str(CONFIG)])


def test_runtime_parameters_apply_and_fixed_ones_are_refused(ros):
    node = make_driver()
    assert node.backend.rig.params == PLANT  # ROS parameters plant.* == the file's plant section
    assert node.get_parameter("dac.u_lo").value == 3.0 and node.backend.rig.dac.params == PLANT.dac
    assert not node.has_parameter("plant.shoulder.valve.dac.u_lo")  # one DAC setting: the rig-wide dac.*
    elbow_range = node.get_parameter("plant.elbow.range").value
    assert elbow_range == pytest.approx([math.radians(60), math.radians(170)])
    ok = node.set_parameters_atomically([Parameter("command_timeout", value=0.25)])
    assert ok.successful and node._watchdog.timeout == pytest.approx(0.25)
    for name, value in (("plant.supply_pressure", 5.0e5), ("sample_rate", 200), ("sim.seed", 4),
                        ("sim.publish_clock", True)):
        result = node.set_parameters_atomically([Parameter(name, value=value)])
        assert not result.successful and f"{name}: read-only while the driver runs" in result.reason
    assert not node.set_parameters_atomically([Parameter("command_timeout", value=0.0)]).successful
    node.shutdown()
    node.destroy_node()


def test_the_plant_gets_exactly_the_commands_code_not_a_second_rounding(ros):
    node = make_driver()
    probe = ValveProbe(node)
    tie = DAC.volts(150) + DAC.step / 2  # halfway: the plant's own rounding would give code 151
    probe.feed_until(lambda: node.backend.held_codes[0] == 150, feed={"elbow": 5.0}, counts={"shoulder": 150},
                     volts={"shoulder": tie})
    probe.feed_for(0.05, feed={"elbow": 5.0})
    assert node.backend.rig.state.joint("shoulder").applied_v == DAC.volts(150) != DAC.quantise(tie)
    probe.close()
    node.shutdown()
    node.destroy_node()


def test_the_driver_centres_at_the_dac_valve_centre(ros):
    node = make_driver(**{"dac.valve_centre": 5.5})
    probe = ValveProbe(node)
    centre = DAC.code(5.5)
    probe.feed_until(lambda: probe.level(STATUS_VALVES) == OK, feed={"shoulder": 6.5, "elbow": 4.0})
    assert node.backend.held_codes == (DAC.code(6.5), DAC.code(4.0))
    probe.spin_until(lambda: all(probe.status(STATUS_VALVES).values[f"{j}.state"] == "centred"
                                 for j in ("shoulder", "elbow")))  # the commands stopped: both stale
    assert probe.level(STATUS_VALVES) == ERROR and node.backend.held_codes == (centre, centre)
    values = probe.status(STATUS_VALVES).values
    assert values["shoulder.command_v"] == values["elbow.command_v"] == "5.5000"
    probe.spin_for(0.05)
    assert [j.applied_v for j in node.backend.rig.state.joints] == [DAC.volts(centre)] * 2
    node.shutdown()  # centres (already centred) and closes the backend
    assert node.backend.held_codes == (centre, centre)
    probe.close()
    node.destroy_node()


def test_plant_fault_centres_the_valves_and_reports_error_without_a_crash(ros, monkeypatch):
    real_step = Rig.step_codes

    def step_codes(self: Rig, *codes: int, dt: float):
        if self.t > 0.3:
            raise PressureLimitError("elbow_B", 6.2e5, 6.0e5, self.t + dt)
        return real_step(self, *codes, dt=dt)

    monkeypatch.setattr(Rig, "step_codes", step_codes)
    node = make_driver()
    probe = ValveProbe(node)
    probe.feed_until(lambda: probe.level(STATUS_BACKEND) == ERROR, feed={"shoulder": 7.0, "elbow": 6.0})
    message = probe.status(STATUS_BACKEND).message
    assert "plant fault, valves centred, simulation stopped: t=0.3" in message and "elbow_B" in message
    assert node.backend.held == (5.0, 5.0)
    probe.spin_for(0.3)
    # no step after the fault: every sample, also those still in flight at the ERROR, is of plant
    # time up to the fault's step (the plant's clock advances only by steps)
    assert max(m.mcu_time_us for m in probe.raw) <= 310_000
    probe.close()
    node.shutdown()
    node.destroy_node()
