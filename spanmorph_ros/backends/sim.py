"""The simulated rig behind the valve_driver: :class:`~spanmorph_ros.core.plant.rig.Rig`, host-timed.

Each :meth:`SimBackend.tick` holds the valves' DAC codes for one sample period (zero-order
hold), steps the plant with them (:meth:`~spanmorph_ros.core.plant.rig.Rig.step_codes`: no second
quantisation) and queues its ADC sample, timestamped with the plant time. A
:class:`~spanmorph_ros.core.plant.rig.PlantError` (e.g. a pressure beyond a muscle's limit)
latches a fault: the valves are centred, the plant stops (its state is kept for inspection)
and health reports ERROR until the backend is rebuilt.

Parameters (declared by :func:`create`): the plant, ``plant.*``
(:class:`~spanmorph_ros.core.plant.rig.PlantModelParams`, the rig YAML's ``plant`` section), its
DAC, ``dac.*`` (:class:`~spanmorph_ros.core.dac.DacParams`, the rig-wide section joint_pid reads
too), and ``sim.seed`` (:class:`SimParams`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from spanmorph_ros.backends.base import AdcSample, BackendHealth, Declare, HostTimedBackend, Level
from spanmorph_ros.core.config import param
from spanmorph_ros.core.dac import DacParams
from spanmorph_ros.core.plant.rig import PlantError, PlantModelParams, PlantParams, Rig

__all__ = ["SimBackend", "SimParams", "create"]


@dataclass(frozen=True)
class SimParams:
    """Simulation settings of the sim backend (ROS parameters ``sim.*``)."""

    seed: int = param(0, "seed of the simulated sensor noise (a run is reproducible)", lo=0, hi=2**31 - 1)


class SimBackend(HostTimedBackend):
    """The simulated rig, stepped one sample period per :meth:`tick`.

    Args:
        rig: the plant, at its initial state (its joints are the valves, its DAC theirs).
        sample_rate: samples per simulated second [Hz].
    """

    def __init__(self, rig: Rig, sample_rate: int) -> None:
        super().__init__(rig.joint_names, rig.muscle_names, rig.dac, rig.last_commands)
        self.rig = rig
        self.period_ns = round(1e9 / sample_rate)
        self._dt = self.period_ns * 1e-9
        self._seq = 0
        self._queue: list[AdcSample] = []
        self._notify: Callable[[], None] | None = None
        self._cost = 0.0  # step cost [s] summed since the last health() call, and the count
        self._cost_max = 0.0
        self._steps = 0

    @property
    def _p_atm(self) -> float:
        return self.rig.params.gas.p_atm

    def start(self, notify: Callable[[], None]) -> None:
        """Ready the simulation; ``notify`` is called when a plant fault latches."""
        self._notify = notify

    def tick(self) -> None:
        """Step the plant one period with the held commands and queue the sample (nothing if faulted)."""
        if self.fault is not None:
            return
        start = time.perf_counter()
        try:
            raw = self.rig.step_codes(*self._codes, dt=self._dt)
        except PlantError as exc:
            self._latch(str(exc))
            if self._notify is not None:
                self._notify()
            return
        cost = time.perf_counter() - start
        self._cost += cost
        self._cost_max = max(self._cost_max, cost)
        self._steps += 1
        self._seq += 1
        self._queue.append(AdcSample(seq=self._seq, time_us=self._seq * self.period_ns // 1000,
                                  pot_counts=raw.pot_counts, pressure_counts=raw.pressure_counts,
                                  applied_v=raw.applied_v, supply_pa=self.rig.supply + self._p_atm))

    def poll(self) -> list[AdcSample]:
        """The samples of the ticks since the last call."""
        out, self._queue = self._queue, []
        return out

    def health(self) -> BackendHealth:
        """ERROR with the plant's message once faulted, else OK; step cost since the previous call."""
        solver = self.rig.params.solver
        values: dict[str, object] = {
            "plant_time_s": f"{self._seq * self.period_ns * 1e-9:.3f}", "samples": self._seq,
            "step_cost_mean_us": f"{self._cost / self._steps * 1e6:.0f}" if self._steps else "-",
            "step_cost_max_us": f"{self._cost_max * 1e6:.0f}" if self._steps else "-",
            "seed": self.rig.seed, "solver": f"{solver.method} {solver.step:g} s"}
        self._cost = self._cost_max = 0.0
        self._steps = 0
        if self.fault is not None:
            return BackendHealth(Level.ERROR, f"plant fault, valves centred, simulation stopped: "
                                 f"{self.fault}", values)
        return BackendHealth(Level.OK, "simulating", values)

    def close(self) -> None:
        """Drop queued samples (the simulation holds no other resource)."""
        self._queue.clear()


def create(declare: Declare, sample_rate: int) -> SimBackend:
    """Declare ``plant.*``, ``dac.*`` and ``sim.seed`` and build the simulated rig (see :mod:`.base`)."""
    plant = PlantParams.of(declare(PlantModelParams, "plant."), declare(DacParams, "dac."))
    seed = declare(SimParams, "sim.").seed
    return SimBackend(Rig.from_params(plant, seed=seed), sample_rate)
