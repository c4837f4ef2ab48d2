"""LeRobot datasets on disk, read (v2.1 and v3.0 layouts) and written (v3.0) with pyarrow and OpenCV.

The layout (https://github.com/huggingface/lerobot, `datasets/utils.py`):

    meta/info.json           codebase_version, fps, features, data_path, video_path, splits, totals
    v2.1: meta/episodes.jsonl, meta/tasks.jsonl, meta/episodes_stats.jsonl
          data/chunk-000/episode_000000.parquet, videos/chunk-000/<video key>/episode_000000.mp4
    v3.0: meta/episodes/chunk-000/file-000.parquet, meta/tasks.parquet, meta/stats.json
          data/chunk-000/file-000.parquet, videos/<video key>/chunk-000/file-000.mp4 (many episodes
          per file; each episode's rows and video time range are in meta/episodes)

A frame's data row holds the non-video features plus timestamp, frame_index, episode_index, index
and task_index; video features live only in the MP4s. Nothing here runs LeRobot's code.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from xskill.io.video import VideoError, fit_max_side

READ_VERSIONS = ("v2.0", "v2.1", "v3.0")
WRITE_VERSION = "v3.0"
DEFAULT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
VIDEO_FILE_MB = 200  # a new video / data file once the current one is this large (LeRobot's defaults)
DATA_FILE_MB = 100


class LeRobotError(ValueError):
    """A dataset that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class LeRobotEpisode:
    index: int
    length: int
    tasks: tuple[str, ...]
    split: str
    data_file: Path
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)  # key -> (mp4, start time in it, s)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LeRobotError(f"{path}: missing (not a LeRobot dataset?)") from None
    except json.JSONDecodeError as exc:
        raise LeRobotError(f"{path}: not valid JSON ({exc})") from exc


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise LeRobotError(f"{path}: missing")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise LeRobotError(f"{path}: line {n} is not valid JSON ({exc})") from exc
    return rows


def _split_of(splits: dict[str, str], index: int) -> str:
    """LeRobot's splits are 'start:end' episode ranges; an episode in none of them is 'train'."""
    for name, span in splits.items():
        start, _, end = str(span).partition(":")
        if start.isdigit() and end.isdigit() and int(start) <= index < int(end):
            return name
    return "train"


def _inside(root: Path, relative: str) -> Path:
    """A path from the dataset's metadata, refused if it leaves the dataset folder."""
    path = (root / relative).resolve()
    if not path.is_relative_to(root.resolve()):
        raise LeRobotError(f"{root / 'meta/info.json'}: path '{relative}' points outside the dataset")
    return path


class LeRobotDataset:
    """A local LeRobot dataset folder (the one holding meta/)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.info = _read_json(self.root / "meta" / "info.json")
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in READ_VERSIONS:
            raise LeRobotError(f"{self.root / 'meta/info.json'}: codebase_version '{self.version}' "
                               f"is not one this reader knows ({', '.join(READ_VERSIONS)})")
        for key in ("fps", "features", "data_path"):
            if key not in self.info:
                raise LeRobotError(f"{self.root / 'meta/info.json'}: no '{key}'")
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict] = self.info["features"]
        self.episodes = self._episodes_v3() if self.version == "v3.0" else self._episodes_v2()

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    @cached_property
    def task_names(self) -> list[str]:
        """Task string of each task_index."""
        if self.version == "v3.0":
            table = pq.read_table(self.root / "meta" / "tasks.parquet")
            names = [c for c in table.column_names if c != "task_index"]  # the (pandas index) task column
            if "task_index" not in table.column_names or not names:
                raise LeRobotError(f"{self.root / 'meta/tasks.parquet'}: needs a task_index and a task column")
            order = np.argsort(table["task_index"].to_numpy())
            return [str(table[names[0]][int(i)]) for i in order]
        rows = sorted(_read_jsonl(self.root / "meta" / "tasks.jsonl"), key=lambda r: r["task_index"])
        return [str(r["task"]) for r in rows]

    def _episodes_v2(self) -> list[LeRobotEpisode]:
        chunks = int(self.info.get("chunks_size", CHUNKS_SIZE))
        splits = self.info.get("splits", {})
        episodes = []
        for row in sorted(_read_jsonl(self.root / "meta" / "episodes.jsonl"), key=lambda r: r["episode_index"]):
            e = int(row["episode_index"])
            where = {"episode_chunk": e // chunks, "episode_index": e}
            videos = {key: (_inside(self.root, self.info["video_path"].format(video_key=key, **where)), 0.0)
                      for key in self.video_keys}
            episodes.append(LeRobotEpisode(e, int(row["length"]), tuple(row.get("tasks", [])), _split_of(splits, e),
                                           _inside(self.root, self.info["data_path"].format(**where)), videos))
        return episodes

    def _episodes_v3(self) -> list[LeRobotEpisode]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotError(f"{self.root / 'meta/episodes'}: no episode tables")
        splits = self.info.get("splits", {})
        episodes = []
        for file in files:
            for row in pq.read_table(file).to_pylist():
                e = int(row["episode_index"])
                data = self.info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
                videos = {}
                for key in self.video_keys:
                    mp4 = self.info["video_path"].format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                         file_index=row[f"videos/{key}/file_index"])
                    videos[key] = (_inside(self.root, mp4), float(row[f"videos/{key}/from_timestamp"]))
                episodes.append(LeRobotEpisode(e, int(row["length"]), tuple(row.get("tasks") or []), _split_of(splits, e),
                                               _inside(self.root, data), videos))
        return sorted(episodes, key=lambda ep: ep.index)

    def read_columns(self, episode: LeRobotEpisode, names: list[str]) -> dict[str, np.ndarray]:
        """The episode's rows of these data columns, in frame order; vectors as (T, N) arrays."""
        if not episode.data_file.is_file():
            raise LeRobotError(f"{episode.data_file}: missing (episode {episode.index})")
        table = pq.read_table(episode.data_file, columns=list(dict.fromkeys([*names, "episode_index", "frame_index"])))
        table = table.filter(pc.equal(table["episode_index"], episode.index))
        table = table.take(pc.sort_indices(table["frame_index"]))
        if len(table) != episode.length:
            raise LeRobotError(f"{episode.data_file}: episode {episode.index} has {len(table)} rows, its metadata says {episode.length}")
        return {name: _column_array(table[name]) for name in names}

    def read_video(self, episode: LeRobotEpisode, key: str, max_side: int | None = None) -> tuple[np.ndarray, tuple[int, int]]:
        """The episode's frames of one camera (T, H, W, 3) uint8 RGB, each shrunk as it is decoded
        to at most `max_side` pixels on its longer side, and the (height, width) in the file."""
        path, start_s = episode.videos[key]
        if not path.is_file():
            raise LeRobotError(f"{path}: missing (episode {episode.index}, {key})")
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise VideoError(f"{path}: OpenCV cannot open this file as a video")
        frames, source_size = None, (0, 0)
        try:
            first = round(start_s * self.fps)
            if first:
                capture.set(cv2.CAP_PROP_POS_FRAMES, first)
            for t in range(episode.length):
                ok, frame = capture.read()
                if not ok:
                    raise LeRobotError(f"{path}: ends after {t} of episode {episode.index}'s {episode.length} frames")
                if frames is None:
                    source_size = frame.shape[:2]
                frame = fit_max_side(frame, max_side)
                if frames is None:
                    frames = np.empty((episode.length, *frame.shape), np.uint8)
                cv2.cvtColor(frame, cv2.COLOR_BGR2RGB, dst=frames[t])
        finally:
            capture.release()
        if frames is None:
            raise LeRobotError(f"{path}: episode {episode.index} has no frames")
        return frames, source_size


def _column_array(column: pa.ChunkedArray) -> np.ndarray:
    column = column.combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(column.type):
        flat = column.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(column), -1) if len(column) else flat.reshape(0, 0)
    return column.to_numpy(zero_copy_only=False)


def open_dataset(root: Path) -> LeRobotDataset:
    root = Path(root)
    if not root.is_dir():
        raise LeRobotError(f"{root}: no such folder")
    return LeRobotDataset(root)


def frame_task_runs(task_index: np.ndarray, names: list[str]) -> tuple[list[str], list[int]]:
    """Per-frame task indices -> the tasks in the order done and the last frame of each run."""
    tasks, ends = [], []
    for frame, t in enumerate(task_index):
        name = names[int(t)] if 0 <= int(t) < len(names) else str(int(t))
        if tasks and tasks[-1] == name and ends[-1] == frame - 1:
            ends[-1] = frame
        else:
            tasks.append(name)
            ends.append(frame)
    return tasks, ends


# -- writing (v3.0) --------------------------------------------------------------------------------


class _Stats:
    """Running min / max / mean / std of one feature (per channel for videos, in [0, 1])."""

    def __init__(self):
        self.n, self.sum, self.sq, self.min, self.max = 0, 0.0, 0.0, None, None

    def add(self, values: np.ndarray) -> None:
        values = values.astype(np.float64)
        self.n += len(values)
        self.sum = self.sum + values.sum(0)
        self.sq = self.sq + (values**2).sum(0)
        low, high = values.min(0), values.max(0)
        self.min = low if self.min is None else np.minimum(self.min, low)
        self.max = high if self.max is None else np.maximum(self.max, high)

    def as_json(self, video: bool = False) -> dict:
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sq / self.n - mean**2, 0))
        shape = (-1, 1, 1) if video else (-1,)
        stats = {k: np.asarray(v).reshape(shape).tolist() for k, v in
                 (("min", self.min), ("max", self.max), ("mean", mean), ("std", std))}
        return stats | {"count": [self.n]}


class LeRobotWriter:
    """Writes a v3.0 dataset: create, add episodes, close (the metadata is written last, so a
    dataset that was not closed has no meta/info.json and does not open)."""

    def __init__(self, root: Path, fps: float, vectors: dict[str, int], videos: dict[str, tuple[int, int]], robot_type: str = ""):
        """vectors: float32 feature name -> width; videos: video key -> (height, width)."""
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            raise LeRobotError(f"{self.root}: exists and is not empty")
        self.fps, self.vectors, self.videos, self.robot_type = fps, vectors, videos, robot_type
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict] = []
        self.frames = 0
        self.stats = {name: _Stats() for name in [*vectors, *videos, *DEFAULT_COLUMNS]}
        self._data_file, self._data_writer, self._data_rows_mb = (0, 0), None, 0.0
        self._video: dict[str, tuple[tuple[int, int], cv2.VideoWriter, float]] = {}  # key -> (file, writer, seconds in it)

    def _data_path(self, chunk: int, file: int) -> Path:
        return self.root / f"data/chunk-{chunk:03d}/file-{file:03d}.parquet"

    def _video_path(self, key: str, chunk: int, file: int) -> Path:
        return self.root / f"videos/{key}/chunk-{chunk:03d}/file-{file:03d}.mp4"

    @staticmethod
    def _next(where: tuple[int, int]) -> tuple[int, int]:
        chunk, file = where
        return (chunk + 1, 0) if file + 1 >= CHUNKS_SIZE else (chunk, file + 1)

    def add_episode(self, columns: dict[str, np.ndarray], frames: dict[str, np.ndarray], tasks: list[str]) -> None:
        """columns: vector feature -> (T, N); frames: video key -> (T, H, W, 3) RGB; tasks: per frame."""
        length = len(tasks)
        e = len(self.episodes)
        task_index = np.array([self.tasks.setdefault(t, len(self.tasks)) for t in tasks], dtype=np.int64)
        default = {
            "timestamp": (np.arange(length) / self.fps).astype(np.float32),
            "frame_index": np.arange(length, dtype=np.int64),
            "episode_index": np.full(length, e, dtype=np.int64),
            "index": np.arange(self.frames, self.frames + length, dtype=np.int64),
            "task_index": task_index,
        }
        arrays = {name: pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(columns[name], np.float32).reshape(-1)), width)
                  for name, width in self.vectors.items()}
        arrays |= {name: pa.array(value) for name, value in default.items()}
        table = pa.Table.from_pydict(arrays)
        if self._data_writer is not None and self._data_rows_mb >= DATA_FILE_MB:
            self._data_writer.close()
            self._data_writer, self._data_file, self._data_rows_mb = None, self._next(self._data_file), 0.0
        if self._data_writer is None:
            path = self._data_path(*self._data_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(path, table.schema)
        self._data_writer.write_table(table)
        self._data_rows_mb += table.nbytes / 2**20
        row = {"episode_index": e, "tasks": list(dict.fromkeys(tasks)), "length": length,
               "data/chunk_index": self._data_file[0], "data/file_index": self._data_file[1],
               "dataset_from_index": self.frames, "dataset_to_index": self.frames + length}
        for key, images in frames.items():
            where, writer, seconds = self._video_writer(key)
            for image in images:
                writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            row |= {f"videos/{key}/chunk_index": where[0], f"videos/{key}/file_index": where[1],
                    f"videos/{key}/from_timestamp": seconds, f"videos/{key}/to_timestamp": seconds + length / self.fps}
            self._video[key] = (where, writer, seconds + length / self.fps)
            self.stats[key].add(images.reshape(-1, 3)[:: max(1, images[0].size // 3 // 1024)] / 255.0)
        for name in self.vectors:
            self.stats[name].add(np.asarray(columns[name], np.float64).reshape(length, -1))
        for name, value in default.items():
            self.stats[name].add(value.reshape(-1, 1))
        self.episodes.append(row)
        self.frames += length

    def _video_writer(self, key: str) -> tuple[tuple[int, int], cv2.VideoWriter, float]:
        if key in self._video:
            where, writer, seconds = self._video[key]
            if os.path.getsize(self._video_path(key, *where)) < VIDEO_FILE_MB * 2**20:
                return where, writer, seconds
            writer.release()
            where = self._next(where)
        else:
            where = (0, 0)
        path = self._video_path(key, *where)
        path.parent.mkdir(parents=True, exist_ok=True)
        height, width = self.videos[key]
        # MPEG-4 Part 2: OpenCV's encoder here (LeRobot's own is AV1); LeRobot's decoders read both.
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
        if not writer.isOpened():
            raise LeRobotError(f"{path}: OpenCV cannot write MP4 here")
        return where, writer, 0.0

    def close(self, splits: dict[str, str] | None = None) -> None:
        if self._data_writer is not None:
            self._data_writer.close()
        for _, writer, _ in self._video.values():
            writer.release()
        episodes = self.root / "meta/episodes/chunk-000/file-000.parquet"
        episodes.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.episodes), episodes)
        self._write_tasks(self.root / "meta/tasks.parquet")
        stats = {name: s.as_json(video=name in self.videos) for name, s in self.stats.items() if s.n}
        (self.root / "meta/stats.json").write_text(json.dumps(stats, indent=1))
        (self.root / "meta/info.json").write_text(json.dumps(self._info(splits or {"train": f"0:{len(self.episodes)}"}), indent=1))

    def _write_tasks(self, path: Path) -> None:
        """The task strings as the table's pandas index (what LeRobot's loader looks a task up by)."""
        names = sorted(self.tasks, key=self.tasks.get)
        pandas = {"index_columns": ["task"], "column_indexes": [], "creator": {"library": "pyarrow", "version": pa.__version__},
                  "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                              {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}]}
        table = pa.table({"task_index": pa.array(range(len(names)), pa.int64()), "task": pa.array(names, pa.string())})
        pq.write_table(table.replace_schema_metadata({b"pandas": json.dumps(pandas).encode()}), path)

    def _info(self, splits: dict[str, str]) -> dict:
        fps = int(self.fps) if float(self.fps).is_integer() else self.fps
        features = {}
        for key, (height, width) in self.videos.items():
            features[key] = {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                             "info": {"video.height": height, "video.width": width, "video.codec": "mpeg4",
                                      "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                                      "video.channels": 3, "has_audio": False}}
        for name, width in self.vectors.items():
            features[name] = {"dtype": "float32", "shape": [width], "names": None, "fps": fps}
        for name in DEFAULT_COLUMNS:
            dtype = "float32" if name == "timestamp" else "int64"
            features[name] = {"dtype": dtype, "shape": [1], "names": None, "fps": fps}
        return {
            "codebase_version": WRITE_VERSION, "robot_type": self.robot_type, "total_episodes": len(self.episodes),
            "total_frames": self.frames, "total_tasks": len(self.tasks), "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": VIDEO_FILE_MB, "fps": fps, "splits": splits,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if self.videos else None,
            "features": features,
        }
