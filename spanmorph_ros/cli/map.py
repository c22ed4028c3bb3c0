"""``spanmorph map SPAN | --area M2``: span % -> tip target -> joint angles, with the FK check.

Human-facing output is in mm and deg, and the wing area of the pose in m^2 (``area_m2``,
:mod:`spanmorph_ros.core.planform`). ``--area`` maps the span whose pose has that area (refused,
exit 2, outside what the span domain reaches). ``--config FILE`` reads the ``geometry``,
``span_map`` and ``wing_area`` sections of the ``/**`` node of a ROS params YAML; without it the
defaults apply.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from spanmorph_ros.cli import UsageError, params_file, pathname
from spanmorph_ros.core.config import ConfigError, build, read_ros_params
from spanmorph_ros.core.kinematics import IK_MODES, KinematicsParams, UnreachableError, datum_angles, forward
from spanmorph_ros.core.mapping import MappingParams, SpanDomainError, span_to_joints
from spanmorph_ros.core.planform import AreaRangeError, Planform, PlanformParams, planform

__all__ = ["load_params", "load_planform", "parse_span", "register", "run", "span_error", "span_of_area"]


def register(subparsers: Any) -> None:
    """Add the ``map`` subcommand to the ``spanmorph`` dispatcher."""
    parser = subparsers.add_parser("map", help="span -> tip target -> joint angles, with the FK check",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("span", metavar="SPAN", nargs="?", help="span command in %% of the maximum semi-span")
    parser.add_argument("--area", metavar="M2", help="instead of SPAN: the semi-span's wing area [m^2]")
    parser.add_argument("--mode", help="IK mode, one of " + ", ".join(IK_MODES) + " (default: from config)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--config", type=pathname, metavar="FILE",
                        help="ROS params YAML (geometry, span_map, wing_area)")
    parser.set_defaults(func=run)


def load_params(config: Path | None, mode: str | None) -> tuple[MappingParams, KinematicsParams]:
    """Mapping and kinematics parameters from ``config`` (or defaults), with ``mode`` overriding ik_mode.

    Raises:
        UsageError: unknown mode, or an unreadable or invalid config file.
    """
    if mode is not None and mode not in IK_MODES:
        raise UsageError(f"--mode {mode!r} is not allowed; allowed one of {', '.join(IK_MODES)}")
    try:
        tree = read_ros_params(params_file(config)) if config is not None else {}
        sections = {name: tree.get(name) or {} for name in ("geometry", "span_map")}
        for name, body in sections.items():
            if not isinstance(body, dict):
                raise ConfigError(name, f"expected a mapping (section), got {body!r}", config)
        geometry = {**sections["geometry"], **({"ik_mode": mode} if mode else {})}
        return (build(MappingParams, sections["span_map"], prefix="span_map.", source=config),
                build(KinematicsParams, geometry, prefix="geometry.", source=config))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def load_planform(config: Path | None, mapping: MappingParams, kinematics: KinematicsParams) -> Planform:
    """The planform of ``config``'s ``wing_area`` section (or the defaults).

    Raises:
        UsageError: an unreadable or invalid section.
    """
    try:
        tree = read_ros_params(params_file(config)) if config is not None else {}
        body = tree.get("wing_area") or {}
        if not isinstance(body, dict):
            raise ConfigError("wing_area", f"expected a mapping (section), got {body!r}", config)
        return planform(build(PlanformParams, body, prefix="wing_area.", source=config), kinematics, mapping)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def span_of_area(text: str, wing: Planform) -> float:
    """The span [%] for ``--area`` TEXT [m^2]; a :class:`UsageError` naming the reachable areas if it is
    not a number, not finite or out of reach."""
    try:
        lo, hi = wing.reach
    except ConfigError as exc:
        raise UsageError(f"--area: {exc}") from None
    try:
        area = float(text)
    except ValueError:
        raise UsageError(f"--area {text!r} is not a number; allowed [{lo:.4f}, {hi:.4f}] m^2") from None
    try:
        return wing.span_of_area(area)
    except AreaRangeError as exc:
        raise UsageError(str(exc).replace(f"area {area:.6g}", f"area {text.strip()}", 1)) from None


def _exact(value: float) -> str:
    """``value`` as ``:g`` prints it when that is exact (25), else every digit (25.0000001)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def parse_span(text: str, mapping: MappingParams) -> float:
    """SPAN [%] as given; a :class:`UsageError` naming the operating domain if it is not a number."""
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"SPAN {text!r} is not a number; allowed [{_exact(mapping.domain_lo)}, "
                         f"{_exact(mapping.domain_hi)}] % of max span") from None


def span_error(text: str, exc: SpanDomainError) -> str:
    """``exc``'s message with SPAN as the user typed it (the core rounds to 6 digits: 24.999999 -> 25)."""
    what = "is outside the operating domain" if math.isfinite(exc.span_pct) else "is not a finite number"
    return f"span {text.strip()} % {what}; allowed [{_exact(exc.lo)}, {_exact(exc.hi)}] % of max span"


def run(args: argparse.Namespace) -> int:
    """Map one span command and print the result (text or ``--json``)."""
    if (args.span is None) == (args.area is None):
        raise UsageError("give either SPAN or --area")
    mapping, kinematics = load_params(args.config, args.mode)
    wing = load_planform(args.config, mapping, kinematics)
    span = parse_span(args.span, mapping) if args.span is not None else span_of_area(args.area, wing)
    try:
        target, joints = span_to_joints(span, mapping, kinematics)
    except SpanDomainError as exc:
        raise UsageError(span_error(args.span, exc)) from None
    except UnreachableError as exc:
        raise UsageError(str(exc)) from None
    tip = forward(*joints.angles, kinematics)
    fk_error_mm = math.hypot(tip.x3 - target.x3, tip.y3 - target.y3) * 1e3
    clamped = target.clamped or joints.clamped
    shoulder, elbow, wrist = (math.degrees(a) for a in joints.angles)
    area = wing.area(joints.angles)
    if args.json:
        print(json.dumps({
            "span_pct": target.span_pct,
            "x3_mm": target.x3 * 1e3,
            "y3_mm": target.y3 * 1e3,
            "theta3_deg": math.degrees(target.theta3),
            "joints_deg": {"shoulder": shoulder, "elbow": elbow, "wrist": wrist},
            "clamped": clamped,
            "mode": joints.mode,
            "fk_error_mm": fk_error_mm,
            "area_m2": area,
        }))
        return 0
    q0, q1, q2 = (math.degrees(a) for a in datum_angles(joints, kinematics))
    capped = f" (eq 19 capped at {math.degrees(mapping.theta3_max):g} deg)" if target.theta3_limited else ""
    print(f"span        {target.span_pct:.3f} % of max span")
    print(f"tip target  x3 = {target.x3 * 1e3:.3f} mm, y3 = {target.y3 * 1e3:.3f} mm, "
          f"theta3 = {math.degrees(target.theta3):.3f} deg{capped}")
    print(f"joints      shoulder theta0 = {shoulder:.3f} deg, elbow theta1 = {elbow:.3f} deg, "
          f"wrist theta2 = {wrist:.3f} deg ({joints.mode})")
    print(f"muscle q    shoulder {q0:.3f} deg, elbow {q1:.3f} deg, wrist {q2:.3f} deg "
          "(q = sigma (theta - theta_c))")
    print(f"clamped     {'yes' if clamped else 'no'}")
    print(f"wing area   {area:.5f} m^2 ({100 * area / wing.full_area:.1f} % of the fully extended "
          f"{wing.full_area:.4f} m^2, {wing.params.model} model)")
    print(f"FK check    x3 = {tip.x3 * 1e3:.3f} mm, y3 = {tip.y3 * 1e3:.3f} mm, theta3 = "
          f"{math.degrees(tip.theta3):.3f} deg; position error {fk_error_mm:.6f} mm")
    return 0
