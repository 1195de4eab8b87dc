"""Compile nmpc_gym's numba kernels into the on-disk cache (what ``nmpc-gym compile``
does; see :mod:`nmpc_gym.evaluation.warm`).

    python scripts/warm_cache.py [--jobs N] [ENV_ID ...]
"""

from nmpc_gym.evaluation.warm import main

if __name__ == "__main__":
    raise SystemExit(main())
