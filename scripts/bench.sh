#!/usr/bin/env bash
# Benchmark: Problem 2 timing split and peak memory at ds = 40, 20, 10, 5 m on the default
# track, and Algorithm 1 per scenario; writes bench/*.json, bench/*.md and the README tables.
# Extra arguments go to `lap-planner bench`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
source "$root/scripts/env.sh"
"$root/.venv/bin/lap-planner" bench --out "$root/bench" --readme "$root/README.md" "$@"
