import numpy as np
import pytest
import torch
from test_sat_training import sat_params, two_skill_episodes
from torch.nn import functional as F

from xskill.data.imagined_lists import RetrievalPool, drawn_list, imagined_lists, sinkhorn_costs
from xskill.data.windows import SkillAlignmentSamples
from xskill.eval.alignment import unit_rows
from xskill.train.sat import evaluate_sat, split_episodes, train_sat

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest


def other_embodiment(skills, seed):
    """The same skills seen through another body: every z moved by one shared offset, so each
    skill's nearest neighbour is still itself but a reader of robot z is fed shifted tokens."""
    offset = np.random.default_rng(seed).normal(size=skills.shape[1]).astype(np.float32)
    return unit_rows(skills + unit_rows(offset)).astype(np.float32)


def block_list(skills, order, block, rng, noise=0.02):
    z = np.concatenate([np.repeat(skills[k][None], block, axis=0) for k in order])
    return (z + rng.normal(scale=noise, size=z.shape)).astype(np.float32)


def unpaired_lists(human_block):
    """12 robot lists of four skills in blocks of 20 steps, 12 human lists of the same skills in
    other orders, in blocks of `human_block` steps."""
    rng = np.random.default_rng(0)
    robot_skills = unit_rows(rng.normal(size=(4, 8))).astype(np.float32)
    human_skills = other_embodiment(robot_skills, seed=1)
    orders = [rng.permutation(4) for _ in range(12)]
    robot = [block_list(robot_skills, order, 20, rng) for order in orders]
    human = [block_list(human_skills, rng.permutation(4), human_block, rng) for _ in range(12)]
    return rng, human_skills, orders, robot, human


def test_transport_cost_is_zero_for_the_same_points_and_ranks_nearer_sets_first():
    rng = np.random.default_rng(0)
    points = F.normalize(torch.as_tensor(rng.normal(size=(16, 8)), dtype=torch.float32), dim=-1)
    shuffled = points[torch.from_numpy(rng.permutation(16))]  # a set: the order does not matter
    near = F.normalize(points + 0.1 * torch.randn(16, 8, generator=torch.Generator().manual_seed(1)), dim=-1)
    far = F.normalize(torch.randn(16, 8, generator=torch.Generator().manual_seed(2)), dim=-1)
    costs = sinkhorn_costs(points, torch.stack([far, near, shuffled]))
    assert costs[2] < 0.01 and costs[2] < costs[1] < costs[0]


def test_each_segment_is_retold_by_a_window_of_the_same_skill():
    rng, human_skills, orders, robot, human = unpaired_lists(30)
    retold = [drawn_list(parts, rng) for parts in imagined_lists(robot, human, segments=4)]
    for order, z in zip(orders, retold, strict=True):
        assert z.shape == (80, 8)
        nearest = (z @ human_skills.T).argmax(axis=1)
        assert (nearest == np.repeat(order, 20)).mean() > 0.95


def test_a_list_retold_from_faster_videos_is_as_short_as_theirs():
    """Human videos played 2x faster give half as many z: each segment of n robot steps is retold
    by n / 2 of theirs, still of the same skill."""
    rng, human_skills, orders, robot, human_at_2x = unpaired_lists(15)
    retold = [drawn_list(parts, rng) for parts in imagined_lists(robot, human_at_2x, segments=4, speed=2.0)]
    for order, z in zip(orders, retold, strict=True):
        assert z.shape == (40, 8)
        assert ((z @ human_skills.T).argmax(axis=1) == np.repeat(order, 10)).mean() > 0.95


def test_a_demonstration_is_never_retold_from_its_own_twin():
    """Paired twins identical to their robot lists would cost nothing; the halves keep them out."""
    rng = np.random.default_rng(0)
    robot = [rng.normal(size=(30, 8)).astype(np.float32) for _ in range(6)]
    twins = [z.copy() for z in robot]
    retold = [drawn_list(parts, rng) for parts in imagined_lists(robot, twins, segments=3, candidates=2)]
    first_half, second_half = {0, 1, 2}, {3, 4, 5}
    pool = RetrievalPool(twins)
    for i, z in enumerate(retold):
        sources = set()
        for part in np.split(z, 3):
            which, first, _ = pool.windows(len(part))
            sources |= {int(k) for k, s in zip(which, first, strict=True) if np.array_equal(twins[k][s : s + len(part)], part)}
        assert sources and sources <= (second_half if i in first_half else first_half)


def test_candidate_windows_come_from_different_videos_of_the_same_skill():
    """Each part keeps the best window of as many human videos as asked, nearest first; a list
    told again from them is another human's telling of the same skills."""
    rng, human_skills, orders, robot, human = unpaired_lists(30)
    pool = RetrievalPool(human[6:])
    parts = pool.retell(robot[0], segments=4, candidates=3)
    assert [len(windows) for windows in parts] == [3, 3, 3, 3]
    for windows, skill in zip(parts, orders[0], strict=True):
        sources = {k for window in windows for k, z in enumerate(pool.lists) if any(
            np.array_equal(z[s : s + 20], window) for s in range(len(z) - 19))}
        assert len(sources) == 3  # three videos, not three shifts of one
        assert all(((window @ human_skills.T).argmax(axis=1) == skill).mean() > 0.95 for window in windows)
    assert all(np.array_equal(windows[0], nearest) for windows, (nearest,) in zip(parts, pool.retell(robot[0], segments=4),
                                                                                    strict=True))
    told = {drawn_list(parts, rng).tobytes() for _ in range(10)}
    assert len(told) > 1


def test_sat_trained_on_imagined_lists_reads_the_other_embodiment(tmp_path):
    """Unpaired human lists, their z moved by an embodiment offset: SAT trained on robot lists alone
    misreads a human list of a held-out demo; with imagined lists it reads it."""
    episodes, skills = two_skill_episodes(40)
    human_skills = other_embodiment(skills, seed=3)
    rng = np.random.default_rng(5)
    human = [block_list(human_skills, rng.choice(4, size=2, replace=False), 10, rng) for _ in range(40)]
    _, held_ids = split_episodes(len(episodes), 0.2, seed=0)
    held = SkillAlignmentSamples([episodes[i] for i in held_ids])
    # the held-out demos as a human would show them (a diagnostic: its own pairing)
    held.z_lists = [block_list(human_skills, [int(np.argmax(ep["z"][0] @ skills.T)), int(np.argmax(ep["z"][-1] @ skills.T))],
                               10, rng) for ep in (episodes[i] for i in held_ids)]
    scores = {}
    for share, candidates in ((0.0, 1), (0.5, 1), (0.5, 3)):
        params = sat_params(imagined_share=share, imagined_segments=2, imagined_candidates=candidates)
        sat, _, _ = train_sat(episodes, params, tmp_path / f"{share}-{candidates}", "cpu", seed=0, human_lists={1.0: human})
        match = evaluate_sat(sat, held, np.zeros(8, np.float32), seed=0, prototypes=skills)["prototype_match"]
        scores[share, candidates] = match
    assert scores[0.5, 1] > 0.9 and scores[0.5, 1] > scores[0.0, 1] + 0.25
    assert scores[0.5, 3] > 0.9  # lists told again each epoch from other human videos read as well


def test_imagined_lists_need_the_other_embodiment(tmp_path):
    episodes, _ = two_skill_episodes(4)
    with pytest.raises(ValueError, match="two training videos of each embodiment"):
        train_sat(episodes, sat_params(imagined_share=0.5), tmp_path, "cpu", seed=0, human_lists={1.0: []})
    with pytest.raises(ValueError, match=r"z lists at speeds \[1.5\]"):
        train_sat(episodes, sat_params(imagined_share=0.5, imagined_speeds=[1.0, 1.5]), tmp_path, "cpu", seed=0,
                  human_lists={1.0: []})
