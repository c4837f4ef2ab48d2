"""The sphere embodiment: same kinematic tree and qpos layout, no robot geom in view."""

import mujoco
import numpy as np

from xskill.sim.kitchen import INIT_QPOS, load_kitchen_model
from xskill.sim.motion import is_robot_body
from xskill.sim.render import SceneRenderer, visible_geoms
from xskill.sim.sphere import SPHERE_GEOM, load_sphere_model


def posed(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = INIT_QPOS
    mujoco.mj_forward(model, data)
    return data


def robot_geoms(model: mujoco.MjModel) -> set[int]:
    mount = model.body("panda0_link0").parentid[0]  # the robot's pedestal counts too
    return {g for g in range(model.ngeom)
            if is_robot_body(model, model.geom_bodyid[g]) or model.geom_bodyid[g] == mount}


def test_qpos_layout_is_the_kitchen_one():
    kitchen, sphere = load_kitchen_model(), load_sphere_model()
    assert (sphere.nq, sphere.nv, sphere.nu, sphere.nbody) == (kitchen.nq, kitchen.nv, kitchen.nu, kitchen.nbody)
    for j in range(kitchen.njnt):
        assert sphere.joint(j).name == kitchen.joint(j).name
        assert sphere.jnt_qposadr[j] == kitchen.jnt_qposadr[j]
    np.testing.assert_allclose(sphere.body_mass, kitchen.body_mass)


def test_segmentation_shows_no_robot_geom_only_the_sphere():
    kitchen, sphere = load_kitchen_model(), load_sphere_model()
    assert visible_geoms(kitchen, posed(kitchen), 48) & robot_geoms(kitchen)
    seen = visible_geoms(sphere, posed(sphere), 48)
    assert seen & robot_geoms(sphere) == {sphere.geom(SPHERE_GEOM).id}


def test_sphere_sits_at_the_end_effector_and_replays_robot_states():
    kitchen, sphere = load_kitchen_model(), load_sphere_model()
    sphere_data, kitchen_data = posed(sphere), posed(kitchen)
    np.testing.assert_allclose(sphere_data.geom_xpos[sphere.geom(SPHERE_GEOM).id],
                               kitchen_data.site_xpos[kitchen.site("end_effector").id], atol=1e-9)
    states = np.stack([np.concatenate([INIT_QPOS, np.zeros(kitchen.nv)])] * 2)
    states[1, 0] += 0.3
    frames = SceneRenderer(sphere, 24).render_states(states)
    assert frames.shape == (2, 24, 24, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[1])  # the sphere moved with joint 1
