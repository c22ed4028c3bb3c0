"""The sweep's figures: Fig 10 style Bode plot and Fig 9 style validation of the band models."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spanmorph_ros.analysis.sweep.analysis import JointResult
from spanmorph_ros.analysis.sweep.options import DEG, SweepOptions

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_bode", "plot_validation"]


def _figure(width: float, height: float) -> Figure:
    """A constrained-layout figure ``width`` x ``height`` [in] on the Agg canvas (no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), constrained_layout=True)
    FigureCanvasAgg(fig)
    return fig


def _no_band_model(ax: Axes) -> None:
    """Say in the middle of ``ax`` that there is no band model to show."""
    ax.text(0.5, 0.5, "no band model", ha="center", va="center", transform=ax.transAxes)


# --- Bode (Fig 10) -----------------------------------------------------------------------------------


def _bode_models(mag: Axes, ph: Axes, r: JointResult, grid: np.ndarray, dt: float) -> None:
    """Each fitted band model's sampled-data response at ``dt`` [s] over ``grid`` [rad/s]: gain [dB]
    and phase [deg], thin everywhere and bold over its own band."""
    for i, b in enumerate(r.bands):
        if b.fit is None:
            continue
        h = b.fit.model.sampled_response(grid, dt)
        inside = (grid >= b.band.lo) & (grid <= b.band.hi)
        colour = f"C{i}"
        mag.semilogx(grid, 20 * np.log10(np.abs(h)), color=colour, lw=0.8, alpha=0.6)
        mag.semilogx(grid[inside], 20 * np.log10(np.abs(h[inside])), color=colour, lw=2.5,
                     label=f"{b.band.name}: {b.fit.model.describe()}" + ("" if b.ok else " (flagged)"))
        ph.semilogx(grid, np.degrees(np.unwrap(np.angle(h))), color=colour, lw=0.8, alpha=0.6)


def _bode_points(mag: Axes, ph: Axes, r: JointResult) -> None:
    """The measured points: gain [dB re 1 rad/V] and phase [deg, unwrapped in frequency order];
    flagged points hollow."""
    order = sorted(range(len(r.points)), key=lambda i: r.points[i].nominal)
    unwrapped = dict(zip(order, np.unwrap([r.points[i].point.phase for i in order]), strict=True))
    styles: tuple[tuple[bool, dict[str, Any]], ...] = (
        (True, {"color": "k"}), (False, {"markerfacecolor": "none", "color": "k"}))
    for ok, style in styles:
        sel = [i for i, p in enumerate(r.points) if p.ok == ok]
        if not sel:
            continue
        w = [r.points[i].nominal for i in sel]
        mag.semilogx(w, [20 * math.log10(max(r.points[i].point.gain, 1e-300)) for i in sel], "o", ms=6,
                     ls="none", label="measured" if ok else "flagged (poor sine fit)", **style)
        ph.semilogx(w, [unwrapped[i] * DEG for i in sel], "o", ms=6, ls="none", **style)


def _shown_gains(r: JointResult, ends: tuple[float, float], dt: float) -> list[float]:
    """The gains [dB] the scale must show: the usable points', the band models' at the plot's ``ends``
    [rad/s] (flagged points with no response, gain ~ 0, would squash the scale)."""
    return [20 * math.log10(p.point.gain) for p in r.points if p.ok] + [
        20 * math.log10(abs(complex(b.fit.model.sampled_response(w, dt)))) for b in r.bands if b.fit
        for w in ends]


def _bode_column(mag: Axes, ph: Axes, joint: str, r: JointResult) -> None:
    """One joint's gain (``mag``) and phase (``ph``) panels, from half the lowest frequency to Nyquist."""
    dt = r.records[0].dt
    lo = min(p.nominal for p in r.points) / 2
    grid = np.geomspace(lo, 0.999 * math.pi / dt, 400)
    _bode_models(mag, ph, r, grid, dt)
    _bode_points(mag, ph, r)
    shown = _shown_gains(r, (lo, math.pi / dt * 0.999), dt)
    if shown:
        mag.set_ylim(min(shown) - 10, max(shown) + 5)
    mag.set(ylabel="gain [dB re 1 rad/V]",
            title=f"{joint}: frequency response (sampled at {1 / dt:g} Hz)")
    ph.set(xlabel="frequency [rad/s]", ylabel="phase [deg]")
    for ax in (mag, ph):
        ax.grid(True, which="both", alpha=0.3)
    mag.legend(fontsize=6, loc="lower left")


def plot_bode(results: dict[str, JointResult], path: Path, dpi: int = 100) -> Path:
    """Fig 10 style: measured gain [dB re 1 rad/V] and phase [deg] per frequency with the band models.

    Models are drawn as their sampled-data response at the sweep's dt (what the points measure),
    bold over their own band. Flagged points are hollow.
    """
    fig = _figure(5.5 * len(results), 6.0)
    axes = fig.subplots(2, len(results), sharex=True, squeeze=False)
    for col, (joint, r) in enumerate(results.items()):
        _bode_column(axes[0][col], axes[1][col], joint, r)
    fig.savefig(path, dpi=dpi)
    return path


# --- validation (Fig 9) ------------------------------------------------------------------------------


def _validation_panel(ax: Axes, joint: str, r: JointResult, w: float) -> None:
    """At ``w`` [rad/s]: the de-trended measured angle [deg] and every band model's simulated output,
    over the first 5 s or two cycles, whichever is longer."""
    shown = False
    for i, b in enumerate(r.bands):
        v = r.validation.get((b.band.name, w))
        if v is None:
            continue
        keep = v.t <= v.t[0] + max(5.0, 2 * 2 * math.pi / w)
        if not shown:
            ax.plot(v.t[keep] - v.t[0], v.y[keep] * DEG, "k", lw=1.6, label="measured")
            shown = True
        ax.plot(v.t[keep] - v.t[0], v.y_model[keep] * DEG, color=f"C{i}", lw=0.9,
                label=f"{b.band.name} ({v.amplitude_error:+.0f} %)")
    ax.set(title=f"{joint} at {w:g} rad/s", xlabel="time [s]", ylabel="angle, de-trended [deg]")
    if shown:
        ax.legend(fontsize=6)
    else:
        _no_band_model(ax)
    ax.grid(alpha=0.3)


def _error_matrix(fig: Figure, ax: Axes, r: JointResult) -> None:
    """The amplitude error [%] of every fitted band model (rows) at every frequency (columns), the
    colours clipped to +/-100 %."""
    names = [b.band.name for b in r.bands if b.fit is not None]
    if not names:
        ax.set(title="amplitude error [%]")
        _no_band_model(ax)
        return
    allw = [p.nominal for p in r.points]
    m = np.array([[r.validation[(n, w)].amplitude_error for w in allw] for n in names])
    image = ax.imshow(np.clip(m, -100, 100), cmap="RdBu_r", vmin=-100, vmax=100, aspect="auto")
    for (i, j), value in np.ndenumerate(m):
        ax.text(j, i, f"{value:.0f}", ha="center", va="center", fontsize=5)
    ax.set_xticks(range(len(allw)), [f"{w:g}" for w in allw], fontsize=6, rotation=90)
    ax.set_yticks(range(len(names)), names, fontsize=6)
    ax.set(title="amplitude error [%]", xlabel="frequency [rad/s]", ylabel="band model")
    fig.colorbar(image, ax=ax, shrink=0.8)


def plot_validation(results: dict[str, JointResult], path: Path, options: SweepOptions, dpi: int = 90
                    ) -> Path:
    """Fig 9 style: at each validation frequency, the de-trended measured angle [deg] and every band
    model's simulated output; last panel the amplitude-error matrix [%] over all frequencies."""
    freqs = [w for w in options.validation if any(w == p.nominal for r in results.values() for p in r.points)]
    ncol = max(2, math.ceil((len(freqs) + 1) / 2))
    fig = _figure(3.6 * ncol, 5.6 * len(results))
    grid = fig.subplots(2 * len(results), ncol, squeeze=False)
    for row, (joint, r) in enumerate(results.items()):
        panels = [*grid[2 * row], *grid[2 * row + 1]]
        for ax in panels[len(freqs):-1]:
            ax.set_visible(False)
        for ax, w in zip(panels, freqs, strict=False):
            _validation_panel(ax, joint, r, w)
        _error_matrix(fig, panels[-1], r)
    fig.savefig(path, dpi=dpi)
    return path
