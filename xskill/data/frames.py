"""Frame-rate and size changes shared by training-data preparation and evaluation."""

from __future__ import annotations

import cv2
import numpy as np


def resample_indices(timestamps: np.ndarray, fps: float | None) -> np.ndarray:
    """Source frame shown at each tick of the target clock (the latest frame not after it)."""
    if fps is None or len(timestamps) < 2:
        return np.arange(len(timestamps))
    ticks = np.arange(timestamps[0], timestamps[-1] + 1e-9, 1.0 / fps)
    return np.clip(np.searchsorted(timestamps, ticks + 1e-9, side="right") - 1, 0, len(timestamps) - 1)


def speed_up(length: int, ratio: float) -> np.ndarray:
    """Frame indices that play a video `ratio` times faster: frame i of the result is source
    frame floor(i * ratio), so x1.5 keeps 1/1.5 of the frames."""
    return np.floor(np.arange(int(np.ceil(length / ratio))) * ratio).astype(np.int64).clip(0, length - 1)


def square_resize(frames: np.ndarray, size: int) -> np.ndarray:
    """(T, H, W, 3): shorter side -> size, then centre crop to size x size."""
    h, w = frames.shape[1:3]
    scale = size / min(h, w)
    nh, nw = max(size, round(h * scale)), max(size, round(w * scale))
    top, left = (nh - size) // 2, (nw - size) // 2
    out = np.empty((len(frames), size, size, 3), np.uint8)
    for i, frame in enumerate(frames):
        out[i] = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)[top : top + size, left : left + size]
    return out


def center_crop(frames: np.ndarray, crop: int) -> np.ndarray:
    """(T, H, W, C) -> (T, crop, crop, C) from the centre."""
    h, w = frames.shape[1:3]
    top, left = (h - crop) // 2, (w - crop) // 2
    return frames[:, top : top + crop, left : left + crop]
