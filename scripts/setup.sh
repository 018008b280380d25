#!/usr/bin/env bash
# Create .venv/ and install everything lap_planner needs from PyPI (idempotent: a second run
# with unchanged requirements returns in well under a second).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
python="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating $venv" >&2
  "$python" -m venv "$venv"
fi
stamp="$venv/.lap_planner-setup"
want="$(cat "$root/requirements.txt" "$root"/ros2_ws/src/*/setup.py | sha256sum | cut -c1-16)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing dependencies (about a minute on a fresh machine)" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$root/requirements.txt" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
    -e "$root/ros2_ws/src/lap_msgs_py" -e "$root/ros2_ws/src/lap_planner" >&2
  echo "$want" > "$stamp"
fi
