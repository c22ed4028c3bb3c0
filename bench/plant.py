"""Benchmark of the simulated PAM rig: speed against real time and accuracy against Radau.

Run: ``python bench/plant.py`` (from the repository root; add ``--help`` for options).

It drives both joints of the default (6 bar, DMSP-20/DMSP-10) rig with u = 5 + 2 sin(omega t) V
(the elbow a quarter period behind) for 60 s at a 10 ms control period, and reports:

* simulated seconds per wall second of ``Rig.run`` on one core (and per CPU second of this process,
  which other load on the machine does not distort), side by side in one run for the pure-Python
  stepper (``rosenbrock2``), the compiled one (``compiled``; physics only, ``sensors=False``, as a
  calibration runs it, and with the sensor model) and the reference, scipy Radau at rtol 1e-9;
* the RMS and largest joint-angle error of each stepper against the reference [deg];
* the median cost of one ``Rig.step_codes(c_s, c_e, dt=0.01)`` call (DAC codes), as the valve_driver
  node's sim backend makes it, for each stepper.

The compiled stepper is compiled (or loaded from numba's cache) before anything is timed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spanmorph_ros.core.plant.integrate import SolverParams
from spanmorph_ros.core.plant.rig import PlantParams, Rig, Trajectory


def _timed_run(params: PlantParams, omega: float, duration: float, dt: float, sensors: bool = True
               ) -> tuple[Trajectory, float, float]:
    """Return the trajectory, the wall time and the CPU time [s] of the run."""
    rig = Rig(params, seed=0)

    def command(t: float) -> tuple[float, float]:
        return 5.0 + 2.0 * math.sin(omega * t), 5.0 + 2.0 * math.sin(omega * t - math.pi / 2)

    wall, cpu = time.perf_counter(), time.process_time()
    trajectory = rig.run(command, dt, duration, sensors=sensors)
    return trajectory, time.perf_counter() - wall, time.process_time() - cpu


def _step_cost(params: PlantParams, dt: float, calls: int) -> float:
    rig = Rig(params, seed=0)
    costs = []
    for k in range(calls):
        code = rig.dac.code(5.0 + 2.0 * math.sin(0.5 * k * dt))  # quantised by joint_pid in the graph
        start = time.perf_counter()
        rig.step_codes(code, code, dt=dt)
        costs.append(time.perf_counter() - start)
    return statistics.median(costs)


def main() -> None:
    """Parse options, run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="simulated time [s] (default 60)")
    parser.add_argument("--omega", type=float, default=0.5, help="command frequency [rad/s] (default 0.5)")
    parser.add_argument("--step", type=float, default=None, help="rosenbrock2 step [s] (default: the "
                        "PlantParams default)")
    parser.add_argument("--dt", type=float, default=0.01, help="control period [s] (default 0.01)")
    args = parser.parse_args()

    base = PlantParams()
    solver = base.solver if args.step is None else dataclasses.replace(base.solver, step=args.step)
    python = dataclasses.replace(base, solver=dataclasses.replace(solver, method="rosenbrock2"))
    fast = dataclasses.replace(base, solver=dataclasses.replace(solver, method="compiled"))
    reference = dataclasses.replace(base, solver=SolverParams(method="radau", rtol=1e-9))
    _timed_run(fast, args.omega, args.dt, args.dt)  # compile, or load the cache, before timing

    runs = {"rosenbrock2 (Python)": _timed_run(python, args.omega, args.duration, args.dt),
            "compiled, physics only": _timed_run(fast, args.omega, args.duration, args.dt, sensors=False),
            "compiled, with sensors": _timed_run(fast, args.omega, args.duration, args.dt)}
    ref, ref_wall, ref_cpu = _timed_run(reference, args.omega, args.duration, args.dt)

    print(f"rig: {', '.join(ref.joints)}; supply {base.supply_pressure / 1e5:g} bar; "
          f"u = 5 + 2 sin({args.omega:g} t) V for {args.duration:g} s, control period {args.dt * 1e3:g} ms, "
          f"step {solver.step * 1e3:g} ms")
    for name, (traj, wall, cpu) in runs.items():
        err = np.degrees(traj.theta - ref.theta)
        rms = np.sqrt(np.mean(err**2, axis=0))
        worst = np.max(np.abs(err), axis=0)
        errors = ", ".join(f"{j} RMS {r:.4f} max {w:.4f} deg" for j, r, w in zip(traj.joints, rms, worst,
                                                                                   strict=True))
        print(f"{name:>24}: {args.duration / wall:8.1f} x real time ({wall:.3f} s wall; "
              f"{args.duration / cpu:.1f} x per CPU second); {errors}")
    print(f"{'reference radau 1e-9':>24}: {args.duration / ref_wall:8.1f} x real time "
          f"({ref_wall:.2f} s wall; {args.duration / ref_cpu:.1f} x per CPU second)")
    for name, params in (("rosenbrock2", python), ("compiled", fast)):
        per_call = _step_cost(params, args.dt, 2000)
        print(f"Rig.step_codes(dt={args.dt:g}), {name}: median {per_call * 1e6:.1f} us per call "
              f"({args.dt / per_call:.0f} x real time)")


if __name__ == "__main__":
    main()
