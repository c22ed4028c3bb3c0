"""Span profiles for ``span_command`` and the extension/retraction rate limiter.

Spans are in % of the maximum semi-span and t [s] is the time since the profile started.
Profiles (``ProfileParams.kind``, YAML section ``profile``):

* ``hold``: x = offset;
* ``step``: x = offset for t < start_time, then level;
* ``ramp``: x = offset until start_time, then it moves toward level at ramp_rate [%/s] and stays;
* ``sine``: x = offset + amplitude sin(omega t), omega in rad/s;
* ``csv``: linear interpolation of a table of (time [s], span [%]) rows; the first span holds
  before the first row and the last after the last row, or, with ``loop``, the table repeats
  with period t_last - t_first.

:class:`RateLimiter` bounds the speed of the command separately for extension (span increasing,
``max_extension_rate``) and retraction (span decreasing, ``max_retraction_rate``), both [%/s].
The paper gives no avian extension or retraction rates: the defaults are illustrative.
The hot path uses scalar :mod:`math` only.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from spanmorph_ros.core.config import ConfigError, param

__all__ = ["PROFILE_KINDS", "ProfileError", "ProfileParams", "RateLimiter", "RateLimits", "SpanProfile",
           "SpanTable", "make_profile", "read_table", "resolve_csv"]

PROFILE_KINDS = ("hold", "step", "ramp", "sine", "csv")
"""Names of the built-in span profiles."""


class ProfileError(ConfigError):
    """A span profile cannot be built: a missing or malformed CSV table, or spans outside the domain."""


@dataclass(frozen=True)
class ProfileParams:
    """Which span profile runs, and its shape (YAML section ``profile``)."""

    kind: str = param("hold", "span profile", choices=PROFILE_KINDS)
    offset: float = param(50.0, "hold level; level before a step or ramp; centre of the sine", unit="%",
                          lo=0.0, hi=100.0)
    amplitude: float = param(10.0, "sine amplitude", unit="%", lo=0.0, hi=50.0)
    omega: float = param(0.1, "sine angular frequency", unit="rad/s", lo=0.0, hi=100.0)
    level: float = param(50.0, "level after a step; end level of a ramp", unit="%", lo=0.0, hi=100.0)
    start_time: float = param(0.0, "time of the step, or start of the ramp, after the profile starts",
                              unit="s", lo=0.0, hi=1e6)
    ramp_rate: float = param(5.0, "ramp speed toward level", unit="%/s", lo=1e-3, hi=1e4)
    csv: str = param("", "CSV table of time [s], span [%] rows (absolute, or relative to the working "
                     "directory or the package config directory)")
    loop: bool = param(False, "repeat the CSV table instead of holding its last span")

    def validate(self) -> None:
        """Check that kind ``csv`` names a table."""
        if self.kind == "csv" and not self.csv:
            raise ConfigError("csv", "kind csv needs a CSV file name")


@dataclass(frozen=True)
class SpanTable:
    """A span-vs-time table [s, %] with strictly increasing times (at least two rows)."""

    times: tuple[float, ...]
    spans: tuple[float, ...]

    def at(self, t: float, loop: bool = False) -> float:
        """Span [%] at time t [s], linearly interpolated (see the module doc for the ends)."""
        t0, t1 = self.times[0], self.times[-1]
        if loop and t > t1:
            t = t0 + math.fmod(t - t0, t1 - t0)
        if t <= t0:
            return self.spans[0]
        if t >= t1:
            return self.spans[-1]
        i = bisect.bisect_right(self.times, t)
        ta, tb = self.times[i - 1], self.times[i]
        xa, xb = self.spans[i - 1], self.spans[i]
        return xa + (xb - xa) * (t - ta) / (tb - ta)


def _content_rows(text: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, stripped cells) of each CSV row of ``text`` that is neither blank nor a ``#`` comment."""
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if any(cells) and not cells[0].startswith("#"):
            yield number, cells


def _parse_row(cells: list[str], where: str, path: Path, header_allowed: bool) -> tuple[float, float] | None:
    """The (time [s], span [%]) of a content row, or None if it is the header (allowed as the first row).

    Raises:
        ProfileError: not two columns, a cell is not a number (outside the header), or not finite.
    """
    if len(cells) != 2:
        raise ProfileError(where, f"expected 2 columns (time_s, span_pct), got {len(cells)}", path)
    try:
        t, x = float(cells[0]), float(cells[1])
    except ValueError:
        if header_allowed:
            return None
        raise ProfileError(where, f"not a number: {','.join(cells)!r}", path) from None
    if not (math.isfinite(t) and math.isfinite(x)):
        raise ProfileError(where, f"time and span must be finite, got {t!r}, {x!r}", path)
    return t, x


def read_table(path: Path) -> SpanTable:
    """Read a CSV span table of ``time_s, span_pct`` rows (``#`` comments, blank lines, one header allowed).

    Raises:
        ProfileError: the file is unreadable, a row is malformed or not finite, times do not
            strictly increase, or there are fewer than two rows.
    """
    try:
        text = path.read_text()
    except OSError as exc:
        raise ProfileError("csv", f"cannot read: {exc.strerror or exc}", path) from None
    times: list[float] = []
    spans: list[float] = []
    for index, (number, cells) in enumerate(_content_rows(text)):
        where = f"line {number}"
        point = _parse_row(cells, where, path, header_allowed=index == 0)
        if point is None:
            continue
        t, x = point
        if times and t <= times[-1]:
            raise ProfileError(where, f"time {t:g} s is not after {times[-1]:g} s", path)
        times.append(t)
        spans.append(x)
    if len(times) < 2:
        raise ProfileError("csv", f"needs at least 2 rows, got {len(times)}", path)
    return SpanTable(tuple(times), tuple(spans))


def resolve_csv(name: str, search: Sequence[Path] = ()) -> Path:
    """The CSV file ``name``: absolute, or the first match in the working directory, then ``search``.

    Raises:
        ProfileError: no such file.
    """
    path = Path(name).expanduser()
    candidates = [path] if path.is_absolute() else [path, *(Path(d) / path for d in search)]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    where = ", ".join(str(c) for c in candidates)
    raise ProfileError("csv", f"no such file (looked for {where})", name)


@dataclass(frozen=True)
class SpanProfile:
    """A ready-to-run span profile: its parameters and, for kind ``csv``, its table."""

    params: ProfileParams
    table: SpanTable | None = None

    def at(self, t: float) -> float:
        """Span [%] at time t [s] after the profile started."""
        p = self.params
        if p.kind == "sine":
            return p.offset + p.amplitude * math.sin(p.omega * t)
        if p.kind == "csv":
            assert self.table is not None
            return self.table.at(t, p.loop)
        if p.kind == "hold" or t < p.start_time:
            return p.offset
        if p.kind == "step":
            return p.level
        travel, distance = p.ramp_rate * (t - p.start_time), p.level - p.offset
        return p.level if travel >= abs(distance) else p.offset + math.copysign(travel, distance)

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest span [%] the profile can produce."""
        p = self.params
        if p.kind == "hold":
            return (p.offset, p.offset)
        if p.kind == "sine":
            return (p.offset - p.amplitude, p.offset + p.amplitude) if p.omega > 0.0 else (p.offset, p.offset)
        if p.kind == "csv":
            assert self.table is not None
            return (min(self.table.spans), max(self.table.spans))
        return (min(p.offset, p.level), max(p.offset, p.level))

    def require_within(self, lo: float, hi: float) -> None:
        """Check the profile stays inside the span domain [lo, hi] %.

        Raises:
            ProfileError: it leaves the domain.
        """
        low, high = self.bounds()
        if low < lo or high > hi:
            raise ProfileError(f"{self.params.kind} profile", f"spans {low:g} to {high:g} %, outside the "
                               f"operating domain [{lo:g}, {hi:g}] % of max span")


def make_profile(params: ProfileParams, search: Sequence[Path] = ()) -> SpanProfile:
    """Build the profile ``params`` describes, reading its CSV table (see :func:`resolve_csv`).

    Raises:
        ProfileError: see :func:`resolve_csv` and :func:`read_table`.
    """
    if params.kind != "csv":
        return SpanProfile(params)
    return SpanProfile(params, read_table(resolve_csv(params.csv, search)))


@dataclass(frozen=True)
class RateLimits:
    """Speed limits of the span command (illustrative defaults: the paper gives no rates)."""

    max_extension_rate: float = param(20.0, "fastest span increase (extension) of the command", unit="%/s",
                                      lo=1e-3, hi=1e4)
    max_retraction_rate: float = param(20.0, "fastest span decrease (retraction) of the command",
                                       unit="%/s", lo=1e-3, hi=1e4)


class RateLimiter:
    """Moves a value toward a target no faster than the extension and retraction limits.

    Args:
        limits: the speed limits [%/s]; may be replaced at any time (attribute ``limits``).
        value: the starting value [%].
    """

    def __init__(self, limits: RateLimits, value: float) -> None:
        self.limits = limits
        self.value = value

    def step(self, target: float, dt: float) -> float:
        """Advance by dt [s] toward ``target`` [%] and return the new value [%].

        The target is reached exactly when it lies within one step's reach.

        Raises:
            ValueError: dt is negative or NaN, or the target is not finite.
        """
        if not dt >= 0.0:
            raise ValueError(f"time step must be >= 0 s, got {dt!r}")
        if not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target!r}")
        up = self.limits.max_extension_rate * dt
        down = self.limits.max_retraction_rate * dt
        delta = target - self.value
        if delta > up:
            self.value += up
        elif delta < -down:
            self.value -= down
        else:
            self.value = target
        return self.value
