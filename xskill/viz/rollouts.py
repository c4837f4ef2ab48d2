"""Evaluation rollouts: the robot's camera beside the prompt video it was asked to follow, its joint
positions and actions, sub-task completions as events, and SAT's predicted skill against the
prompt's (their cosine similarity, and both paths through the skill space). A summary table
covers every rollout; the per-step views show the first rollout of each condition."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import rerun as rr

from xskill.eval.alignment import unit_rows
from xskill.viz.colors import PREDICTED_COLOR, PROMPT_COLOR
from xskill.viz.columns import frame_index, send_series, send_video
from xskill.viz.run_outputs import RunOutputs
from xskill.viz.skill_space import ROOT as SKILL_SPACE
from xskill.viz.skill_space import SkillSpace, log_trajectory

ROOT = "rollouts"
SHOWN_PER_CONDITION = 1  # every rollout's camera would make the recording grow with the evaluation


def rollout_entity(rollout_id: str) -> str:
    return f"{ROOT}/{rr.escape_entity_path_part(str(rollout_id))}"


def trajectory_entity(rollout_id: str, which: str) -> str:
    return f"{SKILL_SPACE}/rollouts/{rr.escape_entity_path_part(str(rollout_id))}/{which}"


def choose_rollouts(rows: list[dict]) -> list[dict]:
    """The first rollout of each condition, preferring those evaluate rendered frames for."""
    shown: dict[str, list[dict]] = defaultdict(list)
    for row in sorted(rows, key=lambda r: r.get("frames_index", -1) < 0):
        if len(shown[row["condition"]]) < SHOWN_PER_CONDITION:
            shown[row["condition"]].append(row)
    return [row for group in shown.values() for row in group]


def log_rollout(rec: rr.RecordingStream, outputs: RunOutputs, space: SkillSpace | None, row: dict) -> None:
    """Everything about one rollout."""
    data = outputs.store("evaluate", "rollouts").get_episode(row["index"])
    base = rollout_entity(row["rollout_id"])
    if row.get("frames_index", -1) >= 0:  # evaluate renders only `eval.record_frames` rollouts
        frames = outputs.store("evaluate", "rollout_frames").get_episode(row["frames_index"])["image"]
        send_video(rec, f"{base}/camera", frames)
    for key in ("qpos", "action"):
        send_series(rec, f"{base}/{key}", data[key], [f"{key}[{i}]" for i in range(data[key].shape[1])])
    has_z = "z_pred" in data  # rollouts of a task- or un-conditioned policy have no z
    if has_z:
        similarity = (unit_rows(data["z_pred"]) * unit_rows(data["z_prompt"])).sum(-1)
        send_series(rec, f"{base}/skill_similarity", similarity, ["cos(predicted z, prompt z)"])
    log_events(rec, f"{base}/events", row, len(data["action"]))
    prompt = outputs.record(row["prompt_embodiment"], row["prompt_id"])
    if prompt is not None:
        send_video(rec, f"{base}/prompt", outputs.store("ingest", prompt.embodiment).get_episode(prompt.index, ["image"])["image"])
    if space is not None and has_z:
        log_trajectory(rec, trajectory_entity(row["rollout_id"], "predicted"), space.projection(data["z_pred"]), PREDICTED_COLOR,
                       f"{row['rollout_id']} predicted z")
        log_trajectory(rec, trajectory_entity(row["rollout_id"], "prompt"), space.projection(data["z_prompt"]), PROMPT_COLOR,
                       f"{row['rollout_id']} prompt z")


def log_events(rec: rr.RecordingStream, entity: str, row: dict, steps: int) -> None:
    """The prompt at the start, each completed sub-task at its step, the score at the end."""
    frames = [0, *row["completion_steps"], steps - 1]
    texts = [f"prompt {row['prompt_id']} ({row['prompt_embodiment']}): {' -> '.join(row['prompted'])}",
             *(f"completed {task}" for task in row["completed"]),
             f"score {row['score']:.2f}, {'full success' if row['full_success'] else 'not all sub-tasks done'}"]
    levels = ["INFO", *["INFO"] * len(row["completed"]), "INFO" if row["full_success"] else "WARN"]
    rec.send_columns(entity, indexes=frame_index(np.asarray(frames)), columns=rr.TextLog.columns(text=texts, level=levels))


def log_summary(rec: rr.RecordingStream, rows: list[dict]) -> None:
    """Score and full-success rate per condition, over every rollout."""
    by_condition: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        by_condition[row["condition"]].append(row)
    lines = ["| condition | rollouts | mean score | full success |", "|---|---|---|---|"]
    for condition, group in by_condition.items():
        score = np.mean([r["score"] for r in group])
        success = np.mean([bool(r["full_success"]) for r in group])
        lines.append(f"| {condition} | {len(group)} | {score:.2f} | {success:.0%} |")
    rec.log(f"{ROOT}/summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
