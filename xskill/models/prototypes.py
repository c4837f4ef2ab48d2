"""Skill prototypes, Sinkhorn-Knopp balanced assignment and the swapped-prediction (SwAV) loss.

Scores are cosine similarities between the L2-normalised skill vector and K unit-norm prototype
rows. Sinkhorn turns one view's scores into soft assignments Q that spread the batch equally over
the prototypes; the other view must predict them. Because each batch holds one embodiment, the
equal-partition constraint pushes both embodiments onto the same shared prototypes.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn


class Prototypes(nn.Module):
    """K learnable unit-norm prototypes; scores = normalize(z) @ prototypes.T, in [-1, 1]."""

    def __init__(self, width: int, count: int):
        super().__init__()
        self.layer = nn.Linear(width, count, bias=False)
        self.normalise_()

    @property
    def weight(self) -> torch.Tensor:
        return self.layer.weight

    @torch.no_grad()
    def normalise_(self) -> None:
        """Project the rows back onto the unit sphere (the optimizer step moves them off it)."""
        self.layer.weight.copy_(F.normalize(self.layer.weight, dim=1))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.layer(F.normalize(z, dim=-1))


# Concatenates a tensor over data-parallel ranks (train/distributed.py, Ranks.gather_cat).
Gather = Callable[[torch.Tensor], torch.Tensor]


def _batch_rows(scores: torch.Tensor, gather: Gather | None) -> int:
    """The rows of the whole batch: this tensor's, or with `gather` every rank's."""
    if gather is None:
        return len(scores)
    return int(gather(torch.tensor([len(scores)], device=scores.device)).sum())


@torch.no_grad()
def sinkhorn(scores: torch.Tensor, eps: float, iters: int, gather: Gather | None = None) -> torch.Tensor:
    """(B, K) scores -> (B, K) float32 soft assignments Q.

    Q starts as exp(scores / eps) and is alternately rescaled so that each prototype (column)
    holds B/K of the mass, then each sample (row) holds 1. The row marginal (every row sums to
    1) is enforced last and so holds exactly; the column marginal (every column sums to B/K) is
    approached with each iteration and holds exactly only at convergence (3 iterations, the
    paper's setting, get it roughly). Everything runs in float32 in the log domain
    (logsumexp), so scores / eps of any size and half-precision inputs stay finite.

    With `gather`, each rank holds some rows of one batch (maybe none): a column's mass is summed
    over every rank's rows (SwAV's distributed Sinkhorn), so the result is the one-process
    result's rows.
    """
    count = scores.shape[1]
    log_q = scores.float() / eps
    batch = _batch_rows(scores, gather)
    for _ in range(iters):
        column = torch.logsumexp(log_q, dim=0, keepdim=True)  # -inf for a rank without rows
        if gather is not None:
            column = torch.logsumexp(gather(column), dim=0, keepdim=True)
        log_q = log_q - column - math.log(count)
        log_q = log_q - torch.logsumexp(log_q, dim=1, keepdim=True) - math.log(batch)
    return torch.exp(log_q + math.log(batch))


def _cross_entropy(targets: torch.Tensor, scores: torch.Tensor, temperature: float, batch: int) -> torch.Tensor:
    return -(targets * F.log_softmax(scores.float() / temperature, dim=1)).sum(dim=1).sum() / batch


def swapped_prediction_loss(
    scores_1: torch.Tensor, scores_2: torch.Tensor, eps: float, iters: int, temperature: float, gather: Gather | None = None
) -> torch.Tensor:
    """0.5 * (CE(q2, softmax(s1 / T)) + CE(q1, softmax(s2 / T))); Q is a target, never a gradient path.

    With `gather` (rows split over ranks) the cross-entropies are summed over this rank's rows and
    divided by the whole batch's: this rank's part of the loss, the parts summing to the loss."""
    batch = _batch_rows(scores_1, gather)
    q_1 = sinkhorn(scores_1.detach(), eps, iters, gather)
    q_2 = sinkhorn(scores_2.detach(), eps, iters, gather)
    return 0.5 * (_cross_entropy(q_2, scores_1, temperature, batch) + _cross_entropy(q_1, scores_2, temperature, batch))
