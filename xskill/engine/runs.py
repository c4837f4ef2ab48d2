"""Run folders: `runs/<run-id>/`, one per run, `runs/latest` pointing at the newest.

    runs/<run>/
      profile.yaml        the resolved profile of the last `run`
      xskill.lock.json    per stage: fingerprint, its components, timing, counts
      <stage>/            committed outputs (replaced by an atomic rename)
      .work/<stage>/      scratch that survives a crash (checkpoints, finished episodes) for resume
      .tmp/               outputs being built
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from xskill.config import Profile

LOCK_FILE = "xskill.lock.json"
PROFILE_FILE = "profile.yaml"
RUN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class RunError(RuntimeError):
    pass


def default_runs_root() -> Path:
    return Path(os.environ.get("XSKILL_RUNS", "runs"))


def resolve_run(root: Path, name: str | None, profile_name: str) -> Path:
    """`latest` -> the newest run; None -> the profile's name; anything else must be a plain name."""
    if name == "latest":
        link = root / "latest"
        if not link.exists():
            raise RunError(f"{root}: no runs yet (runs/latest does not exist)")
        return (root / os.readlink(link)) if link.is_symlink() else link
    name = name or profile_name
    if not RUN_NAME.match(name):
        raise RunError(f"run name '{name}': use letters, digits, '.', '_' or '-' (no paths)")
    return root / name


def mark_latest(root: Path, run_dir: Path) -> None:
    link = root / "latest"
    tmp = root / f".latest-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(run_dir.name)
    os.replace(tmp, link)


def list_runs(root: Path) -> list[Path]:
    if not root.is_dir():
        return []
    return sorted((p for p in root.iterdir() if p.is_dir() and not p.is_symlink() and (p / LOCK_FILE).exists()),
                  key=lambda p: (p / LOCK_FILE).stat().st_mtime)


@contextmanager
def run_lock(run_dir: Path, wait: bool = False):
    """One pipeline at a time per run folder: a second one refuses (or waits with wait=True)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    handle = open(run_dir / ".lock", "w")
    try:
        flags = fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB
        try:
            fcntl.flock(handle, flags)
        except BlockingIOError:
            raise RunError(f"{run_dir}: another xskill process is working on this run (use --wait to queue)") from None
        yield
    finally:
        handle.close()


def read_lock(run_dir: Path) -> dict[str, Any]:
    path = run_dir / LOCK_FILE
    if not path.exists():
        return {"stages": {}}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunError(f"{path}: corrupt lock file ({exc}); delete it to rerun every stage") from exc


def write_lock(run_dir: Path, lock: dict[str, Any]) -> None:
    tmp = run_dir / f".{LOCK_FILE}.tmp"
    tmp.write_text(json.dumps(lock, indent=1, sort_keys=True, default=str))
    os.replace(tmp, run_dir / LOCK_FILE)


def save_profile(run_dir: Path, profile: Profile) -> None:
    tmp = run_dir / f".{PROFILE_FILE}.tmp"
    tmp.write_text(yaml.safe_dump(profile.model_dump(mode="json"), sort_keys=False))
    os.replace(tmp, run_dir / PROFILE_FILE)
