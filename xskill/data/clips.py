"""Clip sampling for skill discovery: which frames of which videos make up a batch.

A clip starting at frame t covers t .. t + clip_len - 1; near the end of a video it is padded
with the last frame, so every frame can start a clip (training and embedding agree on this).
Only the offsets the encoder sees are read, with one `frames()` call per video so a chunked
store reads each chunk once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from xskill.data.sources import FrameSource


def sample_starts(length: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` sorted start frames; distinct when the video has at least `count` frames."""
    starts = rng.choice(length, size=count, replace=length < count)
    return np.sort(starts)


def clip_frame_indices(starts: np.ndarray, offsets: np.ndarray, length: int) -> np.ndarray:
    """(F,) starts -> (F, T_used) frame indices, clamped to the last frame."""
    return np.minimum(starts[:, None] + offsets[None, :], length - 1)


def read_clips(source: FrameSource, episode: int, starts: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """uint8 (F, T_used, H, W, 3) for the clips of one episode starting at `starts`."""
    indices = clip_frame_indices(starts, offsets, source.lengths[episode])
    needed, where = np.unique(indices, return_inverse=True)
    frames = source.frames(episode, needed)
    return frames[where.reshape(indices.shape)]


def sample_clips(
    source: FrameSource,
    episodes: Sequence[int],
    clips_per_video: int,
    offsets: np.ndarray,
    rng: np.random.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 clips (V, F, T_used, H, W, 3) and their start frames (V, F) for the given episodes."""
    lengths = source.lengths
    starts = np.stack([sample_starts(lengths[e], clips_per_video, rng) for e in episodes])
    clips = np.stack([read_clips(source, e, s, offsets) for e, s in zip(episodes, starts, strict=True)])
    return torch.from_numpy(clips), torch.from_numpy(starts)
