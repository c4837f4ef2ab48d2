"""Draws a profile's validation and test orders once, reproducibly (`pipeline/kitchen.yaml` holds
its output, with the command in a comment).

Candidates are random orders of `collect.tasks_per_episode` of the seven sub-tasks, drawn as the
training orders are; one is kept when the scripted operator completes it, as collect would record a
prompt (no action noise), on every one of `--seeds` seeds. The paper's order is always a test
order; the first kept candidates fill the other test slots, the next ones the validation slots.

    python bench/draw_orders.py --profile kitchen --seed 28 --test 3 --validation 2
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from xskill.config import load_profile
from xskill.sim import kitchen
from xskill.sim.motion import TeleopVariation
from xskill.sim.teleop import demonstrate

PAPER_ORDER = ("microwave", "kettle", "light_switch", "slide_cabinet")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="kitchen")
    parser.add_argument("--seed", type=int, default=28, help="seeds the draw of candidate orders")
    parser.add_argument("--test", type=int, default=3, help="test orders, the paper's among them")
    parser.add_argument("--validation", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=3, help="operator seeds an order must all complete")
    args = parser.parse_args()
    profile = load_profile(args.profile)
    params = profile.collect
    variation = TeleopVariation(speed_range=(1 - params.speed_variation, 1 + params.speed_variation), action_noise=0.0)
    rng = np.random.default_rng(args.seed)
    kept: list[tuple[str, ...]] = []
    while len(kept) < args.test - 1 + args.validation:
        order = tuple(str(t) for t in rng.permutation(tuple(kitchen.TASKS))[: params.tasks_per_episode])
        if order == PAPER_ORDER or order in kept:
            continue
        done = [demonstrate(order, seed=s, max_steps=profile.sim.max_steps, variation=variation,
                            stuck_steps=params.stuck_steps, init_noise=profile.sim.init_noise).success
                for s in range(args.seeds)]
        print(json.dumps({"order": order, "completed": done}), flush=True)
        if all(done):
            kept.append(order)
    test = [PAPER_ORDER, *kept[: args.test - 1]]
    print(json.dumps({"held_out_orders": test, "validation_orders": kept[args.test - 1:]}))


if __name__ == "__main__":
    main()
