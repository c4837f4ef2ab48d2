"""Clip sampling and the embedding iterator, on frames whose pixels spell their own index."""

import numpy as np
import torch

from xskill.data.clips import sample_clips, sample_starts
from xskill.data.sources import ArrayFrameSource


def indexed_episode(length, size=4):
    """Frame t is filled with the value t, so a gathered clip tells which frames it holds."""
    return np.broadcast_to(
        np.arange(length, dtype=np.uint8)[:, None, None, None], (length, size, size, 3)
    ).copy()


class CountingSource(ArrayFrameSource):
    def __init__(self, episodes):
        super().__init__(episodes)
        self.calls = []

    def frames(self, episode, indices):
        self.calls.append((episode, np.asarray(indices)))
        return super().frames(episode, indices)


def test_starts_are_sorted_distinct_when_possible():
    rng = np.random.default_rng(0)
    starts = sample_starts(50, 20, rng)
    assert np.all(np.diff(starts) > 0) and starts.min() >= 0 and starts.max() < 50
    short = sample_starts(5, 20, rng)  # shorter than the count: repeats, still sorted
    assert len(short) == 20 and np.all(np.diff(short) >= 0) and set(short) <= set(range(5))


def test_sample_clips_shapes_padding_and_one_read_per_video():
    source = CountingSource([indexed_episode(30), indexed_episode(12)])
    offsets = np.array([0, 7])
    clips, starts = sample_clips(source, [1, 0], 10, offsets, np.random.default_rng(0))
    assert clips.shape == (2, 10, 2, 4, 4, 3) and clips.dtype == torch.uint8
    assert starts.shape == (2, 10)
    lengths = [12, 30]
    for v in range(2):
        first, last = clips[v, :, 0, 0, 0, 0].long(), clips[v, :, 1, 0, 0, 0].long()
        assert first.tolist() == starts[v].tolist()
        assert last.tolist() == np.minimum(starts[v].numpy() + 7, lengths[v] - 1).tolist()
    assert [episode for episode, _ in source.calls] == [1, 0]
    for _, indices in source.calls:  # each needed frame read once, in order
        assert np.all(np.diff(indices) > 0)


def test_sample_clips_all_frames():
    source = ArrayFrameSource([indexed_episode(20)])
    clips, starts = sample_clips(source, [0], 5, np.arange(4), np.random.default_rng(1))
    assert clips.shape == (1, 5, 4, 4, 4, 3)
    expected = np.minimum(starts[0].numpy()[:, None] + np.arange(4), 19)
    assert clips[0, :, :, 0, 0, 0].numpy().tolist() == expected.tolist()
