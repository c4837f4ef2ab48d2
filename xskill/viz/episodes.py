"""Episodes side by side: for each chosen id, the robot episode and its human counterpart (the human
episode with the same id, as the simulator's sphere-agent re-render is), each with its camera, its
prototype and ground-truth sub-task as state lanes, and its trajectory through the skill space.

The `frame` timeline counts training frames (the skill vectors' time base); the camera shows the
ingest frame each one came from.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from xskill.engine.runs import RunError
from xskill.io.tables import EpisodeRecord
from xskill.viz.colors import EMBODIMENT_COLORS, prototype_color
from xskill.viz.columns import send_states, send_video
from xskill.viz.run_outputs import EMBODIMENTS, RunOutputs
from xskill.viz.skill_space import ROOT as SKILL_SPACE
from xskill.viz.skill_space import SkillSpace, log_trajectory

ROOT = "episodes"
TRAJECTORIES = f"{SKILL_SPACE}/episodes"
SHOWN_PER_SPLIT = 2
LISTED_IDS = 8


class UnknownEpisode(RunError):
    pass


def episode_root(episode_id: str) -> str:
    return f"{ROOT}/{rr.escape_entity_path_part(episode_id)}"


def episode_entity(episode_id: str, embodiment: str) -> str:
    return f"{episode_root(episode_id)}/{embodiment}"


def trajectory_entity(episode_id: str, embodiment: str) -> str:
    return f"{TRAJECTORIES}/{rr.escape_entity_path_part(episode_id)}/{embodiment}"


def choose_episodes(records: list[EpisodeRecord], requested: list[str] | None) -> dict[str, list[str]]:
    """Episode id -> the embodiments that have it. By default, per split, up to two ids both
    embodiments have; where there are none, the first episode of each embodiment."""
    by_id: dict[str, list[str]] = {}
    for embodiment in EMBODIMENTS:
        for record in records:
            if record.embodiment == embodiment:
                by_id.setdefault(record.id, []).append(embodiment)
    if requested is not None:
        unknown = [i for i in requested if i not in by_id]
        if unknown:
            listed = ", ".join(list(by_id)[:LISTED_IDS])
            raise UnknownEpisode(f"unknown episode id {', '.join(map(repr, unknown))}; valid ids include {listed} ({len(by_id)} in all)")
        return {i: by_id[i] for i in requested}
    chosen: dict[str, list[str]] = {}
    for split in ("train", "prompt"):
        in_split = [r for r in records if r.split == split]
        pairs = [i for i in dict.fromkeys(r.id for r in in_split) if len(by_id[i]) == len(EMBODIMENTS)]
        if pairs:
            picks = pairs[:SHOWN_PER_SPLIT]
        else:
            picks = [next(r.id for r in in_split if r.embodiment == e) for e in EMBODIMENTS if any(r.embodiment == e for r in in_split)]
        chosen.update({i: by_id[i] for i in picks})
    return chosen


def log_episode(rec: rr.RecordingStream, outputs: RunOutputs, space: SkillSpace | None, episode_id: str, embodiment: str) -> None:
    """Everything about one episode of one embodiment."""
    record = outputs.record(embodiment, episode_id)
    base = episode_entity(episode_id, embodiment)
    source_index = outputs.source_index(record)
    send_video(rec, f"{base}/camera", outputs.store("ingest", embodiment).frames(record.index, source_index))
    subtasks = outputs.subtasks(record)
    if subtasks is not None:
        send_states(rec, f"{base}/subtask", subtasks)
    key = (embodiment, episode_id)
    if space is not None:
        if space.prototypes is not None:
            ids = space.prototypes[key]
            colors = {f"prototype {k}": prototype_color(k) for k in np.unique(ids).tolist()}
            send_states(rec, f"{base}/prototype", np.array([f"prototype {k}" for k in ids.tolist()]), colors)
        log_trajectory(rec, trajectory_entity(episode_id, embodiment), space.points[key], EMBODIMENT_COLORS[embodiment],
                       f"{episode_id} ({embodiment})")
