"""Scripted teleoperation: demonstrations of sub-task sequences in the kitchen, physics only.

Frames are rendered afterwards from the recorded sim states (exact, and failed attempts are
never rendered).
"""

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from xskill.sim.ik import N_ARM_JOINTS
from xskill.sim.kitchen import MAX_STEPS, TASKS, KitchenEnv
from xskill.sim.motion import Operator, TeleopVariation
from xskill.sim.skills import SKILLS

END_HOLD_STEPS = 4  # steps recorded after the last sub-task completes
# Step-to-step correlation of the executed-action noise: an offset lasts ~10 steps (0.8 s), long
# enough to move the arm off the planned path rather than jitter around it.
ACTION_NOISE_CORRELATION = 0.9
# Outside the perturbed phases (by default free motion towards a handle, where a policy's errors
# start) the offset fades within a few steps, or the operator would fail a grasp and lose the attempt.
CONTACT_FADE = 0.5
PROGRESS_EPSILON = 0.002  # a phase's `remaining` must shrink by this much to count as progress


@dataclass(frozen=True)
class TaskAttempt:
    task: str
    success: bool
    steps: int  # control steps from the attempt's start to completion (or to the abort)
    reason: str = ""  # why it failed, or why the demonstration stopped after it


@dataclass
class Demonstration:
    """One demonstration; array row t is the observation before action t."""

    task_order: tuple[str, ...]
    seed: int
    qpos: np.ndarray  # (T, 9)
    qvel: np.ndarray  # (T, 9)
    action: np.ndarray  # (T, 9) joint-position targets sent to KitchenEnv.step
    ee_pos: np.ndarray  # (T, 3)
    ee_quat: np.ndarray  # (T, 4)
    object_qpos: np.ndarray  # (T, 21)
    sim_state: np.ndarray  # (T, S)
    events: list[tuple[int, str, str]] = field(default_factory=list)  # (step, task, "start"|"done")
    phases: list[str] = field(default_factory=list)  # the operator's phase at each step, e.g. "kettle:reach"
    completed: list[str] = field(default_factory=list)
    success: bool = False
    task_attempts: list[TaskAttempt] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.action)

    @property
    def task_ends(self) -> list[int]:
        """The step each sub-task was done at, in order (an episode record's task_ends)."""
        return [step for step, _, kind in self.events if kind == "done"]


class _Recorder:
    def __init__(self):
        self.rows: dict[str, list[np.ndarray]] = {key: [] for key in
                                                   ("qpos", "qvel", "action", "ee_pos", "ee_quat", "object_qpos", "sim_state")}

    def add(self, observation: dict, sim_state: np.ndarray, action: np.ndarray) -> None:
        for key in ("qpos", "qvel", "ee_pos", "ee_quat", "object_qpos"):
            self.rows[key].append(observation[key])
        self.rows["sim_state"].append(sim_state)
        self.rows["action"].append(np.asarray(action, dtype=np.float64))

    def arrays(self, state_size: int) -> dict[str, np.ndarray]:
        widths = {"qpos": 9, "qvel": 9, "action": 9, "ee_pos": 3, "ee_quat": 4, "object_qpos": 21,
                  "sim_state": state_size}
        return {key: np.array(rows, dtype=np.float64).reshape(len(rows), widths[key])
                for key, rows in self.rows.items()}


class ActionPerturbation:
    """An AR(1) offset on the arm joints of each executed action, of stationary std `std`, in the
    `phases` (kinds of phase, e.g. "reach", "pull"); the identity when `std` is 0: noise-free
    demonstrations draw no numbers."""

    def __init__(self, std: float, rng: np.random.Generator, phases: Sequence[str] = ("reach",)):
        self.std, self.rng, self.phases = std, rng, tuple(phases)
        self.offset = np.zeros(N_ARM_JOINTS)

    def __call__(self, action: np.ndarray, phase: str) -> np.ndarray:
        if self.std == 0:
            return action
        if phase.split(":")[-1] in self.phases:
            rho = ACTION_NOISE_CORRELATION
            self.offset = rho * self.offset + np.sqrt(1 - rho**2) * self.std * self.rng.standard_normal(N_ARM_JOINTS)
        else:
            self.offset = CONTACT_FADE * self.offset
        executed = np.array(action, dtype=np.float64)
        executed[:N_ARM_JOINTS] += self.offset
        return executed


def demonstrate(task_order: Sequence[str], seed: int, max_steps: int = MAX_STEPS,
                variation: TeleopVariation | None = None, stuck_steps: int = 40,
                init_noise: float = 0.01) -> Demonstration:
    """Perform `task_order` with the scripted operator; deterministic in (task_order, seed).

    Success means the completed sub-tasks are exactly `task_order`, in that order (no other
    sub-task done by accident). The demonstration stops at the first failed attempt: stuck
    (no progress for `stuck_steps` steps), timeout (`max_steps`), or a wrong completion.
    """
    unknown = [task for task in task_order if task not in TASKS]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; known: {sorted(TASKS)}")
    variation = TeleopVariation() if variation is None else variation
    env = KitchenEnv(max_steps=max_steps, init_noise=init_noise)
    observation, _ = env.reset(seed=seed)
    operator = Operator(env, np.random.default_rng(seed), variation)
    perturb = ActionPerturbation(variation.action_noise, np.random.default_rng([seed, 1]), variation.action_noise_phases)
    recorder = _Recorder()
    events: list[tuple[int, str, str]] = []
    phases: list[str] = []
    attempts: list[TaskAttempt] = []

    def run_attempt(task: str, is_last: bool) -> TaskAttempt:
        nonlocal observation
        start = env.steps
        if task in env.completed:
            return TaskAttempt(task, False, 0, "already completed out of order")
        events.append((start, task, "start"))
        operator.speed_scale = float(operator.rng.uniform(*variation.speed_range))
        done_at = None
        motion, phase, best, last_progress = None, None, np.inf, start
        for command in SKILLS[task](operator):
            if command.motion != motion or command.remaining < best - PROGRESS_EPSILON:
                motion, best, last_progress = command.motion, command.remaining, env.steps
            phase = command.phase
            if env.steps - last_progress >= stuck_steps:
                reason = f"stuck: no progress for {stuck_steps} steps in {phase}"
                if done_at is not None:  # the sub-task is done, but the demonstration is over
                    return TaskAttempt(task, True, done_at - start, f"{reason} (after completion)")
                return TaskAttempt(task, False, env.steps - start, reason)
            if env.steps >= max_steps:
                if done_at is not None:
                    return TaskAttempt(task, True, done_at - start, "timeout (after completion)")
                return TaskAttempt(task, False, env.steps - start, "timeout")
            recorder.add(observation, env.get_sim_state(), command.action)
            phases.append(command.phase)
            known = env.completed
            observation, _, _, _, info = env.step(perturb(command.action, command.phase))
            for finished in info["completed"][len(known):]:
                if finished != task:
                    return TaskAttempt(task, False, env.steps - start, f"completed another task: {finished}")
                done_at = env.steps
                events.append((done_at, task, "done"))
            if done_at is not None and is_last and env.steps - done_at >= END_HOLD_STEPS:
                break
        if done_at is None:
            return TaskAttempt(task, False, env.steps - start, f"plan ended before done ({phase})")
        return TaskAttempt(task, True, done_at - start)

    for index, task in enumerate(task_order):
        attempt = run_attempt(task, index == len(task_order) - 1)
        attempts.append(attempt)
        if attempt.reason:
            break

    completed = env.completed
    return Demonstration(
        task_order=tuple(task_order), seed=seed, **recorder.arrays(env.get_sim_state().size),
        events=events, phases=phases, completed=completed,
        success=completed == list(task_order) and all(a.success for a in attempts),
        task_attempts=attempts,
    )


def random_task_order(rng: np.random.Generator, length: int = 4) -> tuple[str, ...]:
    names = list(TASKS)
    return tuple(names[i] for i in rng.choice(len(names), size=length, replace=False))


def measure_reliability(n_episodes: int, seed: int, variation: TeleopVariation | None = None,
                        max_steps: int = MAX_STEPS) -> dict:
    """Per sub-task attempt statistics over random 4-task orders drawn from all seven tasks."""
    rng = np.random.default_rng(seed)
    per_task = {task: {"attempts": 0, "successes": 0, "steps": [], "failures": {}} for task in TASKS}
    lengths, successes = [], 0
    phase_steps: Counter[str] = Counter()  # by kind of phase (reach, approach, pull, ...), all tasks
    for episode in range(n_episodes):
        order = random_task_order(rng)
        demo = demonstrate(order, seed=seed * 1_000_003 + episode, variation=variation, max_steps=max_steps)
        successes += demo.success
        phase_steps.update(phase.split(":")[-1] for phase in demo.phases)
        if demo.success:
            lengths.append(len(demo))
        for attempt in demo.task_attempts:
            stats = per_task[attempt.task]
            stats["attempts"] += 1
            if attempt.success:
                stats["successes"] += 1
                stats["steps"].append(attempt.steps)
            else:
                stats["failures"][attempt.reason] = stats["failures"].get(attempt.reason, 0) + 1
    for stats in per_task.values():
        stats["success_rate"] = stats["successes"] / stats["attempts"] if stats["attempts"] else float("nan")
        stats["mean_steps"] = float(np.mean(stats.pop("steps"))) if stats["successes"] else float("nan")
    return {
        "episodes": n_episodes,
        "demo_successes": successes,
        "mean_demo_length": float(np.mean(lengths)) if lengths else float("nan"),
        "per_task": per_task,
        "phase_share": {kind: n / max(1, phase_steps.total()) for kind, n in phase_steps.most_common()},
    }
