"""The Ray executor against the local process pool, on the same per-episode work and CPUs:
collect episodes, and closed-loop rollouts of a trained policy (from a run, when given).

    python bench/bench_ray.py [--workers 2] [--episodes 4] [--run runs/kitchen-task --rollouts 8]

Prints each executor's wall time and the ratio local / Ray (goal >= 0.9: Ray's overhead is small
next to simulation). Ray's one-off start is timed apart, on a first small map.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.config import load_profile  # noqa: E402
from xskill.engine.executor import LocalExecutor, RayExecutor  # noqa: E402
from xskill.stages.collect import collect_slot, plan_slots  # noqa: E402
from xskill.stages.evaluate import RolloutJob, run_rollouts  # noqa: E402


def timed_map(executor, fn, jobs) -> float:
    start = time.perf_counter()
    for _, result in executor.map(fn, jobs, desc="bench"):
        if isinstance(result, BaseException):
            raise result
    return time.perf_counter() - start


def compare(name: str, fn, make_jobs, workers: int, ray: RayExecutor) -> None:
    local = timed_map(LocalExecutor(workers, show_progress=False), fn, make_jobs())
    on_ray = timed_map(ray, fn, make_jobs())
    print(f"{name}: local {local:.1f} s, ray {on_ray:.1f} s -> ratio {local / on_ray:.2f} (goal >= 0.9)", flush=True)


def rollout_jobs(run: Path, rollouts: int) -> list[RolloutJob]:
    profile = load_profile(run / "profile.yaml")
    order = tuple(profile.collect.validation_orders[0])
    models = (run / "policy-train" / "policy.pt", run / "sat-train" / "sat.pt")
    return [RolloutJob("bench", "bench", "robot", order, (seed,), None, None, 0, models, profile) for seed in range(rollouts)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--run", type=Path, help="a run whose policy (condition task or none) to roll out")
    parser.add_argument("--rollouts", type=int, default=8)
    args = parser.parse_args()
    ray = RayExecutor(args.workers, show_progress=False)
    profile = load_profile("tiny", [f"collect.train_episodes={args.episodes}", "collect.prompt_episodes=0",
                                    "collect.max_attempts_per_episode=1"])
    slots = plan_slots(profile)
    folders = []

    def collect_jobs():
        folders.append(Path(tempfile.mkdtemp(prefix="xskill-bench-ray-")))
        return [(s, profile, folders[-1]) for s in slots]

    start = time.perf_counter()
    timed_map(ray, collect_slot, collect_jobs()[:1])  # starts Ray and its workers
    print(f"Ray start and first task: {time.perf_counter() - start:.1f} s (once per process)", flush=True)
    compare(f"collect {len(slots)} episodes", collect_slot, collect_jobs, args.workers, ray)
    for folder in folders:
        shutil.rmtree(folder)
    if args.run is None:
        print("rollouts: skipped (give --run with a trained task- or none-conditioned policy)")
        return
    compare(f"{args.rollouts} rollouts of {args.run.name}", run_rollouts, lambda: rollout_jobs(args.run, args.rollouts),
            args.workers, ray)


if __name__ == "__main__":
    main()
