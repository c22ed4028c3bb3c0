"""The sweep run on the simulated single-joint bench, offline (one process per run)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from spanmorph_ros.analysis.experiments import SineSpec, run_many
from spanmorph_ros.analysis.sweep.design import plan
from spanmorph_ros.analysis.sweep.options import SweepOptions
from spanmorph_ros.core.plant.rig import PlantParams
from spanmorph_ros.core.sysid import Dataset

__all__ = ["run_sim_sweep"]


def run_sim_sweep(params: PlantParams, joints: Sequence[str], options: SweepOptions, workers: int = 2,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, list[Dataset]]:
    """Run the sweep on the simulated bench, one process per (joint, frequency) run.

    Each run simulates one joint alone from the rig's initial state (paper: negative-side muscle
    retracted). Returns one record per frequency per joint, ascending in frequency.
    """
    runs = plan(options)
    specs = [SineSpec(j, options.supply, options.offset, options.amplitude, r.omega,
                      r.settle_cycles + r.cycles, options.dt, options.seed) for j in joints for r in runs]
    results = run_many(params, specs, workers=workers, progress=progress)
    out: dict[str, list[Dataset]] = {j: [] for j in joints}
    for spec, run, r in zip(specs, results, runs * len(joints), strict=True):
        centre = getattr(params, spec.joint).valve.u_centre
        out[spec.joint].append(Dataset(run.u - centre, run.theta, options.dt, omega=r.omega, start=r.start,
                                       name=f"{spec.joint} {r.omega:g} rad/s"))
    return out
