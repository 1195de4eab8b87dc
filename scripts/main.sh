#!/usr/bin/env bash
# Set up (if needed) and run the main job; extra arguments go to the evaluation program.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
exec .venv/bin/nmpc-gym leaderboard --robustness "$@"
