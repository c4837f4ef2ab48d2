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

from xskill.config import CameraParams, IngestParams
from xskill.engine.executor import ThreadExecutor
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.episode_store import EpisodeStore
from xskill.io.files import find_files, sha256_file
from xskill.io.tables import EpisodeRecord, write_episodes
from xskill.io.teleop_log import TeleopEpisode, TeleopLogError, read_teleop_log
from xskill.io.video import VIDEO_SUFFIXES, VideoError, fit_max_side, read_video, write_video

ROBOT, HUMAN = "robot", "human"


@dataclass
class LoadedEpisode:
    """A decoded episode on its way from a worker to the store."""

    arrays: dict[str, np.ndarray]
    record: EpisodeRecord


def decode_jpegs(path: Path, topic: str, images: list[bytes], max_side: int | None) -> np.ndarray:
    """All of an episode's images, decoded straight into one array."""
    first = fit_max_side(_decode_image(path, topic, images[0], 0), max_side)
    frames = np.empty((len(images), *first.shape), np.uint8)
    frames[0] = first
    for step in range(1, len(images)):
        frame = fit_max_side(_decode_image(path, topic, images[step], step), max_side)
        if frame.shape != first.shape:
            raise TeleopLogError(f"{path}: image size changes within the episode (step {step}: {frame.shape[:2]}, step 0: {first.shape[:2]})")
        frames[step] = frame
    return frames


def _decode_image(path: Path, topic: str, data: bytes, step: int) -> np.ndarray:
    frame = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if frame is None:
        raise TeleopLogError(f"{path}: image message at step {step} on '{topic}' does not decode")
    return frame


def episode_facts(log: TeleopEpisode) -> dict:
    """What a log says about its episode: id, split, sub-tasks and where each ends."""
    tasks, ends = log.completed_tasks()
    meta = log.metadata
    return {"episode_id": str(meta.get("episode_id", log.path.stem)), "split": str(meta.get("split", "train")),
            "tasks": tasks, "task_ends": ends}


def teleop_record(log: TeleopEpisode) -> EpisodeRecord:
    facts = episode_facts(log)
    return EpisodeRecord(
        id=facts["episode_id"],
        embodiment=str(log.metadata.get("embodiment", ROBOT)),
        index=-1,
        source=str(log.path),
        source_sha256=sha256_file(log.path),
        fps=log.fps,
        length=len(log.images),
        tasks=facts["tasks"],
        task_ends=facts["task_ends"],
        split=facts["split"],
    )


def load_teleop(job: tuple[Path, IngestParams]) -> LoadedEpisode:
    path, params = job
    log = read_teleop_log(path, params.topics)
    arrays = {
        "image": decode_jpegs(path, params.topics.image, log.images, params.max_resolution),
        "timestamp": (log.timestamps_ns - log.timestamps_ns[0]) / 1e9,
        "qpos": log.qpos,
        "qvel": log.qvel,
        "action": log.action,
    }
    if log.sim_state is not None:
        arrays["sim_state"] = log.sim_state
    return LoadedEpisode(arrays, teleop_record(log))


@dataclass(frozen=True)
class SphereJob:
    """Re-render a simulated log as the sphere agent into `folder` (MP4 + sidecar)."""

    folder: Path
    size: int
    camera: CameraParams


_SPHERE_RENDERERS: dict[tuple, object] = {}


def render_sphere_video(job: tuple[Path, IngestParams, SphereJob]) -> Path | None:
    """The other embodiment of the same episode: the log's simulator states replayed with the arm
    hidden and a sphere at the gripper, written as a video so it takes the real-video path.
    None for a log without simulator state (a real robot's)."""
    from xskill.sim.render import SceneRenderer
    from xskill.sim.sphere import load_sphere_model

    path, params, sphere = job
    log = read_teleop_log(path, params.topics)
    if log.sim_state is None:
        return None
    facts = episode_facts(log)  # not teleop_record: the decode pass hashes the file
    key = (sphere.size, sphere.camera)
    if key not in _SPHERE_RENDERERS:  # one GL context per worker process
        _SPHERE_RENDERERS[key] = SceneRenderer(load_sphere_model(), sphere.size, sphere.camera)
    try:
        frames = _SPHERE_RENDERERS[key].render_states(log.sim_state)
    except ValueError as exc:
        raise TeleopLogError(f"{log.path}: cannot replay its simulator state in the kitchen model: {exc}") from exc
    video = sphere.folder / f"{facts['episode_id']}.mp4"
    write_video(video, frames, log.fps, {**facts, "embodiment": HUMAN, "rendered_from": str(log.path)})
    return video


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


# Ingested stores are read whole episodes at a time (by augment, viz, evaluation prompts), so they
# take longer chunks than the training stores' random windows want: half the chunk files to write.
INGEST_CHUNK_FRAMES = 64


class StoreWriter:
    """Opens each embodiment's store on its first episode (features from that episode)."""

    def __init__(self, out: Path):
        self.out = out
        self.stores: dict[str, EpisodeStore] = {}

    def add(self, episode: LoadedEpisode) -> int:
        embodiment = episode.record.embodiment
        if embodiment not in self.stores:
            features = {k: (v.shape[1:], str(v.dtype)) for k, v in episode.arrays.items()}
            self.stores[embodiment] = EpisodeStore.create(
                self.out / f"{embodiment}.zarr", features, episode.record.fps, chunk_frames=INGEST_CHUNK_FRAMES
            )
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
    """The profile's logs, plus the collect stage's when the simulation is on."""
    paths = list(ctx.profile.ingest.teleop)
    if ctx.profile.collect.enabled:
        paths.append(ctx.upstream("collect") / "logs")
    return find_files(paths, {".mcap"})


def run(ctx: StageContext) -> dict:
    params = ctx.profile.ingest
    try:
        logs = teleop_sources(ctx)
        videos = find_files(params.videos, VIDEO_SUFFIXES)
    except FileNotFoundError as exc:
        raise StageFailed(f"ingest: {exc}") from None
    if not logs and not videos:
        raise StageFailed("ingest: no inputs; give --teleop/--videos or set ingest.teleop / ingest.videos")

    rejected: dict[str, str] = {}

    def reject(path: Path, error: BaseException) -> None:
        if not isinstance(error, TeleopLogError | VideoError | ValueError | OSError):
            raise error  # a bug, not bad input: fail loudly with the traceback
        rejected[str(path)] = str(error)
        ctx.console.print(f"[red]rejected[/] {error}")

    # Decoding runs in threads of this process: OpenCV releases the GIL, and the frames go to the
    # store's writer thread without being copied between processes.
    decoder = ThreadExecutor(ctx.profile.engine.workers, show_progress=not ctx.console.quiet)
    writer = StoreWriter(ctx.out)
    records: list[EpisodeRecord] = []

    def ingest(loader, paths: list[Path], desc: str) -> None:
        for (path, _), result in decoder.map(loader, [(p, params) for p in paths], desc=f"ingest {desc}"):
            if not isinstance(result, BaseException):
                try:
                    result.record.index = writer.add(result)
                    records.append(result.record)
                    continue
                except ValueError as exc:
                    result = exc
            reject(path, result)

    sphere_videos: dict[str, Path] = {}  # log -> its re-render
    if params.render_sphere:  # CPU-heavy and returns only a path: worker processes
        sphere = SphereJob(ctx.out / "sphere_videos", ctx.profile.sim.render_size, ctx.profile.sim.camera)
        sphere.folder.mkdir()
        jobs = [(p, params, sphere) for p in logs]
        for (path, _, _), result in ctx.executor.map(render_sphere_video, jobs, desc="render sphere videos"):
            if isinstance(result, BaseException):
                reject(path, result)
            elif result is not None:
                sphere_videos[str(path)] = result
    ingest(load_teleop, [p for p in logs if str(p) not in rejected], "teleop logs")
    # A log rejected in either pass loses both of its embodiments.
    renders = [video for log, video in sphere_videos.items() if log not in rejected]
    ingest(load_video, renders + videos, "videos")
    writer.close(required=(ROBOT, HUMAN))

    if rejected and not params.skip_bad:
        listing = "\n".join(f"  {why}" for why in rejected.values())
        raise StageFailed(f"ingest: {len(rejected)} bad input file(s), nothing committed (use --skip-bad to ingest the rest):\n{listing}")
    if not records:
        raise StageFailed("ingest: every input was rejected")
    write_episodes(ctx.out / "episodes.parquet", records)
    (ctx.out / "report.md").write_text(ingest_report(records, list(rejected.items())))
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
