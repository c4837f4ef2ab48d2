"""Ingest and data-path throughput, each measured side by side with its bare baseline in one run.

    python bench/bench_io.py [--episodes 8] [--steps 200] [--size 128] [--repeat 3]

Each side of a ratio is timed --repeat times, the two sides interleaved, and the best time of each
is kept: on a shared machine a single timing varies by up to 1.5x from run to run.

- MCAP ingest (the ingest stage, one process) vs reading the same messages (every topic ingest
  reads) + decoding the JPEGs.
- Video ingest vs a bare cv2.VideoCapture decode of the same files.
- Batched augmentation (frames/s) and random window reads from the episode store (windows/s).
"""

from __future__ import annotations

import argparse
import itertools
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.reader import make_reader
from rich.console import Console

from xskill.config import TopicMap, load_profile
from xskill.data.augment import ClipAugmenter
from xskill.engine.executor import LocalExecutor
from xskill.engine.pipeline import Pipeline
from xskill.io.episode_store import EpisodeStore
from xskill.io.teleop_log import TeleopLogWriter
from xskill.io.video import write_video


def textured_frames(steps: int, size: int, seed: int) -> np.ndarray:
    """Frames with the statistics of a rendered scene: smooth shading, edges, a moving object."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    base = np.stack([(xx * 255 / size), (yy * 255 / size), np.full_like(xx, 90.0)], -1)
    base += rng.normal(0, 6, base.shape)
    frames = np.repeat(base[None], steps, 0)
    for t in range(steps):
        cx = int(size * (0.2 + 0.6 * t / steps))
        frames[t, size // 3 : size // 3 + size // 6, cx : cx + size // 8] = (220, 40, 40)
    return np.clip(frames, 0, 255).astype(np.uint8)


def write_logs(folder: Path, episodes: int, steps: int, size: int) -> list[Path]:
    paths = []
    for e in range(episodes):
        frames = textured_frames(steps, size, e)
        path = folder / f"ep{e:03d}.mcap"
        writer = TeleopLogWriter(path, {"episode_id": path.stem, "fps": 12.5}, [f"j{i}" for i in range(9)])
        for k, frame in enumerate(frames):
            jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            q = np.full(9, 0.01 * k)
            writer.add_step(k * 80_000_000, jpeg, q, q, q, sim_state=np.zeros(59))
        writer.close()
        paths.append(path)
    return paths


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def best_of(repeat: int, *fns) -> list[float]:
    """The best time of each function over `repeat` interleaved rounds."""
    times = [[timed(fn) for fn in fns] for _ in range(repeat)]
    return [min(column) for column in zip(*times, strict=True)]


def kornia_baseline(params):
    """kornia's VideoSequential with the same operations, the reference the module must beat."""
    import kornia.augmentation as K

    pipeline = K.VideoSequential(
        K.RandomCrop((params.crop, params.crop)),
        K.ColorJitter(*params.jitter, p=params.jitter_p),
        K.RandomGrayscale(p=params.grayscale_p),
        K.RandomGaussianBlur((params.blur_kernel, params.blur_kernel), params.blur_sigma, p=params.blur_p),
        data_format="BTCHW",
        same_on_frame=True,
    )
    return lambda clips: pipeline(clips.permute(0, 1, 4, 2, 3).float() / 255)


def bare_mcap(paths: list[Path]) -> None:
    """Read every message ingest reads (all the topic map's topics) and decode the JPEGs."""
    topics = TopicMap()
    image_topic = topics.image
    for path in paths:
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=list(topics.model_dump().values())):
                if channel.topic == image_topic:
                    img = CompressedImage.FromString(message.data)
                    cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR_RGB)


def bare_video(paths: list[Path]) -> None:
    for path in paths:
        cap = cv2.VideoCapture(str(path))
        while cap.read()[0]:
            pass
        cap.release()


def ingest_run(root: Path, logs: list[Path], videos: list[Path], workers: int):
    """The ingest stage as shipped; each call runs it in a new run folder under `root`."""
    profile = load_profile("tiny", ["collect.enabled=false", f"engine.workers={workers}", "ingest.render_sphere=false",
                                    f"ingest.teleop={[str(p) for p in logs]}", f"ingest.videos={[str(p) for p in videos]}"])
    calls = itertools.count()

    def run() -> None:
        folder = root / f"run{next(calls)}"
        pipeline = Pipeline(folder, profile, console=Console(quiet=True), executor=LocalExecutor(workers, show_progress=False))
        pipeline.run(only="ingest")

    return run


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(2)
    work = Path(tempfile.mkdtemp(prefix="xskill-bench-"))
    try:
        logs = write_logs(work, args.episodes, args.steps, args.size)
        frames = args.episodes * args.steps
        videos = []
        for e in range(args.episodes):
            videos.append(work / f"clip{e:03d}.mp4")
            write_video(videos[-1], textured_frames(args.steps, args.size, 100 + e), 12.5)

        # The bare loops run in one process; ingest runs as shipped, and also restricted to one process.
        for name, bare_fn, run_args, what in [
            ("MCAP ingest", lambda: bare_mcap(logs), (logs, []), "bare read+JPEG decode"),
            ("video ingest", lambda: bare_video(videos), ([], videos), "bare cv2.VideoCapture"),
        ]:
            # engine.workers: decode threads (and render processes)
            runs = [ingest_run(work / f"run-{name[0]}{workers}", *run_args, workers) for workers in (1, 2)]
            bare, *ingests = best_of(args.repeat, bare_fn, *runs)
            for workers, ingest in zip((1, 2), ingests, strict=True):
                print(f"{name} (engine.workers={workers}): {frames / ingest:.0f} frames/s "
                      f"vs {what} (1 process) {frames / bare:.0f} frames/s -> ratio {bare / ingest:.2f} (target >= 0.7)")

        params = load_profile("kitchen").augment  # the paper's 124 px -> 112 px crop
        augment = ClipAugmenter(params)
        clips = torch.from_numpy(np.stack([textured_frames(8, params.size, s) for s in range(64)]))
        augment(clips[:2])
        seconds = min(timed(lambda: augment(clips)) for _ in range(3))
        kornia_augment = kornia_baseline(params)
        kornia_augment(clips[:2])
        kornia_seconds = min(timed(lambda: kornia_augment(clips)) for _ in range(3))
        frames_n = clips.shape[0] * clips.shape[1]
        print(f"batched augmentation: {frames_n / seconds:.0f} frames/s vs kornia VideoSequential "
              f"{frames_n / kornia_seconds:.0f} frames/s (64 clips x 8 frames, {params.size} px -> crop {params.crop})")

        # Windows are read from stores chunked as the training stores (augment's) are, not as
        # ingest's, whose longer chunks suit whole-episode reads.
        ingested = EpisodeStore.open(work / "run-M1" / "run0" / "ingest" / "robot.zarr")
        with EpisodeStore.create(work / "windows.zarr", {"image": ((args.size, args.size, 3), "uint8")}, ingested.fps) as store:
            for e in range(ingested.n_episodes):
                store.add_episode(ingested.get_episode(e, ["image"]))
        store = EpisodeStore.open(work / "windows.zarr")
        rng = np.random.default_rng(0)
        n = 300

        def windows():
            for _ in range(n):
                e = int(rng.integers(store.n_episodes))
                s = int(rng.integers(store.lengths[e] - 8))
                store.window(e, "image", s, s + 8)

        print(f"store window reads: {n / timed(windows):.0f} windows/s (8 frames of {args.size} px, random, "
              f"{store.group['data/image'].chunks[0]}-frame chunks)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
