"""Which code ran: the git commit of the checkout and whether the files that decide a stage's result
(the package, the profiles, the dependency pins) had uncommitted changes; an edit to the docs or
the benchmarks does not make a run's code differ.

Every lock entry records it when its stage commits, so a report can say which code produced each
stage, and warn when one run's stages come from different code.
"""

from __future__ import annotations

import subprocess

from xskill.config import REPO_ROOT

CODE_PATHS = ("xskill", "pipeline", "stages.yaml", "pyproject.toml", "constraints.txt")


def code_version() -> dict[str, str | bool | None]:
    """{"commit": short hash or None outside a git checkout, "dirty": tracked CODE_PATHS changed}."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "--short=7", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS) if commit else None
    return {"commit": commit, "dirty": bool(status)}


def describe_version(version: dict | None) -> str:
    """'abc1234', 'abc1234+changes' or 'unknown' (an entry written before versions were recorded)."""
    if not version or not version.get("commit"):
        return "unknown"
    return version["commit"] + ("+changes" if version.get("dirty") else "")
