# Sourced by the entry scripts: localhost-only DDS and a private ROS log folder
# (traffic to 127.0.0.1 and shared memory only). Nothing started from here leaves this machine.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE="$root/ros2_ws/src/lap_planner/config/fastdds_localhost.xml"
# 190-229: outside the tests' own domains (110-189, tests/test_ros.py), so that what the test
# process itself starts is never taken for a survivor of a race
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 40) + 190 ))}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$(mktemp -d -t lap_planner_roslog.XXXXXX)}"
export ROS_PYTHON_CHECK_FIELDS=1
export AMENT_PREFIX_PATH="$root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export MPLBACKEND=Agg
