"""The control chain offline: span -> avian mapping -> IK -> one PID per joint -> DAC -> simulated rig.

What the graph computes in lockstep, in one process and without ROS, for experiments at the
paper's conditions (Fig 15) faster than real time. At each sample k (period ``dt``) the span
command s(t_k) is mapped to a tip target and joint targets (``core.mapping.span_to_joints``, the
rig's ``span_map`` and ``geometry``); each joint's PID (its ``joint_pid_<joint>`` gains) turns
target and the joint angle at t_k into a command, quantised by the rig's DAC; the plant holds the
codes for one period. As in the graph, the command answering sample k acts from t_k to t_k+1.
Feedback is the true joint angle (no potentiometer noise); no rate limit on the span.

Tracking is measured by :func:`spanmorph_ros.analysis.fig15.tracking`, the metric ``spanmorph plot``
applies to a bag.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spanmorph_ros.analysis.fig15 import Series, Stages, Tracking, tracking
from spanmorph_ros.core.config import build, read_ros_params
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, span_to_joints
from spanmorph_ros.core.pid import Pid, PidParams
from spanmorph_ros.core.plant.rig import PlantParams, Rig, load_plant_params

__all__ = ["Chain", "LoopRun", "load_chain", "loop_tracking", "run_loop", "write_loop_csv"]


@dataclass(frozen=True)
class Chain:
    """Everything the offline loop needs, as a rig YAML gives it."""

    plant: PlantParams
    pids: dict[str, PidParams]
    """PID parameters by joint (``joint_pid_<joint>: pid``)."""
    mapping: MappingParams
    kinematics: KinematicsParams


@dataclass(frozen=True)
class LoopRun:
    """Samples of one offline run: ``t`` [s] (n,), ``span`` [%] (n,); per joint of ``joints`` (n, 2):
    ``target`` and ``measured`` angles theta [rad], ``command`` [V] (DAC output)."""

    joints: tuple[str, ...]
    t: np.ndarray
    span: np.ndarray
    target: np.ndarray
    measured: np.ndarray
    command: np.ndarray


def load_chain(path: str | Path, ik_mode: str | None = None) -> Chain:
    """The plant, the PIDs, the mapping and the kinematics of the rig YAML ``path``.

    ``ik_mode`` overrides ``geometry.ik_mode``. Raises ConfigError naming the file and key.
    """
    tree = read_ros_params(path)
    geometry = dict(tree.get("geometry", {}))
    if ik_mode is not None:
        geometry["ik_mode"] = ik_mode
    pids = {j: build(PidParams, read_ros_params(path, f"joint_pid_{j}").get("pid", {}), prefix="pid.",
                     source=path) for j in ACTIVE_JOINTS}
    return Chain(load_plant_params(path), pids,
                 build(MappingParams, tree.get("span_map", {}), prefix="span_map.", source=path),
                 build(KinematicsParams, geometry, prefix="geometry.", source=path))


def run_loop(chain: Chain, span: Callable[[float], float], duration: float, dt: float = 0.01,
             seed: int = 0) -> LoopRun:
    """Close the loop for ``duration`` [s] of simulated time at period ``dt`` [s]; ``span(t)`` [%]."""
    rig = Rig(chain.plant, seed=seed)
    joints = rig.joint_names
    pids = [Pid(chain.pids[j], rig.dac.params.valve_centre) for j in joints]
    n = round(duration / dt)
    t = np.arange(n) * dt
    spans = np.array([span(x) for x in t])
    target, measured, command = (np.zeros((n, len(joints))) for _ in range(3))
    for k in range(n):
        _, solution = span_to_joints(float(spans[k]), chain.mapping, chain.kinematics)
        angles = rig.true_angles()
        codes = []
        for i, (joint, pid) in enumerate(zip(joints, pids, strict=True)):
            target[k, i] = getattr(solution, joint)
            measured[k, i] = angles[joint]
            code = rig.dac.encode(pid.update(target[k, i], measured[k, i], dt))[1]
            command[k, i] = rig.dac.volts(code)
            codes.append(code)
        rig.step_codes(*codes, dt=dt)
    return LoopRun(joints, t, spans, target, measured, command)


def loop_tracking(run: LoopRun, omega: float, start: float = 0.0) -> list[Tracking]:
    """Amplitude ratio, phase lag and RMS error per joint at ``omega`` [rad/s], from ``start`` [s] on."""
    keep = run.t >= start
    targets, measured = Series(), Series()
    for i, joint in enumerate(run.joints):
        targets.add(joint, run.t[keep].tolist(), run.target[keep, i].tolist())
        measured.add(joint, run.t[keep].tolist(), run.measured[keep, i].tolist())
    return tracking(Stages(Series(), Series(), targets, Series(), measured, 0), omega)


def write_loop_csv(run: LoopRun, path: Path) -> None:
    """One row per sample: t [s], span [%], then per joint target and measured [deg] and command [V]."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "span_pct", *(f"{j}_{c}" for j in run.joints
                                          for c in ("target_deg", "measured_deg", "command_V"))])
        for k in range(len(run.t)):
            row = [run.t[k], run.span[k]]
            for i in range(len(run.joints)):
                row += [np.degrees(run.target[k, i]), np.degrees(run.measured[k, i]), run.command[k, i]]
            w.writerow([f"{v:.6g}" for v in row])
