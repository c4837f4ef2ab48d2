"""One Rerun recording of a run: the skill space, episodes side by side, evaluation rollouts and
training curves, laid out by the blueprint.

Everything a view needs is read first, so the layout can name what is there and a bad request
(an unknown episode id) fails before anything is written. A view whose stage outputs are missing
is skipped with a warning: a run still in progress can be looked at.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.compute as pc
import rerun as rr

from xskill.engine.executor import progress_bar
from xskill.engine.runs import RunError
from xskill.viz.blueprint import Contents, build_blueprint
from xskill.viz.episodes import choose_episodes, log_episode
from xskill.viz.rollouts import choose_rollouts, log_rollout, log_summary
from xskill.viz.run_outputs import STAGES_WITH_CURVES, MissingOutput, RunOutputs
from xskill.viz.skill_space import load_skill_space, log_skill_space
from xskill.viz.training import STEP, curve_metrics, log_curves

VIEWS = ("embeddings", "episodes", "rollouts", "training")
APPLICATION_ID = "xskill"


@dataclass
class Report:
    path: Path
    warnings: list[str] = field(default_factory=list)  # what is missing, and so not shown


def write_recording(run_dir: Path, path: Path, views: list[str] | None = None, episode_ids: list[str] | None = None,
                    show_progress: bool = True) -> Report:
    views = list(views or VIEWS)
    unknown = [v for v in views if v not in VIEWS]
    if unknown:
        raise RunError(f"unknown view {', '.join(map(repr, unknown))}; choose from {', '.join(VIEWS)}")
    outputs = RunOutputs(run_dir)
    report = Report(path)
    contents, jobs = plan(outputs, views, episode_ids, report.warnings.append)
    if not jobs:
        raise RunError(f"{run_dir}: nothing to show ({'; '.join(report.warnings)})")

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")  # a crash never leaves a half-written viz.rrd
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.set_log_time_enabled(False)  # the wall clock of logging means nothing here; keep the timeline list short
    rec.save(partial, default_blueprint=build_blueprint(contents))
    rec.send_recording_name(run_dir.name)
    try:
        bar = progress_bar()
        bar.disable = not show_progress
        with bar:
            task = bar.add_task(f"writing {path.name}", total=len(jobs), status="")
            for name, log, args in jobs:
                bar.update(task, status=name)
                log(rec, *args)
                bar.advance(task)
            bar.update(task, status="")
        rec.flush()
        rec.disconnect()
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, path)
    return report


Job = tuple[str, Callable[..., object], tuple]


def plan(outputs: RunOutputs, views: list[str], episode_ids: list[str] | None, warn: Callable[[str], None]) -> tuple[Contents, list[Job]]:
    """What each view will log, from what the run folder holds."""
    contents, jobs = Contents(), []
    space, no_space = None, ""
    if {"embeddings", "episodes", "rollouts"} & set(views):
        try:
            space = load_skill_space(outputs, warn)
            contents.skill_space = True
        except MissingOutput as exc:
            no_space = str(exc)

    if "embeddings" in views:
        if space is None:
            warn(f"embeddings: not shown: {no_space}")
        else:
            contents.clouds = True
            jobs.append(("skill space", log_skill_space, (space,)))

    if "episodes" in views:
        try:
            chosen = choose_episodes(outputs.episodes, episode_ids)
        except MissingOutput as exc:
            warn(f"episodes: not shown: {exc}")
        else:
            if space is None:
                warn(f"episodes: shown without prototypes or skill-space paths: {no_space}")
            contents.episodes = chosen
            contents.fps = next((r.fps for r in outputs.episodes if r.id in chosen), None)
            jobs += [(f"episode {i} ({e})", log_episode, (outputs, space, i, e)) for i, embodiments in chosen.items() for e in embodiments]

    if "rollouts" in views:
        try:
            rows = outputs.rollouts
        except MissingOutput as exc:
            warn(f"rollouts: not shown: {exc}")
        else:
            if space is None:
                warn(f"rollouts: shown without skill-space paths: {no_space}")
            jobs.append(("rollout summary", log_summary, (rows,)))
            for row in choose_rollouts(rows):
                contents.rollouts[str(row["rollout_id"])] = outputs.record(row["prompt_embodiment"], row["prompt_id"]) is not None
                jobs.append((f"rollout {row['rollout_id']}", log_rollout, (outputs, space, row)))

    if "training" in views:
        try:
            curves = outputs.curves()
        except MissingOutput as exc:
            warn(f"training: not shown: {exc}")
        else:
            missing = [s for s in STAGES_WITH_CURVES if s not in curves]
            if missing:
                warn(f"training: no curves yet from {', '.join(missing)}")
            contents.training = {stage: curve_metrics(table) for stage, table in curves.items()}
            contents.training_steps = {stage: (int(pc.min(table[STEP]).as_py()), int(pc.max(table[STEP]).as_py()))
                                       for stage, table in curves.items()}
            jobs += [(f"{stage} curves", log_curves, (stage, table)) for stage, table in curves.items()]
    return contents, jobs
