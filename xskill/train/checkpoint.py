"""Checkpoints that survive a crash and load safely.

A checkpoint is a plain dict of state dicts, tensors and numbers, written to a temporary file and
renamed into place, so a kill during the write leaves the previous checkpoint intact. Loading uses
`weights_only=True`: a checkpoint from elsewhere can hold tensors, never code.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    try:
        return torch.load(Path(path), map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt or foreign file: say which one
        raise ValueError(f"{path}: not a readable xskill checkpoint ({exc})") from exc


def pick_device(requested: str = "auto") -> torch.device:
    """'auto' -> CUDA when present, else CPU; 'cuda' without a GPU is an error, not a silent fallback."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("engine.device is 'cuda' but no CUDA device is available")
    return torch.device(requested)


def resume_state(path: Path, identity: dict[str, Any], key: str = "config") -> dict[str, Any] | None:
    """The checkpoint to resume from, or None to start fresh. A checkpoint written for other
    settings or data is refused rather than silently mixed in."""
    path = Path(path)
    if not path.exists():
        return None
    state = load_checkpoint(path)
    if state.get(key) != identity:
        raise ValueError(
            f"{path} belongs to a different run (written with other settings or data shapes); "
            "remove it (or use a fresh workdir) to train from scratch"
        )
    return state
