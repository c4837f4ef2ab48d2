"""Frame-rate and size changes shared by training-data preparation and evaluation."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

Fit = Literal["pad", "crop"]

# Rates within 1 % count as the same rate (29.97 and 30 fps): no frame is dropped or repeated.
RATE_TOLERANCE = 0.01


def same_rate(a: float, b: float) -> bool:
    return abs(a - b) <= RATE_TOLERANCE * max(a, b)


def resample_indices(timestamps: np.ndarray, fps: float | None) -> np.ndarray:
    """Source frame shown at each tick of the target clock (the latest frame not after it)."""
    if fps is None or len(timestamps) < 2:
        return np.arange(len(timestamps))
    ticks = np.arange(timestamps[0], timestamps[-1] + 1e-9, 1.0 / fps)
    return np.clip(np.searchsorted(timestamps, ticks + 1e-9, side="right") - 1, 0, len(timestamps) - 1)


def resampled_index(indices: np.ndarray, source_index: int) -> int:
    """Where a source frame (e.g. a sub-task's end) lands after resampling with `indices`: the last
    resampled frame taken at or before it."""
    return max(0, int(np.searchsorted(indices, source_index, side="right")) - 1)


def speed_up(length: int, ratio: float) -> np.ndarray:
    """Frame indices that play a video `ratio` times faster: frame i of the result is source
    frame floor(i * ratio), so x1.5 keeps 1/1.5 of the frames."""
    return np.floor(np.arange(int(np.ceil(length / ratio))) * ratio).astype(np.int64).clip(0, length - 1)


def center_crop(frames: np.ndarray, crop: int) -> np.ndarray:
    """(T, H, W, C) -> (T, crop, crop, C) from the centre."""
    h, w = frames.shape[1:3]
    top, left = (h - crop) // 2, (w - crop) // 2
    return frames[:, top : top + crop, left : left + crop]


def fit_frame(frame: np.ndarray, height: int, width: int, fit: Fit) -> np.ndarray:
    """Resize to (height, width) keeping the aspect ratio: black bars (pad) or a centre crop."""
    h, w = frame.shape[:2]
    if (h, w) == (height, width):
        return frame
    scale = min(height / h, width / w) if fit == "pad" else max(height / h, width / w)
    new_h, new_w = max(1, round(h * scale)), max(1, round(w * scale))
    shrinking = new_h * new_w < h * w
    resized = cv2.resize(frame, (new_w, new_h), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    if fit == "crop":
        top, left = (new_h - height) // 2, (new_w - width) // 2
        return np.ascontiguousarray(resized[top : top + height, left : left + width])
    out = np.zeros((height, width, *frame.shape[2:]), dtype=frame.dtype)
    top, left = (height - new_h) // 2, (width - new_w) // 2
    out[top : top + new_h, left : left + new_w] = resized
    return out


def fit_frames(frames: np.ndarray, height: int, width: int, fit: Fit) -> np.ndarray:
    if frames.shape[1:3] == (height, width):
        return frames
    out = np.empty((len(frames), height, width, *frames.shape[3:]), dtype=frames.dtype)
    for i, frame in enumerate(frames):
        out[i] = fit_frame(frame, height, width, fit)
    return out
