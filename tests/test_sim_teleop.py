"""The scripted teleoperator (physics only, no rendering)."""

import itertools

import numpy as np
import pytest

from xskill.sim.kitchen import TASKS, KitchenEnv
from xskill.sim.teleop import TeleopVariation, demonstrate


@pytest.mark.parametrize("task", list(TASKS))
def test_each_task_succeeds(task):
    # Fixed seeds: single attempts succeed ~80-97 % depending on the task (bench/bench_sim.py).
    for seed in (1, 2):
        demo = demonstrate([task], seed=seed)
        assert demo.success, demo.task_attempts
        assert demo.completed == [task]
        kinds = [(name, kind) for _, name, kind in demo.events]
        assert kinds == [(task, "start"), (task, "done")]
        attempt = demo.task_attempts[0]
        assert attempt.success and attempt.reason == "" and 0 < attempt.steps < len(demo)


@pytest.mark.parametrize("task", ["light_switch", "slide_cabinet", "kettle"])
def test_tasks_after_the_hinge_door_is_open(task):
    # The open door stands in the way of the arm's usual paths to these; before the transits
    # planned from the start posture and the hinge exit out of the door's swing, they failed
    # in most demonstrations (bench/bench_sim.py).
    demos = [demonstrate(["hinge_cabinet", task], seed=seed, max_steps=400) for seed in range(5)]
    assert sum(demo.success for demo in demos) >= 4, [demo.task_attempts for demo in demos]


def test_kettle_after_both_upper_doors_are_open():
    # With the hinge and slide doors open every swing from the slide cabinet to the kettle was
    # blocked, and the Cartesian way round missed the handle: 0 of 11 (bench_sim.py --order).
    # Backing out in front of the cabinets and swinging from there reaches it.
    demos = [demonstrate(["hinge_cabinet", "slide_cabinet", "kettle"], seed=seed, max_steps=480) for seed in range(5)]
    assert sum(demo.success for demo in demos) >= 4, [demo.task_attempts for demo in demos]


def test_two_task_demo_arrays_and_determinism():
    first = demonstrate(["light_switch", "slide_cabinet"], seed=5)
    again = demonstrate(["light_switch", "slide_cabinet"], seed=5)
    assert first.success and first.completed == ["light_switch", "slide_cabinet"]
    steps = len(first)
    shapes = {"qpos": 9, "qvel": 9, "action": 9, "ee_pos": 3, "ee_quat": 4, "object_qpos": 21, "sim_state": 59}
    for key, width in shapes.items():
        assert getattr(first, key).shape == (steps, width)
        np.testing.assert_array_equal(getattr(first, key), getattr(again, key))
    assert first.events == again.events
    # One phase per step, each task's steps in one run, in the demonstrated order.
    assert len(first.phases) == steps and first.phases == again.phases
    runs = [task for task, _ in itertools.groupby(phase.split(":")[0] for phase in first.phases)]
    assert runs == ["light_switch", "slide_cabinet"]
    done_step = [step for step, task, kind in first.events if task == "slide_cabinet" and kind == "done"][0]
    assert steps - done_step < 8  # ends a few steps after the last task


def test_different_seeds_give_different_demonstrations():
    a, b = demonstrate(["kettle"], seed=1), demonstrate(["kettle"], seed=2)
    assert a.success and b.success
    assert len(a) != len(b) or not np.allclose(a.action, b.action)


def test_a_frozen_operator_is_aborted_as_stuck():
    frozen = TeleopVariation(speed_range=(1e-4, 1e-4))
    demo = demonstrate(["microwave", "kettle"], seed=0, variation=frozen, stuck_steps=15)
    assert not demo.success and len(demo.task_attempts) == 1
    assert demo.task_attempts[0].reason.startswith("stuck: no progress for 15 steps")
    assert len(demo) < 60


def test_replaying_actions_reproduces_the_demonstration():
    demo = demonstrate(["microwave", "light_switch"], seed=2)
    assert demo.success
    env = KitchenEnv()
    env.reset(seed=2)  # the logged actions are the whole command: no hidden gravity term
    states = []
    for action in demo.action:
        states.append(env.get_sim_state())
        _, _, _, _, info = env.step(action)
    assert info["completed"] == demo.completed
    np.testing.assert_array_equal(np.array(states), demo.sim_state)


def test_unknown_task_is_rejected():
    with pytest.raises(ValueError, match="unknown tasks"):
        demonstrate(["dishwasher"], seed=0)


def test_action_perturbation_moves_free_motion_and_fades_in_contact():
    """DART-style noise: a slowly varying offset of the stated std on the arm joints while
    reaching, fading within a few steps once in contact; none at all (no draws) at std 0."""
    from xskill.sim.teleop import ActionPerturbation

    action = np.arange(9, dtype=np.float64)
    rng = np.random.default_rng(0)
    untouched = ActionPerturbation(0.0, rng)
    assert untouched(action, "kettle:reach") is action and rng.bit_generator.state == np.random.default_rng(0).bit_generator.state

    perturb = ActionPerturbation(0.05, np.random.default_rng(1))
    offsets = np.array([perturb(action, "kettle:reach") - action for _ in range(4000)])
    assert np.all(offsets[:, 7:] == 0)  # the gripper is never perturbed
    assert 0.04 < offsets[:, :7].std() < 0.06
    assert np.corrcoef(offsets[1:, 0], offsets[:-1, 0])[0, 1] > 0.8  # slowly varying, not jitter
    faded = [np.abs(perturb(action, "kettle:grasp") - action).max() for _ in range(10)]
    np.testing.assert_allclose(faded[1:], 0.5 * np.array(faded[:-1]))  # halves every step: gone in ~10
    assert faded[0] > 0.01


def test_action_perturbation_acts_in_the_phases_asked_for():
    """With the pull phases asked for, a grasped door's swing is perturbed and free motion is not."""
    from xskill.sim.teleop import ActionPerturbation

    action = np.zeros(9)
    perturb = ActionPerturbation(0.05, np.random.default_rng(1), phases=("pull",))
    pulled = np.array([perturb(action, "hinge_cabinet:pull") for _ in range(2000)])
    assert 0.04 < pulled[:, :7].std() < 0.06
    reached = [np.abs(perturb(action, "kettle:reach")).max() for _ in range(10)]
    np.testing.assert_allclose(reached[1:], 0.5 * np.array(reached[:-1]))  # fades, as in contact


def test_the_hinge_pull_keeps_the_handle_when_the_arm_strays():
    # A policy's hand strays off the demonstrated arc; with the hand turned 0.4 rad past the pull
    # the handle slid out of the fingers under 0.02 rad of joint noise in 8 of 10 of these pulls,
    # turned 0.7 in 3 (the door stalled mid-swing with the fingers closed on nothing).
    noisy = TeleopVariation(action_noise=0.02, action_noise_phases=("pull",))
    opened = [demonstrate(["hinge_cabinet"], seed=seed, variation=noisy).success for seed in range(10)]
    assert sum(opened) >= 5, opened


def test_perturbed_demonstration_records_the_operators_targets():
    """With action noise the arm leaves the noise-free path, and what is logged stays the
    operator's own targets (its corrections), so the demonstration still succeeds."""
    clean = demonstrate(("microwave",), seed=3)
    noisy = demonstrate(("microwave",), seed=3, variation=TeleopVariation(action_noise=0.05))
    assert clean.success and noisy.success
    steps = min(len(clean), len(noisy))
    assert np.abs(noisy.qpos[:steps, :7] - clean.qpos[:steps, :7]).max() > 0.02
    lag = np.abs(noisy.action[:steps, :7] - noisy.qpos[:steps, :7]).mean()
    assert lag < 0.5  # targets near the arm: corrections, not the perturbed commands' drift
