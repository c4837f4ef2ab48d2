"""Skill discovery training on tiny synthetic videos: learning, freezing, resume, embedding."""

import numpy as np
import pytest
import torch

from xskill.config import AugmentParams, SkillParams
from xskill.data.sources import ArrayFrameSource
from xskill.train.skill_discovery import (
    SkillModel,
    embed_source,
    load_skill_model,
    prototype_probabilities,
    train_skill_model,
)

SIZE = 48
AUGMENT = AugmentParams(size=SIZE, crop=40)
CPU = torch.device("cpu")


def moving_square_video(rng, length, colour):
    """A square crossing a noisy background along a random straight line: time is visible."""
    background = rng.integers(0, 80, size=(SIZE // 8, SIZE // 8, 3)).repeat(8, 0).repeat(8, 1)
    frames = np.repeat(background[None], length, axis=0).astype(np.uint8)
    start, end = rng.integers(0, SIZE - 12, size=(2, 2))
    for t in range(length):
        y, x = (start + (end - start) * t / (length - 1)).astype(int)
        frames[t, y : y + 12, x : x + 12] = colour
    return frames


def synthetic_sources(videos=4, length=40, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "human": ArrayFrameSource([moving_square_video(rng, length, (255, 60, 60)) for _ in range(videos)]),
        "robot": ArrayFrameSource([moving_square_video(rng, length, (60, 255, 60)) for _ in range(videos)]),
    }


pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest


def small_params(**changes):
    # More prototypes than width: with K <= width a constant z scoring all prototypes equally
    # exists, and tiny models fall into it (swav = log K, tcn = log(1 + negatives)).
    base = dict(
        frames_per_video=16, clip_len=4, width=32, layers=1, heads=2, ff=64, prototypes=64,
        freeze_prototypes_iters=0, batch_videos=2, iterations=2, lr=1e-3, checkpoint_every=1000,
        embed_batch=16,
    )  # fmt: skip
    return SkillParams(**(base | changes))


def without_timing(rows):
    return [{k: v for k, v in row.items() if k not in ("data_s", "step_s", "clips_per_s", "train_s")} for row in rows]


def test_short_training_lowers_the_loss(tmp_path):
    params = small_params(iterations=12)
    _, curves = train_skill_model(synthetic_sources(), params, AUGMENT, tmp_path, CPU, seed=0)
    rows = curves.rows
    assert [r["step"] for r in rows] == list(range(1, 49))
    assert [r["embodiment"] for r in rows[:4]] == ["human", "robot"] * 2  # batches alternate embodiments
    for term in ("loss", "swav", "tcn"):  # seeds 0-3 all give ratios <= 0.83
        first = np.mean([r[term] for r in rows[:4]])
        last = np.mean([r[term] for r in rows[-8:]])
        assert last < 0.9 * first, term
    assert (tmp_path / "checkpoint.pt").exists()


def test_prototypes_frozen_then_trained_and_kept_unit_norm(tmp_path):
    sources = synthetic_sources(videos=2)
    torch.manual_seed(0)
    initial = SkillModel(small_params(), AUGMENT.crop).state_dict()

    frozen, _ = train_skill_model(
        sources, small_params(iterations=1, freeze_prototypes_iters=1), AUGMENT, tmp_path / "a", CPU, seed=0
    )
    assert torch.equal(frozen.prototypes.weight, initial["prototypes.layer.weight"])
    assert not torch.equal(frozen.encoder.to_z.weight, initial["encoder.to_z.weight"])

    trained, _ = train_skill_model(sources, small_params(iterations=1), AUGMENT, tmp_path / "b", CPU, seed=0)
    weight = trained.prototypes.weight
    assert not torch.allclose(weight, initial["prototypes.layer.weight"])
    assert torch.allclose(weight.norm(dim=1), torch.ones(len(weight)), atol=1e-6)


class Killed(Exception):
    pass


def test_resume_after_a_kill_continues_the_curve(tmp_path):
    sources = synthetic_sources(videos=3)  # 2 batches per embodiment: 4 steps per iteration
    params = small_params(iterations=3, checkpoint_every=5)
    reference, reference_curves = train_skill_model(sources, params, AUGMENT, tmp_path / "whole", CPU, seed=1)

    def kill_at_step_7(step, total, row):
        assert total == 12
        if step == 7:
            raise Killed

    with pytest.raises(Killed):
        train_skill_model(sources, params, AUGMENT, tmp_path / "killed", CPU, seed=1, progress=kill_at_step_7)
    seen = []
    resumed, curves = train_skill_model(
        sources, params, AUGMENT, tmp_path / "killed", CPU, seed=1, progress=lambda s, t, r: seen.append(s)
    )
    assert seen == list(range(6, 13))  # continues after the step-5 checkpoint, redoes nothing before it
    assert [r["step"] for r in curves.rows] == list(range(1, 13))
    assert without_timing(curves.rows) == without_timing(reference_curves.rows)
    for name, value in reference.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[name]), name

    # A finished run is only reloaded; a checkpoint of another run is refused.
    seen.clear()
    train_skill_model(
        sources, params, AUGMENT, tmp_path / "killed", CPU, seed=1, progress=lambda *a: seen.append(a)
    )
    assert seen == []
    with pytest.raises(ValueError, match="different run"):
        train_skill_model(sources, params, AUGMENT, tmp_path / "killed", CPU, seed=2)


def test_embedding_every_frame(tmp_path):
    sources = synthetic_sources(videos=2, length=23)
    params = small_params(iterations=1, embed_batch=8)
    model, _ = train_skill_model(sources, params, AUGMENT, tmp_path, CPU, seed=0)
    z = embed_source(model, sources["robot"], params, AUGMENT, CPU, "robot")
    assert [e.shape for e in z] == [(23, 32), (23, 32)] and z[0].dtype == np.float32
    assert model.training  # the caller's mode is restored

    again = embed_source(
        load_skill_model(tmp_path / "checkpoint.pt", CPU), sources["robot"], params, AUGMENT, CPU, "robot"
    )
    np.testing.assert_allclose(again[0], z[0], atol=1e-5)

    probabilities = prototype_probabilities(model, z[0], temperature=0.1)
    assert probabilities.shape == (23, 64)
    np.testing.assert_allclose(probabilities.sum(1), 1, atol=1e-5)
