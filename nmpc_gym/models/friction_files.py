"""The files of an exported neuro-fuzzy friction model: the ``<name>_kernel.npy`` array of a
:class:`~nmpc_gym.models.friction.TakagiSugenoFriction` written by ``train/friction.py``
and the model of the arm's default friction shipped with the package, each checked
against the SHA-256 of its training record before it is used (a corrupted, truncated or
edited file is refused with what to do about it)."""

from __future__ import annotations

import numpy as np

from nmpc_gym.models.friction import TakagiSugenoFriction

__all__ = [
    "KERNEL_SHA256_KEY",
    "SHIPPED_NEURO_FUZZY",
    "load_neuro_fuzzy_friction",
    "load_shipped_neuro_fuzzy_friction",
]

#: File names of the shipped neuro-fuzzy model of the arm's default friction.
SHIPPED_NEURO_FUZZY = {
    "kernel": "arm_neuro_fuzzy_kernel.npy",
    "state_dict": "arm_neuro_fuzzy.pt",
    "record": "arm_neuro_fuzzy.json",
}
#: Key of the training record (``<name>.json`` of ``train/friction.py``) that holds the
#: SHA-256 of the kernel file; ``state_dict_sha256`` holds that of the ``.pt`` file.
KERNEL_SHA256_KEY = "kernel_sha256"
_REGENERATE = "regenerate it with train/friction.py"
_REGENERATE_SHIPPED = (
    "reinstall nmpc_gym or regenerate it with `python train/friction.py --run-experiment "
    "--seed 0 --out-dir nmpc_gym/data/friction`"
)


def _sha256(raw: bytes) -> str:
    import hashlib

    return hashlib.sha256(raw).hexdigest()


def _kernel_from_bytes(raw: bytes, where: str, expected_sha256: str | None,
                       recover: str) -> TakagiSugenoFriction:
    """The model of the ``.npy`` kernel file content ``raw`` (named ``where`` in errors),
    checked against ``expected_sha256`` first when it is given."""
    import io

    if expected_sha256 is not None:
        got = _sha256(raw)
        if got != expected_sha256.lower():
            raise ValueError(
                f"{where}: the SHA-256 checksum of the kernel file does not match its "
                f"training record (expected {expected_sha256}, got {got}): the file is "
                f"corrupted or was changed; {recover}"
            )
    unreadable = f"{where} is not a readable .npy kernel array (truncated or corrupted"
    fh = io.BytesIO(raw)
    try:
        # the header first: a damaged header must not make np.load allocate what it says
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f".npy format version {version} (this loader reads 1.0 and 2.0)")
        if dtype.hasobject:
            raise ValueError("it holds Python objects, not numbers")
        need = int(np.prod(shape, dtype=object)) * dtype.itemsize
        have = len(raw) - fh.tell()
        if need != have:
            raise ValueError(f"the header announces shape {shape} of {dtype} ({need} bytes "
                             f"of data), the file holds {have}")
        arr = np.load(io.BytesIO(raw), allow_pickle=False)
    except Exception as exc:  # ValueError, SyntaxError, tokenize.TokenError, EOFError, ...
        raise ValueError(f"{unreadable}: {type(exc).__name__}: {exc}); {recover}") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise ValueError(f"{where} is not a .npy kernel array (an .npz archive?); {recover}")
    if not (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr))):
        raise ValueError(f"{where} does not hold a finite float kernel array (dtype "
                         f"{arr.dtype}); {recover}")
    try:
        return TakagiSugenoFriction.from_array(arr)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(
            f"{where} does not hold a Takagi-Sugeno kernel array: {exc}; {recover}"
        ) from None


def _record_checksum(record_text: str, kernel_name: str) -> str | None:
    """The kernel checksum of a training record that names the kernel file ``kernel_name``
    (``None``: not such a record, or no checksum in it)."""
    import json

    try:
        record = json.loads(record_text)
    except ValueError:
        return None
    if not isinstance(record, dict):
        return None
    files = record.get("files")
    if not isinstance(files, dict) or files.get("kernel") != kernel_name:
        return None
    value = record.get(KERNEL_SHA256_KEY)
    return value if isinstance(value, str) else None


def load_neuro_fuzzy_friction(
    path, tanh_velocity: float | None = None, *, sha256: str | None = None
) -> TakagiSugenoFriction:
    """A neuro-fuzzy model exported by ``train/friction.py`` (its ``<name>_kernel.npy``).

    The file's SHA-256 is verified when one is available: ``sha256`` if given, else the
    ``kernel_sha256`` of the training record ``<name>.json`` next to the file when that
    record names this kernel file (records written before checksums were kept have none).

    Parameters
    ----------
    path:
        The kernel file (``.npy``).
    tanh_velocity:
        Replace the trained tanh scale ``eps_t``; ``None`` keeps it.
    sha256:
        The expected SHA-256 (hex) of the file.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        If the file is truncated or corrupted, does not hold a kernel array, or its
        checksum does not match.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no neuro-fuzzy kernel file {path}; {_REGENERATE}")
    if sha256 is not None and not isinstance(sha256, str):
        raise TypeError(f"sha256 must be a hex string or None, got {type(sha256).__name__}")
    expected = sha256
    if expected is None:
        stem = path.name[: -len("_kernel.npy")] if path.name.endswith("_kernel.npy") else None
        record = path.with_name(f"{stem}.json") if stem else None
        if record is not None and record.is_file():
            try:
                expected = _record_checksum(record.read_text(encoding="utf-8"), path.name)
            except (OSError, UnicodeDecodeError):
                expected = None
    model = _kernel_from_bytes(path.read_bytes(), str(path), expected,
                               f"{_REGENERATE} (or restore the file)")
    return model if tanh_velocity is None else model.with_tanh_velocity(tanh_velocity)


def load_shipped_neuro_fuzzy_friction(tanh_velocity: float | None = None) -> TakagiSugenoFriction:
    """The neuro-fuzzy model of the arm's default friction shipped with the package.

    It was identified on ``nmpc_gym/Arm-v0`` (training record and command in
    ``nmpc_gym/data/friction/arm_neuro_fuzzy.json``) and exported for the kernels; no
    torch needed. The kernel file is verified against the SHA-256 of the record
    (``kernel_sha256``).

    Parameters
    ----------
    tanh_velocity:
        Replace the trained tanh scale ``eps_t`` (e.g. by a controller's smoothing
        velocity); ``None`` keeps it.

    Raises
    ------
    FileNotFoundError
        If a shipped file is missing.
    ValueError
        If the kernel file is corrupted (checksum mismatch, unreadable) or the record has
        no checksum.
    """
    from importlib import resources

    folder = resources.files("nmpc_gym").joinpath("data", "friction")
    where = "nmpc_gym/data/friction"
    for key in ("kernel", "record"):
        if not folder.joinpath(SHIPPED_NEURO_FUZZY[key]).is_file():
            raise FileNotFoundError(
                f"the shipped neuro-fuzzy friction model is incomplete: "
                f"{SHIPPED_NEURO_FUZZY[key]} is missing in {where}; {_REGENERATE_SHIPPED}"
            )
    record_name = f"{where}/{SHIPPED_NEURO_FUZZY['record']}"
    try:
        text = folder.joinpath(SHIPPED_NEURO_FUZZY["record"]).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{record_name} is not readable ({exc}); {_REGENERATE_SHIPPED}") from None
    expected = _record_checksum(text, SHIPPED_NEURO_FUZZY["kernel"])
    if expected is None:
        raise ValueError(
            f"{record_name} is not the training record of {SHIPPED_NEURO_FUZZY['kernel']} "
            f"with its {KERNEL_SHA256_KEY!r} (corrupted or edited); {_REGENERATE_SHIPPED}"
        )
    raw = folder.joinpath(SHIPPED_NEURO_FUZZY["kernel"]).read_bytes()
    model = _kernel_from_bytes(raw, f"{where}/{SHIPPED_NEURO_FUZZY['kernel']}", expected,
                               _REGENERATE_SHIPPED)
    return model if tanh_velocity is None else model.with_tanh_velocity(tanh_velocity)
