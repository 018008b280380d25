#!/usr/bin/env bash
# The offline solve: set up (idempotent), then solve the default car on the default track in
# the thermally constrained long-run scenario (Algorithm 1) and write summary.json,
# profile.csv and plot.png to out/default (or the folder given as $1).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
source "$root/scripts/env.sh"
out="${1:-$root/out/default}"
"$root/.venv/bin/lap-planner" solve --out "$out" --thermal long-run
