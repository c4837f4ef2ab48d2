"""Training loop of the skill-conditioned diffusion policy (teacher forcing: ground-truth z_t, or
the ground-truth sub-task for `condition: task`).

One loop, every hyperparameter from the profile's `policy` section: AdamW, cosine learning rate
with warm-up, EMA of the weights (power schedule, as diffusion_policy), a checkpoint every
`checkpoint_every` steps and at the end. A rerun in the same workdir resumes from the checkpoint:
the step count, curve, optimizer, EMA and noise generator continue, and each epoch's batch order
is derived from (seed, epoch), so an interrupted run ends where an uninterrupted one would. That
makes resume exact mid-epoch, so epoch ends need no save of their own (with a small data set an
epoch is a step or two, and a save per epoch would cost more than the training). The policy
returned is the EMA copy, the one to evaluate.

Low-dim observations get N(0, obs_noise) in training, the noise evaluation adds; a z policy's z
may get N(0, z_noise) (`z_noise`), so it reads through an error like SAT's. With
`eval_every`, the caller's `check(policy)` runs closed-loop rollouts of the EMA policy every
that many steps; its numbers join the curve, so a run shows when the policy starts to work.

Run in a process group (train/distributed.py), each rank computes its share of every batch and
the gradients are summed: the same steps as one process. Rank 0 checks, reports and saves.
"""

from __future__ import annotations

import copy
import functools
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from diffusers.training_utils import EMAModel

from xskill.config import PolicyParams
from xskill.data.windows import Episode, PolicyWindows, add_observation_noise, shuffled_batches, to_torch
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.train.checkpoint import GeneratorState, TrainingCheckpoint, load_checkpoint, save_checkpoint
from xskill.train.curves import CurveLog, Progress
from xskill.train.distributed import current_ranks

CHECKPOINT_NAME = "checkpoint.pt"
# A closed-loop check of a policy: rollouts -> {metric: value} (e.g. score, full_success).
Check = Callable[[SkillConditionedDiffusionPolicy], dict[str, float]]


def train_policy(
    episodes: Sequence[Episode],
    params: PolicyParams,
    workdir: Path,
    device: torch.device | str,
    seed: int,
    progress: Progress | None = None,
    *,
    tasks: Sequence[str] = (),
    check: Check | None = None,
) -> tuple[SkillConditionedDiffusionPolicy, CurveLog]:
    """episodes: {"obs", "action", "z"} where z is the condition (z, one-hot over `tasks`, or empty)."""
    device = torch.device(device)
    checkpoint_path = Path(workdir) / CHECKPOINT_NAME
    torch.manual_seed(seed)  # weight initialisation

    windows = PolicyWindows(episodes, params.obs_horizon, params.pred_horizon)
    policy = SkillConditionedDiffusionPolicy(windows.obs_shapes, windows.action_dim, windows.z_dim, params, tasks)
    lowdim = {k: torch.from_numpy(v[windows.obs_index]) for k, v in windows.obs.items() if k != "image"}
    chunks = policy.model_actions(lowdim, torch.from_numpy(windows.action[windows.action_index]))
    policy.fit_normalizers(windows.obs, chunks.numpy())
    policy.to(device).train()
    ema = EMAModel(policy.parameters(), use_ema_warmup=True, power=params.ema_power)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=params.lr, weight_decay=params.weight_decay)
    steps_per_epoch = math.ceil(len(windows) / params.batch)
    total_steps = params.epochs * steps_per_epoch
    lr_schedule = get_cosine_schedule_with_warmup(optimizer, params.warmup_steps, total_steps)
    noise_generator = torch.Generator(device).manual_seed(seed)
    checkpoint = TrainingCheckpoint(checkpoint_path, policy.config(), {
        "model": policy, "ema": ema, "optimizer": optimizer, "lr_schedule": lr_schedule,
        "noise_generator": GeneratorState(noise_generator),
    })
    ranks = current_ranks()
    step, rows = checkpoint.resume()
    ema.to(device)
    curve = CurveLog(rows)
    resumed_step = step
    # Training seconds so far (closed-loop checks excluded), carried over a resume by the curve.
    train_seconds = float(curve.rows[-1]["train_s"]) if curve.rows else 0.0

    def save() -> None:
        checkpoint.save(step, curve.state())

    for epoch in range(step // steps_per_epoch, params.epochs):
        batches = shuffled_batches(len(windows), params.batch, np.random.default_rng([seed, epoch]))
        for indices in batches[step - epoch * steps_per_epoch :]:  # skips what a resumed run already did
            started = time.perf_counter()
            batch = to_torch(windows.batch(indices, z_offsets(params, indices, seed, step)), device)
            obs = add_observation_noise(batch["obs"], params.obs_noise, noise_generator)
            z = training_z(batch["z"], params, noise_generator)
            optimizer.zero_grad(set_to_none=True)
            # every rank draws the whole batch's noise, and computes on its share (one process: all)
            share_loss = functools.partial(policy.compute_loss, obs, batch["action"], z, noise_generator)
            (loss,) = ranks.backward(ranks.mean_part(share_loss, len(indices)), len(indices), policy.parameters())
            lr = optimizer.param_groups[0]["lr"]
            optimizer.step()
            lr_schedule.step()
            ema.step(policy.parameters())
            step += 1
            train_seconds += time.perf_counter() - started
            metrics = {}
            if check is not None and ranks.main and params.eval_every and (step % params.eval_every == 0 or step == total_steps):
                metrics = {f"closed_loop_{k}": v for k, v in check(ema_copy(policy, ema)).items()}
            curve.add(step, epoch=epoch, loss=loss, lr=lr, train_s=train_seconds, **metrics)
            if progress is not None and ranks.main:
                progress(step, total_steps, curve.rows[-1])
            if step % params.checkpoint_every == 0:
                save()
    if step != resumed_step and step % params.checkpoint_every != 0:
        save()  # the finished state, so a rerun returns at once
    return ema_copy(policy, ema), curve


def z_offsets(params: PolicyParams, indices: np.ndarray, seed: int, step: int) -> np.ndarray | None:
    """Per window, how many steps from its own the z it reads lies (`z_jitter`; None: its own). Drawn
    from the step's own generator, so a resumed run draws the same."""
    if params.condition != "z" or not params.z_jitter:
        return None
    return np.random.default_rng([seed, step, 1]).integers(-params.z_jitter, params.z_jitter + 1, len(indices))


def training_z(z: torch.Tensor, params: PolicyParams, generator: torch.Generator) -> torch.Tensor:
    """The batch's z as a z policy trains on it: with N(0, `z_noise`) added. Nothing is drawn without
    it, so the other random draws stay as they were."""
    if params.condition != "z" or not params.z_noise:
        return z
    return z + params.z_noise * torch.randn(z.shape, generator=generator, device=z.device)


def ema_copy(policy: SkillConditionedDiffusionPolicy, ema: EMAModel) -> SkillConditionedDiffusionPolicy:
    """The EMA weights in a separate module in eval mode (the training module is left as it is)."""
    ema_policy = copy.deepcopy(policy)
    ema.copy_to(ema_policy.parameters())
    return ema_policy.eval()


def save_policy(path: Path, policy: SkillConditionedDiffusionPolicy) -> None:
    save_checkpoint(Path(path), {"config": policy.config(), "model": policy.state_dict()})


def load_policy(path: Path, device: torch.device | str = "cpu") -> SkillConditionedDiffusionPolicy:
    state = load_checkpoint(Path(path))
    policy = SkillConditionedDiffusionPolicy.from_config(state["config"])
    policy.load_state_dict(state["model"])
    return policy.to(device).eval()
