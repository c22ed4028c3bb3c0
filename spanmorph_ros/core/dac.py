"""Valve-command DAC: volts <-> codes of an n-bit converter spanning [u_lo, u_hi].

The microcontroller drives each MPYE valve through an 8-bit DAC [P]. Code ``c`` outputs

    u(c) = u_lo + c (u_hi - u_lo) / (2^bits - 1),   c = 0 .. 2^bits - 1

so 8 bits over 0-10 V step 39.2 mV, over a 4 V span 15.7 mV. A command is clipped to
[u_lo, u_hi] and rounded to the nearest code (halves upward). Note that with an odd number of
steps (255) the 5 V centre of a span symmetric about 5 V lies between two codes: 5 V over 0-10 V
becomes code 128 = 5.0196 V, inside the valve's overlap (docs/model.md 2.3: s_db = 0.02 of the
stroke, a ±0.1 V overlap).

This is the one home of the rig's DAC and of the valve centre: the rig-wide ``dac`` section of
the rig YAML (``/**: ros__parameters: dac: {bits, u_lo, u_hi, valve_centre}``), read by joint_pid,
the valve_driver (both backends: the simulated plant and the board on the serial line), the
live sweep and the board emulator. joint_pid quantises once (:meth:`Dac.encode`) and publishes
the command and its code; the driver applies exactly that code after :meth:`Dac.check`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spanmorph_ros.core.config import ConfigError, build, param, read_ros_params

__all__ = ["MAX_BITS", "VALVE_CENTRE", "Dac", "DacCodeError", "DacParams", "load_dac_params"]

VALVE_CENTRE = 5.0
"""Default valve centre [V]: the MPYE command of the spool centre, both ports closed [P]."""
MAX_BITS = 8
"""Widest DAC supported: ValveCommand carries the code in one byte (the rig's DAC is 8-bit [P])."""


class DacCodeError(ValueError):
    """A DAC code is outside 0 .. 2^bits - 1, a command to encode is not finite, or a command's
    voltage and code disagree (:meth:`Dac.check`)."""


@dataclass(frozen=True)
class DacParams:
    """Resolution and output span of the valve-command DAC (YAML section ``dac``)."""

    bits: int = param(8, "DAC resolution (the rig's microcontroller DAC is 8-bit)", lo=1, hi=MAX_BITS)
    u_lo: float = param(0.0, "DAC output at code 0", unit="V", lo=0.0, hi=10.0)
    u_hi: float = param(10.0, "DAC output at the top code (the paper later limited the span to <= 4 V)",
                        unit="V", lo=0.0, hi=10.0)
    valve_centre: float = param(VALVE_CENTRE, "valve command of the spool centre, both ports closed: the "
                                "PID's centre (its output with zero error) and the centre the valve_driver "
                                "and joint_pid fail safe to; sent as its DAC code", unit="V", lo=0.0, hi=10.0)

    def validate(self) -> None:
        """Check that the span is not empty (u_lo < u_hi) and holds the valve centre."""
        if not self.u_lo < self.u_hi:
            raise ConfigError("u_lo", f"must be below u_hi = {self.u_hi:g} V, got {self.u_lo:g} V")
        if not self.u_lo <= self.valve_centre <= self.u_hi:
            raise ConfigError("valve_centre", f"must lie in the DAC span [u_lo, u_hi] = [{self.u_lo:g}, "
                              f"{self.u_hi:g}] V, got {self.valve_centre:g} V")


def load_dac_params(path: str | Path) -> DacParams:
    """Read the rig-wide ``dac`` section of a ROS params YAML file (``/**: ros__parameters: dac``).

    Raises:
        ConfigError: naming the file, the dotted key (``dac.*``) and the allowed range.
    """
    return build(DacParams, read_ros_params(path).get("dac", {}), prefix="dac.", source=path)


class Dac:
    """Encoder/decoder of one DAC; plain floats, for use at the control rate."""

    __slots__ = ("params", "top", "_u_lo", "_u_hi", "_step")

    def __init__(self, params: DacParams) -> None:
        self.params = params
        self.top = (1 << params.bits) - 1  # highest code: 255 for 8 bits
        self._u_lo = params.u_lo
        self._u_hi = params.u_hi
        self._step = (params.u_hi - params.u_lo) / self.top

    @property
    def step(self) -> float:
        """Voltage of one code step (1 LSB) [V]."""
        return self._step

    def code(self, volts: float) -> int:
        """The code for command ``volts`` [V]: clipped to [u_lo, u_hi], rounded half up.

        Raises:
            DacCodeError: ``volts`` is NaN or infinite.
        """
        if not math.isfinite(volts):
            raise DacCodeError(f"cannot encode a non-finite command {volts!r} V")
        code = math.floor((volts - self._u_lo) / self._step + 0.5)
        return 0 if code < 0 else self.top if code > self.top else code

    def volts(self, code: int) -> float:
        """The output [V] for ``code``.

        Raises:
            DacCodeError: ``code`` is outside 0 .. 2^bits - 1.
        """
        if not 0 <= code <= self.top:
            raise DacCodeError(f"DAC code {code!r} outside 0..{self.top} ({self.params.bits} bits)")
        return self._u_hi if code == self.top else self._u_lo + code * self._step

    def quantise(self, volts: float) -> float:
        """The voltage [V] the DAC actually outputs for command ``volts`` (clip, then round)."""
        return self.volts(self.code(volts))

    def quantise_array(self, volts: np.ndarray) -> np.ndarray:
        """:meth:`quantise` of each of the finite commands ``volts`` [V] (one call for a whole run)."""
        codes = np.clip(np.floor((volts - self._u_lo) / self._step + 0.5), 0, self.top)
        return np.where(codes == self.top, self._u_hi, self._u_lo + codes * self._step)

    def encode(self, volts: float) -> tuple[float, int]:
        """``(volts clipped to [u_lo, u_hi] [V], its code)``: a consistent ValveCommand's two fields.

        The code's output, :meth:`volts`, is within half a step of the clipped command.

        Raises:
            DacCodeError: ``volts`` is NaN or infinite.
        """
        code = self.code(volts)
        return min(max(volts, self._u_lo), self._u_hi), code

    @property
    def centre(self) -> tuple[float, int]:
        """``(valve_centre [V], its code)``: the centre command, quantised once."""
        return self.encode(self.params.valve_centre)

    def check(self, volts: float, code: int) -> int:
        """``code`` if it is a DAC code whose output is within half a step of ``volts`` [V].

        Raises:
            DacCodeError: ``code`` is outside 0 .. 2^bits - 1, or its output is more than half a step
                (plus rounding) from ``volts``.
        """
        out = self.volts(code)
        if abs(out - volts) > self._step * (0.5 + 1e-9):
            raise DacCodeError(f"dac_counts {code} is {out:.4f} V on the DAC ({self.params.bits} bits over "
                               f"{self._u_lo:g}-{self._u_hi:g} V), not {volts:.4f} V: they differ by more "
                               f"than half a step ({self._step / 2 * 1e3:.2f} mV)")
        return code
