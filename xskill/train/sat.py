"""Training loop of the Skill Alignment Transformer, and its held-out evaluation.

SAT learns to read "which skill now" off a demo's skill list and the robot's state: MSE between
its prediction and the demo's own z_t. The skill tokens are re-drawn every epoch (the authors drew
them once per episode, so SAT saw a single subset of each demo). The paper's lists are the robot
demo's own; with `imagined_share` a share of the demos read, each epoch, their list retold from
the human training videos (`xskill.data.imagined_lists`), so SAT also learns to read the other
embodiment's z; with several `imagined_speeds`, each retold list is drawn from the videos played
at one of them, as a faster prompt would show them; with `imagined_candidates` > 1 each epoch
tells it again from other human videos. With `list_speeds` and `list_dropout` each epoch's lists
are replayed at random speeds and thinned, as a prompt played faster (or shown by a slower
demonstrator) gives them. With `memory` each state also carries the joints of some steps back,
which a rollout keeps from its own past replannings; with `skill_memory` the z of the robot's own
clips that ended some steps back. Whole episodes are held out, because frames of one episode are
near-duplicates: a frame-level split would measure memorisation. Checkpoint and resume work as
in the policy loop.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from xskill.config import SatParams
from xskill.data.imagined_lists import drawn_list, imagined_lists
from xskill.data.windows import (
    Episode,
    SkillAlignmentSamples,
    add_observation_noise,
    shuffled_batches,
    to_torch,
)
from xskill.models.sat import SkillAlignmentTransformer, memory_key
from xskill.train.checkpoint import GeneratorState, TrainingCheckpoint, load_checkpoint, save_checkpoint
from xskill.train.curves import CurveLog, Progress
from xskill.train.distributed import current_ranks

CHECKPOINT_NAME = "checkpoint.pt"
EVAL_BATCH = 256


def split_episodes(count: int, holdout_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) episode indices; at least one held out when the fraction asks for any and
    at least one left to train on."""
    order = np.random.default_rng(seed).permutation(count)
    held = min(max(round(holdout_fraction * count), 1 if holdout_fraction > 0 else 0), count - 1)
    return np.sort(order[held:]), np.sort(order[:held])


def train_sat(
    episodes: Sequence[Episode],
    params: SatParams,
    workdir: Path,
    device: torch.device | str,
    seed: int,
    progress: Progress | None = None,
    *,
    prototypes: np.ndarray | None = None,
    human_lists: Mapping[float, Sequence[np.ndarray]] | None = None,
    frame_encoder: Mapping[str, torch.Tensor] | None = None,
    clip_encoder: Mapping[str, Any] | None = None,
) -> tuple[SkillAlignmentTransformer, CurveLog, dict[str, float]]:
    """episodes: {"obs", "z"} per robot episode (actions unused), in index order. prototypes
    (K, D), optional: adds the held-out share of predictions whose nearest prototype is the
    target's. human_lists: at each of params.imagined_speeds, the human training videos' z lists in
    index order as that speed shows them, which imagined lists are retold from (needed when
    params.imagined_share > 0). frame_encoder: the trained skill encoder's frame CNN weights, which
    image_encoder 'skill' reads the camera through (frozen). clip_encoder, needed with
    params.skill_memory: the trained skill encoder SAT carries to embed a rollout's own clips,
    {"config": SkillAlignmentTransformer's clip_encoder settings, "state": its weights, "z_mean":
    the robot's centring}."""
    device = torch.device(device)
    checkpoint_path = Path(workdir) / CHECKPOINT_NAME
    torch.manual_seed(seed)  # weight initialisation

    train_ids, held_ids = split_episodes(len(episodes), params.holdout_fraction, seed)
    if params.skill_memory and clip_encoder is None:
        raise ValueError("sat.skill_memory needs the trained skill encoder (clip_encoder)")
    clip_config = clip_encoder["config"] if params.skill_memory else None
    clip_steps = clip_config["clip_steps"] if clip_config else 0
    train_set = SkillAlignmentSamples.for_sat([episodes[i] for i in train_ids], params, clip_steps)
    retold = None  # per imagined speed, the training demos' retold lists
    if params.imagined_share > 0:
        human_lists = human_lists or {}
        missing = [speed for speed in params.imagined_speeds if speed not in human_lists]
        if missing:
            raise ValueError(f"imagined skill lists need the human training videos' z lists at speeds {missing}")
        retold = []  # per speed, per training demo, per part: its candidate windows
        for speed in params.imagined_speeds:
            retold_all = imagined_lists([ep["z"] for ep in episodes], human_lists[speed], params.imagined_segments,
                                        speed, params.imagined_candidates)
            retold.append([retold_all[i] for i in train_ids])
    sat = SkillAlignmentTransformer(params.obs, train_set.obs_shapes, train_set.z_dim, params, params.image_feature,
                                    clip_config)
    if clip_config:
        sat.load_clip_encoder(clip_encoder["state"], torch.as_tensor(clip_encoder["z_mean"]))
    sat.obs_encoder.fit_normalizers(train_set.obs, params.obs_range_floor)
    if sat.frozen_frames:
        if frame_encoder is None:
            raise ValueError("sat.image_encoder 'skill' needs the trained skill encoder's frame CNN (frame_encoder)")
        sat.load_frame_encoder(frame_encoder)
    sat.to(device).train()
    optimizer = torch.optim.Adam([p for p in sat.parameters() if p.requires_grad], lr=params.lr)

    def epoch_batches(rng: np.random.Generator) -> list[np.ndarray]:
        if params.demos_per_batch:
            return train_set.demo_chunk_batches(params.batch, params.demos_per_batch, rng)
        return shuffled_batches(len(train_set), params.batch, rng)

    steps_per_epoch = len(epoch_batches(np.random.default_rng(0)))  # the count does not depend on the draw
    total_steps = params.epochs * steps_per_epoch
    noise_generator = torch.Generator(device).manual_seed(seed)
    checkpoint = TrainingCheckpoint(checkpoint_path, sat.config(), {
        "model": sat, "optimizer": optimizer, "noise_generator": GeneratorState(noise_generator),
    })
    ranks = current_ranks()
    step, rows = checkpoint.resume()
    curve = CurveLog(rows)
    resumed_step = step

    def save() -> None:
        checkpoint.save(step, curve.state())

    for epoch in range(step // steps_per_epoch, params.epochs):
        epoch_rng = np.random.default_rng([seed, epoch])
        # speeds and dropout from a generator of their own, so without them SAT trains as before
        vary = functools.partial(varied_skill_lists, rng=np.random.default_rng([seed, epoch, 1]),
                                 speeds=params.list_speeds, dropout=params.list_dropout)
        skill_tokens = train_set.draw_skill_tokens(params.tokens, epoch_rng, vary(train_set.z_lists))
        batches = epoch_batches(epoch_rng)
        if retold is not None:  # drawn after the batches, so imagined_share 0 trains as before
            reads_retold = epoch_rng.random(len(train_ids)) < params.imagined_share
            chosen = retold[0]
            if len(retold) > 1:  # a generator of its own, so one speed trains as before
                speed_of = np.random.default_rng([seed, epoch, 2]).integers(len(retold), size=len(train_ids))
                chosen = [retold[k][i] for i, k in enumerate(speed_of)]
            candidate_rng = np.random.default_rng([seed, epoch, 3])  # its own: one candidate trains as before
            chosen = [drawn_list(parts, candidate_rng) for parts in chosen]
            retold_tokens = train_set.draw_skill_tokens(params.tokens, epoch_rng, vary(chosen))
            skill_tokens = np.where(reads_retold[:, None, None], retold_tokens, skill_tokens)
        for indices in batches[step - epoch * steps_per_epoch :]:  # skips what a resumed run already did
            batch = to_torch(train_set.batch(indices, skill_tokens), device)
            obs = training_observations(batch["obs"], params, noise_generator)
            optimizer.zero_grad(set_to_none=True)
            share_loss = functools.partial(sat_loss, sat, obs, batch["skill_tokens"], batch["demo_index"], batch["z"])
            (loss,) = ranks.backward(ranks.mean_part(share_loss, len(indices)), len(indices), sat.parameters())
            optimizer.step()
            step += 1
            curve.add(step, epoch=epoch, loss=loss)
            if progress is not None and ranks.main:
                progress(step, total_steps, curve.rows[-1])
            if step % params.checkpoint_every == 0:
                save()
    if step != resumed_step and step % params.checkpoint_every != 0:
        save()  # the finished state, so a rerun returns at once

    sat.eval()
    metrics = {"train_episodes": float(len(train_ids)), "heldout_episodes": float(len(held_ids))}
    if len(held_ids):
        held_set = SkillAlignmentSamples.for_sat([episodes[i] for i in held_ids], params, clip_steps)
        metrics |= evaluate_sat(sat, held_set, train_set.z.mean(axis=0), seed, prototypes)
    return sat, curve, metrics


def training_observations(obs: Mapping[str, torch.Tensor], params: SatParams,
                          generator: torch.Generator) -> dict[str, torch.Tensor]:
    """A batch's observations as SAT trains on them: the evaluation's noise on every joint and
    object position (remembered ones too), and `joint_noise` more on the joints alone."""
    obs = add_observation_noise(obs, params.obs_noise, generator)
    if params.joint_noise:
        joints = {k: obs[k] for k in ("qpos", memory_key("qpos")) if k in obs}
        obs |= add_observation_noise(joints, params.joint_noise, generator)
    return obs


def varied_skill_lists(lists: Sequence[np.ndarray], rng: np.random.Generator, speeds: tuple[float, float],
                       dropout: float) -> Sequence[np.ndarray]:
    """Each (L, D) skill list as a prompt at another speed would give it: replayed at a speed drawn
    log-uniformly from `speeds` (every `speed`-th vector, so 2 keeps half), then each vector left
    out with probability `dropout` (one is always kept). The lists themselves when neither varies."""
    if tuple(speeds) == (1.0, 1.0) and dropout == 0:
        return lists
    out = []
    for z_list in lists:
        speed = float(np.exp(rng.uniform(np.log(speeds[0]), np.log(speeds[1]))))
        index = np.arange(0, len(z_list), speed).astype(np.int64)
        keep = rng.random(len(index)) >= dropout
        keep[rng.integers(len(index))] = True
        out.append(z_list[index[keep]])
    return out


def sat_loss(sat: SkillAlignmentTransformer, obs: dict[str, torch.Tensor], skill_tokens: torch.Tensor,
             demo_index: torch.Tensor, z: torch.Tensor, rows: slice) -> torch.Tensor:
    """MSE to the true z over some rows of a batch (a data-parallel rank's share; one process: all)."""
    return F.mse_loss(sat({k: v[rows] for k, v in obs.items()}, skill_tokens, demo_index[rows]), z[rows])


@torch.no_grad()
def predict_steps(sat: SkillAlignmentTransformer, samples: SkillAlignmentSamples, seed: int) -> torch.Tensor:
    """SAT's z for every step of the given episodes, in their order, (N, D) on the CPU; each
    episode's skill tokens one seeded draw from its z list."""
    device = next(sat.parameters()).device
    skill_tokens = samples.draw_skill_tokens(sat.params.tokens, np.random.default_rng(seed))
    predictions = []
    for start in range(0, len(samples), EVAL_BATCH):
        indices = np.arange(start, min(start + EVAL_BATCH, len(samples)))
        batch = to_torch(samples.batch(indices, skill_tokens), device)
        predictions.append(sat.predict(batch["obs"], batch["skill_tokens"], batch["demo_index"]).cpu())
    return torch.cat(predictions)


def evaluate_sat(
    sat: SkillAlignmentTransformer,
    samples: SkillAlignmentSamples,
    train_mean_z: np.ndarray,
    seed: int,
    prototypes: np.ndarray | None = None,
) -> dict[str, float]:
    """MSE and mean cosine similarity to the true z_t over every step of the given episodes, the MSE
    of always predicting the training mean (the bar to beat), and with prototypes the share of
    steps whose predicted and true z have the same nearest prototype (cosine)."""
    predicted = predict_steps(sat, samples, seed)
    target = torch.from_numpy(samples.z)
    metrics = {
        "mse": F.mse_loss(predicted, target).item(),
        "mean_baseline_mse": F.mse_loss(torch.from_numpy(train_mean_z).expand_as(target), target).item(),
        "cosine": F.cosine_similarity(predicted, target, dim=-1).mean().item(),
    }
    if prototypes is not None:
        unit_prototypes = F.normalize(torch.as_tensor(prototypes, dtype=torch.float32), dim=-1)
        nearest_predicted = (F.normalize(predicted, dim=-1) @ unit_prototypes.T).argmax(dim=-1)
        nearest_target = (F.normalize(target, dim=-1) @ unit_prototypes.T).argmax(dim=-1)
        metrics["prototype_match"] = (nearest_predicted == nearest_target).float().mean().item()
    return metrics


def save_sat(path: Path, sat: SkillAlignmentTransformer) -> None:
    save_checkpoint(Path(path), {"config": sat.config(), "model": sat.state_dict()})


def load_sat(path: Path, device: torch.device | str = "cpu") -> SkillAlignmentTransformer:
    state = load_checkpoint(Path(path))
    sat = SkillAlignmentTransformer.from_config(state["config"])
    sat.load_state_dict(state["model"])
    return sat.to(device).eval()
