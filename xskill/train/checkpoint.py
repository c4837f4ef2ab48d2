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

from xskill.train.distributed import current_ranks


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


class GeneratorState:
    """A torch.Generator seen through the state_dict interface the other parts have."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator

    def state_dict(self) -> torch.Tensor:
        return self.generator.get_state()

    def load_state_dict(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)


class GlobalRngState:
    """torch's global RNG (and CUDA's on a GPU run): what draws without an explicit generator use."""

    def __init__(self, device: torch.device):
        self.device = device

    def state_dict(self) -> dict[str, torch.Tensor]:
        state = {"cpu": torch.get_rng_state()}
        if self.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.device)
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        torch.set_rng_state(state["cpu"])
        if "cuda" in state:
            torch.cuda.set_rng_state(state["cuda"], self.device)


class TrainingCheckpoint:
    """Everything a training loop restores to resume exactly where it stopped, in one file.

    `parts` are named objects with state_dict() / load_state_dict() (modules, optimizers, schedules,
    EMA, `GeneratorState`, `GlobalRngState`); the step and the curve rows travel beside them.
    `identity` is plain data naming the settings and data shapes: a checkpoint written for others
    is refused rather than silently mixed in. The saved file also loads as a model: its "config"
    is the identity and its "model" the part of that name.
    """

    def __init__(self, path: Path, identity: dict[str, Any], parts: dict[str, Any]):
        self.path, self.identity, self.parts = Path(path), identity, parts

    def resume(self) -> tuple[int, list[dict]]:
        """(step, curve rows) to continue from: (0, []) without a checkpoint."""
        if not self.path.exists():
            return 0, []
        state = load_checkpoint(self.path)
        if state.get("config") != self.identity:
            raise ValueError(
                f"{self.path} belongs to a different run (written with other settings or data shapes); "
                "remove it (or use a fresh workdir) to train from scratch"
            )
        for name, part in self.parts.items():
            part.load_state_dict(state[name])
        return state["step"], state["curve"]

    def save(self, step: int, curve_rows: list[dict]) -> None:
        """Writes the checkpoint; in data-parallel training only rank 0 does (all hold the same state)."""
        if not current_ranks().main:
            return
        state = {name: part.state_dict() for name, part in self.parts.items()}
        save_checkpoint(self.path, state | {"config": self.identity, "step": step, "curve": list(curve_rows)})
