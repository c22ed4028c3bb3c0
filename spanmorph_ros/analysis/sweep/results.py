"""results.json: the document of a sweep's analysis, written and read back (a band's model for tuning)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from spanmorph_ros.analysis.sweep.analysis import BandResult, JointResult, PointResult
from spanmorph_ros.analysis.sweep.options import DEG, SweepError, SweepOptions
from spanmorph_ros.core.sysid import Band, Model

__all__ = ["FORMAT", "MATRICES", "UNITS", "load_band_model", "to_json", "write_results"]

FORMAT = "spanmorph-sysid/1"
"""``format`` of results.json."""
UNITS = {"input": "valve voltage minus its centre [V]", "output": "joint angle [rad]",
         "gain": "rad/V", "phase": "deg, angle relative to voltage (negative: lag), "
         "sampled-data response at dt",
         "amplitude_error_pct": "100 (model - measured)/measured"}
"""``units`` of results.json."""
MATRICES = (("amplitude_error_pct", "amplitude_error", 1.0), ("phase_error_deg", "phase_error", DEG),
            ("r2", "r2", 1.0), ("fit_r2", "fit_r2", 1.0))
"""The validation matrices of results.json: (key, :class:`~spanmorph_ros.core.sysid.Validation`
attribute, scale to the key's unit)."""


def _clean(v: float) -> float | None:
    """``v``, or None (JSON null) if not finite."""
    return v if math.isfinite(v) else None


def _point_json(p: PointResult) -> dict[str, Any]:
    """One frequency's sine fit (gain rad/V, deg/V and dB; phase, amplitude and midpoint deg)."""
    return {
        "omega_rad_per_s": p.nominal, "omega_analysed_rad_per_s": p.point.omega,
        "gain_rad_per_V": p.point.gain, "gain_deg_per_V": p.point.gain * DEG,
        "gain_dB": 20 * math.log10(p.point.gain) if p.point.gain > 0 else None,
        "phase_deg": p.point.phase * DEG, "amplitude_deg": p.point.y_amplitude * DEG,
        "midpoint_deg": p.point.midpoint * DEG,
        "input_amplitude_V": p.point.u_amplitude, "r2": p.point.r2, "r2_input": p.point.r2_input,
        "cycles": p.point.cycles, "ok": p.ok, "problems": list(p.problems)}


def _band_json(b: BandResult) -> dict[str, Any]:
    """One band's entry: its model (if fitted) and fit quality (R^2 per frequency, RMSE deg)."""
    entry: dict[str, Any] = {"freqs_rad_per_s": list(b.freqs), "ok": b.ok,
                             "problems": list(b.problems), "notes": list(b.notes)}
    if b.fit is not None:
        entry.update(model=b.fit.model.to_dict(), initial=b.fit.initial.to_dict(),
                     r2=dict(zip((f"{w:g}" for w in b.freqs), b.fit.r2, strict=True)),
                     r2_total=b.fit.r2_total, rmse_deg=b.fit.rmse * DEG, nfev=b.fit.nfev)
    return entry


def _validation_json(r: JointResult) -> dict[str, Any]:
    """The validation matrices of one joint: a row per fitted band, a column per frequency [rad/s]."""
    names = [b.band.name for b in r.bands if b.fit is not None]
    freqs = [p.nominal for p in r.points]
    matrix = {key: [[_clean(getattr(r.validation[(n, w)], attr) * scale) for w in freqs] for n in names]
              for key, attr, scale in MATRICES}
    return {"bands": names, "freqs_rad_per_s": freqs, **matrix}


def to_json(results: dict[str, JointResult], options: SweepOptions, source: dict[str, Any]) -> dict[str, Any]:
    """The results.json document (angles in deg and rad, gains rad/V and deg/V, phases deg)."""
    joints = {joint: {"points": [_point_json(p) for p in r.points],
                      "bands": {b.band.name: _band_json(b) for b in r.bands},
                      "validation": _validation_json(r)} for joint, r in results.items()}
    return {"format": FORMAT, "units": dict(UNITS), "source": source, "options": _options_json(options),
            "joints": joints}


def _options_json(options: SweepOptions) -> dict[str, Any]:
    """The options as JSON values (tuples as lists)."""
    d = dataclasses.asdict(options)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def write_results(path: Path, document: dict[str, Any]) -> Path:
    """Write results.json."""
    path.write_text(json.dumps(document, indent=1) + "\n")
    return path


def load_band_model(path: str | Path, band: str, joint: str | None = None
                    ) -> tuple[str, Model, dict[str, Any]]:
    """The model of ``band`` from a results.json: ``(joint, model, band entry)``.

    ``joint`` may be omitted when the file holds one joint.

    Raises:
        SweepError: not a results file, unknown joint or band, or the band has no model.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SweepError(f"{path}: cannot read a results file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SweepError(f"{path}: not a {FORMAT} results file (written by `spanmorph sysid sweep`)")
    joints = doc.get("joints")
    if not isinstance(joints, dict) or not joints:
        raise SweepError(f"{path}: no joints in this results file")
    if joint is None:
        if len(joints) != 1:
            raise SweepError(f"{path}: holds joints {', '.join(joints)}; choose one with --joint")
        joint = next(iter(joints))
    if joint not in joints:
        raise SweepError(f"{path}: no joint {joint!r} (has {', '.join(joints)})")
    bands = joints[joint]["bands"]
    name = Band.parse(band).name
    if name not in bands:
        raise SweepError(f"{path}: {joint} has no band {name!r} (has {', '.join(bands) or 'none'})")
    entry = bands[name]
    if "model" not in entry:
        raise SweepError(f"{path}: {joint} band {name} has no model: {'; '.join(entry['problems'])}")
    return joint, Model.from_dict(entry["model"]), entry
