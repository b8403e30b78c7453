"""Compressed arrays in checkpoints (``dqn_core.checkpoint.pack`` / ``unpack_into``) and the replay buffers that
use them: a round trip is bit for bit for any array, a damaged file is one clear error, never garbage."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import dqn_core.checkpoint
from dqn_core.checkpoint import MISSING_ZSTD, default_codec, load_checkpoint, pack, save_checkpoint, unpack_into
from dqn_core.errors import CheckpointError
from dqn_core.replay.buffers import FrameReplayBuffer, ReplayBuffer
from tests.helpers import anonymous_bytes, needs

HAVE_ZSTD = importlib.util.find_spec("zstandard") is not None
CODECS = ["zlib", pytest.param("zstd", marks=needs("zstandard"))]
DTYPES = [np.uint8, np.bool_, np.int32, np.int64, np.float32, np.float64]


@pytest.mark.parametrize("codec", CODECS)
@settings(max_examples=60, deadline=None)
@given(array=st.sampled_from(DTYPES).flatmap(lambda dtype: hnp.arrays(dtype, hnp.array_shapes(min_dims=1, max_dims=3,
                                                                                            min_side=0, max_side=40))),
       chunk_bytes=st.integers(1, 5000))
def test_pack_then_unpack_is_bit_for_bit(codec, array, chunk_bytes):
    packed = pack(array, codec, chunk_bytes=chunk_bytes)
    assert len(packed["chunks"]) == -(-array.nbytes // chunk_bytes)
    out = np.full_like(array, 1)
    unpack_into(packed, out)
    assert out.tobytes() == array.tobytes()


@pytest.mark.parametrize("codec", CODECS)
def test_a_packed_array_survives_a_weights_only_checkpoint_and_is_smaller(tmp_path: Path, codec):
    frames = np.zeros((500, 84, 84), np.uint8)
    frames[:, 40:44, 10:12] = 236  # a mostly flat screen, as Pong's is
    save_checkpoint(tmp_path / "c.pt", {"frames": pack(frames, codec, chunk_bytes=2**20)})
    assert (tmp_path / "c.pt").stat().st_size < frames.nbytes / 20
    out = np.empty_like(frames)
    unpack_into(load_checkpoint(tmp_path / "c.pt")["frames"], out)  # load_checkpoint: weights_only=True
    assert np.array_equal(out, frames)


def damaged(packed: dict, how: str) -> dict:
    chunks = [c.clone() for c in packed["chunks"]]
    if how == "flipped bytes":
        chunks[1][len(chunks[1]) // 2: len(chunks[1]) // 2 + 8] ^= 0xFF
    elif how == "cut chunk":
        chunks[1] = chunks[1][: len(chunks[1]) // 2]
    elif how == "missing chunk":
        chunks = chunks[:-1]
    elif how == "extra chunk":
        chunks = chunks + chunks[:1]
    return {**packed, "chunks": chunks}


@pytest.mark.parametrize("codec", CODECS)
@pytest.mark.parametrize("how, message", [
    ("flipped bytes", "corrupt"), ("cut chunk", "corrupt"), ("missing chunk", "hold 3,000,000 of the array's"),
    ("extra chunk", "more bytes than the array"),
])
def test_a_damaged_packed_array_is_one_error(codec, how, message):
    rng = np.random.default_rng(0)
    array = rng.integers(0, 4, 4_000_000, dtype=np.uint8)  # four chunks of 1,000,000 bytes
    with pytest.raises(CheckpointError, match=message):
        unpack_into(damaged(pack(array, codec, chunk_bytes=1_000_000), how), np.empty_like(array))


def test_a_packed_array_of_another_shape_or_dtype_is_refused():
    packed = pack(np.zeros((10, 3), np.float32), "zlib")
    for out in (np.zeros((10, 4), np.float32), np.zeros((10, 3), np.float64)):
        with pytest.raises(CheckpointError, match=r"packed array is <f4\[10, 3\]"):
            unpack_into(packed, out)


def test_without_zstandard_buffers_pack_with_zlib_and_a_zstd_checkpoint_names_the_extra(monkeypatch):
    zstd_packed = pack(np.arange(100), "zstd") if HAVE_ZSTD else {"codec": "zstd", "dtype": "<i8", "shape": [100],
                                                                   "chunks": []}
    monkeypatch.setitem(sys.modules, "zstandard", None)  # import zstandard now raises ImportError
    assert default_codec() == "zlib"
    assert ReplayBuffer(8, (2,)).state_dict()["actions"]["codec"] == "zlib"
    with pytest.raises(CheckpointError) as refused:
        unpack_into(zstd_packed, np.empty(100, np.int64))
    assert str(refused.value) == MISSING_ZSTD and "\n" not in MISSING_ZSTD


def test_a_buffer_state_from_before_compression_still_loads():
    """Checkpoints written before ``pack`` hold plain arrays (as tensors): they load the same."""
    import torch
    rng = np.random.default_rng(1)
    buffer = ReplayBuffer(50, (3,), seed=2)
    for _ in range(70):
        truncated = bool(rng.random() < 0.1)
        buffer.add(rng.random(3), rng.random(3), int(rng.integers(4)), float(rng.random()), False, truncated)
    plain = dict(buffer.state_dict())
    for name in buffer._array_names:
        plain[name] = torch.from_numpy(getattr(buffer, name)[: buffer._used(name)].copy())
    copy = ReplayBuffer(50, (3,))
    copy.load_state_dict(plain)
    for name in buffer._array_names:
        assert np.array_equal(getattr(copy, name), getattr(buffer, name))
    assert (copy.cursor, copy.size, copy.high_water) == (buffer.cursor, buffer.size, buffer.high_water)


@pytest.mark.slow
def test_loading_a_packed_buffer_holds_no_second_copy(tmp_path: Path):
    """Chunks are memory-mapped and decompressed one at a time into the live ring."""
    buffer = FrameReplayBuffer(30_000, frame_shape=(84, 84), stack=4, seed=0)  # 212 MB of frames
    frames = np.zeros((4, 84, 84), np.uint8)
    for t in range(30_000):
        nxt = np.roll(frames, -1, axis=0)
        nxt[-1] = t % 251
        buffer.add(frames, nxt, 0, 0.0, False, False)
        frames = nxt
    save_checkpoint(tmp_path / "b.pt", {"buffer": buffer.state_dict()})
    copy = FrameReplayBuffer(30_000, frame_shape=(84, 84), stack=4)
    copy.frames[:] = 1  # touch the live ring, so its pages are counted before the load
    before = anonymous_bytes()
    copy.load_state_dict(load_checkpoint(tmp_path / "b.pt")["buffer"])
    assert anonymous_bytes() - before < 2 * dqn_core.checkpoint.CHUNK_BYTES + 20 * 2**20
    assert np.array_equal(copy.frames, buffer.frames) and np.array_equal(copy.newest_frame, buffer.newest_frame)
