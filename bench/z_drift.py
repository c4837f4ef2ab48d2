"""How far a prompt's z can be from the z the policy trained on, over a built run's robot z.

    python bench/z_drift.py --run runs/kitchen

Prints the mean cosine between two z of one training demonstration `lag` steps apart, and, for
each validation prompt, the cosine between its z and the z of the training step whose state
(joints and object positions, each scaled by its range) is nearest: what a policy that reads only
its own demonstration's exact z meets when a prompt drives it. A diagnostic: it reads the
simulator's object state, which no training loss or choice may.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from xskill.config import load_profile
from xskill.engine.pipeline import StageContext
from xskill.eval.alignment import unit_rows
from xskill.stages.inputs import robot_episodes


def state(episode: dict) -> np.ndarray:
    return np.concatenate([episode["obs"]["qpos"], episode["obs"]["object_qpos"]], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a run built through skill-embed (state observations)")
    parser.add_argument("--lags", type=int, nargs="+", default=[1, 4, 8, 12, 16, 24])
    parser.add_argument("--stride", type=int, default=5, help="every n-th prompt step is matched")
    args = parser.parse_args()
    profile = load_profile(args.run / "profile.yaml", [])
    ctx = StageContext("z-drift", profile, args.run, args.run / ".tmp", args.run / ".work", executor=None, console=None)
    train = robot_episodes(ctx, "state", "train")[1]
    records, prompts = robot_episodes(ctx, "state", "validation")
    for lag in args.lags:
        same_demo = np.concatenate([np.sum(unit_rows(ep["z"][lag:]) * unit_rows(ep["z"][:-lag]), -1) for ep in train])
        print(f"two z of one demonstration {lag} steps apart: mean cosine {same_demo.mean():.3f}")
    states = np.concatenate([state(ep) for ep in train])
    zs = np.concatenate([ep["z"] for ep in train])
    scale = np.maximum(states.max(0) - states.min(0), profile.policy.obs_range_floor)
    states = states / scale
    for record, prompt in zip(records, prompts, strict=True):
        query = state(prompt)[:: args.stride] / scale
        nearest = [int(np.argmin(((states - q) ** 2).sum(1))) for q in query]
        c = np.sum(unit_rows(prompt["z"][:: args.stride]) * unit_rows(zs[nearest]), -1)
        print(f"validation prompt {' > '.join(record.tasks)}: cosine to the nearest training state's z "
              f"median {np.median(c):.3f}, mean {c.mean():.3f}, 10th percentile {np.percentile(c, 10):.3f}")


if __name__ == "__main__":
    main()
