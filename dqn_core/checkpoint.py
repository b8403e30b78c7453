"""Checkpoints that are safe to load and never half-written.

- ``save_checkpoint(path, state)`` writes ``state`` (nested dicts / lists of tensors, numpy arrays
  and plain numbers) with ``torch.save`` to a temporary file in the same folder, flushes it to disk
  and renames it over ``path``. A crash or a full disk mid-write leaves the previous file intact.
  Numpy arrays are stored as tensors (sharing memory, no copy), so nothing needs pickle.
- ``load_checkpoint(path)`` loads with ``torch.load(weights_only=True)`` (no arbitrary code) and
  raises ``CheckpointError`` with one line naming the file when it is missing, truncated or corrupt.
  Tensors land on the CPU whatever device saved them (callers move them), and the file is
  memory-mapped (``mmap=True``): a saved replay buffer is read from the file when it is copied into
  the live buffer, never held twice in memory.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dqn_core.errors import CheckpointError


def _tensors(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value)
    if isinstance(value, dict):
        return {k: _tensors(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_tensors(v) for v in value)
    return value


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise CheckpointError(f"cannot write checkpoint in {path.parent}: {err.strerror or err}") from None
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual permissions
        with os.fdopen(fd, "wb") as f:
            torch.save(_tensors(state), f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, (OSError, RuntimeError)):
            raise CheckpointError(f"failed to write checkpoint {path}: {err}; the previous file is unchanged") from None
        raise
    return path


def _reason(err: Exception) -> str:
    """The informative part of torch.load's error, without its advice to turn weights_only off."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    unpickler = [line for line in lines if "WeightsUnpickler error" in line]
    if unpickler:
        return unpickler[0].split("WeightsUnpickler error:", 1)[1].strip().rstrip(".")
    if lines and "weights_only" not in lines[0]:
        return lines[0]
    return type(err).__name__


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # truncated zip, bad magic, disallowed pickle global, ...
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated, corrupt, or not a checkpoint): "
                              f"{_reason(err)}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} does not hold a dict of state")
    return state
