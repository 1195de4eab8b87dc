"""Train the neuro-fuzzy (Takagi-Sugeno) friction model of the arm from identification data.

    python train/friction.py --run-experiment --seed 0 --out-dir runs/friction
    python train/friction.py --data friction.npz --seed 0 --out-dir runs/friction

Steps (one file, top to bottom):

1. data: load an ``.npz`` written by ``nmpc_gym.identification.FrictionData.save`` or,
   with ``--run-experiment``, run the identification experiment on ``nmpc_gym/Arm-v0``
   (friction on, disturbance off, encoder noise on) and optionally save it
   (``--save-data``);
2. split the samples into training and validation parts (``--validation-fraction``,
   stratified by velocity plateau, seeded);
3. build :class:`~nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction` from the training data
   (symmetric centres at the speed quantiles, widths from their spacing, least-squares
   consequents) and train all its parameters (L-BFGS or Adam) with early stopping on the
   validation RMSE;
4. save ``<name>.pt`` (the ``state_dict``), ``<name>_kernel.npy`` (the exported kernel
   array for the compiled controllers, see ``nmpc_gym.models.friction``) and
   ``<name>.json`` (settings, seed, command, validation RMSE, package version, and the
   SHA-256 checksums ``kernel_sha256`` / ``state_dict_sha256`` of the two files, which the
   loaders verify).

Only the measured samples are used; the simulation truth stored in the data file is not
read here.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

try:
    import torch
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"train/friction.py needs torch: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

import nmpc_gym
from nmpc_gym.cli import float_range, int_range
from nmpc_gym.identification import ExperimentSettings, FrictionData, run_experiment
from nmpc_gym.jobs import check_writable_dir
from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction, TrainingSettings, train_neuro_fuzzy

try:  # progress bar when tqdm is installed, plain prints otherwise
    from tqdm import tqdm
except ImportError:  # pragma: no cover - depends on the environment
    tqdm = None


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The parsed command line; every value is checked here (exit status 2 and the allowed
    range on a bad one), before the experiment or the training runs."""
    p = argparse.ArgumentParser(prog="nmpc-gym train-friction",
                                description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help="identification data (.npz)")
    src.add_argument("--run-experiment", action="store_true",
                     help="run the identification experiment on Arm-v0 first")
    p.add_argument("--save-data", type=Path, default=None,
                   help="with --run-experiment: also save the data here (.npz)")
    p.add_argument("--seed", type=int_range(0), default=0,
                   help="experiment noise, split and torch seed")
    p.add_argument("--n-rules", type=int_range(2), default=4, help="rules per joint (even)")
    p.add_argument("--tanh-velocity", type=float_range(0.0, low_open=True), default=0.01,
                   help="eps_t of the Coulomb regressor tanh(v / eps_t) [rad/s]")
    p.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs")
    p.add_argument("--learning-rate", type=float_range(0.0, low_open=True), default=None,
                   help="default: 1.0 for L-BFGS, 0.01 for Adam")
    p.add_argument("--max-epochs", type=int_range(1), default=60)
    p.add_argument("--steps-per-epoch", type=int_range(1), default=10)
    p.add_argument("--patience", type=int_range(1), default=6)
    p.add_argument("--validation-fraction", type=float_range(0.0, 1.0, low_open=True),
                   default=0.2)
    p.add_argument("--out-dir", type=Path, default=Path("runs/friction"))
    p.add_argument("--name", default="arm_neuro_fuzzy", help="file name stem of the outputs")
    args = p.parse_args(argv)
    if args.n_rules % 2:
        p.error(f"argument --n-rules: must be even, got {args.n_rules}")
    if args.validation_fraction >= 1.0:
        p.error(f"argument --validation-fraction: must be < 1, got {args.validation_fraction}")
    if args.data is not None and not args.data.is_file():
        p.error(f"argument --data: no such file {args.data}")
    if not args.name or Path(args.name).name != args.name:
        p.error(f"argument --name: must be a file name stem without folders, got {args.name!r}")
    try:
        check_writable_dir(args.out_dir, "the output folder (--out-dir)")
    except ValueError as exc:
        p.error(str(exc))
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    t_start = time.perf_counter()
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)

    # 1. data
    if args.run_experiment:
        print(f"running the identification experiment (seed {args.seed}) ...")
        data = run_experiment(ExperimentSettings(), seed=args.seed)
        if args.save_data is not None:
            args.save_data.parent.mkdir(parents=True, exist_ok=True)
            data.save(args.save_data)
            print(f"saved the data to {args.save_data}")
    else:
        try:
            data = FrictionData.load(args.data)
        except ValueError as exc:  # damaged or not identification data: the message says
            raise SystemExit(f"error: {exc}") from None
    print(f"{data.n_samples} samples, {len(data.plateau_velocity)} plateaus")

    # 2. split
    train, val = data.split(args.validation_fraction, seed=args.seed)

    # 3. model and training
    model = NeuroFuzzyFriction.from_data(
        *train.per_joint(), n_rules=args.n_rules, tanh_velocity=args.tanh_velocity
    )
    lr = args.learning_rate
    if lr is None:
        lr = 1.0 if args.optimizer == "lbfgs" else 0.01
    settings = TrainingSettings(
        optimizer=args.optimizer, max_epochs=args.max_epochs,
        steps_per_epoch=args.steps_per_epoch, learning_rate=lr, patience=args.patience,
    )
    bar = tqdm(total=settings.max_epochs, desc="training") if tqdm is not None else None

    def progress(epoch: int, loss: float, val_rmse: float) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.5f}", val_rmse=f"{val_rmse:.5f}")
        else:
            print(f"epoch {epoch:3d}  train loss {loss:.6f}  validation RMSE {val_rmse:.6f}")

    result = train_neuro_fuzzy(
        model, train.per_joint(), val.per_joint(), settings, progress=progress
    )
    if bar is not None:
        bar.close()

    # 4. outputs
    args.out_dir.mkdir(parents=True, exist_ok=True)
    stem = args.out_dir / args.name
    pt_file = stem.with_suffix(".pt")
    kernel_file = args.out_dir / f"{args.name}_kernel.npy"
    torch.save(model.state_dict(), pt_file)
    exported = model.export()
    np.save(kernel_file, exported.as_array())
    record = {
        "command": " ".join(["python", "train/friction.py"] + [shlex.quote(a) for a in
                                                             (argv if argv is not None
                                                              else sys.argv[1:])]),
        "seed": args.seed,
        "data": str(args.data) if args.data is not None else "run_experiment",
        "data_metadata": data.metadata,
        "n_samples": {"train": train.n_samples, "validation": val.n_samples},
        "model": {"class": "NeuroFuzzyFriction", "n_joints": model.n_joints,
                  "n_rules": model.n_rules, "membership": "gaussian",
                  "consequent_regressors": ["1", "v", "tanh(v / eps_t)"],
                  "tanh_velocity": args.tanh_velocity},
        "training": settings.to_dict(),
        "validation_fraction": args.validation_fraction,
        "validation_rmse": result.best_validation_rmse,
        "best_epoch": result.best_epoch,
        "epochs_run": len(result.train_loss),
        "stopped_early": result.stopped_early,
        "initial_train_loss": result.initial_train_loss,
        "final_train_loss": result.train_loss[-1] if result.train_loss else None,
        "seconds": round(time.perf_counter() - t_start, 2),
        "package_version": nmpc_gym.__version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "files": {"state_dict": pt_file.name, "kernel": kernel_file.name},
        # verified by the loaders (nmpc_gym.models.friction_files.load_neuro_fuzzy_friction,
        # NeuroFuzzyFriction.load): a corrupted or changed file is an error, not a model
        "kernel_sha256": hashlib.sha256(kernel_file.read_bytes()).hexdigest(),
        "state_dict_sha256": hashlib.sha256(pt_file.read_bytes()).hexdigest(),
    }
    stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"validation RMSE {result.best_validation_rmse:.5f} N*m (epoch {result.best_epoch}); "
          f"wrote {stem}.pt, {stem}_kernel.npy, {stem}.json in {record['seconds']} s")
    return record


if __name__ == "__main__":
    main()
