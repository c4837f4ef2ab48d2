"""Per-frame data goes to Rerun in one batch per entity (`send_columns`), on the `frame` timeline:
logging row by row (set_time + log) was ~40x slower for 3000 rows of 9 scalars."""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

FRAME = "frame"
JPEG_QUALITY = 80  # JPEG: 24x smaller than raw pixels for 280 camera-like (noisy) 128-px frames


def frame_index(frames: np.ndarray | int) -> list[rr.TimeColumn]:
    frames = np.arange(frames) if isinstance(frames, int) else np.asarray(frames)
    return [rr.TimeColumn(FRAME, sequence=frames)]


def send_video(rec: rr.RecordingStream, entity: str, images: np.ndarray) -> None:
    """(T, H, W, 3) uint8 RGB frames as JPEG-encoded images, frame t at time t."""
    blobs = [cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[1].tobytes()
             for image in images]
    rec.log(entity, rr.EncodedImage.from_fields(media_type="image/jpeg"), static=True)
    rec.send_columns(entity, indexes=frame_index(len(blobs)), columns=rr.EncodedImage.columns(blob=blobs))


def send_states(rec: rr.RecordingStream, entity: str, states: np.ndarray, colors: dict[str, tuple[int, int, int]] | None = None) -> None:
    """A per-frame label as a state lane: one StateChange where the label changes, not one per
    frame. `colors` (one per distinct label) replaces the viewer's own."""
    states = np.asarray(states).astype(str)
    changes = np.flatnonzero(np.r_[True, states[1:] != states[:-1]])
    if colors is not None:
        values = sorted(colors)
        rec.log(entity, rr.StateConfiguration(values=values, colors=[colors[v] for v in values]), static=True)
    rec.send_columns(entity, indexes=frame_index(changes), columns=rr.StateChange.columns(state=states[changes]))


def send_series(rec: rr.RecordingStream, entity: str, values: np.ndarray, names: list[str]) -> None:
    """(T,) or (T, C) values as C named lines, row t at frame t."""
    values = np.asarray(values, dtype=np.float64)
    rec.log(entity, rr.SeriesLines(names=names), static=True)
    rec.send_columns(entity, indexes=frame_index(len(values)), columns=rr.Scalars.columns(scalars=values))
