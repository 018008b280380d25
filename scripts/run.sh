#!/usr/bin/env bash
# The main job: set up (idempotent), then race 3 laps of the default track in closed loop
# (simulator, planner and recorder as ROS 2 processes on localhost-only DDS, five times faster
# than real time) and write race.mcap, summary.json and race.png to out/race (or the folder
# given as $1). Extra arguments go to `lap-planner race`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
source "$root/scripts/env.sh"
out="${1:-$root/out/race}"
shift || true
"$root/.venv/bin/lap-planner" race --laps 3 --out "$out" "$@"
