#!/usr/bin/env bash
# Set up (if needed) and run the fast test suite; extra arguments go to pytest
# (e.g. `scripts/test.sh -m slow` for the slow tests).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
# the documentation site, strict (a warning fails it), into a throw-away folder
docs_site=$(mktemp -d)
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet --site-dir "$docs_site" \
    || { rm -rf "$docs_site"; echo "mkdocs build --strict failed" >&2; exit 1; }
rm -rf "$docs_site"
if [ "$#" -eq 0 ]; then
    set -- -m "not slow"
fi
exec .venv/bin/python -m pytest -n 2 -q "$@"
