"""The skill space in 3-D: every frame's z of both embodiments projected by PCA, one static point
cloud per embodiment coloured by prototype, and trajectories (a path plus the current point on the
`frame` timeline) that other views add for the episodes and rollouts they show."""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr

from xskill.eval.alignment import unit_rows
from xskill.io.tables import NO_TASK
from xskill.viz.colors import EMBODIMENT_COLORS, prototype_color
from xskill.viz.columns import frame_index
from xskill.viz.run_outputs import EMBODIMENTS, MissingOutput, RunOutputs

ROOT = "skill_space"
CLOUD_RADIUS = rr.Radius.ui_points(3.5)  # screen-sized: the PCA extent differs from run to run
CURRENT_RADIUS = rr.Radius.ui_points(7.0)
PATH_RADIUS = rr.Radius.ui_points(1.0)


@dataclass
class Projection:
    mean: np.ndarray
    axes: np.ndarray  # (3, D): the top principal directions, scaled so the cloud spans about a unit ball

    @classmethod
    def fit(cls, z: np.ndarray) -> Projection:
        points = unit_rows(z)  # prototypes score the normalised z: the geometry worth projecting.astype(np.float64)
        mean = points.mean(0)
        centred = points - mean
        # SVD of the (D, D) scatter matrix, not of the (N, D) frames: same directions, ~20x faster at N = 28k.
        u, _, _ = np.linalg.svd(centred.T @ centred)
        axes = np.zeros((3, z.shape[1]))
        axes[: min(3, u.shape[1])] = u.T[:3]  # fewer than 3 dimensions: the missing axes stay flat
        # A barely trained encoder spreads z over ~1e-3: rescaled, every run opens at the same zoom.
        reach = np.percentile(np.linalg.norm(centred @ axes.T, axis=1), 95)
        return cls(mean, axes / reach if reach > 0 else axes)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return ((unit_rows(z) - self.mean) @ self.axes.T).astype(np.float32)


@dataclass
class SkillSpace:
    projection: Projection
    points: dict[tuple[str, str], np.ndarray]  # (embodiment, episode id) -> (T, 3)
    prototypes: dict[tuple[str, str], np.ndarray] | None  # same keys -> (T,) ids; None without prototype-cluster
    prototype_labels: list[str]  # class id k -> "prototype k (dominant sub-task)"


def load_skill_space(outputs: RunOutputs, warn: Callable[[str], None]) -> SkillSpace:
    """Raises MissingOutput without skill-embed; without prototype-cluster the points keep
    their embodiment's colour."""
    z = {(r.embodiment, r.id): outputs.skill_vectors(r) for r in outputs.episodes}
    projection = Projection.fit(np.concatenate(list(z.values())))
    points = {key: projection(value) for key, value in z.items()}
    try:
        prototypes = outputs.prototypes
        count = outputs.prototype_count
    except MissingOutput as exc:
        warn(f"prototypes: {exc}; the skill space is coloured by embodiment, episodes have no prototype lane")
        return SkillSpace(projection, points, None, [])
    subtasks = {(r.embodiment, r.id): outputs.subtasks(r) for r in outputs.episodes}
    return SkillSpace(projection, points, prototypes, prototype_labels(count, prototypes, subtasks))


def prototype_labels(count: int, prototypes: dict, subtasks: dict) -> list[str]:
    """Name each prototype after the ground-truth sub-task most of its frames do, where known."""
    votes: dict[int, Counter] = defaultdict(Counter)
    for key, ids in prototypes.items():
        names = subtasks.get(key)
        if names is None:
            continue
        for k, name in zip(ids.tolist(), names.tolist(), strict=True):
            if name != NO_TASK:
                votes[k][name] += 1
    return [f"prototype {k} ({votes[k].most_common(1)[0][0]})" if votes[k] else f"prototype {k}" for k in range(count)]


# Where 3-D views look from: the projection puts the cloud's centre at 0 and nearly all of it
# within distance 1 (the viewer's own framing would also take in trajectories that stray far).
EYE_POSITION, EYE_TARGET = (2.8, 2.2, 1.8), (0.0, 0.0, 0.0)


def log_skill_space(rec: rr.RecordingStream, space: SkillSpace) -> None:
    """The prototype names and colours, and one static cloud per embodiment."""
    if space.prototypes is not None:
        classes = [rr.AnnotationInfo(id=k, label=label, color=prototype_color(k)) for k, label in enumerate(space.prototype_labels)]
        rec.log(ROOT, rr.AnnotationContext(classes), static=True)
    for embodiment in EMBODIMENTS:
        keys = [key for key in space.points if key[0] == embodiment]
        if not keys:
            continue
        points = np.concatenate([space.points[key] for key in keys])
        if space.prototypes is not None:
            cloud = rr.Points3D(points, class_ids=np.concatenate([space.prototypes[key] for key in keys]), radii=CLOUD_RADIUS)
        else:
            cloud = rr.Points3D(points, colors=EMBODIMENT_COLORS[embodiment], radii=CLOUD_RADIUS)
        rec.log(f"{ROOT}/{embodiment}", cloud, static=True)


def log_trajectory(rec: rr.RecordingStream, entity: str, points: np.ndarray, color: tuple[int, int, int], label: str) -> None:
    """A path through the space (static) and where it is at each frame."""
    rec.log(f"{entity}/path", rr.LineStrips3D([points], colors=color, radii=PATH_RADIUS), static=True)
    rec.log(f"{entity}/now", rr.Points3D.from_fields(colors=color, radii=CURRENT_RADIUS, labels=label, show_labels=True), static=True)
    rec.send_columns(f"{entity}/now", indexes=frame_index(len(points)), columns=rr.Points3D.columns(positions=points))
