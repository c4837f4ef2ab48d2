"""One closed-loop rollout: the robot in the kitchen, steered by a skill source and the diffusion policy.

At every replanning the skill source gives the policy its condition, then the policy turns the
last `obs_horizon` observations and that condition into an action chunk. `policy.execution`
decides what runs: `chunks` executes `action_horizon` actions of the chunk, then replans;
`ensemble` replans every step and executes the weighted mean of what the overlapping chunks
planned for this step (temporal ensembling, as ACT). Skill sources, one per `policy.condition`:
- `SatSkill`   z from SAT reading the prompt's skill tokens and the current observation (XSkill);
- `TaskSkill`  the one-hot of the first prompted sub-task not yet completed (the upper bound);
- `TrackedPromptSkill`  the robot prompt's own z at the prompt frame nearest the current state
               (a control: discovered skills without SAT);
- `NoSkill`    nothing (an unconditioned policy).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from xskill.config import Profile
from xskill.data.augment import center_crop_normalise
from xskill.data.frames import center_crop, fit_frames
from xskill.eval.metrics import in_order_completed, summarise_rollouts
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.models.normalizer import MinMaxNormalizer
from xskill.models.obs_encoder import IMAGE_KEY
from xskill.models.sat import EXECUTED_SKILLS_KEY, SkillAlignmentTransformer, memory_key, sample_skill_tokens
from xskill.sim.kitchen import KitchenEnv, task_distance


class SatSkill:
    """XSkill: SAT predicts the skill to execute from the prompt's skill list and the current state."""

    records_z = True
    env_keys: tuple[str, ...] = ()

    def __init__(self, sat: SkillAlignmentTransformer, prompt_z: np.ndarray, steps_between_calls: int = 1):
        """steps_between_calls: control steps from one call to the next (a replanning's), so that a
        SAT with history or memory reads the call nearest so many steps back, and one with skill
        memory embeds its own clip from the frames of the call nearest a clip's span back and this one."""
        self.sat = sat.eval()
        self.prompt_z = prompt_z
        self.demo: torch.Tensor | None = None
        self.calls_back = max(round(sat.params.history / steps_between_calls), 1)
        self.memory_calls = [max(round(m / steps_between_calls), 1) for m in sat.params.memory]
        self.skill_calls = [round(m / steps_between_calls) for m in sat.params.skill_memory]
        self.clip_calls = max(round(sat.clip_steps / steps_between_calls), 1) if self.skill_calls else 0
        # calls it reads back to
        self.kept = 1 + max([self.calls_back if sat.params.history else 0, *self.memory_calls, self.clip_calls])
        self.seen: list[dict[str, torch.Tensor]] = []
        self.executed: list[torch.Tensor] = []  # per call, the z of the robot's clip ending there (zeros: none yet)

    @torch.no_grad()
    def start(self, rng: np.random.Generator) -> None:
        """One draw of the prompt's skill tokens per rollout, in time order, encoded once (with
        sat.layout cross, each call then only reads it)."""
        tokens = torch.from_numpy(sample_skill_tokens(self.prompt_z, self.sat.params.tokens, rng)).float()[None]
        self.demo = self.sat.encode_demos(tokens)
        self.seen = []
        self.executed = []

    def observation(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """What SAT reads at this call, obs (1, ...) per key: obs itself; with sat.history the
        observation of `calls_back` calls ago stacked before it; with sat.memory the low-dim keys
        of the calls so many back; with sat.skill_memory the z of its own clips that ended so many
        calls back (zeros before one had). Before the first call, the first call's observation."""
        self.seen = [*self.seen, obs][-self.kept:]
        if self.skill_calls:
            self.executed = [*self.executed, self._executed_clip()][-(1 + max(self.skill_calls)):]

        def back(calls: int) -> dict[str, torch.Tensor]:
            return self.seen[max(len(self.seen) - 1 - calls, 0)]

        view = dict(obs)
        if self.sat.params.history:
            view = {k: torch.stack([back(self.calls_back)[k], v], dim=1) for k, v in obs.items()}
        if self.memory_calls:
            view |= {memory_key(k): torch.stack([back(c)[k] for c in self.memory_calls], dim=1)
                     for k in self.sat.lowdim_keys}
        if self.skill_calls:
            remembered = [self.executed[-1 - c] if c < len(self.executed) else torch.zeros(1, self.sat.z_dim)
                          for c in self.skill_calls]
            view[EXECUTED_SKILLS_KEY] = torch.stack(remembered, dim=1)
        return view

    def _executed_clip(self) -> torch.Tensor | None:
        """The z of the clip from the frame clip_calls calls back to this call's (1, D); zeros while
        the rollout is younger than a clip, as training reads it."""
        if len(self.seen) <= self.clip_calls:
            return torch.zeros(1, self.sat.z_dim)
        frames = torch.stack([self.seen[-1 - self.clip_calls][IMAGE_KEY], self.seen[-1][IMAGE_KEY]], dim=1)
        return self.sat.embed_executed(center_crop_normalise(frames, frames.shape[2]))

    @torch.no_grad()
    def __call__(self, obs: dict[str, torch.Tensor], completed: Sequence[str]) -> torch.Tensor:
        return self.sat.read(self.observation(obs), self.demo)


class TaskSkill:
    """The ground-truth skill channel: the first prompted sub-task the robot has not completed yet."""

    records_z = False
    env_keys: tuple[str, ...] = ()

    def __init__(self, policy: SkillConditionedDiffusionPolicy, prompted: Sequence[str]):
        self.policy = policy
        self.prompted = list(prompted)

    def start(self, rng: np.random.Generator) -> None:
        pass

    def __call__(self, obs: dict[str, torch.Tensor], completed: Sequence[str]) -> torch.Tensor:
        remaining = [t for t in self.prompted if t not in completed]
        return self.policy.task_condition(remaining[0] if remaining else None)


class TrackedPromptSkill:
    """A control without SAT that stays in step with the rollout: the z of the robot prompt's frame
    whose state is nearest the robot's current one, searched only forward (within `window` steps)
    from the last match, so it follows the prompt at the rollout's own pace."""

    records_z = True

    def __init__(self, policy: SkillConditionedDiffusionPolicy, prompt_obs: dict[str, np.ndarray],
                 prompt_z: np.ndarray, window: int = 40, on_sim_state: bool = False):
        """prompt_obs: the prompt's low-dim observations (T, dim) per key; prompt_z (T, D) on the same clock.
        It matches on the policy's low-dim keys, or with `on_sim_state` on every key of prompt_obs
        (the joints and the simulator's object state: a diagnostic for a camera policy, whose own
        low-dim keys are the joints alone); a key the policy does not read is normalised by its
        range over the prompt (at least the policy's obs_range_floor)."""
        self.keys = sorted(prompt_obs) if on_sim_state else policy.obs_encoder.lowdim_keys
        own = policy.obs_encoder.normalizers
        self.normalizers = {k: own[k] if k in own else
                            MinMaxNormalizer(prompt_obs[k].shape[-1]).fit(prompt_obs[k], policy.params.obs_range_floor)
                            for k in self.keys}
        self.env_keys = tuple(k for k in self.keys if k not in own)  # read from the env, not the policy's view
        self.states = self._state({k: torch.from_numpy(prompt_obs[k]).float() for k in self.keys})
        self.prompt_z = torch.from_numpy(np.asarray(prompt_z, np.float32))
        self.window = window
        self.index = 0

    def _state(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.normalizers[k].normalize(obs[k].float()) for k in self.keys], dim=-1)

    def start(self, rng: np.random.Generator) -> None:
        self.index = 0

    def __call__(self, obs: dict[str, torch.Tensor], completed: Sequence[str]) -> torch.Tensor:
        ahead = self.states[self.index : self.index + self.window]
        self.index += int((ahead - self._state(obs)).square().sum(-1).argmin())
        return self.prompt_z[self.index][None]


class NoSkill:
    """An unconditioned policy: an empty condition."""

    records_z = False
    env_keys: tuple[str, ...] = ()

    def start(self, rng: np.random.Generator) -> None:
        pass

    def __call__(self, obs: dict[str, torch.Tensor], completed: Sequence[str]) -> torch.Tensor:
        return torch.zeros(1, 0)


SkillSource = SatSkill | TaskSkill | TrackedPromptSkill | NoSkill


@torch.no_grad()
def skill_conditions(skills: Sequence[SkillSource], obs: dict[str, torch.Tensor],
                     completed: Sequence[Sequence[str]], env_obs: Sequence[dict] | None = None) -> torch.Tensor:
    """The condition of each rollout at this step (B, D) from its skill source; obs (B, ...) per key,
    the policy's view. Rollouts whose SAT is one model read it in one batched call (each its own
    encoded prompt). A source with `env_keys` (the diagnostic tracker on the simulator state) also
    reads those keys of its rollout's env observation (env_obs, one dict per rollout)."""
    if all(isinstance(s, SatSkill) and s.sat is skills[0].sat for s in skills):
        views = [s.observation({k: v[b : b + 1] for k, v in obs.items()}) for b, s in enumerate(skills)]
        return skills[0].sat.read({k: torch.cat([v[k] for v in views]) for k in views[0]},
                                  torch.cat([s.demo for s in skills]))
    conditions = []
    for b, (skill, done) in enumerate(zip(skills, completed, strict=True)):
        view = {k: v[b : b + 1] for k, v in obs.items()}
        for key in skill.env_keys:
            view[key] = torch.from_numpy(np.asarray(env_obs[b][key], np.float32))[None]
        conditions.append(skill(view, done))
    return torch.cat(conditions)


@dataclass
class RolloutRecord:
    qpos: list = field(default_factory=list)
    action: list = field(default_factory=list)
    z_pred: list = field(default_factory=list)
    sim_state: list = field(default_factory=list)
    completion_steps: list = field(default_factory=list)


@dataclass(frozen=True)
class ObservationSpec:
    """How the policy saw its training data: which keys, and for images the resize + crop."""

    kind: str  # state | image+proprio
    image_size: int  # the augment stage's stored side
    crop: int

    @classmethod
    def of(cls, profile: Profile) -> ObservationSpec:
        return cls(profile.policy.obs, profile.augment.size, profile.augment.crop)

    @property
    def camera(self) -> bool:
        return self.kind == "image+proprio"


def rollout_env(profile: Profile) -> KitchenEnv:
    """A kitchen for rollouts of the profile's policy: the evaluation's observation noise and step
    limit, and for a camera policy a camera at the render size that `rollouts` renders only at
    the steps a replanning reads."""
    camera = ObservationSpec.of(profile).camera
    return KitchenEnv(render_size=profile.sim.render_size if camera else None, init_noise=profile.sim.init_noise,
                      obs_noise=profile.eval.obs_noise, max_steps=profile.eval.max_steps, image_every_step=False,
                      camera=profile.sim.camera)


def camera_view(frames: np.ndarray, spec: ObservationSpec) -> np.ndarray:
    """(N, S, S, 3) rendered frames as the policy reads them: resized as the augment stage stores
    them, then centre-cropped."""
    return center_crop(fit_frames(frames, spec.image_size, spec.image_size, "crop"), spec.crop)


def policy_observation(obs: dict, spec: ObservationSpec) -> dict[str, np.ndarray]:
    """What the policy reads of an env observation; a camera frame of None (a step no replanning
    reads, left unrendered) becomes a blank frame."""
    if spec.camera:
        if obs.get("image") is None:
            image = np.zeros((spec.crop, spec.crop, 3), np.uint8)
        else:
            image = camera_view(obs["image"][None], spec)[0]
        return {"image": image, "qpos": obs["qpos"].astype(np.float32)}
    return {"qpos": obs["qpos"].astype(np.float32), "object_qpos": obs["object_qpos"].astype(np.float32)}


def _observe(env: KitchenEnv, obs: dict, spec: ObservationSpec, read: bool) -> dict[str, np.ndarray]:
    """The policy's view of this step. A camera frame costs more than the physics step, so it is
    rendered only when a replanning will read this step (`read`)."""
    if spec.camera and "image" not in obs:
        obs = obs | {"image": env.render() if read else None}
    return policy_observation(obs, spec)


class TemporalEnsemble:
    """This step's action from every chunk planned in the last steps that covers it: a chunk
    planned `age` steps ago weighs exp(-decay * age), so the newest plan leads and older ones
    smooth it."""

    def __init__(self, decay: float):
        self.decay = decay
        self.chunks: deque[tuple[int, np.ndarray]] = deque()

    def action(self, step: int, chunk: np.ndarray) -> np.ndarray:
        """chunk: (H, A) actions planned at `step` for steps step..step+H-1."""
        self.chunks.append((step, chunk))
        while step - self.chunks[0][0] >= len(self.chunks[0][1]):
            self.chunks.popleft()
        ages = np.array([step - planned for planned, _ in self.chunks])
        weights = np.exp(-self.decay * ages)
        actions = np.stack([c[age] for age, (_, c) in zip(ages, self.chunks, strict=True)])
        return (weights[:, None] * actions).sum(0) / weights.sum()


def _stack(history: deque) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.stack([h[k] for h in history]))[None] for k in history[0]}


@torch.no_grad()
def rollout(
    env: KitchenEnv,
    policy: SkillConditionedDiffusionPolicy,
    skill: SkillSource,
    obs_spec: ObservationSpec,
    seed: int,
    max_steps: int,
    prompted: Sequence[str] | None = None,
) -> tuple[list[str], RolloutRecord]:
    """Returns the sub-tasks completed, in order, and the recorded trajectory (z_pred only when the
    skill source predicts a z). With `prompted`, it ends once all of them are done."""
    return rollouts([env], policy, [skill], obs_spec, [seed], max_steps, None if prompted is None else [prompted])[0]


@torch.no_grad()
def rollouts(
    envs: Sequence[KitchenEnv],
    policy: SkillConditionedDiffusionPolicy,
    skills: Sequence[SkillSource],
    obs_spec: ObservationSpec,
    seeds: Sequence[int],
    max_steps: int,
    prompted: Sequence[Sequence[str]] | None = None,
) -> list[tuple[list[str], RolloutRecord]]:
    """Rollout i runs env i with skill source i and seed i; all of them side by side, step for step,
    so that each replanning is one batched policy call. Each rollout draws its own noise from its
    own seed, so its actions are those it gets alone (up to float rounding of the batched call).
    With `prompted` (rollout i's prompted sub-tasks), a rollout that has done all of its own stops
    stepping: nothing it does later can change its score."""
    count = len(envs)
    rngs = [np.random.default_rng(seed) for seed in seeds]
    generators = [torch.Generator().manual_seed(seed) for seed in seeds]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds, strict=True)]
    obs_horizon = policy.params.obs_horizon
    histories = [deque([_observe(env, o, obs_spec, read=True)] * obs_horizon, maxlen=obs_horizon)
                 for env, o in zip(envs, obs, strict=True)]
    for skill, rng in zip(skills, rngs, strict=True):
        skill.start(rng)
    records = [RolloutRecord() for _ in range(count)]
    completed: list[list[str]] = [[] for _ in range(count)]
    ensembles = [TemporalEnsemble(policy.params.ensemble_decay) if policy.params.execution == "ensemble" else None
                 for _ in range(count)]
    goals = [set(p) for p in prompted] if prompted is not None else None
    live = list(range(count))
    step = 0
    while step < max_steps and live:
        stacked = [_stack(histories[i]) for i in live]
        batch = {k: torch.cat([st[k] for st in stacked]) for k in stacked[0]}
        z = skill_conditions([skills[i] for i in live], {k: v[:, -1] for k, v in batch.items()},
                             [completed[i] for i in live], [obs[i] for i in live])
        noise = [generators[i] for i in live]
        if ensembles[0] is None:
            chunks = policy.predict_action(batch, z, generator=noise).numpy()
        else:
            plans = policy.predict_action(batch, z, generator=noise, horizon=policy.future_steps).numpy()
            chunks = np.stack([ensembles[i].action(step, plan)[None] for i, plan in zip(live, plans, strict=True)])
        ended = False
        stepping = list(live)
        executed = chunks.shape[1]
        replans = step + executed < max_steps
        for offset in range(executed):
            # the next replanning, if any, reads the last obs_horizon observations of this chunk
            read = replans and offset >= executed - obs_horizon
            for row, i in enumerate(live):
                if i not in stepping:
                    continue
                env, record, action = envs[i], records[i], chunks[row, offset]
                record.qpos.append(obs[i]["qpos"])
                record.action.append(action)
                if skills[i].records_z:
                    record.z_pred.append(z[row].numpy())
                record.sim_state.append(env.get_sim_state())
                obs[i], _, _, truncated, info = env.step(action)
                histories[i].append(_observe(env, obs[i], obs_spec, read))
                new = info["completed"][len(completed[i]):]
                record.completion_steps += [step + 1] * len(new)
                completed[i] = list(info["completed"])
                ended = ended or truncated
                if goals is not None and goals[i] <= set(completed[i]):
                    stepping.remove(i)
            step += 1
            if ended or step >= max_steps or not stepping:
                break
        live = stepping
        if ended:
            break
    return list(zip(completed, records, strict=True))


STILL_WINDOW = 60  # steps over which an arm that has stopped moving is told from one still working
STILL_JOINT_CHANGE = 0.05  # rad: below this summed change of the arm's joints it is "still"


def where_stopped(env: KitchenEnv, prompted: Sequence[str], completed: Sequence[str], record: RolloutRecord) -> dict:
    """Where a rollout ended: the first prompted sub-task not done in order (None when all were),
    its distance to done in the final state, and whether the arm still moved over the last
    STILL_WINDOW steps (stuck, or still trying)."""
    done_in_order = in_order_completed(prompted, completed)
    if done_in_order == len(prompted):
        return {"task": None, "distance": 0.0, "arm_moving": False}
    task = prompted[done_in_order]
    states = record.sim_state[-STILL_WINDOW:]
    change = float(np.abs(states[-1][:7] - states[0][:7]).sum()) if states else 0.0  # the arm's 7 joints lead qpos
    return {"task": task, "distance": round(task_distance(task, env.data.qpos), 3),
            "arm_moving": change > STILL_JOINT_CHANGE}


def prompt_skill(
    policy: SkillConditionedDiffusionPolicy,
    prompted: Sequence[str],
    prompt_z: np.ndarray | None = None,
    prompt_obs: dict | None = None,
    sat: SkillAlignmentTransformer | None = None,
    on_sim_state: bool = False,
) -> SkillSource:
    """The skill source for a rollout of a prompt: by the policy's condition the first prompted
    sub-task not yet done (task) or nothing (none); for a z policy the prompt's z, tracked along the
    prompt's own observations when they are given (`on_sim_state`: on all of them, see
    TrackedPromptSkill), else read by SAT."""
    if policy.params.condition == "task":
        return TaskSkill(policy, prompted)
    if policy.params.condition == "none":
        return NoSkill()
    if prompt_obs is not None:
        return TrackedPromptSkill(policy, prompt_obs, prompt_z, on_sim_state=on_sim_state)
    between = policy.params.action_horizon if policy.params.execution == "chunks" else 1  # steps per replanning
    return SatSkill(sat, prompt_z, between)


def rollout_scores(
    envs: Sequence[KitchenEnv],
    policy: SkillConditionedDiffusionPolicy,
    prompts: Sequence[tuple[Sequence[str], SkillSource]],
    obs_spec: ObservationSpec,
    seeds: Sequence[int],
    max_steps: int,
) -> dict[str, float]:
    """A closed-loop check: mean in-order score, full-sequence success and per-sub-task completion
    (done_<task>) over one rollout per seed, side by side (one env each); rollout r follows prompt
    r mod len(prompts), each prompt being its order and a factory of its skill source."""
    ordered = [prompts[r % len(prompts)] for r in range(len(seeds))]
    done = rollouts(envs[: len(seeds)], policy, [make() for _, make in ordered], obs_spec, seeds, max_steps,
                    [prompted for prompted, _ in ordered])
    summary = summarise_rollouts([list(prompted) for prompted, _ in ordered], [completed for completed, _ in done])
    return {"score": summary["score"], "full_success": summary["full_success"]} | {
        f"done_{t}": v for t, v in summary["per_task"].items()}
