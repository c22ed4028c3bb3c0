"""``spanmorph setpoint`` against a running span_command process, and its input checks."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
import rclpy
from harness import Probe, stop
from spanmorph_msgs.msg import SpanCommand

from spanmorph_ros.cli import main
from spanmorph_ros.graph import NodeSpec, Supervisor
from spanmorph_ros.ros import dds

WAIT = 10.0  # [s] of wall time for span_command's answer to reach the probe


def setpoint(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "spanmorph_ros.cli", "setpoint", *args], capture_output=True,
                          text=True, timeout=30, env=env)


@pytest.mark.parametrize(("value", "problem"), [
    ("nan", "span nan % is not a finite number; allowed [25, 75] % of max span"),
    ("90", "span 90 % is outside the operating domain; allowed [25, 75] % of max span"),
    ("sixty", "SPAN 'sixty' is not a number; allowed [25, 75] % of max span"),
    ("24.999999", "span 24.999999 % is outside the operating domain; allowed [25, 75] % of max span"),
])
def test_bad_values_are_refused_before_any_ros_traffic(value, problem):
    done = setpoint(value)
    assert done.returncode == 2
    assert done.stderr == f"spanmorph setpoint: error: {problem}\n"


@pytest.mark.parametrize(("node", "reason"), [
    pytest.param("a b/../", "node name must not contain characters other than alphanumerics or '_'",
                 id="dots"),
    pytest.param("a b/span_command",
                 "namespace must not contain characters other than alphanumerics, '_', or '/'", id="space"),
    pytest.param("", "node name must not be empty", id="empty"),
    pytest.param("/", "node name must not be empty", id="slash"),
    pytest.param("1abc", "node name must not start with a number", id="digit-first"),
    pytest.param("span-command", "node name must not contain characters other than alphanumerics or '_'",
                 id="dash"),
    pytest.param("rig//span_command", "namespace must not contain repeated '/'", id="double-slash"),
])
def test_an_invalid_node_name_is_refused_in_one_line(capsys, node, reason):
    assert main(["setpoint", "--node", node, "--offset", "50"]) == 2
    assert capsys.readouterr().err == (
        f"spanmorph setpoint: error: --node {node!r}: {reason}; allowed a node name of letters, digits "
        "and '_' (not starting with a digit), optionally under a namespace, e.g. span_command, "
        "/rig/span_command\n")


def test_a_node_without_the_parameter_is_named_with_the_parameter(ros):
    """rclpy's own reason is 'Invalid access to undeclared parameter(s): []'."""
    probe = Probe("no_profile", diagnostics=False, spin_timeout=0.05)
    done = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "setpoint", "--node", "no_profile",
                             "--offset", "40"], stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        probe.spin_until(lambda: done.poll() is not None, timeout=30.0, what="spanmorph setpoint finished")
        assert done.returncode == 1
        assert done.stderr.read() == ("spanmorph setpoint: no_profile rejected profile.offset = 40.0: it has "
                                      "no parameter profile.offset (is no_profile a span_command node?)\n")
    finally:
        stop(done, signal.SIGKILL, group=True)
        done.stderr.close()
        probe.close()


def test_a_value_and_profile_options_do_not_mix():
    done = setpoint("50", "--offset", "40")
    assert done.returncode == 2 and "give one of a SPAN value, --area or profile options" in done.stderr


def test_nobody_listening_is_a_clear_failure():
    env = {**os.environ, "ROS_DOMAIN_ID": str(101 + int(os.environ["ROS_DOMAIN_ID"]) % 100)}  # an empty graph
    done = setpoint("50", "--timeout", "0.3", env=env)
    assert done.returncode == 1 and "no subscriber span_command on /span/setpoint after 0.3 s" in done.stderr
    done = setpoint("--profile", "hold", "--node", "nobody", "--timeout", "0.3", env=env)
    assert done.returncode == 1 and "no service /nobody/set_parameters_atomically after 0.3 s" in done.stderr


def test_another_subscriber_is_not_span_command(ros):
    """A recorder (here a probe) subscribed first must not let the setpoint out before span_command has it."""
    from std_msgs.msg import Float64

    probe = Probe("not_span_command", diagnostics=False, spin_timeout=0.05)
    probe.subscribe(Float64, "/wing/area/setpoint", lambda _m: None, 10)
    done = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "setpoint", "--area", "0.1",
                             "--timeout", "2"], stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        probe.spin_until(lambda: done.poll() is not None, timeout=30.0, what="spanmorph setpoint finished")
        assert done.returncode == 1
        assert "no subscriber span_command on /wing/area/setpoint after 2 s" in done.stderr.read()
    finally:
        stop(done, signal.SIGKILL, group=True)
        done.stderr.close()
        probe.close()


@pytest.fixture()
def span_command(tmp_path):
    config = tmp_path / "rig.yaml"
    config.write_text("span_command:\n  ros__parameters:\n    max_extension_rate: 1000.0\n"
                      "    max_retraction_rate: 1000.0\n")
    supervisor = Supervisor()
    supervisor.start(NodeSpec("span_command", "span_command"), config)
    yield supervisor
    assert supervisor.stop_all(timeout=10.0) == {"span_command": 0}


def test_value_and_profile_switch_reach_span_command(span_command):
    dds.init()
    try:
        probe = Probe("cli_probe", diagnostics=False, spin_timeout=0.01)
        commands: list[float] = []
        sub = probe.subscribe(SpanCommand, "/span/command", lambda m: commands.append(m.span_pct))

        def sine() -> bool:
            """More than 10 commands since the list was cleared, below 40 % and above 60 %."""
            return len(commands) > 10 and min(commands) < 40.0 and max(commands) > 60.0

        probe.spin_until(lambda: sub.get_publisher_count() >= 1 and commands[-1:] == [50.0], WAIT,
                         what="the default hold")

        done = setpoint("60")
        assert (done.returncode, done.stdout) == (0, "published 60 % on /span/setpoint (1 subscriber)\n"), \
            done.stderr
        probe.spin_until(lambda: commands[-1] == 60.0, WAIT, what="60 %")

        done = setpoint("--profile", "sine", "--offset", "50", "--amplitude", "20", "--omega", "3")
        assert done.returncode == 0, done.stderr
        assert done.stdout == ("span_command: set profile.kind = sine, profile.offset = 50.0, "
                               "profile.amplitude = 20.0, profile.omega = 3.0\n")
        del commands[:]
        probe.spin_until(sine, WAIT, what="the sine")
        assert 30.0 - 1e-9 <= min(commands) and max(commands) <= 70.0 + 1e-9

        done = setpoint("--amplitude", "40")
        assert done.returncode == 1
        assert done.stderr == ("spanmorph setpoint: span_command rejected profile.amplitude = 40.0: "
                               "sine profile: spans 10 to 90 %, outside the operating domain [25, 75] % "
                               "of max span\n")
        done = setpoint("--profile", "csv", "--csv", "no_such_profile.csv")
        assert done.returncode == 1 and "no such file" in done.stderr

        del commands[:]
        probe.spin_until(sine, WAIT, what="still the sine")
        assert 30.0 - 1e-9 <= min(commands) and max(commands) <= 70.0 + 1e-9
        probe.close()
    finally:
        rclpy.try_shutdown()
