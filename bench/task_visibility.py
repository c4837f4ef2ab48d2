"""How much of the camera view each sub-task changes: what a camera policy or SAT can see of it.

    python bench/task_visibility.py --profile kitchen [--set sim.camera.distance=1.8] [--out /tmp/visibility.png]

From the kitchen's start state, each sub-task's objects are set to their goal (the arm left where
it is) and both states are rendered as the profile's policy reads them (the render size, the
augment stage's resize and crop). Prints, per sub-task, the pixels whose colour changes by more
than a threshold (summed over the channels, of 765): a sub-task that changes a handful of pixels
cannot be told done from not done by the picture alone. With --out, writes the before / after /
difference images, one row a sub-task. A diagnostic: it reads the simulator's state.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.config import load_profile  # noqa: E402
from xskill.eval.rollout import ObservationSpec, camera_view  # noqa: E402
from xskill.sim.kitchen import TASKS, KitchenEnv, load_render_model  # noqa: E402
from xskill.sim.render import SceneRenderer  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="kitchen", help="whose camera, render size and crop")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a profile override, e.g. another camera (repeatable)")
    parser.add_argument("--threshold", type=int, default=30, help="colour change (sum over RGB) that counts")
    parser.add_argument("--out", type=Path, help="a PNG of before / after / difference per sub-task")
    args = parser.parse_args()
    profile = load_profile(args.profile, args.set)
    spec = ObservationSpec.of(profile)
    env = KitchenEnv(init_noise=0.0)
    env.reset(seed=0)
    start = env.get_sim_state()
    renderer = SceneRenderer(load_render_model(), profile.sim.render_size, profile.sim.camera)
    print(f"| sub-task | pixels changed (of {spec.crop * spec.crop}) | largest change |\n|---|---|---|")
    rows = []
    for task, goal in TASKS.items():
        done = start.copy()
        done[list(goal.qpos_indices)] = goal.goal
        before, after = camera_view(renderer.render_states(np.stack([start, done])), spec).astype(np.int64)
        change = np.abs(after - before).sum(-1)
        print(f"| {task} | {int((change > args.threshold).sum())} | {int(change.max())} |")
        difference = np.repeat(np.minimum(change, 255)[..., None], 3, -1)
        rows.append(np.concatenate([before, after, difference], axis=1).astype(np.uint8))
    if args.out:
        from PIL import Image

        Image.fromarray(np.kron(np.concatenate(rows), np.ones((3, 3, 1), np.uint8))).save(args.out)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
