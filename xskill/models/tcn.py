"""Time-contrastive (TCN) loss: clips close in time should score alike, clips far apart should not.

Works on the clips sampled from each video in a batch: every clip is an anchor, its positive is
another clip of the same video starting within +-pos_window frames, its negatives are clips
starting more than neg_window frames away (drawn with replacement). As in the authors' code the
similarity is the dot product of the unnormalised prototype score vectors.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def tcn_loss(
    scores: torch.Tensor,
    frame_index: torch.Tensor,
    pos_window: int,
    neg_window: int,
    negatives: int,
    temperature: float,
    generator: torch.Generator,
    videos: slice = slice(None),
) -> torch.Tensor:
    """scores (V, F, K) for F clips of each of V videos, frame_index (V, F) their start frames.

    The positive and negatives are drawn on frame_index's device with `generator` (which must
    live there). Anchors without any positive or negative candidate are left out of the mean.
    With `videos`, frame_index is a whole batch's and scores are only those videos' (a
    data-parallel rank's share): the draws are still the batch's, and the result is this share's
    part of the batch's loss (the parts sum to it).
    """
    frame_index = torch.as_tensor(frame_index)
    all_videos, clips = frame_index.shape
    gap = (frame_index[:, :, None] - frame_index[:, None, :]).abs()  # (V, F, F)
    not_self = ~torch.eye(clips, dtype=torch.bool, device=gap.device)
    is_positive = (gap <= pos_window) & not_self
    is_negative = gap > neg_window
    usable = is_positive.any(-1) & is_negative.any(-1)  # (V, F)

    # multinomial needs a non-zero row; unusable anchors get a dummy row and are masked out below.
    def draw(candidates: torch.Tensor, count: int) -> torch.Tensor:
        weights = (candidates | ~candidates.any(-1, keepdim=True)).flatten(0, 1).float()
        picks = torch.multinomial(weights, count, replacement=True, generator=generator)
        return picks.view(all_videos, clips, count)[videos].to(scores.device)

    positive = draw(is_positive, 1)  # (V, F, 1)
    negative = draw(is_negative, negatives)  # (V, F, N)
    video = torch.arange(len(scores), device=scores.device)[:, None, None]
    others = scores[video, torch.cat([positive, negative], dim=-1)]  # (V, F, 1 + N, K)
    logits = torch.einsum("vfk,vfnk->vfn", scores, others).float() / temperature
    target = torch.zeros(len(scores) * clips, dtype=torch.long, device=scores.device)
    per_anchor = F.cross_entropy(logits.flatten(0, 1), target, reduction="none")
    anchors = usable.sum().clamp(min=1)  # the whole batch's
    return (per_anchor * usable[videos].flatten().to(scores.device)).sum() / anchors.to(scores.device)
