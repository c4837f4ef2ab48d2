"""A trained policy executed in chunks of other action horizons (actions run per predicted chunk
before replanning; also for a policy whose profile ensembles), without retraining: the horizon is
used only at execution. Rollouts of the run's first held-out order with the policy's own skill
source for `task` and `none` policies, the evaluate stage's seeds and settings.

    python bench/bench_action_horizon.py --run runs/kitchen-task --horizons 8,15 --rollouts 50

Prints per horizon the in-order score, full-sequence success and per-sub-task completion.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.config import load_profile  # noqa: E402
from xskill.eval.rollout import ObservationSpec, prompt_skill, rollout_env, rollout_scores  # noqa: E402
from xskill.train.policy import load_policy  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a run with a task- or none-conditioned policy")
    parser.add_argument("--horizons", default="8,15", help="comma-separated action horizons")
    parser.add_argument("--rollouts", type=int, default=50)
    args = parser.parse_args()
    profile = load_profile(args.run / "profile.yaml")
    policy = load_policy(args.run / "policy-train" / "policy.pt")
    if policy.params.condition == "z":
        raise SystemExit(f"{args.run}: a z-conditioned policy needs SAT or a prompt; evaluate it with `xskill evaluate`")
    orders = profile.collect.validation_orders  # a setting is chosen here: never on the test orders
    if not orders:
        raise SystemExit(f"{args.run}: its profile has no collect.validation_orders to choose the horizon on")
    envs = [rollout_env(profile) for _ in range(args.rollouts)]
    spec = ObservationSpec.of(profile)
    seeds = [profile.eval.seed + r for r in range(args.rollouts)]
    for horizon in map(int, args.horizons.split(",")):
        limit = policy.params.pred_horizon - policy.params.obs_horizon + 1
        if not 1 <= horizon <= limit:
            raise SystemExit(f"action horizon {horizon}: must be 1-{limit} for this policy (pred_horizon - obs_horizon + 1)")
        policy.params = policy.params.model_copy(update={"action_horizon": horizon, "execution": "chunks"})
        prompts = [(order, functools.partial(prompt_skill, policy, order)) for order in orders]
        started = time.perf_counter()
        scores = rollout_scores(envs, policy, prompts, spec, seeds, profile.eval.max_steps)
        print(json.dumps({"run": args.run.name, "action_horizon": horizon, "rollouts": len(seeds),
                          **{k: round(v, 3) for k, v in scores.items()}, "seconds": round(time.perf_counter() - started)}),
              flush=True)


if __name__ == "__main__":
    main()
