"""Alignment metrics on synthetic labels with known answers."""

import numpy as np
import pytest

from xskill.eval.alignment import (
    alignment_metrics,
    distribution_similarity,
    normalized_mutual_information,
    retrieval_chance,
    retrieval_top1,
    skipped_label_metrics,
    twin_rank,
)
from xskill.eval.results import ablation_table


def test_nmi_perfect_mapping_is_one_and_independent_labels_near_zero():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 5, size=5000)
    relabelled = np.array([7, 3, 11, 0, 2])[labels]
    assert normalized_mutual_information(labels, relabelled) == pytest.approx(1.0)
    assert normalized_mutual_information(labels, rng.integers(0, 5, size=5000)) < 0.01
    # Splitting each label into two prototypes still determines the label: NMI high, below 1.
    split = labels * 2 + rng.integers(0, 2, size=5000)
    assert 0.6 < normalized_mutual_information(labels, split) < 1.0
    assert normalized_mutual_information(np.zeros(10), np.zeros(10)) == 1.0


def test_distribution_similarity_bounds():
    assert distribution_similarity([1, 2, 3], [2, 4, 6]) == pytest.approx(1.0)
    assert distribution_similarity([1, 0, 0], [0, 0, 5]) == pytest.approx(0.0, abs=1e-12)
    partial = distribution_similarity([1, 1, 0], [0, 1, 1])
    assert 0.0 < partial < 1.0


def _clusters(rng, labels, centres, noise):
    return centres[labels] + noise * rng.standard_normal((len(labels), centres.shape[1]))


def test_retrieval_on_separable_clusters_beats_chance():
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((4, 16)) * 5
    labels_q, labels_r = rng.integers(0, 4, 300), rng.integers(0, 4, 400)
    z_q, z_r = _clusters(rng, labels_q, centres, 0.1), _clusters(rng, labels_r, centres, 0.1)
    assert retrieval_top1(z_q, labels_q, z_r, labels_r, block=64) == pytest.approx(1.0)
    chance = retrieval_chance(labels_q, labels_r)
    assert chance == pytest.approx(0.25, abs=0.05)
    shuffled = rng.permutation(labels_r)
    assert retrieval_top1(z_q, labels_q, z_r, shuffled) == pytest.approx(chance, abs=0.1)


def test_retrieval_with_own_episode_left_out_sees_only_other_episodes():
    # Each episode's frames sit at their own point; a frame's twin is in the same episode. Labels
    # are consistent within an episode but the episodes' points say nothing about the label
    # across episodes, so plain retrieval is perfect and other-episode retrieval is not.
    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(20), 10)
    points = rng.standard_normal((20, 8))
    z = points[episodes] + 0.01 * rng.standard_normal((200, 8))
    labels = rng.integers(0, 2, 20)[episodes]
    assert retrieval_top1(z, labels, z + 0.001, labels, block=32) == pytest.approx(1.0)
    other = retrieval_top1(z, labels, z + 0.001, labels, episodes, episodes, block=32)
    assert other < 0.8
    # When the label decides the point, leaving the own episode out loses nothing.
    z_by_label = points[labels] + 0.01 * rng.standard_normal((200, 8))
    assert retrieval_top1(z_by_label, labels, z_by_label, labels, episodes, episodes) == pytest.approx(1.0)
    # A query with no reference outside its own episode is a miss, not a hit.
    assert retrieval_top1(z[:10], labels[:10], z[:10], labels[:10], episodes[:10], episodes[:10]) == 0.0


def test_twin_rank_is_zero_for_copies_and_near_half_for_unrelated_z():
    rng = np.random.default_rng(0)
    ref = rng.standard_normal((500, 16))
    order = rng.permutation(500)
    twin = order  # query i is ref[order[i]]
    median, top1 = twin_rank(ref[order] + 0.01 * rng.standard_normal((500, 16)), ref, twin, block=64)
    assert (median, top1) == (0.0, 1.0)
    median, top1 = twin_rank(rng.standard_normal((500, 16)), ref, twin)
    assert 0.4 < median < 0.6 and top1 < 0.02
    # Queries without a twin (-1) are left out.
    median, _ = twin_rank(ref[:3], ref, np.array([0, -1, 2]))
    assert median == 0.0


def test_chance_level_formula():
    assert retrieval_chance(np.array([0, 0, 0, 1]), np.array([0, 1])) == pytest.approx(
        0.75 * 0.5 + 0.25 * 0.5
    )


def test_alignment_metrics_for_aligned_and_misaligned_embodiments():
    rng = np.random.default_rng(0)
    n = 400
    labels = np.tile(rng.integers(0, 4, n), 2)
    labels[:10] = -1  # frames without a known sub-task are ignored
    embodiment = np.array(["human"] * n + ["robot"] * n)
    centres = rng.standard_normal((4, 8)) * 5
    z = _clusters(rng, labels.clip(0), centres, 0.1)

    aligned = alignment_metrics(labels.clip(0) * 2, z, labels, embodiment)
    assert aligned["nmi"] == pytest.approx(1.0)
    assert aligned["distribution_similarity"] == pytest.approx(1.0)
    assert aligned["retrieval/human_to_robot"] == pytest.approx(1.0)
    assert aligned["retrieval/robot_to_human"] == pytest.approx(1.0)
    assert aligned["retrieval_chance/human_to_robot"] < 0.4
    assert aligned["shared_prototypes"] == 1.0

    # Robot frames on their own prototypes (+100): sub-tasks still separate, embodiments do not share.
    split_ids = labels.clip(0) + (embodiment == "robot") * 100
    split = alignment_metrics(split_ids, z, labels, embodiment)
    assert split["nmi/human"] == pytest.approx(1.0) and split["nmi/robot"] == pytest.approx(1.0)
    assert split["distribution_similarity"] == pytest.approx(0.0, abs=1e-12)
    assert split["shared_prototypes"] == 0.0
    assert set(split) >= {"distribution_similarity/0", "distribution_similarity/3"}

    with pytest.raises(ValueError, match="two embodiments"):
        alignment_metrics(split_ids, z, labels, np.array(["human"] * (2 * n)))

    # With episode ids and source frames: both halves show the same 8 episodes of n / 8 frames,
    # so every frame has its twin, and other-episode retrieval finds the sub-task elsewhere.
    episodes = np.tile(np.repeat(np.arange(8), n // 8), 2)
    frames = np.tile(np.arange(n), 2)
    twinned = alignment_metrics(labels.clip(0) * 2, z, labels, embodiment, episodes, frames)
    assert twinned["retrieval_other_episodes/human_to_robot"] == pytest.approx(1.0)
    assert 0.0 <= twinned["twin_rank/human_to_robot"] < 0.5 and "twin_top1/robot_to_human" in twinned
    assert "twin_rank/human_to_robot" not in alignment_metrics(labels.clip(0) * 2, z, labels, embodiment, episodes)


def test_ablation_table_rows_and_the_papers_numbers():
    def summary(same, cross):
        return {"same": {"score": same}, "cross_x1": {"score": cross}, "cross_x1.5": {"score": cross / 2}}

    table = ablation_table("skill.prototypes", [("32", summary(0.5, 0.25)), ("128", None), ("64", summary(1.0, 0.0))], [1.0, 1.5])
    rows = {line.split(" | ")[0].strip("| "): line for line in table.splitlines() if line.startswith("| ") and "---" not in line}
    assert "| Same x1 | Cross x1 | Cross x1.5 |" in table
    assert rows["32"] == "| 32 | 50.0 | 25.0 | 12.5 | 91.6 / 67.5 / 48.7 |"  # ours beside the paper's K = 32
    assert rows["128"].startswith("| 128 | not run | not run | not run | 95.8")
    assert rows["64"] == "| 64 | 100.0 | 0.0 | 0.0 | - |"  # a K the paper did not report


def test_unlabelled_videos_skip_the_label_metrics_that_need_them():
    """Real human videos come without sub-task labels: the robot-side metrics remain, the
    cross-embodiment ones are skipped with a reason, nothing crashes."""
    rng = np.random.default_rng(0)
    labels = np.r_[rng.integers(0, 3, 40), np.full(30, -1)]
    embodiment = np.r_[np.full(40, "robot"), np.full(30, "human")]
    ids = rng.integers(0, 5, 70)
    metrics = alignment_metrics(ids, rng.normal(size=(70, 4)), labels, embodiment)
    assert {"nmi", "nmi/robot", "shared_prototypes"} <= set(metrics)
    assert not any(k.startswith(("retrieval", "distribution_similarity", "nmi/human")) for k in metrics)
    skipped = skipped_label_metrics(labels, embodiment)
    assert set(skipped) == {"nmi/human", "distribution_similarity", "retrieval"} and "human" in skipped["retrieval"]
    assert skipped_label_metrics(np.r_[labels[:40], labels[:30]], embodiment) == {}
