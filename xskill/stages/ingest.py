"""ingest: teleop logs (MCAP) and videos -> one episode store per embodiment + the episodes table.

Robot episodes come from teleop logs; human episodes from videos. Each file is read and decoded
in a worker (through the executor); a bad file is reported with what is wrong, and either fails
the stage (nothing is committed) or, with ingest.skip_bad, is listed as rejected while its good
neighbours are ingested.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from xskill.config import IngestParams
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.episode_store import EpisodeStore
from xskill.io.files import find_files, sha256_file
from xskill.io.tables import EpisodeRecord, write_episodes
from xskill.io.teleop_log import TeleopLogError, read_teleop_log
from xskill.io.video import VIDEO_SUFFIXES, VideoError, fit_max_side, read_video

ROBOT, HUMAN = "robot", "human"


@dataclass
class LoadedEpisode:
    """A decoded episode on its way from a worker to the store."""

    arrays: dict[str, np.ndarray]
    record: EpisodeRecord


def load_teleop(job: tuple[Path, IngestParams]) -> LoadedEpisode:
    path, params = job
    log = read_teleop_log(path, params.topics)
    frames = []
    for step, data in enumerate(log.images):
        frame = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if frame is None:
            raise TeleopLogError(f"{path}: image message at step {step} on '{params.topics.image}' does not decode")
        frames.append(fit_max_side(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), params.max_resolution))
    if len({f.shape for f in frames}) != 1:
        raise TeleopLogError(f"{path}: image size changes within the episode")
    arrays = {
        "image": np.stack(frames),
        "timestamp": (log.timestamps_ns - log.timestamps_ns[0]) / 1e9,
        "qpos": log.qpos,
        "qvel": log.qvel,
        "action": log.action,
    }
    if log.sim_state is not None:
        arrays["sim_state"] = log.sim_state
    tasks, ends = log.completed_tasks()
    meta = log.metadata
    record = EpisodeRecord(
        id=str(meta.get("episode_id", path.stem)),
        embodiment=str(meta.get("embodiment", ROBOT)),
        index=-1,
        source=str(path),
        source_sha256=sha256_file(path),
        fps=log.fps,
        length=len(frames),
        tasks=tasks,
        task_ends=ends,
        split=str(meta.get("split", "train")),
    )
    return LoadedEpisode(arrays, record)


def load_video(job: tuple[Path, IngestParams]) -> LoadedEpisode:
    path, params = job
    video = read_video(path, params.max_resolution)
    side = video.sidecar
    tasks = [str(t) for t in side.get("tasks", [])]
    ends = [int(e) for e in side.get("task_ends", [])]
    if len(tasks) != len(ends):
        raise VideoError(f"{path}: sidecar lists {len(tasks)} tasks but {len(ends)} task_ends")
    record = EpisodeRecord(
        id=str(side.get("episode_id", path.stem)),
        embodiment=str(side.get("embodiment", params.video_embodiment)),
        index=-1,
        source=str(path),
        source_sha256=sha256_file(path),
        fps=video.fps,
        length=len(video.frames),
        tasks=tasks,
        task_ends=ends,
        split=str(side.get("split", "train")),
    )
    return LoadedEpisode({"image": video.frames, "timestamp": video.timestamps_s}, record)


class StoreWriter:
    """Opens each embodiment's store on its first episode (features from that episode)."""

    def __init__(self, out: Path):
        self.out = out
        self.stores: dict[str, EpisodeStore] = {}

    def add(self, episode: LoadedEpisode) -> int:
        embodiment = episode.record.embodiment
        if embodiment not in self.stores:
            features = {k: (v.shape[1:], str(v.dtype)) for k, v in episode.arrays.items()}
            self.stores[embodiment] = EpisodeStore.create(self.out / f"{embodiment}.zarr", features, episode.record.fps)
        store = self.stores[embodiment]
        if abs(store.fps - episode.record.fps) > 1e-6:
            raise ValueError(f"{episode.record.source}: {episode.record.fps} fps, but this store's episodes are {store.fps} fps")
        try:
            return store.add_episode(episode.arrays)
        except ValueError as exc:
            raise ValueError(f"{episode.record.source}: {exc}") from exc

    def close(self, required: tuple[str, ...]) -> None:
        for store in self.stores.values():
            store.close()
        for embodiment in required:  # downstream stages expect both stores, even if empty
            if embodiment not in self.stores:
                EpisodeStore.create(self.out / f"{embodiment}.zarr", {}, fps=1.0).close()


def teleop_sources(ctx: StageContext) -> list[Path]:
    return find_files(ctx.profile.ingest.teleop, {".mcap"})


def run(ctx: StageContext) -> dict:
    params = ctx.profile.ingest
    try:
        logs = teleop_sources(ctx)
        videos = find_files(params.videos, VIDEO_SUFFIXES)
    except FileNotFoundError as exc:
        raise StageFailed(f"ingest: {exc}") from None
    if not logs and not videos:
        raise StageFailed("ingest: no inputs; give --teleop/--videos or set ingest.teleop / ingest.videos")

    writer = StoreWriter(ctx.out)
    records: list[EpisodeRecord] = []
    rejected: list[tuple[str, str]] = []
    jobs = [(load_teleop, [(p, params) for p in logs], "teleop logs"), (load_video, [(p, params) for p in videos], "videos")]
    for loader, items, desc in jobs:
        for (path, _), result in ctx.executor.map(loader, items, desc=f"ingest {desc}"):
            if not isinstance(result, BaseException):
                try:
                    result.record.index = writer.add(result)
                    records.append(result.record)
                    continue
                except ValueError as exc:
                    result = exc
            if not isinstance(result, TeleopLogError | VideoError | ValueError | OSError):
                raise result  # a bug, not bad input: fail loudly with the traceback
            rejected.append((str(path), str(result)))
            ctx.console.print(f"[red]rejected[/] {result}")
    writer.close(required=(ROBOT, HUMAN))

    if rejected and not params.skip_bad:
        listing = "\n".join(f"  {why}" for _, why in rejected)
        raise StageFailed(f"ingest: {len(rejected)} bad input file(s), nothing committed (use --skip-bad to ingest the rest):\n{listing}")
    if not records:
        raise StageFailed("ingest: every input was rejected")
    write_episodes(ctx.out / "episodes.parquet", records)
    (ctx.out / "report.md").write_text(ingest_report(records, rejected))
    return {
        "robot_episodes": sum(r.embodiment == ROBOT for r in records),
        "human_episodes": sum(r.embodiment == HUMAN for r in records),
        "frames": sum(r.length for r in records),
        "rejected": len(rejected),
    }


def ingest_report(records: list[EpisodeRecord], rejected: list[tuple[str, str]]) -> str:
    lines = ["# Ingest report", "", "| embodiment | split | episodes | frames | mean duration (s) |", "|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault((r.embodiment, r.split), []).append(r)
    for (embodiment, split), rs in sorted(groups.items()):
        frames = sum(r.length for r in rs)
        duration = np.mean([r.length / r.fps for r in rs])
        lines.append(f"| {embodiment} | {split} | {len(rs)} | {frames} | {duration:.1f} |")
    lines += ["", f"## Rejected files: {len(rejected)}", ""]
    lines += [f"- `{path}`: {why}" for path, why in rejected] or ["none"]
    return "\n".join(lines) + "\n"
