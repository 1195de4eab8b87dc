"""The run folders of ``nmpc-gym train`` (:mod:`nmpc_gym.training.rl`): the lock of a run
while it trains, the hidden partial folder it is trained in and its publication, the
atomic checkpoints and what a resumed run reads back from them, and the paths recorded in
a run's files."""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

try:
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"nmpc_gym.training.rl_runs needs the rl extra: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

from nmpc_gym.agents import zoo_layout
from nmpc_gym.jobs import LockedError, atomic_path, atomic_write_text
from nmpc_gym.jobs import RunLock as _FileLock

if TYPE_CHECKING:
    from nmpc_gym.training.rl import Args

__all__ = [
    "AtomicCheckpoint",
    "CHECKPOINT_PREFIX",
    "REPO_ROOT",
    "RunExistsError",
    "RunLock",
    "checkpoint_files",
    "last_checkpoint",
    "portable",
    "prepare_run_folder",
    "publish",
]

CHECKPOINT_PREFIX = "rl_model"
_CHECKPOINT_RE = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip")


class RunExistsError(RuntimeError):
    """The run's folder already holds a complete run (or an interrupted one) and neither
    ``--overwrite`` nor ``--resume`` was given."""


def checkpoint_files(folder: Path, steps: int) -> dict[str, Path]:
    """The files of the checkpoint at ``steps`` (SB3 ``CheckpointCallback`` names)."""
    stem = f"{CHECKPOINT_PREFIX}_{{}}{steps}_steps"
    return {"model": folder / (stem.format("") + ".zip"),
            "vecnormalize": folder / (stem.format("vecnormalize_") + ".pkl"),
            "replay_buffer": folder / (stem.format("replay_buffer_") + ".pkl"),
            "meta": folder / (stem.format("") + ".json")}


def last_checkpoint(folder: Path) -> Path | None:
    """The newest complete checkpoint model in ``folder`` (its model zip is written last)."""
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir()
             if (m := _CHECKPOINT_RE.fullmatch(p.name))]
    return max(found)[1] if found else None


def _remove_checkpoints(folder: Path, keep: int | None = None) -> None:
    for p in list(folder.iterdir()) if folder.is_dir() else []:
        m = re.fullmatch(rf"\.?{CHECKPOINT_PREFIX}_(?:vecnormalize_|replay_buffer_)?(\d+)"
                         r"_steps(?:\.\d+\.\d+\.tmp)?\.(zip|pkl|json)", p.name)
        if m and (keep is None or int(m.group(1)) != keep):
            p.unlink(missing_ok=True)


class AtomicCheckpoint(BaseCallback):
    """Checkpoint (model, VecNormalize statistics, replay buffer, elapsed wall time) between
    collections once ``num_timesteps`` reaches each multiple of ``every``; each file is
    written under a temporary name and renamed, the model last, and older checkpoints are
    removed once the new one is complete."""

    def __init__(self, folder: Path, every: int, replay_buffer: bool,
                 elapsed: Callable[[], float]) -> None:
        super().__init__(0)
        self.folder = Path(folder)
        self.every = every
        self.replay_buffer = replay_buffer
        self.elapsed = elapsed
        self.saved: list[int] = []
        self._next = every

    def _init_callback(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next:
            self.save()
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def save(self) -> Path:
        steps = int(self.model.num_timesteps)
        files = checkpoint_files(self.folder, steps)
        if self.replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            with atomic_path(files["replay_buffer"]) as tmp:
                self.model.save_replay_buffer(str(tmp))
        vecnorm = self.model.get_vec_normalize_env()
        if vecnorm is not None:
            with atomic_path(files["vecnormalize"]) as tmp:
                vecnorm.save(str(tmp))
        atomic_write_text(files["meta"], json.dumps({"num_timesteps": steps,
                                                     "wall_time_s": self.elapsed()}))
        with atomic_path(files["model"]) as tmp:
            self.model.save(str(tmp))
        _remove_checkpoints(self.folder, keep=steps)
        self.saved.append(steps)
        return files["model"]


def _checkpoint_extras(checkpoint: Path) -> tuple[Path | None, Path | None, dict[str, Any]]:
    """The VecNormalize statistics, replay buffer and metadata saved with ``checkpoint``
    (``<prefix>_<steps>_steps.zip``), ``None`` / ``{}`` where absent."""
    m = re.fullmatch(r"(.*)_(\d+)_steps", checkpoint.stem)
    if m is None:
        return None, None, {}
    prefix, steps = m.groups()
    vecnorm = checkpoint.with_name(f"{prefix}_vecnormalize_{steps}_steps.pkl")
    buffer = checkpoint.with_name(f"{prefix}_replay_buffer_{steps}_steps.pkl")
    meta_file = checkpoint.with_name(f"{prefix}_{steps}_steps.json")
    meta = json.loads(meta_file.read_text(encoding="utf-8")) if meta_file.is_file() else {}
    return (vecnorm if vecnorm.is_file() else None), (buffer if buffer.is_file() else None), meta


#: The repository root: paths under it are recorded relative to it (a run's records name
#: no directory of the machine it was trained on).
REPO_ROOT = Path(__file__).resolve().parents[2]


def portable(value: object) -> str:
    """``value`` (a path or a command-line word) as recorded in a run's files: a path
    inside the repository relative to its root, anything else unchanged."""
    text = str(value)
    try:
        path = Path(text)
        if path.is_absolute():
            return path.resolve().relative_to(REPO_ROOT).as_posix()
    except (ValueError, OSError):
        pass
    return text

class RunLock(_FileLock):
    """An exclusive lock on one run while it trains (:class:`nmpc_gym.jobs.RunLock` on the
    run's folder: the file ``.<EnvName>_<id>.lock`` beside it), so that two sweeps (or a
    sweep and a ``--resume`` by hand) never train the same run folder at once. A second
    trainer raises :class:`RunExistsError` naming the process that holds it; a lock left
    by a process that is gone is taken over."""

    def __init__(self, final: Path) -> None:
        super().__init__(final, hidden=True)
        self.final = Path(final)

    def acquire(self) -> RunLock:
        try:
            super().acquire()
        except LockedError as exc:
            who = exc.holder
            raise RunExistsError(
                f"{self.final} is being trained by process {who.get('pid', '?')} on "
                f"{who.get('host', 'this machine')} since {who.get('since', '?')} (lock file "
                f"{exc.lock_file}); wait for it to finish") from None
        return self


def prepare_run_folder(args: Args, env_id: str) -> tuple[Path, Path, Path | None]:
    """``(final folder, partial folder, checkpoint to resume or None)`` of the run, after
    the overwrite / resume checks (raises :class:`RunExistsError`)."""
    final = zoo_layout.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)
    partial = zoo_layout.staging_folder(final)
    if final.exists() and not args.overwrite:
        state = "a complete run" if zoo_layout.is_complete(final, env_id) else "a run folder"
        raise RunExistsError(f"{final} already holds {state}; pass --overwrite to replace it "
                             "(it is kept until the new run is complete)")
    if args.resume == "last":
        checkpoint = last_checkpoint(partial)
    elif args.resume is not None:
        checkpoint = Path(args.resume)
    else:
        checkpoint = None
        previous = last_checkpoint(partial)
        if previous is not None and not args.overwrite:
            raise RunExistsError(
                f"{partial} holds an interrupted run (checkpoint {previous.name}); pass "
                "--resume to continue it or --overwrite to start again")
    if checkpoint is None and partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    return final, partial, checkpoint


def publish(partial: Path, final: Path) -> None:
    """Rename the finished ``partial`` folder to ``final``, replacing an older run there
    only now."""
    old = final.with_name(f".{final.name}.old")
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    os.replace(partial, final)
    if old.exists():
        shutil.rmtree(old)
