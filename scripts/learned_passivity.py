"""Print how far each learned friction model in the agent zoo is from dissipative.

    python scripts/learned_passivity.py [--zoo agents_zoo]

Friction dissipates: ``h(v) v >= 0`` (it never pushes along the motion). A model learned
from closed-loop data need not be: where the data are noisy or sparse (the crane's winches
near rest, the arm's mismatch plant whose heavier link the fit explains as friction) it can
push along the motion, and the controller that plans with it then loses what it gained.
For every plant variant of both learned kinds (``nmpc-learned``, ``nmpc-learned-nf``) this
prints, per joint, the share of a velocity grid over the residual network's data range
(its recorded ``velocity_low``/``velocity_high``; 2001 points) where ``h(v) v < 0``, and the
most negative slope ``dh/dv`` there (a negative slope is anti-damping).
"""

from __future__ import annotations

import argparse

import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.learned_friction import LEARNED_KINDS, load_learned
from nmpc_gym.agents.zoo_layout import default_zoo

ENVS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")
VARIANTS = ("default", "mismatch", "unmodelled")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--zoo", default=None, help="agent zoo (default: the checkout's)")
    args = p.parse_args(argv)
    zoo = args.zoo or default_zoo()
    print("| env | plant variant | kind | non-dissipative share per joint | min dh/dv |")
    print("|---|---|---|---|---|")
    for env_id in ENVS:
        for variant in VARIANTS:
            try:
                mlp, _ = load_learned(env_id, variant, zoo)
            except FileNotFoundError:
                continue
            ends = np.array([[abs(x) for x in pair if x is not None and np.isfinite(x)]
                             for pair in zip(mlp.velocity_low, mlp.velocity_high)],
                            dtype=object)
            vmax = np.array([max(e) if len(e) else 1.0 for e in ends], dtype=np.float64)
            grid = np.linspace(-1.0, 1.0, 2001)[:, None] * vmax
            for kind in LEARNED_KINDS.values():
                try:
                    model, _ = load_learned(env_id, variant, zoo, kind=kind)
                except FileNotFoundError:
                    continue
                h, dh = model.evaluate(grid)
                share = (h * grid < -1e-12).mean(axis=0)
                print(f"| {env_id.split('/')[-1]} | {variant} | {kind} | "
                      f"{', '.join(f'{s:.3f}' for s in share)} | "
                      f"{', '.join(f'{d:.3g}' for d in dh.min(axis=0))} |")


if __name__ == "__main__":
    main()
