"""The paper's second embodiment: the kitchen with the arm replaced by a floating sphere.

Robot trajectories are re-rendered, not re-simulated: every robot geom is removed, the bodies,
joints and qpos layout stay, and a sphere rides on panda0_link7 at the end-effector site, so a
robot log's sim states replayed with mj_forward show the sphere doing the same task.
"""

import mujoco
import numpy as np

from xskill.sim.kitchen import END_EFFECTOR_SITE, load_kitchen_spec, robot_bodies

SPHERE_RADIUS = 0.05
SPHERE_RGBA = (0.1, 0.85, 0.2, 1.0)  # green: no other object in the kitchen is green
SPHERE_GEOM = "agent_sphere"


def load_sphere_model() -> mujoco.MjModel:
    spec = load_kitchen_spec()
    original = spec.compile()  # also gives every spec element its compiled id
    for body in robot_bodies(spec):
        keep_inertia(body, original)
        for geom in list(body.geoms):
            spec.delete(geom)
    site = spec.site(END_EFFECTOR_SITE)
    site.parent.add_geom(
        name=SPHERE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[SPHERE_RADIUS, 0, 0],
        pos=site.pos,
        rgba=SPHERE_RGBA,
        contype=0,
        conaffinity=0,
        group=0,
        mass=0,
    )
    return spec.compile()


def keep_inertia(body: mujoco.MjsBody, original: mujoco.MjModel) -> None:
    """Pin the body's mass and inertia to the original's: without geoms it would have none."""
    compiled = original.body(body.id)
    body.explicitinertial = True
    body.mass = float(compiled.mass[0])
    body.inertia = np.maximum(compiled.inertia, mujoco.mjMINVAL * 10)
    body.ipos = compiled.ipos
    body.iquat = compiled.iquat
