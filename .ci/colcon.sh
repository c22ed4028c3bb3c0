#!/usr/bin/env bash
# Build both packages with colcon exactly as the README's colcon section does, against the ROS 2 of
# the venv given as $1 (the venv stands in for a sourced /opt/ros/jazzy), in a scratch workspace
# holding a clone of this repository; then check the install space with .ci/colcon_check.py.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
venv=$(cd "$1" && pwd)
ws=$(mktemp -d /tmp/spanmorph_ws.XXXXXX)
trap 'rm -rf "$ws"' EXIT
export VIRTUAL_ENV=$venv AMENT_PREFIX_PATH=$venv CMAKE_PREFIX_PATH=$venv PATH=$venv/bin:$PATH
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
mkdir -p "$ws/src" && cd "$ws/src" && git clone -q "$repo" spanmorph_ros && cd "$ws"
echo "ci: colcon build --paths src/spanmorph_ros src/spanmorph_ros/msg_defs (in $ws)"
colcon build --paths src/spanmorph_ros src/spanmorph_ros/msg_defs --event-handlers console_cohesion- \
    > "$ws/colcon.log" 2>&1 || { tail -n 40 "$ws/colcon.log"; exit 1; }
grep -E '^(Finished|Summary)' "$ws/colcon.log" | sed 's/^/ci: colcon: /'
set +u; source install/setup.bash; set -u
python "$repo/.ci/colcon_check.py" "$ws/install"
