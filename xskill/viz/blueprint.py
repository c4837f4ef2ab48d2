"""The layout the recording opens with, so nothing has to be dragged into place: an overview tab
(skill space, the first episode's cameras side by side, its prototype / sub-task lanes), then a
tab for the whole skill space, one per episode, one per rollout, and one with every training curve."""

from __future__ import annotations

from dataclasses import dataclass, field

import rerun.blueprint as rrb

from xskill.viz import episodes, rollouts, skill_space, training
from xskill.viz.columns import FRAME
from xskill.viz.run_outputs import EMBODIMENTS


@dataclass
class Contents:
    """What a recording holds, as far as the layout needs to know."""

    skill_space: bool = False  # projected skill vectors, so trajectories in 3-D
    clouds: bool = False  # the skill-space point clouds
    episodes: dict[str, list[str]] = field(default_factory=dict)  # episode id -> embodiments shown
    rollouts: dict[str, bool] = field(default_factory=dict)  # rollout id -> has its prompt video
    training: dict[str, list[str]] = field(default_factory=dict)  # stage -> metrics
    training_steps: dict[str, tuple[int, int]] = field(default_factory=dict)  # stage -> (first, last) step
    fps: float | None = None  # playback rate of the `frame` timeline: the episodes' own


def build_blueprint(contents: Contents) -> rrb.Blueprint:
    tabs = [overview_tab(contents)] if contents.skill_space or contents.episodes else []
    if contents.clouds:
        tabs.append(skill_space_view("Skill space", [episodes.TRAJECTORIES]))
    tabs += [episode_tab(i, embodiments, contents.skill_space) for i, embodiments in contents.episodes.items()]
    tabs += [rollout_tab(i, has_prompt, contents.skill_space) for i, has_prompt in contents.rollouts.items()]
    if contents.training:  # on both timelines (see viz/training.py)
        tabs.append(rrb.Grid(*training_views(contents.training, contents.training_steps), name="Training"))
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FRAME, fps=contents.fps),
        auto_views=False,
    )


def skill_space_view(name: str, trajectories: list[str]) -> rrb.Spatial3DView:
    """The two clouds plus only the given trajectories (entity paths), framed on the clouds."""
    contents = [f"{skill_space.ROOT}/{e}" for e in EMBODIMENTS] + [f"{t}/**" for t in trajectories]
    eye = rrb.EyeControls3D(position=skill_space.EYE_POSITION, look_target=skill_space.EYE_TARGET)
    return rrb.Spatial3DView(name=name, origin="/", contents=contents, eye_controls=eye)


def cameras(episode_id: str, embodiments: list[str]) -> rrb.Horizontal:
    return rrb.Horizontal(*(rrb.Spatial2DView(name=f"{episode_id} ({e})", origin=f"{episodes.episode_entity(episode_id, e)}/camera")
                            for e in embodiments))


def lanes(episode_id: str) -> rrb.StateTimelineView:
    return rrb.StateTimelineView(name=f"{episode_id}: prototype and sub-task", origin=episodes.episode_root(episode_id))


def overview_tab(contents: Contents) -> rrb.Container:
    left, right = [], []
    first = next(iter(contents.episodes.items()), None)
    if contents.skill_space:
        shown = [episodes.trajectory_entity(first[0], e) for e in first[1]] if first else []
        left.append(skill_space_view("Skill space", shown))
    if first:
        right += [cameras(*first), lanes(first[0])]
    if right:
        left.append(rrb.Vertical(*right, row_shares=[2, 1]))
    return rrb.Horizontal(*left, name="Overview")


def episode_tab(episode_id: str, embodiments: list[str], with_skill_space: bool) -> rrb.Container:
    top = [cameras(episode_id, embodiments)]
    if with_skill_space:
        top.append(skill_space_view("Skill space", [episodes.trajectory_entity(episode_id, e) for e in embodiments]))
    return rrb.Vertical(rrb.Horizontal(*top), lanes(episode_id), row_shares=[3, 1], name=f"Episode {episode_id}")


def rollout_tab(rollout_id: str, has_prompt: bool, with_skill_space: bool) -> rrb.Container:
    base = rollouts.rollout_entity(rollout_id)
    top = [rrb.Spatial2DView(name="robot camera", origin=f"{base}/camera")]
    if has_prompt:
        top.append(rrb.Spatial2DView(name="prompt video", origin=f"{base}/prompt"))
    if with_skill_space:
        top.append(skill_space_view("predicted vs prompt z", [rollouts.trajectory_entity(rollout_id, w) for w in ("predicted", "prompt")]))
    series = [rrb.TimeSeriesView(name=name, origin=f"{base}/{key}")
              for key, name in (("qpos", "joint positions"), ("action", "actions"), ("skill_similarity", "cosine(predicted z, prompt z)"))]
    bottom = rrb.Horizontal(rrb.TextLogView(name="events", origin=f"{base}/events"),
                            rrb.TextDocumentView(name="all rollouts", origin=f"{rollouts.ROOT}/summary"))
    return rrb.Vertical(rrb.Horizontal(*top), rrb.Horizontal(*series), bottom, row_shares=[3, 2, 1], name=f"Rollout {rollout_id}")


def training_views(curves: dict[str, list[str]], steps: dict[str, tuple[int, int]]) -> list[rrb.TimeSeriesView]:
    """Each plot shows its stage's whole run of steps: not the viewer's default, a window that
    follows the time cursor, nor a range linked to the other stages' (1000 skill steps, 5000 policy)."""
    views = []
    for stage, metrics in curves.items():
        first, last = steps[stage]
        span = rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=first), end=rrb.TimeRangeBoundary.absolute(seq=last))
        views += [rrb.TimeSeriesView(name=f"{stage} {metric}", origin=training.metric_entity(stage, metric),
                                     axis_x=rrb.TimeAxis(link="Independent", view_range=span)) for metric in metrics]
    return views
