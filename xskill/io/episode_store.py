"""Episode store: one Zarr v3 group per embodiment, in diffusion_policy's replay-buffer layout.

    <store>.zarr/
      data/<key>          every episode concatenated along time (chunked along time, zstd)
      meta/episode_ends   cumulative end index of each episode
      attrs               fps, features {key: {shape, dtype}}, format version

Frames are chunked in blocks of `chunk_frames` along time (never one frame per chunk: 10x slower
to write), so a window of a few frames decompresses one or two chunks, not the whole episode.
Writes are buffered to whole chunks; the store is only complete after `close()`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

FORMAT_VERSION = 1
FLUSH_BYTES = 64 << 20


class EpisodeStore:
    def __init__(self, group: zarr.Group, writable: bool):
        self.group = group
        self.writable = writable
        self.features: dict[str, dict[str, Any]] = dict(group.attrs["features"])
        self.fps: float = float(group.attrs["fps"])
        self._ends: list[int] = [int(e) for e in group["meta/episode_ends"][:]]
        self._pending: dict[str, list[np.ndarray]] = {k: [] for k in self.features}

    # -- creation and opening --------------------------------------------------------------
    @classmethod
    def create(
        cls, path: Path, features: dict[str, tuple[tuple[int, ...], str]], fps: float, chunk_frames: int = 32
    ) -> EpisodeStore:
        """features: key -> (per-frame shape, dtype). Fails if the store already exists."""
        group = zarr.open_group(str(path), mode="w-")
        spec = {}
        for key, (shape, dtype) in features.items():
            group.create_array(
                f"data/{key}",
                shape=(0, *shape),
                chunks=(chunk_frames, *shape),
                dtype=dtype,
                compressors=ZstdCodec(level=3),
            )
            spec[key] = {"shape": list(shape), "dtype": str(np.dtype(dtype))}
        group.create_array("meta/episode_ends", shape=(0,), chunks=(4096,), dtype="int64")
        group.attrs.update({"fps": float(fps), "features": spec, "format_version": FORMAT_VERSION})
        return cls(group, writable=True)

    @classmethod
    def open(cls, path: Path) -> EpisodeStore:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: episode store not found")
        group = zarr.open_group(str(path), mode="r")
        if group.attrs.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: not an xskill episode store (format {group.attrs.get('format_version')})")
        return cls(group, writable=False)

    # -- writing --------------------------------------------------------------------------
    def add_episode(self, arrays: dict[str, np.ndarray]) -> int:
        """Append one episode; every feature must be present with the same length."""
        if set(arrays) != set(self.features):
            raise ValueError(f"episode keys {sorted(arrays)} differ from the store's {sorted(self.features)}")
        lengths = {k: len(v) for k, v in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"streams of mismatched length: {lengths}")
        for key, value in arrays.items():
            expected = tuple(self.features[key]["shape"])
            if tuple(value.shape[1:]) != expected:
                raise ValueError(f"'{key}' has frame shape {tuple(value.shape[1:])}, store expects {expected}")
            self._pending[key].append(np.asarray(value, dtype=self.features[key]["dtype"]))
        self._ends.append((self._ends[-1] if self._ends else 0) + next(iter(lengths.values())))
        self._flush(final=False)
        return len(self._ends) - 1

    def _flush(self, final: bool) -> None:
        """Write buffered frames in blocks of whole chunks once a key holds FLUSH_BYTES (or at
        close): few large appends, and no chunk is ever compressed twice."""
        for key, parts in self._pending.items():
            pending = sum(p.nbytes for p in parts)
            if not parts or (not final and pending < FLUSH_BYTES):
                continue
            block = np.concatenate(parts) if len(parts) > 1 else parts[0]
            arr = self.group[f"data/{key}"]
            keep = 0 if final else min((arr.shape[0] + len(block)) % arr.chunks[0], len(block))
            if len(block) > keep:
                arr.append(block[: len(block) - keep])
            self._pending[key] = [block[len(block) - keep :]] if keep else []

    def close(self) -> None:
        if self.writable:
            self._flush(final=True)
            ends = self.group["meta/episode_ends"]
            ends.resize((len(self._ends),))
            if self._ends:
                ends[:] = np.asarray(self._ends, dtype=np.int64)

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading --------------------------------------------------------------------------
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
        return {k: self.group[f"data/{k}"][start:stop] for k in (keys or list(self.features))}

    def window(self, episode: int, key: str, start: int, stop: int) -> np.ndarray:
        """Frames start..stop-1 of one episode (clipped to it); reads only the chunks involved."""
        first, last = self.bounds(episode)
        return self.group[f"data/{key}"][first + max(start, 0) : first + min(stop, last - first)]

    def frames(self, episode: int, indices: np.ndarray, key: str = "image") -> np.ndarray:
        """Arbitrary frames of one episode (the FrameSource interface), via one contiguous read."""
        indices = np.asarray(indices)
        lo, hi = int(indices.min()), int(indices.max()) + 1
        return self.window(episode, key, lo, hi)[indices - lo]


class ImageSource:
    """An EpisodeStore seen through the FrameSource interface for one image key."""

    def __init__(self, store: EpisodeStore, key: str = "image"):
        self.store, self.key = store, key

    @property
    def lengths(self) -> list[int]:
        return self.store.lengths

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray:
        return self.store.frames(episode, indices, self.key)
