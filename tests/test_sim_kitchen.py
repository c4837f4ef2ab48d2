"""The kitchen environment: task definitions, state handling, action clipping."""

import ast
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from xskill.sim import kitchen
from xskill.sim.kitchen import COMPLETION_THRESHOLD, INIT_QPOS, TASKS, KitchenEnv, completed_tasks, task_done


def gymnasium_robotics_constants() -> dict:
    """OBS_ELEMENT_INDICES / OBS_ELEMENT_GOALS / BONUS_THRESH read from the package source as
    data: importing the env module would import its (crashing) environment class."""
    package = Path(next(iter(importlib.util.find_spec("gymnasium_robotics").submodule_search_locations)))
    tree = ast.parse((package / "envs" / "franka_kitchen" / "kitchen_env.py").read_text())
    constants = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
            if name in ("OBS_ELEMENT_INDICES", "OBS_ELEMENT_GOALS"):
                constants[name] = {ast.literal_eval(key): ast.literal_eval(value.args[0])
                                   for key, value in zip(node.value.keys, node.value.values, strict=True)}
            elif name == "BONUS_THRESH":
                constants[name] = ast.literal_eval(node.value)
    return constants


def test_tasks_match_gymnasium_robotics():
    published = gymnasium_robotics_constants()
    assert published["BONUS_THRESH"] == COMPLETION_THRESHOLD
    names = {name.replace(" ", "_"): name for name in published["OBS_ELEMENT_INDICES"]}
    assert set(names) == set(TASKS)
    for ours, theirs in names.items():
        assert list(TASKS[ours].qpos_indices) == published["OBS_ELEMENT_INDICES"][theirs]
        assert list(TASKS[ours].goal) == published["OBS_ELEMENT_GOALS"][theirs]


def test_task_done_uses_the_l2_threshold():
    qpos = INIT_QPOS.copy()
    assert completed_tasks(qpos) == set()
    qpos[22] = -0.75 + 0.29  # microwave just inside the threshold
    assert task_done("microwave", qpos)
    qpos[22] = -0.75 + 0.31
    assert not task_done("microwave", qpos)


def test_burner_tasks_are_knobs_2_and_4():
    # The table's qpos indices move the knob bodies whose sites the teleoperator uses.
    model = kitchen.load_kitchen_model()
    owner = {model.jnt_qposadr[j]: model.body(model.jnt_bodyid[j]).name for j in range(model.njnt)}
    assert owner[TASKS["bottom_burner"].qpos_indices[0]] == "knob 2"
    assert owner[TASKS["top_burner"].qpos_indices[0]] == "knob 4"


def test_reset_is_deterministic_and_noisy_only_on_the_arm():
    env = KitchenEnv(init_noise=0.01)
    first, info = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.allclose(first["qpos"], other["qpos"])
    assert np.all(np.abs(first["qpos"][:7] - INIT_QPOS[:7]) <= 0.01 + 1e-12)
    np.testing.assert_array_equal(first["object_qpos"], INIT_QPOS[9:])
    assert info["completed"] == [] and info["sim_state"].dtype == np.float64
    assert {key: value.shape for key, value in first.items()} == {
        "qpos": (9,), "qvel": (9,), "ee_pos": (3,), "ee_quat": (4,), "object_qpos": (21,)}


def test_step_clips_targets_to_velocity_and_control_limits():
    env = KitchenEnv()
    obs, _ = env.reset(seed=0)
    far = obs["qpos"] + 2.0
    target = env.clip_action(far)
    step_limit = kitchen.JOINT_VELOCITY_LIMITS * kitchen.CONTROL_TIMESTEP
    np.testing.assert_allclose(target, np.minimum(obs["qpos"] + step_limit, env.model.actuator_ctrlrange[:, 1]))
    env.step(far)
    np.testing.assert_allclose(env.data.ctrl, target)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(7))


def test_sim_state_round_trip_and_wrong_size_message():
    env = KitchenEnv()
    env.reset(seed=0)
    env.step(env.data.qpos[:9] + 0.05)
    state = env.get_sim_state()
    assert state.shape == (env.model.nq + env.model.nv,)
    env.reset(seed=1)
    env.set_sim_state(state)
    np.testing.assert_array_equal(env.get_sim_state(), state)
    with pytest.raises(ValueError, match=r"shape \(10,\), expected \(59,\)"):
        env.set_sim_state(np.zeros(10))


def test_completion_is_recorded_once_in_order():
    env = KitchenEnv()
    env.reset(seed=0)
    state = env.get_sim_state()
    state[22] = -0.8  # microwave open
    env.set_sim_state(state)
    hold = env.data.qpos[:9].copy()
    _, reward, _, _, info = env.step(hold)
    assert info["completed"] == ["microwave"] and reward == 1.0
    _, reward, _, truncated, info = env.step(hold)
    assert info["completed"] == ["microwave"] and reward == 0.0 and not truncated


def test_truncates_at_max_steps_and_adds_noise_and_images_on_request():
    env = KitchenEnv(max_steps=2, obs_noise=0.01, render_size=24)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (24, 24, 3) and obs["image"].dtype == np.uint8
    assert not np.allclose(obs["qpos"], env.data.qpos[:9])  # noisy observation, exact state
    hold = env.data.qpos[:9].copy()
    assert not env.step(hold)[3]
    assert env.step(hold)[3]
    env.close()
