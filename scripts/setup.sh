#!/usr/bin/env bash
# Create .venv (if missing) and install nmpc_gym with all its extras ([all]: RL, real-time,
# reports, Ray, development tools).
# torch is pinned first so that no CUDA build is pulled in by stable-baselines3.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import nmpc_gym, torch, gymnasium, numba, sympy, casadi, zmq, matplotlib, ray, rliable, rl_zoo3, sb3_contrib, mkdocs, mkdocstrings" >/dev/null 2>&1 \
    || [ pyproject.toml -nt .venv/.installed ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet "torch==2.13.0"
    .venv/bin/python -m pip install --quiet -e ".[all]"
    touch .venv/.installed
fi
# headless Chromium, in which the tests render the HTML report as a reader sees it (Debian's
# package; without it those tests are skipped with a message)
if [ ! -x /usr/bin/chromium ] && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
        >/dev/null 2>&1 || echo "setup: could not install chromium (the report's rendering tests will be skipped)" >&2
fi
# compile the numba kernels once into the cache (a few seconds when they are there)
SDL_VIDEODRIVER=dummy .venv/bin/nmpc-gym compile
