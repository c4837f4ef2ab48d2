"""The skill lab: the fast inner loop for the skill space, on a run's augmented frames.

    python bench/skill_lab.py train NAME --run kitchen --rung robot-sphere [--set skill.batch_videos=16 ...]
    python bench/skill_lab.py table

`train` trains the project's skill model (skill-embed's loop) on two "embodiments" built from the
run's training episodes, one rung of a ladder from easy to the real task:

    robot-recolour   robot videos against the same robot videos with their colour channels rotated
    sphere-recolour  sphere videos against the same sphere videos, colours rotated
    robot-sphere     robot against sphere, all episodes (what skill-embed does)
    disjoint         robot on the even episodes, sphere on the odd ones: no episode in both

Frames are held in memory (the run's augment stores, read once). Every `skill.eval_every` steps,
and at the end, skill-embed's alignment check runs on the first `--eval-episodes` training
episodes of each side: NMI, distribution similarity, retrieval with and without the query's own
episode, twin rank. It reads the run's training episodes only (split `train`): no validation or
test prompt reaches its training or its check, so what it selects is never fitted to the test
orders. Each run's curve goes to NAME/curves.parquet, its last check with the
settings to results.jsonl; `table` prints them. A second `train` with the same NAME and settings
resumes or reuses the checkpoint.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from xskill.config import load_profile
from xskill.data.sources import ArrayFrameSource, FrameSource
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes
from xskill.stages.inputs import EMBODIMENTS, task_vocabulary, training_frame_labels
from xskill.stages.skill_embed import AlignmentCheck, CheckEpisode
from xskill.train.skill_discovery import train_skill_model

DEFAULT_LAB = Path("runs/skill-lab")
RUNGS = ("robot-recolour", "sphere-recolour", "robot-sphere", "disjoint")
SHOWN = ("nmi", "distribution_similarity", "retrieval/human_to_robot", "retrieval_other_episodes/human_to_robot",
         "retrieval_chance/human_to_robot", "twin_rank/human_to_robot")


class Recoloured:
    """Another appearance of the same videos: colour channels rotated (R, G, B) -> (B, R, G)."""

    def __init__(self, source: FrameSource):
        self.source = source

    @property
    def lengths(self) -> list[int]:
        return self.source.lengths

    def frames(self, episode: int, indices: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(self.source.frames(episode, indices)[..., [2, 0, 1]])


class Side:
    """One side of a rung: frames of some training episodes, with their labels and ids."""

    def __init__(self, source: FrameSource, episode_ids: list[str], labels: list[np.ndarray],
                 source_frames: list[np.ndarray]):
        self.source, self.episode_ids, self.labels, self.source_frames = source, episode_ids, labels, source_frames

    def subset(self, keep: list[int], recolour: bool = False) -> Side:
        source = ArrayFrameSource([self.source.episodes[i] for i in keep])
        return Side(Recoloured(source) if recolour else source, [self.episode_ids[i] for i in keep],
                    [self.labels[i] for i in keep], [self.source_frames[i] for i in keep])


def load_side(run: Path, embodiment: str, vocabulary: list[str]) -> Side:
    """Every training episode of one embodiment, frames in memory, ordered by episode id so both
    embodiments list the same episodes in the same order."""
    records = sorted((r for r in read_episodes(run / "ingest" / "episodes.parquet")
                      if r.embodiment == embodiment and r.split == "train" and r.tasks), key=lambda r: r.id)
    store = EpisodeStore.open(run / "augment" / f"{embodiment}.zarr")
    frames, labels, source_frames = [], [], []
    for record in records:
        episode = store.get_episode(record.index, ["image", "source_index"])
        frames.append(np.asarray(episode["image"]))
        source_frames.append(np.asarray(episode["source_index"]))
        labels.append(training_frame_labels(record, source_frames[-1], vocabulary))
    print(f"{embodiment}: {len(records)} training episodes, {sum(len(f) for f in frames)} frames", flush=True)
    return Side(ArrayFrameSource(frames), [r.id for r in records], labels, source_frames)


def rung_sides(rung: str, robot: Side, sphere: Side, episodes: int) -> dict[str, Side]:
    """The two sides a rung trains on, under skill-embed's embodiment names."""
    if robot.episode_ids != sphere.episode_ids:
        raise SystemExit("the run's robot and sphere training episodes differ: the ladder needs re-rendered twins")
    first = list(range(min(episodes, len(robot.episode_ids))))
    if rung == "robot-recolour":
        return {"robot": robot.subset(first), "human": robot.subset(first, recolour=True)}
    if rung == "sphere-recolour":
        return {"robot": sphere.subset(first, recolour=True), "human": sphere.subset(first)}
    if rung == "robot-sphere":
        return {"robot": robot.subset(first), "human": sphere.subset(first)}
    return {"robot": robot.subset(first[0::2]), "human": sphere.subset(first[1::2])}


def check_for(sides: dict[str, Side], profile, eval_episodes: int) -> AlignmentCheck:
    stride = profile.skill.eval_stride
    chosen = {}
    for name, side in sides.items():
        chosen[name] = []
        for i in range(min(eval_episodes, len(side.episode_ids))):
            starts = np.arange(0, len(side.labels[i]), stride)
            chosen[name].append(CheckEpisode(i, starts, side.labels[i][starts], side.episode_ids[i],
                                             side.source_frames[i][starts]))
    return AlignmentCheck({name: side.source for name, side in sides.items()}, chosen, profile.skill, profile.augment)


def train(args) -> None:
    profile = load_profile(args.profile, args.set)
    run = Path("runs") / args.run
    records = read_episodes(run / "ingest" / "episodes.parquet")
    vocabulary = task_vocabulary(records)
    robot, sphere = (load_side(run, e, vocabulary) for e in EMBODIMENTS)
    sides = rung_sides(args.rung, robot, sphere, args.episodes)
    check = check_for(sides, profile, args.eval_episodes)
    workdir = args.lab / args.name
    workdir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def progress(step, total, row):
        if step % 50 == 0 or step == total or "align_nmi" in row:
            shown = " ".join(f"{k.split('/')[0][:12]} {row['align_' + k]:.3f}" for k in SHOWN if f"align_{k}" in row)
            print(f"{args.name}: step {step}/{total} loss {row['loss']:.3f} ({row['train_s']:.0f} s) {shown}", flush=True)

    _, curves = train_skill_model({name: side.source for name, side in sides.items()}, profile.skill, profile.augment,
                                  workdir, torch.device("cpu"), profile.seed, progress=progress, check=check)
    curves.write(workdir / "curves.parquet")
    checks = [r for r in curves.rows if "align_nmi" in r]
    row = {"name": args.name, "rung": args.rung, "profile": profile.name, "set": args.set,
           "episodes": {name: len(side.episode_ids) for name, side in sides.items()},
           "eval_episodes": args.eval_episodes, "steps": int(curves.rows[-1]["step"]),
           "train_s": round(float(curves.rows[-1]["train_s"])), "threads": torch.get_num_threads(),
           "untrained": {k[6:]: checks[0][k] for k in checks[0] if k.startswith("align_")},
           "trained": {k[6:]: checks[-1][k] for k in checks[-1] if k.startswith("align_")},
           "seconds_so_far": round(time.perf_counter() - started)}
    with open(args.lab / "results.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row, indent=1), flush=True)


def table(args) -> None:
    rows = [json.loads(line) for line in (args.lab / "results.jsonl").read_text().splitlines() if line.strip()]
    print("| name | rung | settings (--set) | steps | train s | " + " | ".join(SHOWN) + " |")
    print("|---|---|---|---|---|" + "---|" * len(SHOWN))
    for row in rows:
        cells = [f"{row['trained'].get(k, float('nan')):.3f} ({row['untrained'].get(k, float('nan')):.3f})" for k in SHOWN]
        print(f"| {row['name']} | {row['rung']} | {' '.join(row['set']) or '-'} | {row['steps']} | {row['train_s']} | "
              + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lab", type=Path, default=DEFAULT_LAB, help="the lab's folder (checkpoints, curves, results)")
    commands = parser.add_subparsers(dest="command", required=True)
    trainer = commands.add_parser("train", help="train a skill model on one rung and measure its alignment")
    trainer.add_argument("name", help="names the checkpoint folder and the results row")
    trainer.add_argument("--run", default="kitchen", help="the run under runs/ whose ingest and augment outputs to read")
    trainer.add_argument("--rung", choices=RUNGS, default="robot-sphere")
    trainer.add_argument("--profile", default="kitchen")
    trainer.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a profile override (repeatable)")
    trainer.add_argument("--episodes", type=int, default=10_000, help="training episodes per rung (before the disjoint split)")
    trainer.add_argument("--eval-episodes", type=int, default=16, help="episodes per side in the alignment check")
    trainer.add_argument("--threads", type=int, default=1, help="torch threads (one core per configuration)")
    commands.add_parser("table", help="print results.jsonl as a markdown table (trained, untrained in brackets)")
    args = parser.parse_args()
    if args.command == "train":
        torch.set_num_threads(args.threads)
        train(args)
    else:
        table(args)


if __name__ == "__main__":
    main()
