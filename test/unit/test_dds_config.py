"""spanmorph_ros.ros.dds.configure: when the loopback-only Fast DDS profile applies, and when it must not."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from spanmorph_ros.ros import dds
from spanmorph_ros.ros.dds import DISCOVERY_ENV, LOOPBACK_PROFILE, PROFILES_ENVS, configure

OURS = str(LOOPBACK_PROFILE)
PROFILE_ENV, PROFILE_ENV_3 = PROFILES_ENVS  # Fast DDS 2.x (Jazzy), 3.x (Kilted)


@pytest.fixture(autouse=True)
def _jazzy_in_a_clean_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no DEFAULT_FASTRTPS_PROFILES.xml unless a test writes one
    monkeypatch.setattr(dds, "ros_distro", lambda: "jazzy")  # the wheels' answer, whichever venv runs this


@pytest.mark.parametrize("env", [
    pytest.param({}, id="unset"),
    pytest.param({DISCOVERY_ENV: ""}, id="empty-range"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST"}, id="localhost"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", PROFILE_ENV: ""}, id="empty-profile-path"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", PROFILE_ENV: OURS}, id="inherited-from-bringup"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, id="fastrtps-named"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", "ROS_STATIC_PEERS": ""}, id="empty-static-peers"),
])
def test_default_and_localhost_get_the_loopback_profile(env):
    assert configure(env) is True
    assert env[DISCOVERY_ENV] == "LOCALHOST" and env[PROFILE_ENV] == OURS and PROFILE_ENV_3 not in env


@pytest.mark.parametrize(("distro", "variables"), [
    pytest.param("jazzy", [PROFILE_ENV], id="jazzy-fastdds2"),
    pytest.param("kilted", [PROFILE_ENV_3], id="kilted-fastdds3"),
    pytest.param("", [PROFILE_ENV, PROFILE_ENV_3], id="unknown-both"),
])
def test_the_profile_goes_into_the_variable_of_the_distributions_fast_dds(monkeypatch, distro, variables):
    monkeypatch.setattr(dds, "ros_distro", lambda: distro)
    env = {PROFILE_ENV: OURS, PROFILE_ENV_3: OURS}  # e.g. inherited from a parent that did not know
    assert configure(env) is True
    assert {name: env[name] for name in PROFILES_ENVS if name in env} == dict.fromkeys(variables, OURS)
    env = {"ROS_DISTRO": "kilted"}  # a ROS install says so itself
    assert configure(env) is True and PROFILE_ENV not in env and env[PROFILE_ENV_3] == OURS


@pytest.mark.parametrize("env", [
    pytest.param({DISCOVERY_ENV: "SUBNET"}, id="subnet"),
    pytest.param({DISCOVERY_ENV: "SYSTEM_DEFAULT"}, id="system-default"),
    pytest.param({DISCOVERY_ENV: "OFF"}, id="off"),
    # bringup --discovery-range SUBNET: the child drops the profile it inherited
    pytest.param({DISCOVERY_ENV: "SUBNET", PROFILE_ENV: OURS}, id="subnet-inherited-profile"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", "ROS_STATIC_PEERS": "192.168.1.7"}, id="static-peers"),
    pytest.param({DISCOVERY_ENV: "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, id="other-rmw"),
])
def test_widened_discovery_static_peers_or_another_rmw_keep_their_transports(env):
    range_before = env[DISCOVERY_ENV]
    assert configure(env) is False
    assert not set(PROFILES_ENVS) & set(env) and env[DISCOVERY_ENV] == range_before


@pytest.mark.parametrize("variable", PROFILES_ENVS)
def test_a_profile_of_the_users_is_left_alone(tmp_path, variable):
    env = {DISCOVERY_ENV: "LOCALHOST", variable: str(tmp_path / "mine.xml")}
    assert configure(env) is False
    assert env == {DISCOVERY_ENV: "LOCALHOST", variable: str(tmp_path / "mine.xml")}


@pytest.mark.parametrize("name", ["DEFAULT_FASTRTPS_PROFILES.xml", "DEFAULT_FASTDDS_PROFILES.xml"])
def test_a_default_profile_in_the_working_directory_counts_as_the_users(tmp_path, name):
    (tmp_path / name).write_text("<dds/>")
    env = {DISCOVERY_ENV: "LOCALHOST", PROFILE_ENV: OURS}
    assert configure(env) is False and PROFILE_ENV not in env
    env = {DISCOVERY_ENV: "LOCALHOST", "SKIP_DEFAULT_XML_FILE": "1"}  # Fast DDS does not read it then
    assert configure(env) is True and env[PROFILE_ENV] == OURS


def test_the_profile_allows_udp_on_127_0_0_1_only_and_keeps_shared_memory():
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(LOOPBACK_PROFILE).getroot()
    kinds = {t.findtext("d:type", namespaces=ns): t for t in root.iterfind(".//d:transport_descriptor", ns)}
    assert set(kinds) == {"UDPv4", "SHM"}
    allowed = [i.get("name") for i in kinds["UDPv4"].iterfind("d:interfaces/d:allowlist/d:interface", ns)]
    assert allowed == ["127.0.0.1"]
    participant = root.find(".//d:participant", ns)
    assert participant.get("is_default_profile") == "true"
    assert participant.findtext("d:rtps/d:useBuiltinTransports", namespaces=ns) == "false"
    used = [t.text for t in participant.iterfind("d:rtps/d:userTransports/d:transport_id", ns)]
    assert sorted(used) == sorted(t.findtext("d:transport_id", namespaces=ns) for t in kinds.values())
