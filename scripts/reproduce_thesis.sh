#!/usr/bin/env bash
# Run the thesis' case studies on the default track and write the side-by-side table into
# README.md (between the reproduction markers) and out/reproduce/reproduction.md.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
source "$root/scripts/env.sh"
"$root/.venv/bin/lap-planner" reproduce --out "$root/out/reproduce" --readme "$root/README.md" "$@"
