"""What trainers read frames from: an interface, so tests use arrays and stages use the Zarr store."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np


class FrameSource(Protocol):
    """Episodes of uint8 frames (T, H, W, 3); `frames` gathers arbitrary indices of one episode."""

    @property
    def lengths(self) -> list[int]: ...

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray: ...


class ArrayFrameSource:
    """Frames held in memory: one array per episode."""

    def __init__(self, episodes: Sequence[np.ndarray]):
        self.episodes = list(episodes)

    @property
    def lengths(self) -> list[int]:
        return [len(e) for e in self.episodes]

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray:
        return self.episodes[episode][np.asarray(indices)]


class SubsetSource:
    """Some episodes of another source (e.g. the training split), renumbered from 0."""

    def __init__(self, source: FrameSource, episodes: Sequence[int]):
        self.source, self.episodes = source, list(episodes)

    @property
    def lengths(self) -> list[int]:
        all_lengths = self.source.lengths
        return [all_lengths[e] for e in self.episodes]

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray:
        return self.source.frames(self.episodes[episode], indices)
