#!/usr/bin/env bash
# Create .venv (if missing) and install nmpc_gym with its development extras.
# torch is pinned first so that no CUDA build is pulled in by stable-baselines3.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import nmpc_gym, torch, gymnasium, numba, sympy, casadi" >/dev/null 2>&1 \
    || [ pyproject.toml -nt .venv/.installed ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet "torch==2.13.0"
    .venv/bin/python -m pip install --quiet -e ".[dev]"
    touch .venv/.installed
fi
