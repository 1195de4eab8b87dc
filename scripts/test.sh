#!/usr/bin/env bash
# Set up (if needed) and run the fast test suite; extra arguments go to pytest
# (e.g. `scripts/test.sh -m slow` for the slow tests).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
if [ "$#" -eq 0 ]; then
    set -- -m "not slow"
fi
exec .venv/bin/python -m pytest -n 2 -q "$@"
