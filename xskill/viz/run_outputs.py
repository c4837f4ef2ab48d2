"""What the viewer reads from a run folder, each piece through the io modules: the episodes table,
episode stores, skill vectors, prototype assignments, training curves and evaluation rollouts.

A missing stage output raises MissingOutput naming the file, so a view that needs it is skipped
with a warning while the others are still shown.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from xskill.engine.runs import RunError
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import EpisodeRecord, read_episodes, subtask_labels

EMBODIMENTS = ("robot", "human")
STAGES_WITH_CURVES = ("skill-embed", "sat-train", "policy-train")


class MissingOutput(Exception):
    """A stage output the viewer wanted is not in the run folder."""


class RunOutputs:
    def __init__(self, run_dir: Path):
        if not run_dir.is_dir():
            raise RunError(f"{run_dir}: no such run folder")
        self.run_dir = run_dir
        self._stores: dict[tuple[str, str], EpisodeStore] = {}

    def require(self, stage: str, name: str) -> Path:
        path = self.run_dir / stage / name
        if not path.exists():
            raise MissingOutput(f"{stage}/{name} is missing (run the {stage} stage)")
        return path

    # -- episodes ---------------------------------------------------------------------------
    @cached_property
    def episodes(self) -> list[EpisodeRecord]:
        return read_episodes(self.require("ingest", "episodes.parquet"))

    def record(self, embodiment: str, episode_id: str) -> EpisodeRecord | None:
        return next((r for r in self.episodes if r.embodiment == embodiment and r.id == episode_id), None)

    def store(self, stage: str, name: str) -> EpisodeStore:
        if (stage, name) not in self._stores:
            self._stores[stage, name] = EpisodeStore.open(self.require(stage, f"{name}.zarr"))
        return self._stores[stage, name]

    def source_index(self, record: EpisodeRecord) -> np.ndarray:
        """The ingest frame behind each training frame (identity when augment has not run)."""
        try:
            store = self.store("augment", record.embodiment)
        except MissingOutput:
            return np.arange(record.length)
        return store.get_episode(record.index, ["source_index"])["source_index"]

    def subtasks(self, record: EpisodeRecord) -> np.ndarray | None:
        """Ground-truth sub-task of each training frame; None when the episode has no labels."""
        if not record.tasks:
            return None
        return subtask_labels(record)[self.source_index(record)]

    def skill_vectors(self, record: EpisodeRecord) -> np.ndarray:
        return self.store("skill-embed", record.embodiment).get_episode(record.index, ["z"])["z"]

    # -- prototype-cluster -------------------------------------------------------------------
    @cached_property
    def prototype_count(self) -> int:
        usage = json.loads(self.require("prototype-cluster", "usage.json").read_text())
        return len(next(iter(usage.values())))

    @cached_property
    def prototypes(self) -> dict[tuple[str, str], np.ndarray]:
        """(embodiment, episode id) -> prototype of each training frame."""
        path = self.require("prototype-cluster", "assignments.parquet")
        table = pq.read_table(path, columns=["embodiment", "episode_id", "frame", "prototype"])
        embodiment, episode, frame, prototype = (table[c].to_numpy(zero_copy_only=False) for c in table.column_names)
        order = np.lexsort((frame, episode, embodiment))
        embodiment, episode, prototype = embodiment[order], episode[order], prototype[order]
        starts = np.flatnonzero(np.r_[True, (embodiment[1:] != embodiment[:-1]) | (episode[1:] != episode[:-1])])
        ends = np.r_[starts[1:], len(order)]
        return {(str(embodiment[s]), str(episode[s])): prototype[s:e] for s, e in zip(starts, ends, strict=True)}

    # -- training and evaluation ---------------------------------------------------------------
    def curves(self) -> dict[str, pa.Table]:
        """Stage -> its curves table, for every training stage that has run."""
        found = {s: pq.read_table(self.run_dir / s / "curves.parquet") for s in STAGES_WITH_CURVES
                 if (self.run_dir / s / "curves.parquet").exists()}
        if not found:
            raise MissingOutput(f"no curves.parquet from any of {', '.join(STAGES_WITH_CURVES)}")
        return found

    @cached_property
    def rollouts(self) -> list[dict]:
        rows = pq.read_table(self.require("evaluate", "rollouts.parquet")).to_pylist()
        self.require("evaluate", "rollouts.zarr")
        return rows
