#!/usr/bin/env bash
# The main job on built-in defaults: see README.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/tools/bootstrap.sh"
source "$here/tools/env.sh"
cd "$here"
exec "$VIRTUAL_ENV/bin/python" -m shoulder_ros.demo "$@"
