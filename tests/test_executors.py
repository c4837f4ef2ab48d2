"""The executors behind `engine.executor` give the same results: collect's MCAP logs on a local
Ray instance are byte for byte the ones of the local process pool, and a failing task comes back
as its own exception, naming what failed."""

import pytest

from xskill.config import load_profile
from xskill.engine.executor import LocalExecutor, RayExecutor, ThreadExecutor, make_executor
from xskill.stages.collect import Slot, collect_slot

ray = pytest.importorskip("ray", reason="the Ray executor is an optional extra: pip install -e '.[ray]'")


@pytest.fixture(scope="module")
def local_ray():
    yield RayExecutor(workers=2, show_progress=False)
    ray.shutdown()


def _collect(executor, folder, slots, profile):
    folder.mkdir()
    return [(slot.episode_id, result) for (slot, _, _), result in
            executor.map(collect_slot, [(s, profile, folder) for s in slots], desc="collect")]


def test_collect_on_ray_writes_the_same_logs_as_local_processes(tmp_path, local_ray):
    profile = load_profile("tiny", ["sim.render_size=32", "collect.max_attempts_per_episode=3"])
    slots = [Slot("train-0000", ("microwave",), "train", seed=1), Slot("train-0001", ("kettle",), "train", seed=2)]
    local = _collect(LocalExecutor(2, show_progress=False), tmp_path / "local", slots, profile)
    on_ray = _collect(local_ray, tmp_path / "ray", slots, profile)
    assert on_ray == local and all(result["success"] for _, result in local)
    for slot in slots:
        name = f"{slot.episode_id}.mcap"
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_a_failing_task_comes_back_as_its_own_error(tmp_path, local_ray):
    profile = load_profile("tiny", ["sim.render_size=32"])
    slots = [Slot("train-0000", ("no_such_task",), "train", seed=1)]
    [(_, result)] = _collect(local_ray, tmp_path / "bad", slots, profile)
    assert isinstance(result, ValueError) and "unknown tasks ['no_such_task']" in str(result)


def test_the_profile_picks_the_executor():
    kinds = {"local": LocalExecutor, "threads": ThreadExecutor, "ray": RayExecutor}
    for name, kind in kinds.items():
        executor = make_executor(load_profile("tiny", [f"engine.executor={name}", "engine.workers=3"]).engine)
        assert type(executor) is kind and executor.workers == 3
