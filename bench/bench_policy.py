"""Policy and SAT speed: inference latency against the control budget, training and loader throughput.

    .venv/bin/python bench/bench_policy.py                    # full-size models, this machine
    .venv/bin/python bench/bench_policy.py --device cuda --train-steps 20

- Inference: one action chunk (batch 1, DDIM 10 and 16 steps) for the 'state' policy and the
  'image+proprio' policy (112x112), both at full size (down dims 256/512/1024), against the
  real-time budget: a chunk of 8 actions at 12.5 Hz must be ready within 0.64 s. Also one call
  for many parallel rollouts (evaluation runs them batched).
- Training: samples/s of the real training loops (`train_policy`, `train_sat` at full size: 16
  layers, 100 tokens, width 256; and at `kitchen`'s 2 layers in both `sat.layout`s), timed between the first and last step reported to `progress`,
  so loader, optimizer, EMA and all are included; the first step (warm-up) is excluded.
- Loader: windows/s of the batch gather alone (indices -> tensors), which must be at least 3x what
  training consumes so training never waits on data.
Data are random arrays of the real shapes held in memory.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from xskill.config import PolicyParams, SatParams
from xskill.data.windows import PolicyWindows, SkillAlignmentSamples, shuffled_batches, to_torch
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.train.policy import train_policy
from xskill.train.sat import train_sat

CHUNK_BUDGET_S = 8 / 12.5  # action_horizon actions at the 12.5 Hz control rate
Z_DIM = 256
IMAGE_SIZE = 112


def episodes(count: int, length: int, kind: str, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        obs = {"qpos": rng.normal(size=(length, 9)).astype(np.float32)}
        if kind == "state":
            obs["object_qpos"] = rng.normal(size=(length, 21)).astype(np.float32)
        else:
            obs["image"] = rng.integers(0, 256, size=(length, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
        out.append(
            {
                "obs": obs,
                "action": rng.normal(size=(length, 9)).astype(np.float32),
                "z": rng.normal(size=(length, Z_DIM)).astype(np.float32),
            }
        )
    return out


def inference_latency(
    kind: str, steps: int, device: torch.device, repeats: int, batch: int = 1
) -> tuple[float, float]:
    """(median, fastest) seconds per call that predicts `batch` action chunks (one per parallel
    rollout). On shared cores the median includes the neighbours' load, the fastest does not."""
    params = PolicyParams(obs=kind)
    data = episodes(1, 32, kind)
    windows = PolicyWindows(data, params.obs_horizon, params.pred_horizon)
    policy = SkillConditionedDiffusionPolicy(windows.obs_shapes, windows.action_dim, Z_DIM, params)
    policy.fit_normalizers(windows.obs, windows.action)
    policy.to(device).eval()
    inputs = to_torch(windows.batch(np.arange(batch) % len(windows)), device)
    times = []
    for _ in range(repeats + 1):  # the first call warms up
        start = time.perf_counter()
        policy.predict_action(inputs["obs"], inputs["z"], inference_steps=steps)
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:])), float(np.min(times[1:]))


def loop_samples_per_s(train, batch: int, steps: int) -> float:
    """Samples/s between the first and the last step of a training loop."""
    stamps = []
    with tempfile.TemporaryDirectory() as workdir:
        train(Path(workdir), lambda step, total, loss: stamps.append(time.perf_counter()))
    return batch * (len(stamps) - 1) / (stamps[-1] - stamps[0])


def policy_training(kind: str, batch: int, steps: int, device: torch.device) -> float:
    params = PolicyParams(obs=kind, batch=batch, epochs=1, checkpoint_every=10**9, warmup_steps=0)
    data = episodes(1, batch * steps, kind)
    return loop_samples_per_s(lambda wd, cb: train_policy(data, params, wd, device, 0, cb), batch, steps)


def sat_training(batch: int, steps: int, device: torch.device, **settings) -> float:
    """settings: SatParams fields (layout, layers, demos_per_batch, ...); 32 demos of the steps' frames."""
    params = SatParams(batch=batch, epochs=1, checkpoint_every=10**9, holdout_fraction=0.0, **settings)
    data = episodes(32, max(batch * steps // 32, 16), "state")
    return loop_samples_per_s(lambda wd, cb: train_sat(data, params, wd, device, 0, cb), batch, steps)


def policy_loader(kind: str, batch: int, device: torch.device, seconds: float = 2.0) -> float:
    params = PolicyParams(obs=kind)
    windows = PolicyWindows(episodes(10, 280, kind), params.obs_horizon, params.pred_horizon)
    return gather_rate(lambda idx: windows.batch(idx), len(windows), batch, device, seconds)


def sat_loader(batch: int, device: torch.device, seconds: float = 2.0) -> float:
    samples = SkillAlignmentSamples(episodes(10, 280, "state"))
    tokens = samples.draw_skill_tokens(SatParams().tokens, np.random.default_rng(0))
    return gather_rate(lambda idx: samples.batch(idx, tokens), len(samples), batch, device, seconds)


def gather_rate(gather, size: int, batch: int, device: torch.device, seconds: float) -> float:
    rng = np.random.default_rng(0)
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for indices in shuffled_batches(size, batch, rng):
            to_torch(gather(indices), device)
            count += len(indices)
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=5, help="timed chunks per latency (median)")
    parser.add_argument("--train-steps", type=int, default=4, help="timed steps per training loop")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--rollouts", type=int, default=50, help="parallel rollouts for the batched latency")
    parser.add_argument(
        "--image-batch", type=int, default=16, help="image policy training batch (128 on a GPU)"
    )
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"device {device}, torch threads {torch.get_num_threads()}, budget {CHUNK_BUDGET_S:.2f} s per chunk"
    )

    print("\ninference, one chunk (batch 1), full size:")
    for kind in ["state", "image+proprio"]:
        for steps in [10, 16]:
            median, fastest = inference_latency(kind, steps, device, args.repeats)
            verdict = "within" if median <= CHUNK_BUDGET_S else "OVER"
            print(
                f"  {kind:14s} DDIM {steps:2d} steps: median {median * 1000:7.1f} ms, fastest {fastest * 1000:7.1f} ms"
                f"  ({verdict} budget, median {median / CHUNK_BUDGET_S:.2f}x)"
            )

    median, fastest = inference_latency("state", 10, device, args.repeats, batch=args.rollouts)
    print(
        f"  state, {args.rollouts} rollouts in one call, DDIM 10 steps: median {median * 1000:7.1f} ms,"
        f" fastest {fastest * 1000:7.1f} ms per call"
    )

    print("\ntraining loops vs. loader alone (samples/s):")
    runs = [
        (
            "policy state",
            128,
            lambda: policy_training("state", 128, args.train_steps + 1, device),
            lambda: policy_loader("state", 128, device),
        ),
        (
            "policy image+proprio",
            args.image_batch,
            lambda: policy_training("image+proprio", args.image_batch, args.train_steps + 1, device),
            lambda: policy_loader("image+proprio", args.image_batch, device),
        ),
        (
            "SAT state, 16 layers",
            64,
            lambda: sat_training(64, args.train_steps + 1, device),
            lambda: sat_loader(64, device),
        ),
        (
            "SAT kitchen, joint",  # the paper's layout at kitchen's size: 2 layers, batch 256
            256,
            lambda: sat_training(256, args.train_steps + 1, device, layers=2, layout="joint"),
            lambda: sat_loader(256, device),
        ),
        (
            "SAT kitchen, cross",  # kitchen's: each demo encoded once for 16 of its states
            256,
            lambda: sat_training(256, args.train_steps + 1, device, layers=2, layout="cross", demos_per_batch=16),
            lambda: sat_loader(256, device),
        ),
    ]
    for name, batch, train, load in runs:
        trained, loaded = train(), load()
        verdict = "ok" if loaded >= 3 * trained else "LOADER TOO SLOW"
        print(
            f"  {name:22s} batch {batch:3d}: train {trained:8.1f}/s, loader {loaded:9.0f}/s ({loaded / trained:6.0f}x, {verdict})"
        )


if __name__ == "__main__":
    main()
