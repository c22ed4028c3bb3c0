"""``spanmorph setpoint``: send one span setpoint, or switch span_command's profile at run time.

``spanmorph setpoint 60`` checks 60 % against the span domain (``span_map`` of ``--config``, by
default the rig's default config when it exists, else the built-in defaults), waits up to
``--timeout`` s for a subscriber of ``/span/setpoint``, publishes the value once, waits for its
acknowledgement and exits. ``spanmorph setpoint --area 0.11`` does the same with a wing area
[m^2] on ``/wing/area/setpoint``, checked against the areas the span domain reaches (``wing_area``
of the same config, :mod:`spanmorph_ros.core.planform`).

``spanmorph setpoint --profile sine --offset 50 --amplitude 20 --omega 0.5`` sets the given
``profile.*`` parameters of ``--node`` (default span_command) in one call of its
``set_parameters_atomically`` service (rcl_interfaces/srv/SetParametersAtomically), so the
profile switches once, with every value, or not at all; the node's reason is printed if it refuses
(naming any parameter it does not have: rclpy's own reason lists none).

Exit codes: 0 done; 1 no subscriber or service within the timeout, or the node refused; 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

from spanmorph_ros.cli import UsageError, number, pathname
from spanmorph_ros.cli.map import load_params, load_planform, parse_span, span_error, span_of_area
from spanmorph_ros.core.config import iter_specs
from spanmorph_ros.core.mapping import SpanDomainError, domain_span
from spanmorph_ros.core.profiles import ProfileParams
from spanmorph_ros.ros.interrupt import deferred_interrupt

__all__ = ["PROFILE_PREFIX", "register", "run"]

PROFILE_PREFIX = "profile."
_OPTION = {"kind": "profile"}
"""Command-line option names that differ from their parameter names."""


def _option(name: str) -> str:
    return _OPTION.get(name, name).replace("_", "-")


def register(subparsers: Any) -> None:
    """Add the ``setpoint`` subcommand to the ``spanmorph`` dispatcher."""
    parser = subparsers.add_parser(
        "setpoint", help="publish a span setpoint, or switch span_command's profile at run time",
        description=__doc__.splitlines()[0])
    parser.add_argument("value", metavar="SPAN", nargs="?",
                        help="span setpoint in %% of the maximum semi-span")
    parser.add_argument("--area", metavar="M2", help="instead of SPAN: a wing area setpoint of the semi-span "
                        "[m^2]")
    group = parser.add_argument_group("profile (sets span_command's profile.* parameters)")
    for name, hint, _default, spec in iter_specs(ProfileParams):
        text = spec.doc.replace("%", "%%") + (f"; {spec.describe_range().replace('%', '%%')}"
                                                if spec.choices or spec.lo is not None else "")
        flag = f"--{_option(name)}"
        if hint is bool:
            group.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, help=text)
        elif hint is str:
            group.add_argument(flag, dest=name, choices=spec.choices, metavar=name.upper(), help=text)
        else:  # the node's own range, checked before any ROS traffic
            group.add_argument(flag, dest=name, type=number(spec.lo, spec.hi, spec.unit, hint),
                               metavar=name.upper(), help=text)
    parser.add_argument("--node", default="span_command",
                        help="span_command's node name, optionally with its namespace (default: %(default)s)")
    parser.add_argument("--timeout", type=number(0.01, 3600.0, "s"), default=5.0, metavar="S",
                        help="how long to wait for a subscriber or the service [s] (default: %(default)s)")
    parser.add_argument("--config", type=pathname, metavar="FILE",
                        help="ROS params YAML whose span_map domain checks SPAN (default: the rig's default)")
    parser.set_defaults(func=run)


def _profile_changes(args: argparse.Namespace) -> dict[str, Any]:
    names = (name for name, *_ in iter_specs(ProfileParams))
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _config(config: Path | None) -> Path | None:
    """``config``, or the rig's default config when it exists, else None (the built-in defaults)."""
    if config is None:
        from spanmorph_ros.config_files import default_config

        config = default_config()
        config = config if config.is_file() else None
    return config


def _checked_area(text: str, config: Path | None) -> float:
    config = _config(config)
    mapping, kinematics = load_params(config, None)
    wing = load_planform(config, mapping, kinematics)
    span_of_area(text, wing)  # the check: a UsageError naming the reachable areas
    return float(text)


def _checked_span(text: str, config: Path | None) -> float:
    mapping, _ = load_params(_config(config), None)
    value = parse_span(text, mapping)
    try:
        domain_span(value, dataclasses.replace(mapping, out_of_domain="error"))
    except SpanDomainError as exc:
        raise UsageError(span_error(text, exc)) from None
    return value


def _node_name(text: str) -> str:
    """``text`` without leading or trailing '/', if rcl accepts it as a node name under a namespace."""
    from rclpy.exceptions import NameValidationException
    from rclpy.validate_namespace import validate_namespace
    from rclpy.validate_node_name import validate_node_name

    path = "/" + text.strip("/")
    try:
        validate_node_name(path.rpartition("/")[2])
        validate_namespace(path)  # namespace and name as one path: repeated '/', bad namespace tokens
    except NameValidationException as exc:
        reason = str(exc).splitlines()[0].partition(": ")[2].rstrip(":")
        raise UsageError(f"--node {text!r}: {reason}; allowed a node name of letters, digits and '_' (not "
                         "starting with a digit), optionally under a namespace, e.g. span_command, "
                         "/rig/span_command") from None
    return text.strip("/")


def run(args: argparse.Namespace) -> int:
    """Publish the setpoint or set the profile; see the module doc for the exit codes."""
    changes = _profile_changes(args)
    if [args.value is not None, args.area is not None, bool(changes)].count(True) != 1:
        raise UsageError("give one of a SPAN value, --area or profile options (--profile, --offset, ...)")
    span = _checked_span(args.value, args.config) if args.value is not None else None
    area = _checked_area(args.area, args.config) if args.area is not None else None
    target = _node_name(args.node)
    import rclpy

    from spanmorph_ros.ros import dds

    dds.init(args=[])
    node = rclpy.create_node(f"spanmorph_setpoint_{os.getpid()}", start_parameter_services=False)
    try:
        if span is not None:
            return _publish(node, target, span, args.timeout)
        if area is not None:
            return _publish(node, target, area, args.timeout, area=True)
        return _set_profile(node, target, changes, args.timeout)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _fail(message: str) -> int:
    print(f"spanmorph setpoint: {message}", file=sys.stderr)
    return 1


def _publish(node: Any, target: str, value: float, timeout: float, area: bool = False) -> int:
    """Publish ``value``: a span [%] on /span/setpoint, or with ``area`` an area [m^2] on
    /wing/area/setpoint, once ``target`` (span_command) and every other subscriber discovered is matched:
    a recorder matched first must not let the value go out before span_command has it."""
    from rclpy.duration import Duration
    from std_msgs.msg import Float64

    from spanmorph_ros.ros.topics import SPAN_SETPOINT, WING_AREA_SETPOINT

    topic, unit = (WING_AREA_SETPOINT, "m^2") if area else (SPAN_SETPOINT, "%")
    pub = node.create_publisher(Float64, topic, 10)
    deadline = time.monotonic() + timeout
    while not _matched(node, pub, topic, target):
        if time.monotonic() >= deadline:
            return _fail(f"no subscriber {target} on {topic} after {timeout:g} s: is it running "
                         f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})?")
        time.sleep(0.01)
    pub.publish(Float64(data=value))
    if not pub.wait_for_all_acked(Duration(seconds=timeout)):  # its own budget: discovery may be slow
        return _fail(f"{topic}: the setpoint was not acknowledged within {timeout:g} s")
    count = pub.get_subscription_count()
    print(f"published {value:g} {unit} on {topic} ({count} subscriber{'s' if count > 1 else ''})")
    return 0


def _matched(node: Any, pub: Any, topic: str, target: str) -> bool:
    """Whether ``target`` subscribes to ``topic`` and ``pub`` is matched with every subscriber discovered."""
    infos = node.get_subscriptions_info_by_topic(topic)
    names = {f"{i.node_namespace.rstrip('/')}/{i.node_name}".lstrip("/") for i in infos}
    return target in names and pub.get_subscription_count() >= len(infos)


def _set_profile(node: Any, target: str, changes: dict[str, Any], timeout: float) -> int:
    import rclpy
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.parameter import Parameter

    service = f"/{target}/set_parameters_atomically"
    client = node.create_client(SetParametersAtomically, service)
    deadline = time.monotonic() + timeout
    if not client.wait_for_service(timeout_sec=timeout):
        return _fail(f"no service {service} after {timeout:g} s: is {target} running "
                     f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})?")
    params = [Parameter(PROFILE_PREFIX + name, value=v).to_parameter_msg() for name, v in changes.items()]
    future = client.call_async(SetParametersAtomically.Request(parameters=params))
    with deferred_interrupt():
        rclpy.spin_until_future_complete(node, future, timeout_sec=max(deadline - time.monotonic(), 0.1))
    if not future.done():
        return _fail(f"{service} did not answer within {timeout:g} s")
    result = future.result().result
    listing = ", ".join(f"{PROFILE_PREFIX}{name} = {value}" for name, value in changes.items())
    if not result.successful:
        missing = _undeclared(node, target, [p.name for p in params], timeout)
        reason = (f"it has no parameter {', '.join(missing)} (is {target} a span_command node?)" if missing
                  else result.reason)
        return _fail(f"{target} rejected {listing}: {reason}")
    print(f"{target}: set {listing}")
    return 0


def _undeclared(node: Any, target: str, names: list[str], timeout: float) -> list[str]:
    """Those of ``names`` that node ``target`` has not declared (its list_parameters service).

    rclpy's refusal of an undeclared parameter names none of them ("parameter(s): []": it lists what
    is left of a generator after ``any()`` consumed it), so they are asked for here.
    """
    import rclpy
    from rcl_interfaces.srv import ListParameters

    client = node.create_client(ListParameters, f"/{target}/list_parameters")
    if not client.wait_for_service(timeout_sec=timeout):
        return []
    request = ListParameters.Request(prefixes=sorted({name.rpartition(".")[0] for name in names}),
                                     depth=ListParameters.Request.DEPTH_RECURSIVE)
    future = client.call_async(request)
    with deferred_interrupt():
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if not future.done():
        return []
    declared = set(future.result().result.names)
    return [name for name in names if name not in declared]
