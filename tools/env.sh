# Source-able environment for running shoulder_ros from the project venv (tests, demo, benchmarks).
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="${SHOULDER_VENV:-$here/.venv}"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$here/out/ros_log}"
export MPLBACKEND=Agg
# numba's cache does not notice edits in other modules a cached kernel inlines: key it on the
# model sources so that an edited dynamics.py never runs stale compiled code.
_model_hash="$(cat "$here"/shoulder_ros/model/*.py 2>/dev/null | sha1sum | cut -c1-12)"
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$here/out/numba_cache/$_model_hash}"
