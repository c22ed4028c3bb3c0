"""The rig's sensors as the microcontroller reports them: ADC counts, not engineering units.

The encoders are those of :mod:`spanmorph_ros.core.calibration` (the live pipeline decodes with
the same classes), configured here with the *simulated hardware's* calibration: a joint
potentiometer per actuated joint, a Festo SPAU transducer per muscle. Set the pipeline's
``calibration`` section to the same values to read the plant exactly, or to other values to
simulate a miscalibrated pipeline.

Noise is Gaussian, in engineering units (rad, Pa), added before encoding, drawn from a seeded
``random.Random`` so a run is reproducible.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass

from spanmorph_ros.core.calibration import (
    Potentiometer,
    PotentiometerParams,
    PressureParams,
    PressureSensor,
)
from spanmorph_ros.core.config import param, section

__all__ = ["SensorParams", "SimulatedSensors"]


@dataclass(frozen=True)
class SensorParams:
    """Simulated sensors (YAML section ``plant.sensors``)."""

    pot: PotentiometerParams = section(PotentiometerParams, "joint potentiometers and their ADC")
    pressure: PressureParams = section(PressureParams, "SPAU transducers and their ADC (all muscles)")
    pot_noise: float = param(1.5e-3, "standard deviation of the potentiometer noise (~0.5 count "
                             "at the default gain) [A]", unit="rad", lo=0.0, hi=1.0)
    pressure_noise: float = param(500.0, "standard deviation of the SPAU noise (~0.5 count at the "
                                  "default range) [A]", unit="Pa", lo=0.0, hi=1e5)


class SimulatedSensors:
    """Encodes true angles and pressures into ADC counts, with seeded noise."""

    def __init__(self, params: SensorParams, joints: Sequence[str], seed: int) -> None:
        """``joints``: names with a section in ``params.pot``; ``seed``: noise generator seed."""
        self.params = params
        self._pots = [Potentiometer(j, getattr(params.pot, j), params.pot) for j in joints]
        self._pressure = PressureSensor("pressure", params.pressure)
        self._p_atm_assumed = params.pressure.p_atm
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the noise sequence from ``seed``."""
        self._rng = random.Random(seed)

    def pot_counts(self, angles: Sequence[float]) -> tuple[int, ...]:
        """Potentiometer counts for the true joint angles [rad], in joint order."""
        std, gauss = self.params.pot_noise, self._rng.gauss
        return tuple(pot.counts(a + gauss(0.0, std) if std else a)
                     for pot, a in zip(self._pots, angles, strict=True))

    def pressure_counts(self, gauges: Sequence[float]) -> tuple[int, ...]:
        """SPAU counts for the true gauge pressures [Pa] (a transducer measures gauge pressure)."""
        std, gauss = self.params.pressure_noise, self._rng.gauss
        counts = self._pressure.counts
        base = self._p_atm_assumed
        return tuple(counts(base + g + (gauss(0.0, std) if std else 0.0)) for g in gauges)
