#!/usr/bin/env bash
# Refresh requirements.lock (the exact versions and hashes scripts/setup.sh installs) from the
# ranges in requirements.txt, with pip-tools in a throwaway virtual environment. Run it with
# the Python the lock is for (the lock's header names it); commit the lock, then run
# `bash scripts/setup.sh` and the tests. Extra arguments go to pip-compile, for instance
# `--upgrade-package cvxpy` to move one package only.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
tools="$(mktemp -d -t lap_planner_lock.XXXXXX)"
trap 'rm -rf "$tools"' EXIT
"$python" -m venv "$tools"
"$tools/bin/python" -m pip install --quiet --disable-pip-version-check "pip-tools>=7.4,<8" >&2
cd "$root"
"$tools/bin/pip-compile" --quiet --generate-hashes --allow-unsafe --strip-extras \
  --no-emit-index-url --no-emit-find-links --output-file requirements.lock "$@" requirements.txt
echo "lock: wrote $root/requirements.lock ($(grep -c '^[A-Za-z0-9]' requirements.lock) packages)" >&2
