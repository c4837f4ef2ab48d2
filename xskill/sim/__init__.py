"""Simulation: the Franka kitchen, its renderers, the sphere embodiment and a scripted
teleoperator that produces demonstrations."""

import os

# Offscreen rendering needs a GL backend chosen before mujoco is imported; EGL works headless.
os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.sim.kitchen import (  # noqa: E402
    EVAL_ORDER,
    TASKS,
    KitchenEnv,
    completed_tasks,
    load_kitchen_model,
    task_done,
)
from xskill.sim.render import SceneRenderer, free_camera, render_segmentation  # noqa: E402
from xskill.sim.sphere import load_sphere_model  # noqa: E402
from xskill.sim.teleop import (  # noqa: E402
    Demonstration,
    TaskAttempt,
    TeleopVariation,
    demonstrate,
    measure_reliability,
)

__all__ = [
    "EVAL_ORDER",
    "TASKS",
    "Demonstration",
    "KitchenEnv",
    "SceneRenderer",
    "TaskAttempt",
    "TeleopVariation",
    "completed_tasks",
    "demonstrate",
    "load_kitchen_model",
    "load_sphere_model",
    "measure_reliability",
    "free_camera",
    "render_segmentation",
    "task_done",
]
