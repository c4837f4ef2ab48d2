"""ingest: teleop logs (MCAP) and videos -> one episode store per embodiment + the episodes table.

Robot episodes come from teleop logs; human episodes from videos. Each file is read and decoded
in a worker (through the executor); a bad file is reported with what is wrong, and either fails
the stage (nothing is committed) or, with ingest.skip_bad, is listed as rejected while its good
neighbours are ingested.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from xskill.config import CameraParams, IngestParams, LeRobotMap
from xskill.data.frames import Fit, fit_frames, resample_indices, resampled_index, same_rate
from xskill.engine.executor import ThreadExecutor
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.episode_store import EpisodeStore
from xskill.io.files import find_files, sha256_file
from xskill.io.lerobot import LeRobotDataset, LeRobotEpisode, LeRobotError, frame_task_runs, open_dataset
from xskill.io.tables import NO_TASK, EpisodeRecord, write_episodes
from xskill.io.teleop_log import TeleopEpisode, TeleopLogError, read_teleop_log
from xskill.io.video import VIDEO_SUFFIXES, VideoError, fit_max_side, read_video, write_video

ROBOT, HUMAN = "robot", "human"


@dataclass
class LoadedEpisode:
    """A decoded episode on its way from a worker to the store."""

    arrays: dict[str, np.ndarray]
    record: EpisodeRecord


def decode_jpegs(path: Path, topic: str, images: list[bytes], max_side: int | None) -> tuple[np.ndarray, tuple[int, int]]:
    """All of an episode's images, decoded straight into one array, and their size in the log."""
    source = _decode_image(path, topic, images[0], 0)
    first = fit_max_side(source, max_side)
    frames = np.empty((len(images), *first.shape), np.uint8)
    frames[0] = first
    for step in range(1, len(images)):
        frame = fit_max_side(_decode_image(path, topic, images[step], step), max_side)
        if frame.shape != first.shape:
            raise TeleopLogError(f"{path}: image size changes within the episode (step {step}: {frame.shape[:2]}, step 0: {first.shape[:2]})")
        frames[step] = frame
    return frames, source.shape[:2]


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


def teleop_record(log: TeleopEpisode, source_size: tuple[int, int]) -> EpisodeRecord:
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
        source_fps=log.fps,
        source_height=source_size[0],
        source_width=source_size[1],
    )


def load_teleop(job: tuple[Path, IngestParams]) -> LoadedEpisode:
    path, params = job
    log = read_teleop_log(path, params.topics)
    frames, source_size = decode_jpegs(path, params.topics.image, log.images, params.max_resolution)
    arrays = {
        "image": frames,
        "timestamp": (log.timestamps_ns - log.timestamps_ns[0]) / 1e9,
        "qpos": log.qpos,
        "qvel": log.qvel,
        "action": log.action,
    }
    if log.sim_state is not None:
        arrays["sim_state"] = log.sim_state
    return LoadedEpisode(arrays, teleop_record(log, source_size))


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
        source_fps=video.fps,
        source_height=video.source_size[0],
        source_width=video.source_size[1],
    )
    return LoadedEpisode({"image": video.frames, "timestamp": video.timestamps_s}, record)


def lerobot_record(dataset: LeRobotDataset, episode: LeRobotEpisode, embodiment: str, tasks: list[str],
                   ends: list[int], size: tuple[int, int]) -> EpisodeRecord:
    return EpisodeRecord(
        id=f"{dataset.root.name}-{episode.index:06d}",
        embodiment=embodiment,
        index=-1,
        source=str(LeRobotJob(dataset, episode)),
        source_sha256=dataset_file_hash(episode.data_file),
        fps=dataset.fps,
        length=episode.length,
        tasks=tasks,
        task_ends=ends,
        split=episode.split,
        source_fps=dataset.fps,
        source_height=size[0],
        source_width=size[1],
    )


@functools.lru_cache(maxsize=64)
def dataset_file_hash(path: Path) -> str:
    """In v3.0 many episodes share a data file: hash it once."""
    return sha256_file(path)


def check_lerobot_features(dataset: LeRobotDataset, names: LeRobotMap) -> None:
    """The mapped features exist with the right kind, or the dataset is refused naming them."""
    where = dataset.root / "meta/info.json"
    if names.camera not in dataset.video_keys:
        raise LeRobotError(f"{where}: no video feature '{names.camera}' (ingest.lerobot_features.camera); "
                           f"its videos: {', '.join(dataset.video_keys) or 'none'}")
    if names.embodiment == ROBOT:
        for key in ("qpos", "action"):
            if getattr(names, key) not in dataset.features:
                raise LeRobotError(f"{where}: no feature '{getattr(names, key)}' (ingest.lerobot_features.{key}); "
                                   f"its features: {', '.join(dataset.features)} (videos of people: set "
                                   "ingest.lerobot_features.embodiment=human)")


@dataclass(frozen=True)
class LeRobotJob:
    """One episode of a LeRobot dataset, named like a file in the report."""

    dataset: LeRobotDataset
    episode: LeRobotEpisode

    def __str__(self) -> str:
        return f"{self.dataset.root}#episode={self.episode.index}"


def load_lerobot(job: tuple[LeRobotJob, IngestParams]) -> LoadedEpisode:
    (item, params) = job
    dataset, episode = item.dataset, item.episode
    names = params.lerobot_features
    frames, size = dataset.read_video(episode, names.camera, params.max_resolution)
    arrays = {"image": frames, "timestamp": np.arange(episode.length) / dataset.fps}
    wanted = ["task_index"]
    if names.embodiment == ROBOT:
        vectors = {"qpos": names.qpos, "action": names.action}
        vectors |= {key: getattr(names, key) for key in ("qvel", "sim_state") if getattr(names, key) in dataset.features}
        columns = dataset.read_columns(episode, [*wanted, *vectors.values()])
        arrays |= {key: columns[name].astype(np.float64) for key, name in vectors.items()}
        if "qvel" not in arrays:  # not recorded: the joints' finite differences
            arrays["qvel"] = np.gradient(arrays["qpos"], 1 / dataset.fps, axis=0) if episode.length > 1 else np.zeros_like(arrays["qpos"])
    else:
        columns = dataset.read_columns(episode, wanted)
    tasks, ends = frame_task_runs(columns["task_index"], dataset.task_names)
    labelled = [(t, e) for t, e in zip(tasks, ends, strict=True) if t != NO_TASK]
    record = lerobot_record(dataset, episode, names.embodiment, [t for t, _ in labelled], [e for _, e in labelled], size)
    return LoadedEpisode(arrays, record)


# Ingested stores are read whole episodes at a time (by augment, viz, evaluation prompts), so they
# take longer chunks than the training stores' random windows want: half the chunk files to write.
INGEST_CHUNK_FRAMES = 64


def conform(episode: LoadedEpisode, fps: float, frame_size: tuple[int, int], fit: Fit) -> LoadedEpisode:
    """The episode at its store's rate (nearest frames; sub-task ends follow) and frame size
    (aspect kept). A slower episode is refused: frames cannot be made up."""
    record, arrays = episode.record, episode.arrays
    if not same_rate(record.fps, fps):
        if record.fps < fps:
            raise ValueError(f"{record.fps:g} fps is slower than this store's {fps:g} fps and frames "
                             f"cannot be made up; set ingest.fps to {record.fps:g} or lower to keep it")
        indices = resample_indices(arrays["timestamp"], fps)
        arrays = {key: value[indices] for key, value in arrays.items()}
        arrays["timestamp"] = np.arange(len(indices)) / fps
        record.task_ends = [resampled_index(indices, end) for end in record.task_ends]
    record.fps, record.length = fps, len(arrays["image"])
    arrays["image"] = fit_frames(arrays["image"], *frame_size, fit)
    return LoadedEpisode(arrays, record)


class StoreWriter:
    """Opens each embodiment's store on its first episode: its rate and frame size are the
    profile's (ingest.fps, ingest.frame_size) or that episode's; every episode is conformed to them."""

    def __init__(self, out: Path, params: IngestParams):
        self.out, self.params = out, params
        self.stores: dict[str, EpisodeStore] = {}

    def add(self, episode: LoadedEpisode) -> int:
        embodiment = episode.record.embodiment
        if embodiment not in self.stores:
            fps = self.params.fps or episode.record.fps
            height, width = self.params.frame_size or episode.arrays["image"].shape[1:3]
            features = {k: (v.shape[1:], str(v.dtype)) for k, v in episode.arrays.items()}
            features["image"] = ((height, width, 3), "uint8")
            self.stores[embodiment] = EpisodeStore.create(
                self.out / f"{embodiment}.zarr", features, fps, chunk_frames=INGEST_CHUNK_FRAMES
            )
        store = self.stores[embodiment]
        try:
            episode = conform(episode, store.fps, tuple(store.features["image"]["shape"][:2]), self.params.fit)
            return store.add_episode(episode.arrays)
        except ValueError as exc:
            raise ValueError(f"{episode.record.source}: {exc}") from exc  # conform and the store name no file

    def frame_sizes(self) -> dict[str, tuple[int, int]]:
        return {embodiment: tuple(store.features["image"]["shape"][:2]) for embodiment, store in self.stores.items()}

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


def lerobot_episodes(params: IngestParams, reject) -> list[LeRobotJob]:
    """Every episode of the profile's LeRobot datasets; a dataset that cannot be opened, or lacks
    the mapped features, is rejected whole."""
    episodes = []
    for root in map(Path, params.lerobot):
        try:
            dataset = open_dataset(root)
            check_lerobot_features(dataset, params.lerobot_features)
        except (LeRobotError, OSError) as exc:
            reject(root, exc)
            continue
        episodes += [LeRobotJob(dataset, episode) for episode in dataset.episodes]
    return episodes


def run(ctx: StageContext) -> dict:
    params = ctx.profile.ingest
    try:
        logs = teleop_sources(ctx)
        videos = find_files(params.videos, VIDEO_SUFFIXES)
    except FileNotFoundError as exc:
        raise StageFailed(f"ingest: {exc}") from None
    if not logs and not videos and not params.lerobot:
        raise StageFailed("ingest: no inputs; give --teleop/--videos/--lerobot or set ingest.teleop / ingest.videos / ingest.lerobot")

    rejected: dict[str, str] = {}

    def reject(path: Path, error: BaseException) -> None:
        if not isinstance(error, TeleopLogError | VideoError | LeRobotError | ValueError | OSError):
            raise error  # a bug, not bad input: fail loudly with the traceback
        rejected[str(path)] = str(error)
        ctx.console.print(f"[red]rejected[/] {error}")

    # Decoding runs in threads of this process: OpenCV releases the GIL, and the frames go to the
    # store's writer thread without being copied between processes.
    decoder = ThreadExecutor(ctx.profile.engine.workers, show_progress=not ctx.console.quiet)
    writer = StoreWriter(ctx.out, params)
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
    ingest(load_lerobot, lerobot_episodes(params, reject), "LeRobot episodes")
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
    (ctx.out / "report.md").write_text(ingest_report(records, list(rejected.items()), writer.frame_sizes()))
    return {
        "robot_episodes": sum(r.embodiment == ROBOT for r in records),
        "human_episodes": sum(r.embodiment == HUMAN for r in records),
        "frames": sum(r.length for r in records),
        "rejected": len(rejected),
    }


def ingest_report(records: list[EpisodeRecord], rejected: list[tuple[str, str]], sizes: dict[str, tuple[int, int]]) -> str:
    """sizes: each store's (height, width)."""
    lines = ["# Ingest report", "", "| embodiment | split | episodes | frames | mean duration (s) |", "|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault((r.embodiment, r.split), []).append(r)
    for (embodiment, split), rs in sorted(groups.items()):
        frames = sum(r.length for r in rs)
        duration = np.mean([r.length / r.fps for r in rs])
        lines.append(f"| {embodiment} | {split} | {len(rs)} | {frames} | {duration:.1f} |")
    conformed = [r for r in records if not same_rate(r.source_fps, r.fps) or (r.source_height, r.source_width) != sizes[r.embodiment]]
    lines += ["", f"## Conformed to their store's rate and frame size: {len(conformed)}", ""]
    lines += [f"- `{r.source}`: {r.source_fps:g} fps, {r.source_width}x{r.source_height} -> {r.fps:g} fps" for r in conformed] or ["none"]
    lines += ["", f"## Rejected files: {len(rejected)}", ""]
    lines += [f"- `{path}`: {why}" for path, why in rejected] or ["none"]
    return "\n".join(lines) + "\n"
