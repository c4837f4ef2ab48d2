"""Episode store: one Zarr v3 group per embodiment, in diffusion_policy's replay-buffer layout.

    <store>.zarr/
      data/<key>          every episode concatenated along time (chunked along time, zstd)
      meta/episode_ends   cumulative end index of each episode
      attrs               fps, features {key: {shape, dtype}}, format version

Frames are chunked in blocks of `chunk_frames` along time (never one frame per chunk: 10x slower
to write), so a window of a few frames decompresses one or two chunks, not the whole episode.
Low-dimensional keys (a vector per frame) take LOW_DIM_CHUNK_FRAMES per chunk: in 32-frame chunks
a joint vector makes 2 KB files, thousands of them, which cost more to write than the images.
Writes go out in whole chunks from a background thread; the store is only complete after `close()`.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from zarr.codecs import ZstdCodec

FORMAT_VERSION = 1
# zstd level 1: on rendered kitchen frames it compresses 1.9x faster than level 3 (10.7k vs
# 5.8k frames/s of 128 px) for 11 % more bytes (5.5x vs 6.2x smaller than raw).
COMPRESSOR = ZstdCodec(level=1)
_CHUNK_CODEC = numcodecs.Zstd(level=COMPRESSOR.level, checksum=COMPRESSOR.checksum)  # the same frames
LOW_DIM_CHUNK_FRAMES = 4096
FLUSH_BYTES = 8 << 20
MAX_QUEUED_WRITES = 4


class EpisodeStore:
    def __init__(self, group: zarr.Group, arrays: dict[str, zarr.Array] | None = None):
        """`arrays`: the data arrays to write to (a store opened for reading has none)."""
        self.group = group
        self.writable = arrays is not None
        self.features: dict[str, dict[str, Any]] = dict(group.attrs["features"])
        self.fps: float = float(group.attrs["fps"])
        self._ends: list[int] = [int(e) for e in group["meta/episode_ends"][:]]
        self._tails: dict[str, np.ndarray] = {}  # per key: frames after the last whole chunk
        self._ready: dict[str, list[np.ndarray]] = {k: [] for k in self.features}  # whole chunks
        self._writes: deque[Future] = deque()
        self._writer: ThreadPoolExecutor | None = None
        # The Array objects create() made, not reopened ones: the write_empty_chunks setting lives
        # in the object, not in the metadata; and each knows its own length after an append.
        self._arrays = arrays or {}

    # -- creation and opening --------------------------------------------------------------
    @classmethod
    def create(
        cls, path: Path, features: dict[str, tuple[tuple[int, ...], str]], fps: float, chunk_frames: int = 32
    ) -> EpisodeStore:
        """features: key -> (per-frame shape, dtype). Fails if the store already exists."""
        group = zarr.open_group(str(path), mode="w-")
        spec, arrays = {}, {}
        for key, (shape, dtype) in features.items():
            arrays[key] = group.create_array(
                f"data/{key}",
                shape=(0, *shape),
                chunks=(chunk_frames if len(shape) > 1 else LOW_DIM_CHUNK_FRAMES, *shape),
                dtype=dtype,
                compressors=COMPRESSOR,
                # Chunk files side by side (c.0.0.0.0), not one folder per chunk (c/0/0/0/0): the
                # folders cost more syscalls to make than the compressed chunk costs to write.
                chunk_key_encoding={"name": "default", "separator": "."},
                # Zarr otherwise scans every chunk to skip all-zero ones: 4x slower appends.
                config={"write_empty_chunks": True},
            )
            spec[key] = {"shape": list(shape), "dtype": str(np.dtype(dtype))}
        group.create_array("meta/episode_ends", shape=(0,), chunks=(4096,), dtype="int64")
        group.attrs.update({"fps": float(fps), "features": spec, "format_version": FORMAT_VERSION})
        return cls(group, arrays)

    @classmethod
    def open(cls, path: Path) -> EpisodeStore:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: episode store not found")
        group = zarr.open_group(str(path), mode="r")
        if group.attrs.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: not an xskill episode store (format {group.attrs.get('format_version')})")
        return cls(group)

    # -- writing --------------------------------------------------------------------------
    def add_episode(self, arrays: dict[str, np.ndarray]) -> int:
        """Append one episode; every feature must be present with the same length.

        The arrays are compressed and written by a background thread while the caller prepares
        the next episode; they must not be modified afterwards. Errors surface here or in close().
        """
        if set(arrays) != set(self.features):
            raise ValueError(f"episode keys {sorted(arrays)} differ from the store's {sorted(self.features)}")
        lengths = {k: len(v) for k, v in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"streams of mismatched length: {lengths}")
        for key, value in arrays.items():
            expected = tuple(self.features[key]["shape"])
            if tuple(value.shape[1:]) != expected:
                raise ValueError(f"'{key}' has frame shape {tuple(value.shape[1:])}, store expects {expected}")
        for key, value in arrays.items():
            self._append(key, np.asarray(value, dtype=self.features[key]["dtype"]))
        self._ends.append((self._ends[-1] if self._ends else 0) + next(iter(lengths.values())))
        return len(self._ends) - 1

    def _append(self, key: str, value: np.ndarray) -> None:
        """Collect whole chunks straight from the episode's array (the frames after the last whole
        chunk wait for the next episode, so no chunk is ever compressed twice) and hand them to
        the writer once a key holds FLUSH_BYTES: few appends, as each one rewrites metadata."""
        chunk = self._arrays[key].chunks[0]
        tail = self._tails.pop(key, None)
        if tail is not None:
            head = np.concatenate([tail, value[: chunk - len(tail)]])
            value = value[chunk - len(tail) :]
            if len(head) < chunk:  # a very short episode: the chunk is still not full
                self._tails[key] = head
                return
            self._ready[key].append(head)
        whole = len(value) - len(value) % chunk
        if whole:
            self._ready[key].append(value[:whole])
        if whole < len(value):
            self._tails[key] = value[whole:].copy()  # a copy, so the episode's array can be freed
        if sum(block.nbytes for block in self._ready[key]) >= FLUSH_BYTES:
            self._queue_write(key)

    def _queue_write(self, key: str) -> None:
        blocks, self._ready[key] = self._ready[key], []
        if not blocks:
            return
        if self._writer is None:  # one thread: blocks are appended in order
            self._writer = ThreadPoolExecutor(1, thread_name_prefix="episode-store")
        self._writes.append(self._writer.submit(_write_blocks, self._arrays[key], blocks))
        while len(self._writes) > MAX_QUEUED_WRITES:  # bounds the frames held in memory
            self._writes.popleft().result()

    def close(self) -> None:
        if not self.writable:
            return
        try:
            for key, tail in self._tails.items():
                self._ready[key].append(tail)
            self._tails.clear()
            for key in self._ready:
                self._queue_write(key)
            while self._writes:
                self._writes.popleft().result()
        finally:
            if self._writer is not None:
                self._writer.shutdown(wait=True, cancel_futures=True)
                self._writer = None
        ends = self.group["meta/episode_ends"]
        ends.resize((len(self._ends),))
        if self._ends:
            ends[:] = np.asarray(self._ends, dtype=np.int64)

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading --------------------------------------------------------------------------
    def data(self, key: str) -> zarr.Array:
        """The array of one key, opened once: opening reads its metadata file, which cost as much
        as the 8-frame window read itself."""
        if key not in self._arrays:
            self._arrays[key] = self.group[f"data/{key}"]
        return self._arrays[key]

    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    @property
    def lengths(self) -> list[int]:
        starts = [0, *self._ends[:-1]]
        return [e - s for s, e in zip(starts, self._ends, strict=True)]

    def bounds(self, episode: int) -> tuple[int, int]:
        if not 0 <= episode < len(self._ends):
            raise IndexError(f"episode {episode} out of range (store has {len(self._ends)})")
        return (self._ends[episode - 1] if episode else 0), self._ends[episode]

    def get_episode(self, episode: int, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        start, stop = self.bounds(episode)
        return {k: self.data(k)[start:stop] for k in (keys or list(self.features))}

    def window(self, episode: int, key: str, start: int, stop: int) -> np.ndarray:
        """Frames start..stop-1 of one episode (clipped to it); reads only the chunks involved."""
        first, last = self.bounds(episode)
        return self.data(key)[first + max(start, 0) : first + min(stop, last - first)]

    def frames(self, episode: int, indices: np.ndarray, key: str = "image") -> np.ndarray:
        """Arbitrary frames of one episode (the FrameSource interface), via one contiguous read."""
        indices = np.asarray(indices)
        lo, hi = int(indices.min()), int(indices.max()) + 1
        return self.window(episode, key, lo, hi)[indices - lo]


def _write_blocks(array: zarr.Array, blocks: list[np.ndarray]) -> None:
    """Append consecutive blocks of whole chunks (only a store's last chunk may be short) with one
    resize, which rewrites the array's metadata. The chunk files are encoded and written here, by
    the Zarr v3 rules (codecs bytes + zstd, key from the array's chunk key encoding): Zarr's own
    write path passes every chunk between its threads several times, and while decode threads
    hold the GIL each hand-over waits, which made writing cost 4x compressing."""
    start = array.shape[0]
    chunk = array.chunks[0]
    if start % chunk:
        raise ValueError(f"appending at frame {start}, inside a chunk of {chunk}")
    array.resize((start + sum(len(b) for b in blocks), *array.shape[1:]))
    folder = Path(array.store_path.store.root) / array.store_path.path
    for block in blocks:
        for offset in range(0, len(block), chunk):
            piece = block[offset : offset + chunk]
            if len(piece) < chunk:  # Zarr stores an edge chunk at full size
                padding = np.full((chunk - len(piece), *piece.shape[1:]), array.fill_value, piece.dtype)
                piece = np.concatenate([piece, padding])
            key = array.metadata.encode_chunk_key(((start + offset) // chunk,) + (0,) * (piece.ndim - 1))
            (folder / key).write_bytes(_CHUNK_CODEC.encode(np.ascontiguousarray(piece, piece.dtype.newbyteorder("<"))))
        start += len(block)


class ImageSource:
    """An EpisodeStore seen through the FrameSource interface for one image key."""

    def __init__(self, store: EpisodeStore, key: str = "image"):
        self.store, self.key = store, key

    @property
    def lengths(self) -> list[int]:
        return self.store.lengths

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray:
        return self.store.frames(episode, indices, self.key)
