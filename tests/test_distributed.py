"""Data-parallel training (engine.processes): two gloo processes take the steps one process takes
on the same global batch for each of the three models, also when a last batch leaves a rank
without rows, and the distributed Sinkhorn gives the one-process assignments."""

import numpy as np
import pytest
import torch
from test_policy_training import smooth_episode
from test_sat_training import sat_params, two_skill_episodes
from test_skill_training import AUGMENT, small_params, synthetic_sources
from typer.testing import CliRunner

from xskill.cli import app
from xskill.config import PolicyParams
from xskill.models.prototypes import sinkhorn
from xskill.train.checkpoint import load_checkpoint
from xskill.train.distributed import Ranks, current_ranks, run_ranks, train_data_parallel
from xskill.train.policy import train_policy
from xskill.train.sat import train_sat
from xskill.train.skill_discovery import train_skill_model

# Summation order differs between one and two processes. Over the steps compared here the curves
# stay within 1e-6 relative (measured with threads pinned); 1e-4 leaves room for another CPU's
# kernels and is far below what a wrong share, weight or missing all-reduce gives (1e-2 and up).
# Float32 rounding grows chaotically in longer runs (the skill model: 2e-5 at step 9, 1e-2 by
# step 12), so each test stops before that.
TOLERANCE = 1e-4


@pytest.fixture(autouse=True)
def pinned_arithmetic():
    """One thread and deterministic algorithms here and (NumericSettings) in every rank: a
    thread count that follows the cores or the load would change the rounding of the one-process
    run against the two-process one from run to run."""
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(deterministic)


def test_shares_cover_a_batch_once():
    for batch in (7, 8, 1):
        shares = [Ranks(r, 3).share(batch) for r in range(3)]
        rows = [i for s in shares for i in range(batch)[s]]
        assert rows == list(range(batch))
        assert sum(Ranks(r, 3).weight(batch) for r in range(3)) == pytest.approx(1.0)


def _one_and_two_processes(tmp_path, train, *args, **kwargs):
    """The curves of `train` on one process and on two, at the same global batch. Each step's loss
    depends on every earlier update, so equal curves mean equal training. (Weights are not
    compared one by one: a parameter without effect, such as attention's key bias, has a gradient
    of rounding noise only, which Adam turns into steps of full size in either run.)"""
    cpu = torch.device("cpu")
    one = train_data_parallel(1, cpu, train, *args, tmp_path / "one", **kwargs)
    two = train_data_parallel(2, cpu, train, *args, tmp_path / "two", **kwargs)
    assert load_checkpoint(tmp_path / "two" / "checkpoint.pt")["step"] == one[1].rows[-1]["step"]
    return one[1], two[1]


def test_two_processes_train_the_policy_as_one(tmp_path):
    # 46 windows in batches of 15: each epoch ends on a 1-row batch, rank 1's share is empty there
    # and its noise generator must still draw the batch's noise.
    params = PolicyParams(obs="state", down_dims=(16, 32), pred_horizon=8, action_horizon=4, train_timesteps=20,
                          lr=1e-3, warmup_steps=2, batch=15, epochs=3, checkpoint_every=10_000, obs_noise=0.01)
    one, two = _one_and_two_processes(tmp_path, train_policy, [smooth_episode(20), smooth_episode(26)], params, seed=5)
    assert [r["step"] for r in two.rows] == [r["step"] for r in one.rows] and len(one.rows) >= 9
    np.testing.assert_allclose([r["loss"] for r in two.rows], [r["loss"] for r in one.rows], rtol=TOLERANCE)


def test_two_processes_train_sat_as_one(tmp_path):
    params = sat_params(batch=11, epochs=3, obs_noise=0.01)  # 100 samples: a 1-row last batch
    one, two = _one_and_two_processes(tmp_path, train_sat, two_skill_episodes(6)[0], params, seed=2)
    assert len(one.rows) >= 6 and [r["step"] for r in two.rows] == [r["step"] for r in one.rows]
    np.testing.assert_allclose([r["loss"] for r in two.rows], [r["loss"] for r in one.rows], rtol=TOLERANCE)


def test_two_processes_train_the_skill_model_as_one(tmp_path):
    # 3 videos per embodiment in batches of 2: every iteration ends on a 1-video batch, where rank
    # 1 has no rows but must still join the batch mean and Sinkhorn's sums (and draw TCN's pairs).
    # Two iterations: one with frozen prototypes, one that trains them.
    params = small_params(iterations=2, batch_videos=2, freeze_prototypes_iters=1, frames_per_video=8,
                          center_per_embodiment=True,  # the batch mean of z is all-reduced
                          embodiment_adversary=0.5)  # its cross-entropy is divided by the whole batch's rows
    one, two = _one_and_two_processes(tmp_path, train_skill_model, synthetic_sources(videos=3, length=30), params,
                                      AUGMENT, seed=1)
    assert [r["step"] for r in two.rows] == list(range(1, 9)) == [r["step"] for r in one.rows]
    for term in ("loss", "swav", "tcn", "adversary"):
        np.testing.assert_allclose([r[term] for r in two.rows], [r[term] for r in one.rows], rtol=TOLERANCE)


def _sinkhorn_on_rank(scores: torch.Tensor, out: str) -> None:
    ranks = current_ranks()
    mine = scores[ranks.share(len(scores))]
    torch.save(sinkhorn(mine, 0.05, 3, gather=ranks.gather_cat), f"{out}.{ranks.rank}")


def test_distributed_sinkhorn_gives_the_one_process_assignments(tmp_path):
    scores = torch.randn(11, 6, generator=torch.Generator().manual_seed(0)).clamp(-1, 1)
    run_ranks(_sinkhorn_on_rank, 2, "cpu", scores, str(tmp_path / "q"))
    together = torch.cat([torch.load(tmp_path / f"q.{r}", weights_only=True) for r in range(2)])
    alone = sinkhorn(scores, 0.05, 3)
    torch.testing.assert_close(together, alone, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(torch.cat([sinkhorn(scores[:6], 0.05, 3), sinkhorn(scores[6:], 0.05, 3)]), alone, atol=1e-3)


@pytest.mark.parametrize("rank", ["0", "1"])
def test_under_torchrun_only_a_training_stage_runs(tmp_path, rank):
    """Every rank refuses, before touching the run, what only one process may do: the whole
    pipeline, or a stage that is not data-parallel."""
    cli = CliRunner()
    env = {"RANK": rank, "WORLD_SIZE": "2", "LOCAL_RANK": rank}
    base = ["run", "--profile", "tiny", "--runs-dir", str(tmp_path)]
    whole = cli.invoke(app, base, env=env)
    assert whole.exit_code == 1 and "xskill run --only STAGE" in whole.output
    collect = cli.invoke(app, [*base, "--only", "collect"], env=env)
    assert collect.exit_code == 1 and "'collect' is not a data-parallel stage" in collect.output
    assert "skill-embed, sat-train, policy-train" in collect.output
    assert not (tmp_path / "tiny" / "xskill.lock.json").exists() and not (tmp_path / "tiny" / "collect").exists()
