"""Runs the DAG with DVC's semantics: a stage is skipped only when its fingerprint is unchanged
and its outputs are intact, and every run or skip says why.

A stage writes into a fresh temporary folder; only when it returns are its outputs moved into
place by a rename and its lock entry replaced, so a crash (even SIGKILL) leaves the last good
outputs and lock. Scratch in `.work/<stage>/` survives crashes so long stages resume.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from xskill.config import Profile
from xskill.engine.executor import Executor, make_executor
from xskill.engine.fingerprint import (
    Components,
    HashCache,
    code_hash,
    input_hashes,
    module_hashes,
    param_values,
)
from xskill.engine.provenance import code_version
from xskill.engine.runs import read_lock, write_lock
from xskill.engine.stages import StageSpec, load_stages

DISABLED = "disabled"


class StageFailed(RuntimeError):
    pass


@dataclass
class StageContext:
    """What a stage's run(ctx) gets: its parameters, where to write, and the upstream outputs."""

    name: str
    profile: Profile
    run_dir: Path
    out: Path  # write outputs here; committed atomically when run() returns
    work: Path  # scratch kept across crashes of this stage (same fingerprint): resume state
    executor: Executor
    console: Console
    verbose: bool = False

    def upstream(self, stage: str) -> Path:
        return self.run_dir / stage


@dataclass
class StageState:
    name: str
    status: str  # up to date | stale | never run | disabled
    reasons: list[str] = field(default_factory=list)
    fingerprint: str = ""


class Pipeline:
    def __init__(
        self,
        run_dir: Path,
        profile: Profile,
        console: Console | None = None,
        executor: Executor | None = None,
        stages: dict[str, StageSpec] | None = None,
        verbose: bool = False,
    ):
        self.run_dir = Path(run_dir)
        self.profile = profile
        self.stages = stages or load_stages()
        self.console = console or Console()
        self.executor = executor or make_executor(profile.engine, show_progress=not self.console.quiet)
        self.verbose = verbose
        self.hashes = HashCache(self.run_dir.parent / ".hash-cache.json")
        self._components: dict[str, Components | None] = {}

    # -- fingerprints and status ---------------------------------------------------------------
    def enabled(self, name: str) -> bool:
        when = self.stages[name].when
        return bool(self.profile.get(when)) if when else True

    def components(self, name: str) -> Components | None:
        """None for a disabled stage."""
        if name not in self._components:
            spec = self.stages[name]
            if not self.enabled(name):
                self._components[name] = None
            else:
                upstream = {}
                for dep in spec.deps:
                    c = self.components(dep)
                    upstream[dep] = c.fingerprint() if c else DISABLED
                self._components[name] = Components(
                    command=f"{spec.module} deps={list(spec.deps)} inputs={list(spec.inputs)} "
                    f"params={list(spec.params)} outs={list(spec.outs)}",
                    upstream=upstream,
                    inputs=input_hashes(self.profile, spec.inputs, self.hashes),
                    params=param_values(self.profile, spec.params),
                    code=code_hash(spec.module),
                )
        return self._components[name]

    def state(self, name: str, lock: dict[str, Any] | None = None) -> StageState:
        lock = lock if lock is not None else read_lock(self.run_dir)
        current = self.components(name)
        if current is None:
            return StageState(name, DISABLED, [f"{self.stages[name].when} is false"])
        entry = lock["stages"].get(name)
        if entry is None:
            return StageState(name, "never run", [], current.fingerprint())
        reasons = explain_change(Components(**entry["components"]), current)
        missing = [o for o in self.stages[name].outs if not (self.run_dir / name / o).exists()]
        reasons += [f"output {name}/{o} is missing" for o in missing]
        return StageState(name, "stale" if reasons else "up to date", reasons, current.fingerprint())

    def status(self) -> list[StageState]:
        lock = read_lock(self.run_dir)
        return [self.state(name, lock) for name in self.stages]

    def adopt(self, other_run: Path) -> list[str]:
        """Share another run's committed outputs for every stage whose fingerprint is the same
        here (hard links, no copy): sibling runs of an ablation compute each stage once."""
        theirs = read_lock(other_run)["stages"]
        mine = read_lock(self.run_dir)
        adopted = []
        for name in self.stages:
            current = self.components(name)
            entry = theirs.get(name)
            if current is None or entry is None or entry["fingerprint"] != current.fingerprint():
                continue
            if self.state(name, mine).status == "up to date" or not (other_run / name).is_dir():
                continue
            tmp = self.run_dir / ".tmp" / f"{name}-adopted-{os.getpid()}"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(other_run / name, tmp, copy_function=os.link)
            self._commit(name, tmp)
            mine["stages"][name] = {**entry, "adopted_from": str(other_run)}
            write_lock(self.run_dir, mine)
            adopted.append(name)
        return adopted

    # -- running -------------------------------------------------------------------------------
    def plan(self, until: str | None = None, only: str | None = None) -> list[str]:
        names = list(self.stages)
        for stage in (until, only):
            if stage is not None and stage not in self.stages:
                raise StageFailed(f"unknown stage '{stage}'; stages: {', '.join(names)}")
        if only:
            return [only]
        if until:
            return names[: names.index(until) + 1]
        return names

    def run(self, until: str | None = None, only: str | None = None, force: bool = False, dry_run: bool = False) -> list[StageState]:
        self._clean_tmp()
        states = []
        for name in self.plan(until, only):
            state = self.state(name)
            states.append(state)
            if state.status == DISABLED:
                self.console.print(f"[dim]{name}: disabled ({state.reasons[0]})[/]")
                continue
            if state.status == "up to date" and not force:
                self.console.print(f"[green]{name}[/]: skipped, up to date ({state.fingerprint})")
                continue
            for dep in self.stages[name].deps:
                if self.enabled(dep) and not (self.run_dir / dep).is_dir():
                    raise StageFailed(f"{name}: upstream stage '{dep}' has no outputs yet; run it first (xskill run --until {dep})")
            why = "forced" if force and state.status == "up to date" else describe(state)
            if dry_run:
                self.console.print(f"[yellow]{name}[/]: would run ({why})")
                continue
            self.console.print(f"[yellow]{name}[/]: running ({why})")
            self._execute(name)
        self.hashes.save()
        return states

    def require_data_parallel(self, name: str) -> StageSpec:
        spec = self.stages.get(name)
        if spec is None or not spec.data_parallel:
            raise StageFailed(f"'{name}' is not a data-parallel stage; under torchrun run one of: "
                              + ", ".join(s for s, sp in self.stages.items() if sp.data_parallel))
        return spec

    def follow(self, name: str, force: bool = False) -> None:
        """Take part, as a launched rank other than 0, in the training of data-parallel stage `name`
        whenever rank 0 runs it (the same state and fingerprint decide it on the shared run folder).
        Rank 0 holds the run lock and commits the outputs; this rank writes nothing into the run:
        its scratch is a private temporary folder, and it leaves when training is done."""
        from xskill.train.distributed import FollowerDone  # torch: only where training runs

        spec = self.require_data_parallel(name)
        state = self.state(name)
        if state.status == DISABLED or (state.status == "up to date" and not force):
            return
        work = self.run_dir / ".work" / name  # rank 0 prepares it; read for resume, written by rank 0
        with tempfile.TemporaryDirectory(prefix=f"xskill-{name}-follower-") as tmp:
            ctx = StageContext(name, self.profile, self.run_dir, Path(tmp), work, self.executor, self.console)
            try:
                spec.runner()(ctx)
            except FollowerDone:
                return
        raise StageFailed(f"{name}: finished without training on this rank")

    def _clean_tmp(self) -> None:
        # We hold the run lock, so anything in .tmp is left over from a killed process.
        shutil.rmtree(self.run_dir / ".tmp", ignore_errors=True)

    def _execute(self, name: str) -> None:
        spec = self.stages[name]
        components = self.components(name)
        fingerprint = components.fingerprint()
        tmp = self.run_dir / ".tmp" / f"{name}-{os.getpid()}"
        tmp.mkdir(parents=True)
        work = self._work_dir(name, fingerprint)
        ctx = StageContext(name, self.profile, self.run_dir, tmp, work, self.executor, self.console, self.verbose)
        started = time.time()
        try:
            counts = spec.runner()(ctx) or {}
            missing = [o for o in spec.outs if not (tmp / o).exists()]
            if missing:
                raise StageFailed(f"{name}: finished without writing {', '.join(missing)}")
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._commit(name, tmp)
        lock = read_lock(self.run_dir)
        lock["stages"][name] = {
            "fingerprint": fingerprint,
            "components": asdict(components),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
            "duration_s": round(time.time() - started, 3),
            "counts": counts,
            "code_version": code_version(),
            "code_modules": module_hashes(self.stages[name].module),
        }
        write_lock(self.run_dir, lock)
        shutil.rmtree(work, ignore_errors=True)
        self.console.print(f"[green]{name}[/]: done in {time.time() - started:.1f}s {format_counts(counts)}")

    def _work_dir(self, name: str, fingerprint: str) -> Path:
        """Scratch kept for resume, but only for the same fingerprint: other inputs, fresh start."""
        work = self.run_dir / ".work" / name
        marker = work / ".fingerprint"
        if work.exists() and (not marker.exists() or marker.read_text() != fingerprint):
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        marker.write_text(fingerprint)
        return work

    def _commit(self, name: str, tmp: Path) -> None:
        final = self.run_dir / name
        old = self.run_dir / ".tmp" / f"{name}-replaced-{os.getpid()}"
        if final.exists():
            os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)


def explain_change(before: Components, now: Components) -> list[str]:
    reasons = []
    if before.command != now.command:
        reasons.append("stage declaration changed in stages.yaml")
    for dep in sorted(set(before.upstream) | set(now.upstream)):
        if before.upstream.get(dep) != now.upstream.get(dep):
            reasons.append(f"upstream '{dep}' changed")
    changed = sorted(p for p in set(before.inputs) | set(now.inputs) if before.inputs.get(p) != now.inputs.get(p))
    for path in changed[:3]:
        kind = "added" if path not in before.inputs else "removed" if path not in now.inputs else "changed"
        reasons.append(f"input {path} {kind}")
    if len(changed) > 3:
        reasons.append(f"and {len(changed) - 3} more inputs changed")
    for key in sorted(set(before.params) | set(now.params)):
        if before.params.get(key) != now.params.get(key):
            reasons.append(f"param {key}: {before.params.get(key)!r} -> {now.params.get(key)!r}")
    if before.code != now.code:
        reasons.append("code changed")
    return reasons


def describe(state: StageState) -> str:
    return "never run" if state.status == "never run" else "; ".join(state.reasons)


def format_counts(counts: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in counts.items() if not isinstance(v, dict | list))
