"""The simulated Franka kitchen: model, environment, rendering, sphere agent, scripted teleoperator."""

import os

# Headless by default: EGL needs no display. Set before anything imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")
