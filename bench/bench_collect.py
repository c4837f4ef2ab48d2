"""Collect throughput: the collect stage's per-episode work (teleoperator physics, rendering the
recorded states, JPEG + MCAP writing) against the sum of physics-only and render-only time for the
same steps, and how it scales from 1 to 2 worker processes.

    python bench/bench_collect.py [--episodes 4] [--size 128]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from xskill.config import load_profile
from xskill.engine.executor import LocalExecutor
from xskill.sim import kitchen
from xskill.sim.render import SceneRenderer
from xskill.sim.teleop import demonstrate
from xskill.stages.collect import collect_slot, plan_slots


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args()
    profile = load_profile("tiny", [f"collect.train_episodes={args.episodes}", "collect.prompt_episodes=0",
                                    f"sim.render_size={args.size}", "collect.max_attempts_per_episode=1"])
    slots = plan_slots(profile)

    # Physics only, then rendering only, of the same demonstrations (one process).
    start = time.perf_counter()
    demos = [demonstrate(s.order, seed=s.seed, max_steps=profile.sim.max_steps) for s in slots]
    physics = time.perf_counter() - start
    renderer = SceneRenderer(kitchen.load_render_model(), args.size, profile.sim.camera)
    renderer.render_states(demos[0].sim_state[:2])  # GL context warm-up
    start = time.perf_counter()
    for demo in demos:
        if demo.success:
            renderer.render_states(demo.sim_state)
    render = time.perf_counter() - start
    steps = sum(len(d.action) for d in demos)
    rendered = sum(len(d.action) for d in demos if d.success)
    print(f"{len(demos)} episodes, {steps} control steps ({rendered} rendered at {args.size} px)")
    print(f"physics only: {steps / physics:.0f} steps/s; render only: {rendered / render:.0f} frames/s")

    for workers in (1, 2):
        out = Path(tempfile.mkdtemp(prefix="xskill-collect-"))
        executor = LocalExecutor(workers, show_progress=False)
        start = time.perf_counter()
        for _, result in executor.map(collect_slot, [(s, profile, out) for s in slots], desc="collect"):
            if isinstance(result, BaseException):
                raise result
        wall = time.perf_counter() - start
        shutil.rmtree(out)
        line = f"collect with {workers} worker(s): {steps / wall:.0f} steps/s"
        if workers == 1:
            line += f" -> ratio to physics + render time {(physics + render) / wall:.2f} (target >= 0.8)"
            single = wall
        else:
            line += f" -> {single / wall:.2f}x the 1-worker rate"
        print(line)


if __name__ == "__main__":
    main()
