"""Skill encoder, prototypes, Sinkhorn, swapped prediction and TCN on small tensors."""

import numpy as np
import pytest
import torch

from xskill.config import SkillParams
from xskill.models.prototypes import Prototypes, sinkhorn, swapped_prediction_loss
from xskill.models.skill_encoder import SkillEncoder, clip_offsets
from xskill.models.tcn import tcn_loss

SMALL = dict(width=32, layers=1, heads=2, ff=64, prototypes=8)


def test_clip_offsets_follow_clip_frames():
    assert clip_offsets(SkillParams(clip_len=8, clip_frames="first_last")).tolist() == [0, 7]
    assert clip_offsets(SkillParams(clip_len=5, clip_frames="all")).tolist() == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("clip_frames, frames", [("first_last", 2), ("all", 4)])
def test_encoder_maps_clips_to_width(clip_frames, frames):
    params = SkillParams(clip_len=4, clip_frames=clip_frames, **SMALL)
    encoder = SkillEncoder(params, image_size=40)
    z = encoder(torch.randn(3, frames, 3, 40, 40))
    assert z.shape == (3, 32)
    with pytest.raises(ValueError, match="frames per clip"):
        encoder(torch.randn(3, frames + 1, 3, 40, 40))


def test_encoder_output_depends_on_frame_order():
    """Positions are encoded: swapping the first and last frame changes z."""
    torch.manual_seed(0)
    encoder = SkillEncoder(SkillParams(**SMALL), image_size=40)
    clips = torch.randn(2, 2, 3, 40, 40)
    assert not torch.allclose(encoder(clips), encoder(clips.flip(1)), atol=1e-5)


@pytest.mark.parametrize("clip_input", ["frames", "frames+motion", "motion"])
def test_motion_input_sees_what_moved_during_the_clip(clip_input):
    """The same motion over two different static scenes: only the motion token alone is blind to
    the scene; with the frames too, z still sees it."""
    torch.manual_seed(0)
    encoder = SkillEncoder(SkillParams(clip_input=clip_input, **SMALL), image_size=40)
    moving = torch.zeros(1, 2, 3, 40, 40)
    moving[0, 1, :, 10:14, 10:14] = 2.0  # a square appears
    scenes = torch.randn(2, 1, 3, 40, 40)
    z = encoder(moving + scenes)  # (2 scenes, 2 frames each)
    assert torch.allclose(z[0], z[1], atol=1e-5) == (clip_input == "motion")
    assert not torch.allclose(encoder(moving), encoder(moving.flip(1)), atol=1e-5)  # the direction counts


def test_encoder_rejects_too_small_images():
    with pytest.raises(ValueError, match="too small"):
        SkillEncoder(SkillParams(**SMALL), image_size=32)


def test_prototype_rows_are_unit_norm_and_scores_are_cosines():
    torch.manual_seed(0)
    prototypes = Prototypes(16, 5)
    with torch.no_grad():
        prototypes.weight.mul_(3.0)
    prototypes.normalise_()
    assert torch.allclose(prototypes.weight.norm(dim=1), torch.ones(5), atol=1e-6)
    scores = prototypes(torch.randn(7, 16) * 100)
    assert scores.abs().max() <= 1 + 1e-6


def test_sinkhorn_marginals():
    torch.manual_seed(0)
    batch, count = 64, 8
    skew = torch.linspace(0, 1, count)  # most samples prefer the last prototypes
    scores = torch.randn(batch, count) * 0.3 + skew
    few = sinkhorn(scores, eps=0.05, iters=3)
    many = sinkhorn(scores, eps=0.05, iters=500)
    # Rows (samples) sum to 1 exactly: the last normalisation.
    assert torch.allclose(few.sum(1), torch.ones(batch), atol=1e-5)
    assert torch.allclose(many.sum(1), torch.ones(batch), atol=1e-5)
    # Columns (prototypes) converge to B/K; three iterations already balance far better than a softmax.
    assert torch.allclose(many.sum(0), torch.full((count,), batch / count), atol=1e-3)
    softmax_spread = torch.softmax(scores / 0.05, dim=1).sum(0).std()
    assert few.sum(0).std() < 0.5 * softmax_spread


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_sinkhorn_and_loss_are_finite_at_extreme_scores(dtype):
    torch.manual_seed(0)
    scores = (torch.randint(0, 2, (32, 8)) * 2 - 1).to(dtype) * 1e4
    q = sinkhorn(scores, eps=0.03, iters=3)
    assert q.dtype == torch.float32 and torch.isfinite(q).all()
    assert torch.allclose(q.sum(1), torch.ones(32), atol=1e-4)
    s1 = scores.clone().requires_grad_()
    loss = swapped_prediction_loss(s1, scores.flip(0), eps=0.03, iters=3, temperature=0.1)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(s1.grad).all()


def test_swapped_prediction_is_lower_when_views_agree():
    torch.manual_seed(0)
    scores = torch.randn(64, 8) * 3
    agree = swapped_prediction_loss(scores, scores + 0.01 * torch.randn(64, 8), 0.05, 3, 0.1)
    disagree = swapped_prediction_loss(scores, scores[torch.randperm(64)], 0.05, 3, 0.1)
    assert agree < disagree


def test_swapped_prediction_does_not_backpropagate_through_targets():
    s1 = torch.randn(16, 4, requires_grad=True)
    s2 = torch.randn(16, 4, requires_grad=True)
    q2 = sinkhorn(s2, 0.05, 3)
    swapped_prediction_loss(s1, s2, 0.05, 3, 0.1).backward()
    # d/ds1 of the s1 half = 0.5 * (softmax(s1 / T) - q2) / (T * B): no term from s1's own targets.
    expected = 0.5 * (torch.softmax(s1 / 0.1, dim=1) - q2) / (0.1 * 16)
    assert torch.allclose(s1.grad, expected.detach(), atol=1e-5)


def _smooth_scores(videos, clips, count):
    """Scores that drift slowly with time: neighbouring clips alike, distant ones different."""
    starts = torch.stack([torch.sort(torch.randperm(200)[:clips]).values for _ in range(videos)])
    phase = starts[..., None].float() / 30 + torch.arange(count) * 2 * np.pi / count
    return torch.cos(phase), starts


def test_tcn_prefers_temporally_coherent_scores():
    torch.manual_seed(0)
    scores, starts = _smooth_scores(videos=3, clips=50, count=8)
    shuffled = torch.stack([s[torch.randperm(50)] for s in scores])
    args = dict(pos_window=4, neg_window=12, negatives=16, temperature=0.1)
    coherent = tcn_loss(scores, starts, generator=torch.Generator().manual_seed(0), **args)
    incoherent = tcn_loss(shuffled, starts, generator=torch.Generator().manual_seed(0), **args)
    assert coherent < 0.5 * incoherent


def test_tcn_ignores_anchors_without_candidates_and_gives_gradients():
    # Two clips far apart: no positive for either, so the loss is zero (yet still differentiable).
    scores = torch.randn(1, 2, 4, requires_grad=True)
    loss = tcn_loss(scores, torch.tensor([[0, 100]]), 4, 12, 3, 0.1, torch.Generator().manual_seed(0))
    assert loss.item() == 0
    loss.backward()
    # Three clips: 0 and 2 are positives of each other, 50 is their negative (and has no positive).
    scores = torch.randn(1, 3, 4, requires_grad=True)
    loss = tcn_loss(scores, torch.tensor([[0, 2, 50]]), 4, 12, 3, 0.1, torch.Generator().manual_seed(0))
    loss.backward()
    assert loss.item() > 0 and scores.grad.abs().sum() > 0


def test_embodiment_adversary_trains_its_classifier_and_reverses_the_encoders_gradient():
    from xskill.train.skill_discovery import SkillModel

    torch.manual_seed(0)
    model = SkillModel(SkillParams(**SMALL, embodiment_adversary=0.5), 40)
    z = torch.randn(6, 32, requires_grad=True)
    reversed_logits = model.embodiment_logits(z)
    reversed_logits.sum().backward()
    reversed_grad, classifier_grad = z.grad.clone(), model.adversary[0].weight.grad.clone()
    z.grad = None
    model.zero_grad()
    plain = model.adversary(torch.nn.functional.normalize(z, dim=-1)).squeeze(-1)
    torch.testing.assert_close(reversed_logits, plain)
    plain.sum().backward()
    torch.testing.assert_close(reversed_grad, -0.5 * z.grad)  # the encoder is pushed the other way
    torch.testing.assert_close(classifier_grad, model.adversary[0].weight.grad)  # the classifier is not
    assert not hasattr(SkillModel(SkillParams(**SMALL), 40), "adversary")
