"""The episodes table: one Parquet row per episode of every embodiment's store."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

EPISODE_SCHEMA = pa.schema(
    [
        ("id", pa.string()),
        ("embodiment", pa.string()),
        ("index", pa.int64()),  # position in the embodiment's episode store
        ("source", pa.string()),
        ("source_sha256", pa.string()),
        ("fps", pa.float64()),
        ("length", pa.int64()),
        ("tasks", pa.list_(pa.string())),  # sub-tasks in the order they were done, where known
        ("task_ends", pa.list_(pa.int64())),  # frame at which each of them was completed
        ("split", pa.string()),  # train | validation | prompt (the test orders)
        ("source_fps", pa.float64()),  # the file's own rate and frame size, before ingest conformed them
        ("source_height", pa.int64()),
        ("source_width", pa.int64()),
    ]
)


@dataclass
class EpisodeRecord:
    id: str
    embodiment: str
    index: int
    source: str
    source_sha256: str
    fps: float
    length: int
    tasks: list[str] = field(default_factory=list)
    task_ends: list[int] = field(default_factory=list)
    split: str = "train"
    source_fps: float = 0.0
    source_height: int = 0
    source_width: int = 0


def write_episodes(path: Path, records: list[EpisodeRecord]) -> None:
    table = pa.Table.from_pylist([asdict(r) for r in records], schema=EPISODE_SCHEMA)
    pq.write_table(table, path)


def read_episodes(path: Path) -> list[EpisodeRecord]:
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: episodes table not found")
    return [EpisodeRecord(**row) for row in pq.read_table(path).to_pylist()]


NO_TASK = "none"


def subtask_labels(record: EpisodeRecord, length: int | None = None) -> np.ndarray:
    """Per-frame ground-truth sub-task name: frames up to a task's completion belong to that task;
    frames after the last completion are NO_TASK."""
    n = record.length if length is None else length
    labels = np.full(n, NO_TASK, dtype=object)
    start = 0
    for task, end in zip(record.tasks, record.task_ends, strict=True):
        labels[start : min(end + 1, n)] = task
        start = end + 1
    return labels.astype(str)
