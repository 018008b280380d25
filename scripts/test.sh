#!/usr/bin/env bash
# Set up (idempotent), then run the whole test suite (slow tests included).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
source "$root/scripts/env.sh"
cd "$root"
# two workers, each test module on one of them (module fixtures are computed once); the
# suite is CPU-bound, and its ROS tests are built to pass with a core kept busy
exec "$root/.venv/bin/python" -m pytest -n 2 --dist loadfile "$@"
