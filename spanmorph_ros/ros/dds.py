"""DDS set-up of every spanmorph process that starts rclpy: discovery on loopback, sockets on loopback.

Discovery defaults to ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. With LOCALHOST, rmw_fastrtps (8.4,
Jazzy) keeps discovery traffic on 127.0.0.1 but gives the participant an unrestricted UDPv4
transport, so every process binds UDP sockets on 0.0.0.0 and on each network interface. The Fast
DDS profile :data:`LOOPBACK_PROFILE` does LOCALHOST's job with a UDPv4 transport allowed only
127.0.0.1 (plus shared memory); :func:`init` applies it (:data:`PROFILES_ENVS`, inherited by child
processes) and initialises rcl with ``SYSTEM_DEFAULT``, the range for which rmw leaves the transports
to the profile. The environment keeps saying LOCALHOST. The same file serves Fast DDS 2.14 (Jazzy)
and 3.x (Kilted on), which read different variables: the one of the running distribution is set.

The profile is not applied when the user widened discovery (SUBNET, SYSTEM_DEFAULT, OFF), named
static peers (``ROS_STATIC_PEERS``: they may be other hosts), chose another RMW, or has a Fast DDS
profile of their own (in :data:`PROFILES_ENVS`, or one of :data:`CWD_PROFILES` in the working
directory, which Fast DDS loads too); a profile path inherited from a parent is then removed.

Publication mode: rmw_fastrtps (Jazzy and later) publishes synchronously, from the caller's thread,
unless ``RMW_FASTRTPS_PUBLICATION_MODE`` says otherwise; this module leaves that variable alone.

DDS Security (SROS2) is not available with the PyPI wheels: their Fast DDS (2.14.5 Jazzy, 3.2.3 Kilted)
is built without the security plugins and rmw_fastrtps without ``HAVE_SECURITY`` (README, Networking).
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

from spanmorph_ros.recording.distro import ros_distro

__all__ = ["CWD_PROFILES", "DEFAULT_DISCOVERY", "DISCOVERY_ENV", "DISCOVERY_RANGES", "FASTDDS2_DISTROS",
           "FASTDDS_RMWS", "LOOPBACK_PROFILE", "PROFILES_ENVS", "configure", "init"]

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DEFAULT_DISCOVERY = "LOCALHOST"
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
"""The values rmw accepts for :data:`DISCOVERY_ENV`."""
PROFILES_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""Where Fast DDS 2.x and 3.x look for the default XML profile file."""
FASTDDS2_DISTROS = ("jazzy",)
"""Distributions on Fast DDS 2.x (the first of :data:`PROFILES_ENVS`); later ones are on 3.x."""
LOOPBACK_PROFILE = Path(__file__).resolve().with_name("fastdds_loopback.xml")
"""The loopback-only Fast DDS profile shipped with this module."""
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
"""``RMW_IMPLEMENTATION`` values the profile is for (empty: the default, rmw_fastrtps_cpp)."""
CWD_PROFILES = ("DEFAULT_FASTRTPS_PROFILES.xml", "DEFAULT_FASTDDS_PROFILES.xml")
"""Profile files Fast DDS 2.x and 3.x load from the working directory unless ``SKIP_DEFAULT_XML_FILE=1``."""


def _ours(path: str) -> bool:
    return Path(path).resolve() == LOOPBACK_PROFILE


def _user_profile(environ: MutableMapping[str, str]) -> bool:
    if any(environ.get(name) and not _ours(environ[name]) for name in PROFILES_ENVS):
        return True
    skip = environ.get("SKIP_DEFAULT_XML_FILE") == "1"
    return not skip and any((Path.cwd() / name).is_file() for name in CWD_PROFILES)


def _variables(environ: MutableMapping[str, str]) -> tuple[str, ...]:
    """The profile variable(s) of the running Fast DDS: both if the distribution is unknown.

    Only the right one: rmw_fastrtps 9 (Kilted) warns on every start about the 2.x variable.
    """
    distro = environ.get("ROS_DISTRO", "").strip() or ros_distro()
    if not distro:
        return PROFILES_ENVS
    return PROFILES_ENVS[:1] if distro in FASTDDS2_DISTROS else PROFILES_ENVS[1:]


def configure(environ: MutableMapping[str, str] | None = None) -> bool:
    """Default the discovery range to LOCALHOST; point Fast DDS at :data:`LOOPBACK_PROFILE` where it applies.

    ``environ`` (default ``os.environ``) is changed in place. Returns whether the profile applies
    (see the module docstring for when it does not; it is then removed if a parent had set it).
    """
    env = os.environ if environ is None else environ
    if not env.get(DISCOVERY_ENV):
        env[DISCOVERY_ENV] = DEFAULT_DISCOVERY
    ours = env.get("RMW_IMPLEMENTATION", "") in FASTDDS_RMWS and not _user_profile(env)
    applies = ours and env[DISCOVERY_ENV] == DEFAULT_DISCOVERY and not env.get("ROS_STATIC_PEERS")
    wanted = _variables(env) if applies else ()
    for name in PROFILES_ENVS:
        if name in wanted:
            env[name] = str(LOOPBACK_PROFILE)
        elif env.get(name) and _ours(env[name]):
            del env[name]
    return applies


def init(**options: Any) -> None:
    """``rclpy.init(**options)`` after :func:`configure`; with the profile, rcl's range is SYSTEM_DEFAULT.

    Only rcl's copy of the range changes (it is read by ``rclpy.init``); the environment says
    LOCALHOST again afterwards, for child processes and anyone who reads it.
    """
    import rclpy

    if not configure():
        rclpy.init(**options)
        return
    os.environ[DISCOVERY_ENV] = "SYSTEM_DEFAULT"
    try:
        rclpy.init(**options)
    finally:
        os.environ[DISCOVERY_ENV] = DEFAULT_DISCOVERY
