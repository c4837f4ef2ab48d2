"""Shared fixtures: small teleop logs and videos written by the project's own writers."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.io.teleop_log import TeleopLogWriter  # noqa: E402
from xskill.io.video import write_video  # noqa: E402

TEST_PROFILES = Path(__file__).parent / "profiles"
JOINTS = [f"joint{i}" for i in range(9)]


def striped_frame(step: int, size: int = 64) -> np.ndarray:
    frame = np.zeros((size, size, 3), np.uint8)
    frame[:, (step * 3) % size] = (255, 128, 0)
    return frame


def write_log(path: Path, steps: int = 30, fps: float = 12.5, episode_id: str | None = None, split: str = "train",
              image_steps: int | None = None, corrupt_image_at: int | None = None) -> Path:
    """A teleop log with a moving stripe, 9 joints, one sub-task done halfway."""
    writer = TeleopLogWriter(path, {"episode_id": episode_id or path.stem, "fps": fps, "split": split}, JOINTS)
    period = int(1e9 / fps)
    for k in range(steps):
        t = k * period
        jpeg = cv2.imencode(".jpg", striped_frame(k))[1].tobytes()
        if k == corrupt_image_at:
            jpeg = b"not a jpeg"
        q = np.full(9, 0.01 * k)
        camera_on = image_steps is None or k < image_steps  # a camera that stops early
        writer.add_step(t, jpeg if camera_on else None, q, np.zeros(9), q + 0.1, sim_state=np.arange(5.0) + k)
        if k == steps // 2:
            writer.add_event(t, "kettle", "done")
    writer.close()
    return path


def write_clip(path: Path, frames: int = 24, fps: float = 12.5, sidecar: dict | None = None) -> Path:
    write_video(path, np.stack([striped_frame(k) for k in range(frames)]), fps, sidecar)
    return path


@pytest.fixture
def one_thread():
    """Tiny models on shared cores: one thread is faster than two that wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    d = tmp_path / "data"
    (d / "logs").mkdir(parents=True)
    (d / "videos").mkdir()
    for i in range(3):
        write_log(d / "logs" / f"robot{i}.mcap", steps=30 + 5 * i)
    for i in range(2):
        write_clip(d / "videos" / f"human{i}.mp4", frames=24 + 4 * i, sidecar={"tasks": ["kettle"], "task_ends": [10]})
    return d
