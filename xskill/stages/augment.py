"""augment: training-resolution frames for the skill encoder, low-dimensional statistics, and a
preview of the random augmentations.

The random augmentations themselves are not stored: trainers apply them batched on the training
device (xskill.data.augment), different on every draw. This stage stores what they start from:
frames at the training frame rate, resized so the shorter side is `augment.size` and centre
cropped square, and for each stored frame the index of its source frame in the ingest store.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import torch

from xskill.config import AugmentParams
from xskill.data.augment import IMAGENET_MEAN, IMAGENET_STD, ClipAugmenter
from xskill.data.frames import fit_frames, resample_indices
from xskill.engine.pipeline import StageContext
from xskill.io.episode_store import EpisodeStore

EMBODIMENTS = ("robot", "human")


def low_dim_stats(store: EpisodeStore) -> dict:
    stats = {}
    for key, spec in store.features.items():
        if key == "image" or store.n_episodes == 0:
            continue
        data = np.asarray(store.data(key)[:], dtype=np.float64)
        stats[key] = {
            "shape": spec["shape"],
            "min": data.min(0).tolist(),
            "max": data.max(0).tolist(),
            "mean": data.mean(0).tolist(),
            "std": data.std(0).tolist(),
        }
    return stats


def preview_grid(stores: dict[str, EpisodeStore], spec: AugmentParams, n_clips: int, seed: int) -> np.ndarray:
    """Rows: random clips (both embodiments); columns: 4 frames of view 1, then of view 2."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    clips = []
    for i in range(n_clips):
        store = stores[EMBODIMENTS[i % 2]] if stores[EMBODIMENTS[i % 2]].n_episodes else stores["robot"]
        episode = int(rng.integers(store.n_episodes))
        length = store.lengths[episode]
        start = int(rng.integers(max(1, length - 8)))
        idx = np.clip(start + np.array([0, 2, 5, 7]), 0, length - 1)
        clips.append(store.frames(episode, idx))
    batch = torch.from_numpy(np.stack(clips))
    augment = ClipAugmenter(spec)
    views = [augment(batch) for _ in range(2)]
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1)
    rows = []
    for c in range(n_clips):
        tiles = [((v[c] * std[0] + mean[0]).clamp(0, 1) * 255).byte().permute(0, 2, 3, 1).numpy() for v in views]
        row = np.concatenate([np.concatenate(list(t), axis=1) for t in tiles], axis=1)
        rows.append(row)
    return np.concatenate(rows, axis=0)


def run(ctx: StageContext) -> dict:
    params = ctx.profile.augment
    source_dir = ctx.upstream("ingest")
    counts = {}
    outputs = {}
    for embodiment in EMBODIMENTS:
        source = EpisodeStore.open(source_dir / f"{embodiment}.zarr")
        fps = params.fps or source.fps
        features = {"image": ((params.size, params.size, 3), "uint8"), "source_index": ((), "int64")}
        with EpisodeStore.create(ctx.out / f"{embodiment}.zarr", features, fps) as out:
            for episode in range(source.n_episodes):
                stamps = source.get_episode(episode, ["timestamp"])["timestamp"]
                index = resample_indices(stamps, params.fps)
                frames = source.frames(episode, index)
                out.add_episode({"image": fit_frames(frames, params.size, params.size, "crop"), "source_index": index})
        counts[f"{embodiment}_frames"] = int(sum(out.lengths))
        outputs[embodiment] = EpisodeStore.open(ctx.out / f"{embodiment}.zarr")
        if embodiment == "robot":
            (ctx.out / "stats.json").write_text(json.dumps(low_dim_stats(source), indent=1))

    grid = preview_grid(outputs, params, params.preview_clips, ctx.profile.seed)
    cv2.imwrite(str(ctx.out / "preview.png"), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    return counts
