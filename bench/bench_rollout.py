"""Where an evaluate rollout's time goes: physics, policy calls, SAT calls, recording the state,
and rendering the frames a rollout keeps for the viewer.

    .venv/bin/python bench/bench_rollout.py [--profile kitchen] [--rollouts 4] [--side-by-side N]
                                            [--set sat.layout=joint]

The profile's policy and SAT at their real sizes with random weights (the cost of a call does
not depend on what was learned), a random prompt skill list, and the profile's step limit. The
policy's random actions move the arm much as a trained policy does; the physics cost per step
barely depends on where the arm goes. One thread, as in an evaluate worker; `--side-by-side N`
runs N rollouts step for step with one batched policy call (evaluate's `eval.batch`; 1: one
rollout at a time).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
import torch

from xskill.config import load_profile
from xskill.data.windows import PolicyWindows
from xskill.eval.rollout import ObservationSpec, SatSkill, rollout_env, rollouts
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.models.sat import SkillAlignmentTransformer
from xskill.sim.render import SceneRenderer

Z_DIM = 128


def timed(totals: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - start
    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="kitchen")
    parser.add_argument("--rollouts", type=int, default=4)
    parser.add_argument("--side-by-side", type=int, default=1, help="rollouts run step for step, policy calls batched")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a profile override (repeatable)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    profile = load_profile(args.profile, args.set)
    rng = np.random.default_rng(0)
    length = 64
    obs = {"qpos": rng.normal(size=(length, 9)).astype(np.float32), "object_qpos": rng.normal(size=(length, 21)).astype(np.float32)}
    data = [{"obs": obs, "action": rng.normal(size=(length, 9)).astype(np.float32) * 0.1,
             "z": rng.normal(size=(length, Z_DIM)).astype(np.float32)}]
    windows = PolicyWindows(data, profile.policy.obs_horizon, profile.policy.pred_horizon)
    policy = SkillConditionedDiffusionPolicy(windows.obs_shapes, windows.action_dim, Z_DIM, profile.policy)
    policy.fit_normalizers(windows.obs, windows.action)
    policy.eval()
    sat = SkillAlignmentTransformer(profile.sat.obs, {k: v.shape[1:] for k, v in obs.items()}, Z_DIM, profile.sat).eval()
    envs = [rollout_env(profile) for _ in range(args.side_by_side)]
    totals: dict[str, float] = defaultdict(float)
    for env in envs:
        env.step = timed(totals, "physics (env.step)", env.step)
        env.get_sim_state = timed(totals, "recording the state", env.get_sim_state)
    policy.predict_action = timed(totals, "policy calls", policy.predict_action)
    sat.encode_demos = timed(totals, "SAT calls", sat.encode_demos)
    sat.read = timed(totals, "SAT calls", sat.read)
    spec = ObservationSpec.of(profile)
    started = time.perf_counter()
    states = []
    for first in range(0, args.rollouts, args.side_by_side):
        seeds = list(range(first, min(first + args.side_by_side, args.rollouts)))
        skills = [SatSkill(sat, rng.normal(size=(300, Z_DIM)).astype(np.float32)) for _ in seeds]
        done = rollouts(envs[: len(seeds)], policy, skills, spec, seeds, profile.eval.max_steps)
        states += [np.asarray(record.sim_state) for _, record in done]
    total = time.perf_counter() - started
    renderer = SceneRenderer(envs[0].model, profile.sim.render_size, profile.sim.camera)
    start = time.perf_counter()
    renderer.render_states(states[0])
    render_s = time.perf_counter() - start
    per = {name: seconds / args.rollouts for name, seconds in totals.items()}
    per["the rest (observations, loop)"] = total / args.rollouts - sum(per.values())
    print(f"profile {profile.name} {' '.join(args.set)}: {profile.eval.max_steps} steps per rollout, {args.rollouts} rollouts "
          f"{args.side_by_side} side by side, one thread")
    print("| part | s per rollout | share |\n|---|---|---|")
    for name, seconds in per.items():
        print(f"| {name} | {seconds:.2f} | {100 * seconds * args.rollouts / total:.0f} % |")
    print(f"| total | {total / args.rollouts:.2f} | 100 % |")
    print(f"rendering one kept rollout ({len(states[0])} frames at {profile.sim.render_size} px): {render_s:.2f} s")


if __name__ == "__main__":
    main()
