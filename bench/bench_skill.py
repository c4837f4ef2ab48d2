"""Skill discovery throughput: training step, data path (clip sampling + two augmented views), embedding.

    .venv/bin/python bench/bench_skill.py                       # full-size model, small batch (CPU)
    .venv/bin/python bench/bench_skill.py --batch-videos 16 --clips 100 --device cuda   # the paper's batch

Frames are random uint8 at the stored training size (124) held in memory, so the numbers exclude
storage reads. Training clips/s counts clips (each seen as two views) per second of optimizer step
excluding the data path; the data path is timed on its own, as the training loop runs it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from xskill.config import AugmentParams, SkillParams, load_profile
from xskill.data.augment import ClipAugmenter
from xskill.data.clips import sample_clips
from xskill.data.sources import ArrayFrameSource
from xskill.models.skill_encoder import clip_offsets
from xskill.train.skill_discovery import embed_source, train_skill_model


def random_source(videos: int, length: int, size: int, seed: int = 0) -> ArrayFrameSource:
    rng = np.random.default_rng(seed)
    return ArrayFrameSource(
        [rng.integers(0, 256, (length, size, size, 3), dtype=np.uint8) for _ in range(videos)]
    )


def bench_data_path(source, params, augment, device, repeats):
    """Median seconds per batch of clip sampling (uint8, to the device) and of making the two views."""
    augmenter = ClipAugmenter(augment).to(device)
    offsets = clip_offsets(params)
    rng = np.random.default_rng(0)
    episodes = list(range(params.batch_videos))
    sampling, augmenting = [], []
    for _ in range(repeats + 1):  # the first round warms kornia up
        started = time.perf_counter()
        clips, _ = sample_clips(source, episodes, params.frames_per_video, offsets, rng)
        clips = clips.to(device).flatten(0, 1)
        sampled = time.perf_counter()
        augmenter(torch.cat([clips, clips]))
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        sampling.append(sampled - started)
        augmenting.append(time.perf_counter() - sampled)
    return np.median(sampling[1:]), np.median(augmenting[1:])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--profile", default=None, help="take the model, batch and image sizes from this profile")
    parser.add_argument("--batch-videos", type=int, default=2)
    parser.add_argument("--clips", type=int, default=50, help="clips sampled per video")
    parser.add_argument("--clip-frames", choices=["first_last", "all"], default="first_last")
    parser.add_argument("--steps", type=int, default=4, help="training steps timed (after one warm-up)")
    parser.add_argument("--length", type=int, default=120, help="frames per synthetic video")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    device = torch.device(args.device)
    if args.profile:
        profile = load_profile(args.profile)
        augment = profile.augment
        params = profile.skill.model_copy(update={"iterations": 1, "checkpoint_every": 10**6})
        args.batch_videos, args.clips = params.batch_videos, params.frames_per_video
    else:
        augment = AugmentParams()
        params = SkillParams(
            frames_per_video=args.clips,
            clip_frames=args.clip_frames,
            batch_videos=args.batch_videos,
            iterations=1,
            checkpoint_every=10**6,
        )
    # Two embodiments with enough videos for the timed steps plus one warm-up step.
    per_embodiment = args.batch_videos * ((args.steps + 2) // 2)
    sources = {
        name: random_source(per_embodiment, args.length, augment.size, seed)
        for seed, name in enumerate(["human", "robot"])
    }
    clips_per_step = args.batch_videos * args.clips
    print(
        f"device {device} threads {torch.get_num_threads()} | model width {params.width} layers {params.layers} "
        f"K {params.prototypes} clip_frames {params.clip_frames} | {augment.size}->{augment.crop} px | "
        f"batch {args.batch_videos} videos x {args.clips} clips = {clips_per_step} clips (x2 views)"
    )

    sampling_s, augmenting_s = bench_data_path(sources["human"], params, augment, device, repeats=args.steps)
    data_rate = clips_per_step / (sampling_s + augmenting_s)
    print(
        f"data path: {data_rate:.0f} clips/s = sampling {clips_per_step / sampling_s:.0f} clips/s "
        f"+ two augmented views {clips_per_step / augmenting_s:.0f} clips/s"
    )

    with tempfile.TemporaryDirectory() as workdir:
        model, curves = train_skill_model(sources, params, augment, Path(workdir), device, seed=0)
    rows = curves.rows[1:]  # first step warms up
    step_s = np.median([r["step_s"] for r in rows])
    compute_s = np.median([r["step_s"] - r["data_s"] for r in rows])
    print(
        f"training: {step_s:.2f} s per step in the loop ({clips_per_step / step_s:.1f} clips/s); "
        f"model step alone {compute_s:.2f} s ({clips_per_step / compute_s:.1f} clips/s); "
        f"data path / training = {data_rate / (clips_per_step / compute_s):.1f}x"
    )

    embed_source_frames = random_source(1, 4 * params.embed_batch, augment.size)
    embed_source(
        model, random_source(1, params.embed_batch, augment.size), params, augment, device, "robot"
    )  # warm-up
    started = time.perf_counter()
    embed_source(model, embed_source_frames, params, augment, device, "robot")
    frames = embed_source_frames.lengths[0]
    print(f"embedding: {frames / (time.perf_counter() - started):.0f} frames/s (batch {params.embed_batch})")


if __name__ == "__main__":
    main()
