# Source-able environment for running shoulder_ros from the project venv (tests, demo, benchmarks).
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="${SHOULDER_VENV:-$here/.venv}"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$here/out/ros_log}"
export MPLBACKEND=Agg
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$here/out/numba_cache}"
