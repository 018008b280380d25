# Sourced by the entry scripts: localhost-only DDS and a private ROS log folder
# (UDP bound to 127.0.0.1 only, no shared memory: README "DDS on this machine"; the same
# settings as lap_planner.ros.race.dds_settings, which a test compares). Nothing started from
# here leaves this machine.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS ROS_DISCOVERY_SERVER ROS_SUPER_CLIENT FASTDDS_BUILTIN_TRANSPORTS
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
export FASTRTPS_DEFAULT_PROFILES_FILE="$root/ros2_ws/src/lap_planner/config/fastdds_localhost.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
# 190-229: outside the tests' own domains (110-189, tests/test_ros.py), so that what the test
# process itself starts is never taken for a survivor of a race
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 40) + 190 ))}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$(mktemp -d -t lap_planner_roslog.XXXXXX)}"
export ROS_PYTHON_CHECK_FIELDS=1
export AMENT_PREFIX_PATH="$root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export MPLBACKEND=Agg
