"""Skill discovery: train the skill encoder + prototypes on videos of several embodiments.

One iteration is one pass over every video. Each optimisation batch holds `batch_videos` videos
of ONE embodiment, and batches alternate between embodiments: Sinkhorn's equal-partition
constraint then applies within each embodiment, which forces both onto the same prototypes.
Every sampled clip is augmented twice; loss = swav_coef * swapped prediction + tcn_coef * TCN.
With `embodiment_adversary`, a small classifier learns to tell the embodiment from z while the
encoder gets its gradient reversed (times that weight): z is pushed to carry nothing that says
which embodiment it came from (domain-adversarial training). On the kitchen, at weight 1, it held
both losses at their chance levels for 200 steps (docs/lab/skill-lab.md).

Curves carry the chance level of both losses (a uniform assignment scores ln K; a TCN that cannot
tell its positive from `tcn_negatives` negatives scores ln(1 + negatives)), and with `eval_every`
the caller's `check(model)` (alignment metrics on labelled frames) joins them every that many steps.

The run checkpoints to `workdir/checkpoint.pt` and resumes from it, so a killed run continues
its curve. Batches and clips are drawn from generators seeded by (seed, iteration, step), and the
torch RNG states are checkpointed, so a resumed run repeats exactly what an uninterrupted one does.

Run in a process group (train/distributed.py), every rank samples and augments the whole batch,
then encodes only its share of the videos; the batch mean of z and Sinkhorn's column sums are
all-reduced, so the ranks take the one-process steps. Rank 0 checks, reports and saves.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from xskill.config import AugmentParams, SkillParams
from xskill.data.augment import ClipAugmenter, center_crop_normalise
from xskill.data.clips import read_clips, sample_clips
from xskill.data.sources import FrameSource
from xskill.models.prototypes import Prototypes, swapped_prediction_loss
from xskill.models.skill_encoder import SkillEncoder, clip_offsets
from xskill.models.tcn import tcn_loss
from xskill.train.checkpoint import GeneratorState, GlobalRngState, TrainingCheckpoint, load_checkpoint
from xskill.train.curves import CurveLog, Progress
from xskill.train.distributed import Ranks, current_ranks

EMBODIMENT_NAMES = ("human", "robot")
Z_MEAN_MOMENTUM = 0.05  # running mean of z per embodiment: ~20 batches of memory
BatchMean = Callable[[torch.Tensor], torch.Tensor]  # (rows, width) -> the batch's (width,) mean


class _ReverseGradient(torch.autograd.Function):
    """Identity forward; backward multiplies the gradient by -scale."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return -ctx.scale * grad, None


class SkillModel(nn.Module):
    """Skill encoder + prototype layer: clips of one embodiment -> (z, prototype scores).

    With `center_per_embodiment`, z is taken relative to its embodiment's mean (the batch's in
    training, every batch holding one embodiment; a running mean when embedding), so an offset
    that only says "robot" or "human" cannot decide the prototype.
    """

    def __init__(self, params: SkillParams, image_size: int):
        super().__init__()
        self.encoder = SkillEncoder(params, image_size)
        self.prototypes = Prototypes(params.width, params.prototypes)
        self.centred = params.center_per_embodiment
        self.register_buffer("z_mean", torch.zeros(len(EMBODIMENT_NAMES), params.width))
        self.adversary_weight = params.embodiment_adversary
        if self.adversary_weight:
            self.adversary = nn.Sequential(nn.Linear(params.width, params.width), nn.ReLU(), nn.Linear(params.width, 1))

    def embodiment_logits(self, z: torch.Tensor) -> torch.Tensor:
        """The adversary's (rows,) logit that z is a robot's; the gradient reaching z is reversed."""
        return self.adversary(_ReverseGradient.apply(F.normalize(z, dim=-1), self.adversary_weight)).squeeze(-1)

    def embed(self, clips: torch.Tensor, embodiment: str, batch_mean: BatchMean | None = None) -> torch.Tensor:
        """batch_mean: how training takes the batch's mean of z (data-parallel: over every rank's
        rows, see Ranks.batch_mean); the mean of these rows without it."""
        z = self.encoder(clips)
        if not self.centred:
            return z
        index = EMBODIMENT_NAMES.index(embodiment)
        if not self.training:
            return z - self.z_mean[index]
        mean = z.mean(0) if batch_mean is None else batch_mean(z)
        with torch.no_grad():
            self.z_mean[index].lerp_(mean.detach(), Z_MEAN_MOMENTUM)
        return z - mean

    def forward(self, clips: torch.Tensor, embodiment: str, batch_mean: BatchMean | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.embed(clips, embodiment, batch_mean)
        return z, self.prototypes(z)


# An alignment check of the skill model during training -> {metric: value}.
SkillCheck = Callable[["SkillModel"], dict[str, float]]


def chance_levels(params: SkillParams) -> dict[str, float]:
    """What each loss scores when nothing is learnt: swapped prediction with uniform
    assignments (ln K) and TCN with an anchor that cannot rank its positive (ln(1 + negatives))."""
    return {"swav_chance": math.log(params.prototypes), "tcn_chance": math.log(1 + params.tcn_negatives)}


def batch_schedule(
    video_counts: dict[str, int], batch_videos: int, rng: np.random.Generator
) -> list[tuple[str, np.ndarray]]:
    """One iteration's batches: shuffled videos of one embodiment each, embodiments alternating."""
    batches = {}
    for name, count in video_counts.items():
        order = rng.permutation(count)
        batches[name] = [order[i : i + batch_videos] for i in range(0, count, batch_videos)]
    rounds = max(len(b) for b in batches.values())
    return [(name, b[i]) for i in range(rounds) for name, b in batches.items() if i < len(b)]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def train_skill_model(
    sources: dict[str, FrameSource],
    params: SkillParams,
    augment: AugmentParams,
    workdir: Path,
    device: torch.device,
    seed: int,
    progress: Progress | None = None,
    check: SkillCheck | None = None,
) -> tuple[SkillModel, CurveLog]:
    """Train (or resume, or just reload when finished) a skill model; `progress(step, total, row)`.

    Curve rows: step, iteration, embodiment, loss, swav, tcn (and adversary, with one), their chance levels, data_s
    (sampling + augmentation), step_s (whole step), clips_per_s, train_s (training seconds so
    far), and every `eval_every` steps the check's metrics (`align_<metric>`).
    """
    checkpoint_path = Path(workdir) / "checkpoint.pt"
    video_counts = {name: len(source.lengths) for name, source in sources.items()}
    run_identity = {
        "params": params.model_dump(),
        "seed": seed,
        "videos": video_counts,
        "image_size": augment.crop,
    }

    torch.manual_seed(seed)
    model = SkillModel(params, augment.crop).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=params.lr)
    augmenter = ClipAugmenter(augment).to(device)
    tcn_generator = torch.Generator().manual_seed(seed)
    offsets = clip_offsets(params)
    # The number of batches does not depend on the shuffle.
    steps_per_iteration = len(batch_schedule(video_counts, params.batch_videos, np.random.default_rng(0)))
    total_steps = params.iterations * steps_per_iteration
    chance = chance_levels(params)
    checkpoint = TrainingCheckpoint(checkpoint_path, run_identity, {
        "model": model, "optimizer": optimizer, "torch_rng": GlobalRngState(device),
        "tcn_rng": GeneratorState(tcn_generator),
    })
    ranks = current_ranks()
    step, rows = checkpoint.resume()
    curves = CurveLog(rows)
    train_seconds = float(curves.rows[-1]["train_s"]) if curves.rows else 0.0
    if check is not None and ranks.main and params.eval_every and step == 0:
        curves.add(0, iteration=0, **{f"align_{k}": v for k, v in check(model).items()})  # the untrained start

    model.train()
    for iteration in range(step // steps_per_iteration, params.iterations):
        schedule = batch_schedule(video_counts, params.batch_videos, np.random.default_rng([seed, iteration]))
        frozen = iteration < params.freeze_prototypes_iters
        for embodiment, episodes in schedule[step - iteration * steps_per_iteration :]:
            started = time.perf_counter()
            rng = np.random.default_rng([seed, iteration, step])
            clips, starts = sample_clips(sources[embodiment], episodes, params.frames_per_video, offsets, rng)
            clips = clips.to(device).flatten(0, 1)
            # One kornia call for both views: each copy of a clip gets its own augmentation draw.
            views = augmenter(torch.cat([clips, clips]))
            _sync(device)
            data_seconds = time.perf_counter() - started

            optimizer.zero_grad(set_to_none=True)
            loss, swav, tcn, adversary = ranks.backward(
                functools.partial(skill_loss, model, views, embodiment, starts, params, tcn_generator, ranks),
                len(episodes), model.parameters(), terms=4)
            for group in optimizer.param_groups:  # a function of the step alone, so resume needs no state
                group["lr"] = params.lr * min(1.0, (step + 1) / params.warmup_steps) if params.warmup_steps else params.lr
            if frozen:
                model.prototypes.weight.grad = None  # Adam skips a parameter without a gradient
            optimizer.step()
            if not frozen:
                model.prototypes.normalise_()  # every forward (and the saved model) sees unit rows
            step += 1

            step_seconds = time.perf_counter() - started
            train_seconds += step_seconds
            aligned = {}
            if check is not None and ranks.main and params.eval_every and (step % params.eval_every == 0 or step == total_steps):
                aligned = {f"align_{k}": v for k, v in check(model).items()}
                model.train()
            curves.add(
                step,
                iteration=iteration,
                embodiment=embodiment,
                loss=loss,
                swav=swav,
                tcn=tcn,
                **({"adversary": adversary} if model.adversary_weight else {}),
                **chance,
                data_s=data_seconds,
                step_s=step_seconds,
                clips_per_s=len(clips) / step_seconds,
                train_s=train_seconds,
                **aligned,
            )
            if step % params.checkpoint_every == 0 or step % steps_per_iteration == 0:
                checkpoint.save(step, curves.state())
            if progress is not None and ranks.main:
                progress(step, total_steps, curves.rows[-1])
    return model, curves


def skill_loss(model: SkillModel, views: torch.Tensor, embodiment: str, starts: np.ndarray, params: SkillParams,
               tcn_generator: torch.Generator, ranks: Ranks, videos: slice) -> torch.Tensor:
    """[loss, swav, tcn, adversary] of one batch, as this rank's part for its `videos` (one
    process: all); adversary is the embodiment classifier's cross-entropy (0 without one).

    views: both augmented views of the whole batch's clips, video-major within each view; starts
    (V, F) their start frames. The batch mean of z, Sinkhorn's column sums, the TCN draws and the
    losses' denominators are the whole batch's, so the ranks' parts sum to the one-process terms.
    """
    per_view, clips = len(views) // 2, params.frames_per_video
    rows = slice(videos.start * clips, videos.stop * clips)
    mine = torch.cat([views[rows], views[per_view:][rows]])
    z, scores = model(mine, embodiment, ranks.batch_mean(len(views)))
    scores_1, scores_2 = scores[: len(scores) // 2], scores[len(scores) // 2 :]  # (split fails on no rows)
    gather = ranks.gather_cat if ranks.world > 1 else None
    swav = swapped_prediction_loss(scores_1, scores_2, params.sinkhorn_eps, params.sinkhorn_iters, params.temperature,
                                   gather)
    tcn = 0.5 * sum(
        tcn_loss(view_scores.unflatten(0, (-1, clips)), starts, params.tcn_pos_window, params.tcn_neg_window,
                 params.tcn_negatives, params.tcn_temperature, tcn_generator, videos)
        for view_scores in (scores_1, scores_2)
    )
    loss = params.swav_coef * swav + params.tcn_coef * tcn
    adversary = torch.zeros((), device=loss.device)
    if model.adversary_weight:
        logits = model.embodiment_logits(z)
        target = torch.full_like(logits, float(embodiment == "robot"))
        adversary = F.binary_cross_entropy_with_logits(logits, target, reduction="sum") / len(views)
    return torch.stack([loss + adversary, swav, tcn, adversary])


def load_skill_model(checkpoint_path: Path, device: torch.device) -> SkillModel:
    """The trained model from a training checkpoint, in eval mode."""
    state = load_checkpoint(checkpoint_path)
    model = SkillModel(SkillParams(**state["config"]["params"]), state["config"]["image_size"])
    model.load_state_dict(state["model"])
    return model.to(device).eval()


@torch.no_grad()
def embed_starts(
    model: SkillModel,
    source: FrameSource,
    episode: int,
    starts: np.ndarray,
    params: SkillParams,
    augment: AugmentParams,
    device: torch.device,
    embodiment: str,
) -> np.ndarray:
    """z (float32, (len(starts), width)) of the clips of one episode of `embodiment` starting at
    `starts`, centre crop, `embed_batch` clips per forward pass."""
    was_training = model.training
    model.eval()
    offsets = clip_offsets(params)
    parts = []
    for first in range(0, len(starts), params.embed_batch):
        clips = torch.from_numpy(read_clips(source, episode, starts[first : first + params.embed_batch], offsets))
        parts.append(model.embed(center_crop_normalise(clips.to(device), augment.crop), embodiment).float().cpu().numpy())
    model.train(was_training)
    return np.concatenate(parts) if parts else np.zeros((0, params.width), np.float32)


def embed_source(
    model: SkillModel, source: FrameSource, params: SkillParams, augment: AugmentParams, device: torch.device,
    embodiment: str,
) -> list[np.ndarray]:
    """z_t (float32, (T, width)) for every frame t of every episode: the clip starting at t, centre crop."""
    return [
        embed_starts(model, source, episode, np.arange(length), params, augment, device, embodiment)
        for episode, length in enumerate(source.lengths)
    ]


@torch.no_grad()
def prototype_probabilities(model: SkillModel, z: np.ndarray, temperature: float) -> np.ndarray:
    """(T, width) skill vectors -> (T, K) softmax(prototype scores / temperature)."""
    device = model.prototypes.weight.device
    scores = model.prototypes(torch.as_tensor(z, dtype=torch.float32, device=device))
    return torch.softmax(scores / temperature, dim=-1).cpu().numpy()
