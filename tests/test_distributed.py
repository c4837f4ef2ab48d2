"""Data-parallel training (engine.processes): two gloo processes take the steps one process takes
on the same global batch, and the distributed Sinkhorn gives the one-process assignments."""

import numpy as np
import pytest
import torch
from test_policy_training import smooth_episode

from xskill.config import PolicyParams
from xskill.models.prototypes import sinkhorn
from xskill.stages.policy_train import train_on_rank
from xskill.train.checkpoint import load_checkpoint
from xskill.train.distributed import Ranks, current_ranks, run_ranks
from xskill.train.policy import train_policy

# Summation order differs between one and two processes; over a few steps that stays at float32
# rounding: 1e-4 relative is far below what a wrong share, weight or missing all-reduce gives.
TOLERANCE = 1e-4


def test_shares_cover_a_batch_once():
    for batch in (7, 8, 1):
        shares = [Ranks(r, 3).share(batch) for r in range(3)]
        rows = [i for s in shares for i in range(batch)[s]]
        assert rows == list(range(batch))
        assert sum(Ranks(r, 3).weight(batch) for r in range(3)) == pytest.approx(1.0)


def test_two_processes_train_the_policy_as_one(tmp_path):
    params = PolicyParams(obs="state", down_dims=(16, 32), pred_horizon=8, action_horizon=4, train_timesteps=20,
                          lr=1e-3, warmup_steps=2, batch=13, epochs=3, checkpoint_every=10_000, obs_noise=0.01)
    episodes = [smooth_episode(20), smooth_episode(26)]
    _, one = train_policy(episodes, params, tmp_path / "one", "cpu", seed=5)
    run_ranks(train_on_rank, 2, "cpu", episodes, params, tmp_path / "two", "cpu", 5, [], None)
    two = load_checkpoint(tmp_path / "two" / "checkpoint.pt")
    assert [r["step"] for r in two["curve"]] == [r["step"] for r in one.rows] and len(one.rows) >= 9
    np.testing.assert_allclose([r["loss"] for r in two["curve"]], [r["loss"] for r in one.rows], rtol=TOLERANCE)
    single = load_checkpoint(tmp_path / "one" / "checkpoint.pt")
    for name, weight in single["model"].items():  # the same weights at the end
        np.testing.assert_allclose(two["model"][name].numpy(), weight.numpy(), rtol=TOLERANCE, atol=1e-6, err_msg=name)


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
