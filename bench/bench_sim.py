"""Simulation benchmarks: rendering speed, sphere re-rendering, teleop reliability, physics.

    python bench/bench_sim.py [--episodes 120] [--seed 0] [--max-steps 480]
    python bench/bench_sim.py --order hinge_cabinet,slide_cabinet,kettle [--episodes 12]
    python bench/bench_sim.py --order hinge_cabinet --episodes 30 --action-noise 0.02 --noise-phases pull

Prints (a) sphere re-render frames/s against a bare mujoco.Renderer loop on the same model,
camera and settings (target ratio >= 0.9), (b) ms/frame at 112 and 384 px, (c) the scripted
teleoperator's per-sub-task reliability over random 4-task orders drawn from all seven tasks,
(d) physics control steps/s, (e) open-loop replay of logged actions. With --order, only the
outcome of each sub-task of that one order over --episodes seeds (0, 1, ...), optionally with
DART noise on the executed actions in the given kinds of phase (how much a hand off the
operator's path a motion survives).
"""

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from xskill.sim.kitchen import KitchenEnv, load_kitchen_model, set_sim_state  # noqa: E402
from xskill.sim.render import SceneRenderer, configure_fast_rendering, disable_costly_effects, free_camera  # noqa: E402
from xskill.sim.sphere import load_sphere_model  # noqa: E402
from xskill.sim.teleop import TeleopVariation, demonstrate, measure_reliability, random_task_order  # noqa: E402


def bare_loop_fps(model: mujoco.MjModel, states: np.ndarray, size: int) -> float:
    """The reference: a plain mujoco.Renderer loop with the same camera and settings."""
    configure_fast_rendering(model, size)
    data = mujoco.MjData(model)
    camera = free_camera()
    with mujoco.Renderer(model, size, size) as renderer:
        disable_costly_effects(renderer.scene)
        start = time.perf_counter()
        for state in states:
            set_sim_state(model, data, state)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            renderer.render()
        return len(states) / (time.perf_counter() - start)


def scene_renderer_fps(model: mujoco.MjModel, states: np.ndarray, size: int) -> float:
    renderer = SceneRenderer(model, size)
    start = time.perf_counter()
    renderer.render_states(states)
    fps = len(states) / (time.perf_counter() - start)
    renderer.close()
    return fps


def bench_rerender(states: np.ndarray, size: int = 112) -> None:
    sphere = load_sphere_model()
    scene_renderer_fps(sphere, states[:5], size)  # warm up the GL context
    # Interleaved rounds, the best of each: single timings on this shared machine vary by 1.3x.
    rounds = [(bare_loop_fps(sphere, states, size), scene_renderer_fps(sphere, states, size)) for _ in range(5)]
    bare, ours = (max(column) for column in zip(*rounds, strict=True))
    print(f"(a) sphere re-render at {size} px: SceneRenderer {ours:.1f} frames/s, bare mujoco.Renderer loop "
          f"{bare:.1f} frames/s, ratio {ours / bare:.2f} (target >= 0.9)")


def bench_frame_time(states: np.ndarray) -> None:
    for size in (112, 384):
        fps = np.median([scene_renderer_fps(load_kitchen_model(), states, size) for _ in range(3)])
        print(f"(b) kitchen render at {size} px: {1000.0 / fps:.1f} ms/frame")


def bench_reliability(episodes: int, seed: int, max_steps: int) -> None:
    start = time.perf_counter()
    result = measure_reliability(episodes, seed, max_steps=max_steps)
    seconds = time.perf_counter() - start
    print(f"(c) teleop reliability, {episodes} episodes of random 4-task orders, max_steps {max_steps} "
          f"(seed {seed}, {seconds:.0f} s): "
          f"{result['demo_successes']} full successes, mean successful demo length "
          f"{result['mean_demo_length']:.1f} steps")
    print(f"    {'task':15s} {'attempts':>8s} {'successes':>9s} {'rate':>6s} {'mean steps':>10s}  failures")
    for task, stats in result["per_task"].items():
        failures = ", ".join(f"{count}x {reason}" for reason, count in stats["failures"].items())
        print(f"    {task:15s} {stats['attempts']:8d} {stats['successes']:9d} {stats['success_rate']:6.2f} "
              f"{stats['mean_steps']:10.1f}  {failures}")
    shares = ", ".join(f"{kind} {share:.0%}" for kind, share in result["phase_share"].items())
    print(f"    share of all steps by phase: {shares}")


def bench_order(order: list[str], seeds: int, max_steps: int, variation: TeleopVariation) -> None:
    """Each sub-task's outcome in one task order over seeds 0..seeds-1: a failure the random
    orders of (c) rarely contain shows here."""
    outcomes: dict[str, list[str]] = {task: [] for task in order}
    for seed in range(seeds):
        demo = demonstrate(order, seed=seed, max_steps=max_steps, variation=variation)
        for attempt in demo.task_attempts:
            outcomes[attempt.task].append("ok" if attempt.success else attempt.reason)
    noise = (f", action noise {variation.action_noise} in {'/'.join(variation.action_noise_phases)}"
             if variation.action_noise else "")
    print(f"order {' -> '.join(order)}, {seeds} seeds, max_steps {max_steps}{noise}:")
    for task, results in outcomes.items():
        failures = {reason: results.count(reason) for reason in results if reason != "ok"}
        print(f"    {task:15s} {results.count('ok')}/{len(results)} attempted succeed  "
              + ", ".join(f"{n}x {reason}" for reason, n in failures.items()))


def bench_physics(steps: int = 500) -> None:
    env = KitchenEnv()
    obs, _ = env.reset(seed=0)
    hold = obs["qpos"]
    start = time.perf_counter()
    for _ in range(steps):
        env.step(hold)
    physics = steps / (time.perf_counter() - start)
    start = time.perf_counter()
    demo = demonstrate(["microwave", "kettle", "light_switch", "slide_cabinet"], seed=0)
    teleop = len(demo) / (time.perf_counter() - start)
    print(f"(d) physics: {physics:.0f} control steps/s (40 substeps each); scripted teleop incl. IK and "
          f"collision checks: {teleop:.0f} steps/s")


def bench_replay(demos: int, seed: int) -> None:
    """Replay logged actions open-loop: from the same initial state (exact), and from a
    different initial arm noise (how far the open-loop actions still carry)."""
    rng = np.random.default_rng(seed)
    same = other = total = found = episode = 0
    while found < demos:
        order, episode = random_task_order(rng), episode + 1
        demo = demonstrate(order, seed=episode)
        if not demo.success:
            continue
        found, total = found + 1, total + len(demo.completed)
        for replay_seed in (episode, episode + 10_000):
            env = KitchenEnv()
            env.reset(seed=replay_seed)
            for action in demo.action:
                _, _, _, _, info = env.step(action)
            done = sum(task in info["completed"] for task in demo.completed)
            same, other = (same + done, other) if replay_seed == episode else (same, other + done)
    print(f"(e) open-loop replay of {demos} successful random 4-task demos: same seed {same}/{total} sub-tasks "
          f"completed; different initial arm noise {other}/{total}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=120, help="teleop episodes for the reliability table")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=480, help="step budget per demonstration (the profiles use 480)")
    parser.add_argument("--order", help="comma-separated task order: measure only it, over --episodes seeds")
    parser.add_argument("--action-noise", type=float, default=0.0,
                        help="with --order: rad, std of DART noise on the executed arm targets")
    parser.add_argument("--noise-phases", default="reach",
                        help="with --order: comma-separated kinds of phase the noise acts in (reach, pull, ...)")
    args = parser.parse_args()
    if args.order:
        variation = TeleopVariation(action_noise=args.action_noise,
                                    action_noise_phases=tuple(args.noise_phases.split(",")))
        bench_order(args.order.split(","), args.episodes, args.max_steps, variation)
        return
    states = demonstrate(["microwave", "kettle"], seed=0).sim_state
    bench_rerender(states)
    bench_frame_time(states[:60])
    bench_physics()
    bench_replay(8, args.seed)
    bench_reliability(args.episodes, args.seed, args.max_steps)


if __name__ == "__main__":
    main()
