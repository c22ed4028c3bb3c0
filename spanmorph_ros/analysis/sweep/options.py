"""The sweep's settings and the paper's defaults (§II.A.2, Figs 8-10), and the error it raises."""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param, section
from spanmorph_ros.core.dac import VALVE_CENTRE
from spanmorph_ros.core.sysid import Band, FitOptions, SysidError

__all__ = ["DEG", "PAPER_BANDS", "PAPER_FREQS", "PAPER_VALIDATION", "SweepError", "SweepOptions"]

PAPER_FREQS = (0.1, 0.5, 1.0, 3.0, 5.0, 7.0, 10.0, 15.0, 25.0, 50.0, 100.0)
"""The paper's sweep frequencies [rad/s] (Fig 8)."""
PAPER_BANDS = ("0.1-1", "1-3", "3-5", "5-7", "7-10")
"""The paper's model bands [rad/s] (Fig 9)."""
PAPER_VALIDATION = (0.5, 1.0, 3.0, 5.0, 7.0)
"""The frequencies of the paper's Fig 9 panels [rad/s]."""
DEG = 180.0 / math.pi
"""Degrees per radian (the human-facing output of results.json and the figures)."""


class SweepError(SysidError):
    """A sweep cannot be run or read as asked (missing frequency, joint or data)."""


@dataclass(frozen=True)
class SweepOptions:
    """A sweep and its analysis (defaults: the paper's §II.A.2)."""

    freqs: tuple[float, ...] = param(PAPER_FREQS, "input frequencies", unit="rad/s", lo=1e-3, hi=1e4)
    offset: float = param(5.0, "input sine offset", unit="V", lo=0.0, hi=10.0)
    amplitude: float = param(2.0, "input sine amplitude (the paper's 3-7 V)", unit="V", lo=0.01, hi=5.0)
    supply: float = param(3.0e5, "supply pressure, gauge (sim)", unit="Pa", lo=1.0e4, hi=2.0e6)
    dt: float = param(0.02, "sampling period (50 Hz as the paper)", unit="s", lo=1e-4, hi=1.0)
    cycles: float = param(3.0, "fewest input cycles analysed per frequency", lo=0.5, hi=1000.0)
    window: float = param(5.0, "shortest analysed window per frequency (the paper's 5 s)", unit="s", lo=0.0,
                          hi=1e4)
    settle_cycles: float = param(1.0, "fewest input cycles dropped before the window", lo=0.0, hi=1000.0)
    settle_time: float = param(5.0, "shortest time dropped before the window (the start-up drift)",
                               unit="s", lo=0.0, hi=1e4)
    min_cycles: float = param(2.0, "a window with fewer input cycles is refused", lo=0.5, hi=1000.0)
    min_r2: float = param(0.5, "a frequency whose angle sine fit explains less of the de-trended variance "
                          "is flagged and not used in band fits (a square wave scores 8/pi^2 = 0.81)",
                          lo=0.0, hi=1.0)
    min_input_r2: float = param(0.9, "a frequency whose voltage is less of a sine is flagged", lo=0.0, hi=1.0)
    min_model_r2: float = param(0.7, "a band model fitting one of its records worse is flagged", lo=-1.0,
                                hi=1.0)
    bands: tuple[str, ...] = param(PAPER_BANDS, "model bands LO-HI, both ends included", unit="rad/s")
    validation: tuple[float, ...] = param(PAPER_VALIDATION, "frequencies of the Fig 9 panels (those swept)",
                                          unit="rad/s", lo=1e-3, hi=1e4)
    order: int = param(1, "band model order: 1 K/(tau s+1) as the paper, 2 K wn^2/(s^2+2 zeta wn s+wn^2)",
                       lo=1, hi=2)
    delay: bool = param(False, "fit a dead time in the band models")
    u_centre: float = param(VALVE_CENTRE, "valve centre subtracted from a recorded command (bag; default "
                            "the default dac.valve_centre; the sim uses its valve's physical null "
                            "u_centre)", unit="V", lo=0.0, hi=10.0)
    seed: int = param(0, "sensor-noise seed of the sim runs", lo=0, hi=2**31 - 1)
    fit: FitOptions = section(FitOptions, "time-domain fits")

    def validate(self) -> None:
        """Check what single ranges cannot: bands parse, the sine stays in 0-10 V, distinct freqs."""
        for i, text in enumerate(self.bands):
            try:
                Band.parse(text)
            except SysidError as exc:
                raise ConfigError(f"bands[{i}]", str(exc)) from None
        if not (0.0 <= self.offset - self.amplitude and self.offset + self.amplitude <= 10.0):
            raise ConfigError("amplitude", f"u = {self.offset:g} +/- {self.amplitude:g} V leaves the valve's "
                              "0-10 V range")
        if len(set(self.freqs)) != len(self.freqs) or not self.freqs:
            raise ConfigError("freqs", f"need distinct frequencies, got {self.freqs}")

    @property
    def band_list(self) -> list[Band]:
        """The bands, parsed."""
        return [Band.parse(b) for b in self.bands]
