"""The frequency-response sweep of paper §II.A.2 (Figs 8-10): run or read it, analyse it, plot it.

A sweep holds ``u = offset + amplitude sin(w t)`` [V] on one valve at each frequency in turn and
samples the joint angle at ``dt`` (the paper: 3 bar, 3-7 V, 50 Hz, 0.1-100 rad/s). Each record is
analysed after ``settle`` (at least ``settle_cycles`` cycles and ``settle_time`` s) over a window of
at least ``cycles`` cycles and ``window`` s. Analysis (:func:`analyse`): a sine fit per frequency
(gain, phase: :func:`~spanmorph_ros.core.sysid.frequency_point`), one model per band fitted on the
records of the frequencies in the band (:func:`~spanmorph_ros.core.sysid.fit_time_domain`), and the
cross-validation of every band model against every record (Fig 9). Input = valve voltage minus
the valve centre [V], output = joint angle [rad], gains rad/V; human-facing output in deg.

Sources: :func:`run_sim_sweep` (the simulated single-joint bench, offline, one process per run) and
:func:`read_bag_sweep` (a recorded sweep: ``/valve/<joint>/command`` and ``/joints/state``, split
into one record per frequency). :func:`analyse_bag` is the whole path from a bag, the hook for a
sweep driven through the live ROS graph. Quality is checked, never assumed: a frequency whose sine
fit explains less than ``min_r2`` of the angle's de-trended variance is flagged and left out of
the band fits; a band model whose fit R^2 is below ``min_model_r2`` on one of its records is
flagged (``spanmorph tune`` refuses it).

Modules: :mod:`.options` (settings, the paper's defaults, :class:`SweepError`), :mod:`.design`
(cycles per frequency), :mod:`.sim` (the simulated source), :mod:`.bag` (reading a recorded sweep),
:mod:`.segment` (splitting it per frequency), :mod:`.analysis` (sine fits, band models,
validation), :mod:`.results` (results.json), :mod:`.plots` (Figs 9 and 10).
"""

from spanmorph_ros.analysis.sweep.analysis import BandResult, JointResult, PointResult, analyse, analyse_bag
from spanmorph_ros.analysis.sweep.bag import Recording, SweepTopics, read_bag
from spanmorph_ros.analysis.sweep.design import RunPlan, plan
from spanmorph_ros.analysis.sweep.options import (
    DEG,
    PAPER_BANDS,
    PAPER_FREQS,
    PAPER_VALIDATION,
    SweepError,
    SweepOptions,
)
from spanmorph_ros.analysis.sweep.plots import plot_bode, plot_validation
from spanmorph_ros.analysis.sweep.results import FORMAT, load_band_model, to_json, write_results
from spanmorph_ros.analysis.sweep.segment import read_bag_sweep, segment
from spanmorph_ros.analysis.sweep.sim import run_sim_sweep

__all__ = [
    "DEG",
    "FORMAT",
    "PAPER_BANDS",
    "PAPER_FREQS",
    "PAPER_VALIDATION",
    "BandResult",
    "JointResult",
    "PointResult",
    "Recording",
    "RunPlan",
    "SweepError",
    "SweepOptions",
    "SweepTopics",
    "analyse",
    "analyse_bag",
    "load_band_model",
    "plan",
    "plot_bode",
    "plot_validation",
    "read_bag",
    "read_bag_sweep",
    "run_sim_sweep",
    "segment",
    "to_json",
    "write_results",
]
