#!/usr/bin/env bash
# ROS1 for clipgrasp's `ros` feature (the `clipgrasp ros` node and its integration test).
# Source it:  source .ci/ros-setup.sh   (installs Debian's ROS1 packages when missing, then
# exports what rosrust_msg and the ROS tools need). Debian bookworm: ros-core 1.16.
# Run the node test afterwards with .ci/ros-test.sh.

ROS_DEBS=(ros-core ros-std-msgs ros-geometry-msgs ros-trajectory-msgs ros-visualization-msgs
          ros-rosgraph-msgs ros-sensor-msgs python3-geometry-msgs python3-trajectory-msgs
          python3-visualization-msgs python3-sensor-msgs)

_missing=()
for p in "${ROS_DEBS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || _missing+=("$p")
done
if [ "${#_missing[@]}" -gt 0 ]; then
    echo "ros-setup: installing ${_missing[*]}" >&2
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO env DEBIAN_FRONTEND=noninteractive nice -n 19 apt-get update -qq >&2 &&
    $SUDO env DEBIAN_FRONTEND=noninteractive nice -n 19 apt-get install -y -qq --no-install-recommends "${_missing[@]}" >&2 ||
        { echo "ros-setup: apt-get install failed" >&2; return 1 2>/dev/null || exit 1; }
fi
unset _missing

# rosrust_msg generates message structs from these .msg folders at build time; without them
# it silently generates empty structs (our code then fails to compile, loudly).
export ROSRUST_MSG_PATH=/usr/share/std_msgs:/usr/share/geometry_msgs:/usr/share/trajectory_msgs:/usr/share/visualization_msgs:/usr/share/rosgraph_msgs:/usr/share/sensor_msgs
for d in ${ROSRUST_MSG_PATH//:/ }; do
    [ -d "$d/msg" ] || { echo "ros-setup: $d/msg missing" >&2; return 1 2>/dev/null || exit 1; }
done
# Loopback only; the integration test starts its own roscore on a free port.
export ROS_MASTER_URI="${ROS_MASTER_URI:-http://127.0.0.1:11311}"
export ROS_IP=127.0.0.1
unset ROS_HOSTNAME
echo "ros-setup: ROSRUST_MSG_PATH=$ROSRUST_MSG_PATH ROS_MASTER_URI=$ROS_MASTER_URI" >&2
