"""Compressed replay-buffer checkpoints on a real Pong buffer: which codec, how large, how long, how much memory.

    python benchmarks/buffer_compression.py                         # 1M transitions (7.1 GB of frames)
    python benchmarks/buffer_compression.py --capacity 100000       # a tenth, for a quick look

Fills a ``FrameReplayBuffer`` to capacity with uniformly random play on PongNoFrameskip-v4 (the standard
Atari wrappers of ``make_atari_env``, frame stack 4), then:

1. zlib, lz4 and zstd at the levels in ``--levels`` on the arrays a checkpoint holds (the written rows,
   ``CHUNK_BYTES`` chunks, one thread): compressed bytes and the seconds to compress and to decompress
   all of it (lz4 needs the lz4 package, a measurement only: ``pip install lz4``);
2. with the codec ``save_buffer`` uses (``default_codec()``): ``save_checkpoint`` of the buffer's ``state_dict()``
   (the pause a checkpoint causes in the training loop, almost all of it), the file's size, the peak
   memory the write adds above the filled buffer (VmHWM, reset before), ``load_checkpoint`` plus
   ``load_state_dict`` into the same buffer after zeroing it, and a check that every array came back
   bit for bit (BLAKE2 digests taken before).

Writes ``benchmarks/results/buffer_compression[_<capacity>].json`` with the machine's description.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from dqn_core.checkpoint import (
    CHUNK_BYTES,
    _bytes_of,
    _compressor,
    _decompressor,
    default_codec,
    load_checkpoint,
    save_checkpoint,
)
from dqn_core.envs.atari import make_atari_env
from dqn_core.replay.buffers import FrameReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402


@dataclass
class Args:
    capacity: int = 1_000_000
    """transitions in the buffer, all of them written (in [1000, 10000000])"""
    levels: list[str] = field(default_factory=lambda: ["zlib:1", "zlib:6", "lz4:0", "zstd:1", "zstd:3"])
    """codec:level pairs to compare"""
    seed: int = 0
    """seed of the env and of the random actions"""
    folder: str = ""
    """where the checkpoint is written (default: a temporary folder, removed afterwards)"""
    output: str = ""
    """results file (default: benchmarks/results/buffer_compression[_<capacity>].json)"""


def fill(capacity: int, seed: int) -> tuple[FrameReplayBuffer, float, int]:
    env = make_atari_env("PongNoFrameskip-v4", seed=seed)
    rng = np.random.default_rng(seed)
    buffer = FrameReplayBuffer(capacity, seed=seed)
    obs, _ = env.reset(seed=seed)
    start, episodes = time.perf_counter(), 0
    for _ in range(capacity):
        action = int(rng.integers(env.action_space.n))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, next_obs, action, float(reward), terminated, truncated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            episodes += 1
    return buffer, time.perf_counter() - start, episodes


def peak_rss_reset() -> None:
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current resident size


def status_kb(key: str) -> int:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith(key + ":"))
    return int(line.split()[1])


def written(buffer: FrameReplayBuffer) -> dict[str, np.ndarray]:
    """The arrays a checkpoint holds, uncompressed: the written rows of each (views, no copy)."""
    return {name: getattr(buffer, name)[: buffer._used(name)] for name in buffer._array_names}


def digests(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    return {name: hashlib.blake2b(_bytes_of(value)).hexdigest() for name, value in arrays.items()}


def codecs(codec: str, level: int):
    if codec == "lz4":
        import lz4.frame
        return (lambda data: lz4.frame.compress(data, compression_level=level, content_checksum=True),
                lz4.frame.decompress)
    return _compressor(codec, level), _decompressor(codec)


def codec_row(arrays: dict[str, np.ndarray], spec: str) -> dict:
    codec, level = spec.split(":")
    compress, decompress = codecs(codec, int(level))
    raw = packed = 0
    t_compress = t_decompress = 0.0
    for array in arrays.values():
        flat = _bytes_of(array)
        for i in range(0, flat.size, CHUNK_BYTES):
            piece = flat[i: i + CHUNK_BYTES]
            t0 = time.perf_counter()
            out = compress(piece)
            t1 = time.perf_counter()
            back = decompress(out)
            t2 = time.perf_counter()
            assert len(back) == piece.size
            raw, packed = raw + piece.size, packed + len(out)
            t_compress, t_decompress = t_compress + t1 - t0, t_decompress + t2 - t1
    return {"codec": codec, "level": int(level), "raw_bytes": raw, "compressed_bytes": packed,
            "ratio": raw / packed, "compress_s": t_compress, "decompress_s": t_decompress,
            "compress_mb_per_s": raw / 2**20 / t_compress, "decompress_mb_per_s": raw / 2**20 / t_decompress}


def main(args: Args) -> None:
    buffer, fill_s, episodes = fill(args.capacity, args.seed)
    print(f"filled {args.capacity:,} transitions ({episodes} games) in {fill_s:.0f} s; "
          f"{buffer.nbytes / 2**30:.2f} GiB", flush=True)
    arrays = written(buffer)
    rows = []
    for spec in args.levels:
        rows.append(codec_row(arrays, spec))
        r = rows[-1]
        print(f"{spec:>7}: {r['compressed_bytes'] / 2**20:8.1f} MiB (x{r['ratio']:.1f}), "
              f"compress {r['compress_s']:.1f} s, "
              f"decompress {r['decompress_s']:.1f} s", flush=True)
    before = digests(arrays)
    del arrays

    with tempfile.TemporaryDirectory(dir=args.folder or None) as folder:
        path = Path(folder) / "buffer.pt"
        rss = status_kb("VmRSS")
        peak_rss_reset()
        t0 = time.perf_counter()
        save_checkpoint(path, {"parts": {"buffer": buffer.state_dict()}})
        write_s = time.perf_counter() - t0
        write_extra = (status_kb("VmHWM") - rss) * 1024
        size = path.stat().st_size
        print(f"{default_codec()}: checkpoint {size / 2**20:.1f} MiB written in {write_s:.1f} s, "
              f"{write_extra / 2**20:.0f} MiB above the filled buffer", flush=True)
        for name in buffer._array_names:
            getattr(buffer, name)[:] = 0
        rss = status_kb("VmRSS")
        peak_rss_reset()
        t0 = time.perf_counter()
        buffer.load_state_dict(load_checkpoint(path)["parts"]["buffer"])
        load_s = time.perf_counter() - t0
        load_extra = (status_kb("VmHWM") - rss) * 1024
    same = digests(written(buffer)) == before
    print(f"loaded in {load_s:.1f} s, {load_extra / 2**20:.0f} MiB above the buffer; bit for bit: {same}")
    assert same, "the loaded buffer differs from the saved one"
    result = {
        "machine": machine(), "command": "python benchmarks/buffer_compression.py " + " ".join(sys.argv[1:]),
        "capacity": args.capacity, "games": episodes, "policy": "uniformly random actions", "fill_s": fill_s,
        "buffer_bytes": buffer.nbytes, "chunk_bytes": CHUNK_BYTES, "codecs": rows,
        "checkpoint": {"codec": default_codec(), "file_bytes": size, "write_s": write_s,
                       "write_extra_bytes": write_extra,
                       "load_s": load_s, "load_extra_bytes": load_extra, "bit_for_bit": same},
    }
    suffix = "" if args.capacity == 1_000_000 else f"_{args.capacity}"
    out = Path(args.output or Path(__file__).parent / "results" / f"buffer_compression{suffix}.json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
