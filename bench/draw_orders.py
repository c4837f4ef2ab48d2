"""Draws a profile's validation and test orders once, reproducibly (`pipeline/kitchen.yaml` holds
its output, with the command in a comment).

Candidates are random orders of `collect.tasks_per_episode` of the seven sub-tasks, drawn as the
training orders are; one is kept when the scripted operator completes it, as collect would record a
prompt (no action noise), on every one of `--seeds` seeds. The paper's order is always a test
order; the first kept candidates fill the other test slots, the next ones the validation slots.
With `--every-first`, the draw goes on after those until every sub-task that can begin an order
(one the operator completes alone from the start pose on every seed) begins at least one
validation order: a later candidate is kept only when no validation order begins with its first
sub-task yet. The first sub-task decides how a prompt's skill list starts, and a validation set
whose orders mostly begin alike cannot rank settings for the others.

    python bench/draw_orders.py --profile kitchen --seed 28 --test 3 --validation 2 [--every-first]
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
    parser.add_argument("--every-first", action="store_true",
                        help="then more validation orders, until every sub-task that can begin one does")
    args = parser.parse_args()
    profile = load_profile(args.profile)
    params = profile.collect
    variation = TeleopVariation(speed_range=(1 - params.speed_variation, 1 + params.speed_variation), action_noise=0.0)
    rng = np.random.default_rng(args.seed)

    def completed(order: tuple[str, ...]) -> list[bool]:
        return [demonstrate(order, seed=s, max_steps=profile.sim.max_steps, variation=variation,
                            stuck_steps=params.stuck_steps, init_noise=profile.sim.init_noise).success
                for s in range(args.seeds)]

    kept: list[tuple[str, ...]] = []
    test_slots = args.test - 1
    first_slots = test_slots + args.validation  # filled in draw order, before any --every-first draw
    # A sub-task the operator fails alone from the start pose on one of the seeds begins no order
    # it completes on all of them (its first attempt does not depend on what follows).
    firsts: set[str] = set()
    if args.every_first:
        firsts = {task for task in kitchen.TASKS if all(completed((task,)))}
        print(json.dumps({"can_begin": sorted(firsts)}), flush=True)

    def firsts_missing() -> set[str]:
        return firsts - {order[0] for order in kept[test_slots:]}

    while len(kept) < first_slots or firsts_missing():
        order = tuple(str(t) for t in rng.permutation(tuple(kitchen.TASKS))[: params.tasks_per_episode])
        if order == PAPER_ORDER or order in kept:
            continue
        if len(kept) >= first_slots and order[0] not in firsts_missing():
            continue
        done = completed(order)
        print(json.dumps({"order": order, "completed": done}), flush=True)
        if all(done):
            kept.append(order)
    test = [PAPER_ORDER, *kept[:test_slots]]
    print(json.dumps({"held_out_orders": test, "validation_orders": kept[test_slots:]}))


if __name__ == "__main__":
    main()
