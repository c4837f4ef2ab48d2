"""`xskill export --lerobot`: a run's ingested episodes as LeRobot datasets, one per embodiment.

A LeRobot dataset has one set of features for all its episodes, and the embodiments do not share
one (the human side has no joints or actions), so `OUT/robot` and `OUT/human` are two datasets.
Feature names are the profile's `ingest.lerobot_features`, so `xskill ingest --lerobot OUT/robot`
reads the export back. Each frame's task is the sub-task being done (`none` after the last one),
and the splits are episode ranges (train first, then prompt, then the rest).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from xskill.config import LeRobotMap
from xskill.io.episode_store import EpisodeStore
from xskill.io.lerobot import LeRobotWriter
from xskill.io.tables import read_episodes, subtask_labels

ROBOT = "robot"


def export_lerobot(run_dir: Path, out: Path, names: LeRobotMap, progress=None) -> dict[str, Path]:
    """Writes OUT/<embodiment> for every embodiment with episodes; returns them. Each dataset is
    written beside its final place and moved there when complete."""
    ingest = Path(run_dir) / "ingest"
    records = read_episodes(ingest / "episodes.parquet")
    written = {}
    for embodiment in sorted({r.embodiment for r in records}):
        mine = [r for r in records if r.embodiment == embodiment]
        order = sorted(mine, key=lambda r: (r.split != "train", r.split != "prompt", r.split, r.index))
        store = EpisodeStore.open(ingest / f"{embodiment}.zarr")
        target = Path(out) / embodiment
        if target.exists():
            raise FileExistsError(f"{target}: exists; export into a new folder")
        partial = target.with_name(f".{target.name}.partial")
        shutil.rmtree(partial, ignore_errors=True)
        vectors = {}
        if embodiment == ROBOT:
            keys = {"qpos": names.qpos, "action": names.action, "qvel": names.qvel, "sim_state": names.sim_state}
            vectors = {key: name for key, name in keys.items() if name and key in store.features}
        height, width = store.features["image"]["shape"][:2]
        writer = LeRobotWriter(partial, store.fps, {name: store.features[key]["shape"][0] for key, name in vectors.items()},
                               {names.camera: (height, width)}, robot_type="franka-kitchen-sim" if embodiment == ROBOT else "")
        for record in order:
            episode = store.get_episode(record.index, ["image", *vectors])
            writer.add_episode({name: episode[key] for key, name in vectors.items()}, {names.camera: episode["image"]},
                               list(subtask_labels(record, len(episode["image"]))))
            if progress:
                progress(embodiment, record)
        splits, start = {}, 0
        for split in dict.fromkeys(r.split for r in order):
            count = sum(r.split == split for r in order)
            splits[split], start = f"{start}:{start + count}", start + count
        writer.close(splits)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(partial, target)
        written[embodiment] = target
    return written
