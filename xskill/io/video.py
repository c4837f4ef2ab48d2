"""Videos: any container OpenCV decodes, read with their timestamps; MP4 written for re-renders.

A video may come with a sidecar `<name>.json` holding what a video cannot carry: the sub-tasks and
their end frames (where known), the split (train | validation | prompt) and the embodiment. Everything in it is
optional; see docs/data-formats.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"}


class VideoError(ValueError):
    """A video that cannot be ingested; the message names the file and the problem."""


@dataclass
class Video:
    path: Path
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    timestamps_s: np.ndarray  # (T,)
    fps: float
    source_size: tuple[int, int]  # (height, width) in the file, before max_side
    sidecar: dict[str, Any] = field(default_factory=dict)


def read_video(path: Path, max_side: int | None = None) -> Video:
    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: no such file")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise VideoError(f"{path}: OpenCV cannot open this file as a video")
    fps = capture.get(cv2.CAP_PROP_FPS) or 0.0
    # Frames are colour-converted straight into one growing array: no per-frame copies to stack.
    frames: np.ndarray | None = None
    count, stamps = 0, []
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            stamps.append(capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
            if frames is None:
                source_size = frame.shape[:2]
            frame = fit_max_side(frame, max_side)
            if frames is None:
                capacity = max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 1)  # an estimate in some containers
                frames = np.empty((capacity, *frame.shape), np.uint8)
            elif frame.shape != frames.shape[1:]:
                raise VideoError(f"{path}: frame size changes at frame {count} ({frame.shape[:2]} after {frames.shape[1:3]})")
            if count == len(frames):
                frames = np.concatenate([frames, np.empty_like(frames)])
            cv2.cvtColor(frame, cv2.COLOR_BGR2RGB, dst=frames[count])
            count += 1
    finally:
        capture.release()
    if frames is None:
        raise VideoError(f"{path}: the video has no decodable frames")
    if fps <= 0:
        raise VideoError(f"{path}: the container reports no frame rate")
    frames = frames[:count] if count > len(frames) // 2 else frames[:count].copy()
    timestamps = np.asarray(stamps, dtype=np.float64)
    if not np.all(np.diff(timestamps) > 0):  # some containers report no per-frame times
        timestamps = np.arange(count) / fps
    return Video(path, frames, timestamps, float(fps), source_size, read_sidecar(path))


def fit_max_side(frame: np.ndarray, max_side: int | None) -> np.ndarray:
    """Downscale so the longer side is at most max_side (None: unchanged)."""
    h, w = frame.shape[:2]
    if max_side is None or max(h, w) <= max_side:
        return frame
    scale = max_side / max(h, w)
    return cv2.resize(frame, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)


def sidecar_path(video: Path) -> Path:
    return Path(video).with_suffix(".json")


def read_sidecar(video: Path) -> dict[str, Any]:
    path = sidecar_path(video)
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise VideoError(f"{path}: sidecar is not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise VideoError(f"{path}: sidecar must be a JSON object")
    return data


def write_video(path: Path, frames: np.ndarray, fps: float, sidecar: dict[str, Any] | None = None) -> None:
    """RGB frames -> MP4 (mp4v), plus the sidecar JSON when given."""
    path = Path(path)
    h, w = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not writer.isOpened():
        raise VideoError(f"{path}: OpenCV cannot write MP4 here")
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    if sidecar is not None:
        sidecar_path(path).write_text(json.dumps(sidecar, indent=1))
