"""The on-disk cache of the plants generated from equations
(:func:`~nmpc_gym.plants.symbolic.generate_plant`): the folder (:func:`cache_dir`), the key
of a plant's module (:func:`cache_key`, a hash of the equations' source and names), the
atomic write of a generated module (:func:`write_once`) and its import from the cache
(:func:`import_file`)."""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["cache_dir", "cache_key", "equations_source", "import_file", "write_once"]


def cache_dir() -> Path:
    """The folder of the generated plant modules: ``$NMPC_GYM_CACHE_DIR/generated``, else
    ``$XDG_CACHE_HOME/nmpc_gym/generated``, else ``~/.cache/nmpc_gym/generated``."""
    base = os.environ.get("NMPC_GYM_CACHE_DIR")
    if base:
        return Path(base) / "generated"
    xdg = os.environ.get("XDG_CACHE_HOME")
    root = Path(xdg) if xdg else Path.home() / ".cache"
    return root / "nmpc_gym" / "generated"


def equations_source(fn: Callable) -> bytes | None:
    """The bytes of the source file that defines ``fn`` (what the cache key hashes), or
    ``None`` where it has none."""
    try:
        path = inspect.getsourcefile(fn)
    except TypeError:
        return None
    if path is None or not os.path.isfile(path):
        return None
    return Path(path).read_bytes()


def write_once(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically unless the file exists (the first writer
    wins; readers never see a partial file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(tmp, path)  # atomic, fails if another process was first
        except FileExistsError:
            pass
        except OSError:  # no hard links on this file system
            if not path.exists():
                os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def import_file(path: Path, module_name: str):
    """The module of the file ``path``, imported as ``module_name`` (and so in
    :data:`sys.modules`; removed again if its import fails)."""
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(module_name, None)
        raise
    return module


def cache_key(fields: list, material: bytes) -> str:
    """The cache key of a generated module: 20 hex digits of the SHA-256 of ``fields``
    (JSON: the generator's version, the plant's names, ...) and the SHA-256 of
    ``material`` (the equations' source)."""
    return hashlib.sha256(json.dumps(
        [*fields, hashlib.sha256(material).hexdigest()]).encode()).hexdigest()[:20]
