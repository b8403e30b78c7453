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
- ``pack(array)`` compresses an array into independent chunks (``CHUNK_BYTES`` of the array
  each) held as uint8 tensors next to its dtype and shape, so a packed replay buffer still loads
  with ``weights_only=True``. ``unpack_into(packed, out)`` decompresses chunk by chunk straight
  into ``out`` (no second copy of the array); ``unpack(packed)`` returns a new array. Each chunk
  carries its codec's checksum: a corrupted or cut chunk is a ``CheckpointError``, never silent
  garbage. The codec is zstd when the zstandard package is installed (``.[compress]``), else the
  standard library's zlib; a zstd checkpoint read without zstandard is one line naming the extra.
"""

from __future__ import annotations

import importlib
import os
import tempfile
import zlib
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


# -- compressed arrays ----------------------------------------------------------------------------------------------

CODECS = ("zstd", "zlib")  # zstd when the zstandard package is there (the compress extra), else the stdlib's zlib
CHUNK_BYTES = 16 * 2**20
MISSING_ZSTD = 'zstd compression needs the zstandard package; install it with: pip install -e ".[compress]"'


def _zstd() -> Any:
    try:
        return importlib.import_module("zstandard")
    except ImportError:
        raise CheckpointError(MISSING_ZSTD) from None


def default_codec() -> str:
    """The codec ``pack`` uses: zstd (benchmarks/buffer_compression.py: faster and smaller) when installed."""
    try:
        importlib.import_module("zstandard")
    except ImportError:
        return "zlib"
    return "zstd"


def _compressor(codec: str, level: int | None = None) -> Any:
    """A function bytes -> compressed bytes; each result is one self-checking frame of the codec."""
    if codec == "zstd":
        return _zstd().ZstdCompressor(level=3 if level is None else level, write_checksum=True,
                                      write_content_size=True).compress
    if codec == "zlib":
        return lambda data: zlib.compress(data, 1 if level is None else level)
    raise ValueError(f"unknown codec {codec!r}; choose one of {', '.join(CODECS)}")


def _decompressor(codec: str) -> Any:
    if codec == "zstd":
        return _zstd().ZstdDecompressor().decompress
    if codec == "zlib":
        return zlib.decompress
    raise CheckpointError(f"unknown compression codec {codec!r} (a newer dqn version?)")


def _bytes_of(array: np.ndarray) -> np.ndarray:
    """The array's memory as a flat uint8 view (no copy for the C-contiguous arrays the buffers hold)."""
    return np.ascontiguousarray(array).reshape(-1).view(np.uint8)


def pack(array: np.ndarray, codec: str | None = None, level: int | None = None,
         chunk_bytes: int = CHUNK_BYTES) -> dict[str, Any]:
    """``array`` compressed in chunks: ``{"codec", "dtype", "shape", "chunks"}`` (see the module docstring)."""
    codec = codec or default_codec()
    compress = _compressor(codec, level)
    flat = _bytes_of(array)
    chunks = [torch.frombuffer(bytearray(compress(flat[i: i + chunk_bytes])), dtype=torch.uint8)
              for i in range(0, flat.size, chunk_bytes)]
    return {"codec": codec, "dtype": array.dtype.str, "shape": list(array.shape), "chunks": chunks}


def is_packed(value: Any) -> bool:
    return isinstance(value, dict) and {"codec", "dtype", "shape", "chunks"} <= set(value)


def packed_shape(packed: dict[str, Any]) -> tuple[np.dtype, tuple[int, ...]]:
    return np.dtype(packed["dtype"]), tuple(int(n) for n in packed["shape"])


def unpack(packed: dict[str, Any]) -> np.ndarray:
    """A new array holding what ``pack`` compressed (for tools that read one array of a checkpoint)."""
    dtype, shape = packed_shape(packed)
    out = np.empty(shape, dtype)
    unpack_into(packed, out)
    return out


def unpack_into(packed: dict[str, Any], out: np.ndarray) -> None:
    """Decompresses ``pack``'s chunks into ``out`` (of the dtype and shape ``pack`` saw); CheckpointError when a
    chunk is corrupt or cut short, or the chunks do not fill ``out`` exactly."""
    if packed_shape(packed) != (out.dtype, out.shape):
        raise CheckpointError(f"packed array is {packed['dtype']}{list(packed['shape'])}, expected "
                              f"{out.dtype.str}{list(out.shape)}")
    if not out.flags.c_contiguous:
        raise ValueError("unpack_into needs a C-contiguous destination")
    decompress, flat = _decompressor(packed["codec"]), _bytes_of(out)
    done = 0
    for chunk in packed["chunks"]:
        try:
            data = decompress(memoryview(chunk.numpy()))
        except Exception as err:  # each codec has its own error type
            raise CheckpointError(f"a compressed chunk is corrupt ({packed['codec']}: {err})") from None
        if done + len(data) > flat.size:
            raise CheckpointError("the compressed chunks hold more bytes than the array")
        flat[done: done + len(data)] = np.frombuffer(data, dtype=np.uint8)
        done += len(data)
    if done != flat.size:
        raise CheckpointError(f"the compressed chunks hold {done:,} of the array's {flat.size:,} bytes")
