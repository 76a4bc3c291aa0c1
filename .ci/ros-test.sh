#!/usr/bin/env bash
# Build clipgrasp with the ROS1 node and run its test against a real roscore (the test starts
# a private `roscore -p <free port>`, publishes queries with `rostopic pub`, reads the pose
# with `rostopic echo`). Usage: .ci/ros-test.sh   (from the repository root)
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=ros-setup.sh
source .ci/ros-setup.sh
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
nice -n 19 cargo clippy -p clipgrasp --features ros --all-targets -- -D warnings
nice -n 19 cargo test --release -p clipgrasp --features ros --test ros_node -- --nocapture
