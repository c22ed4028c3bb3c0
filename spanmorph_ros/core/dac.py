"""Valve-command DAC: volts <-> codes of an n-bit converter spanning [u_lo, u_hi].

The microcontroller drives each MPYE valve through an 8-bit DAC [P]. Code ``c`` outputs

    u(c) = u_lo + c (u_hi - u_lo) / (2^bits - 1),   c = 0 .. 2^bits - 1

so 8 bits over 0-10 V step 39.2 mV, over a 4 V span 15.7 mV. A command is clipped to
[u_lo, u_hi] and rounded to the nearest code (halves upward). Note that with an odd number of
steps (255) the 5 V centre of a span symmetric about 5 V lies between two codes: 5 V over 0-10 V
becomes code 128 = 5.0196 V, inside the valve's overlap (docs/model.md 2.3: s_db = 0.02 of the
stroke, a ±0.1 V overlap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param

MAX_BITS = 8
"""Widest DAC supported: ValveCommand carries the code in one byte (the rig's DAC is 8-bit [P])."""


class DacCodeError(ValueError):
    """A DAC code is outside 0 .. 2^bits - 1, or a command to encode is not finite."""


@dataclass(frozen=True)
class DacParams:
    """Resolution and output span of the valve-command DAC (YAML section ``dac``)."""

    bits: int = param(8, "DAC resolution (the rig's microcontroller DAC is 8-bit)", lo=1, hi=MAX_BITS)
    u_lo: float = param(0.0, "DAC output at code 0", unit="V", lo=0.0, hi=10.0)
    u_hi: float = param(10.0, "DAC output at the top code (the paper later limited the span to <= 4 V)",
                        unit="V", lo=0.0, hi=10.0)

    def validate(self) -> None:
        """Check that the span is not empty (u_lo < u_hi)."""
        if not self.u_lo < self.u_hi:
            raise ConfigError("u_lo", f"must be below u_hi = {self.u_hi:g} V, got {self.u_lo:g} V")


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
