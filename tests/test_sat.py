import numpy as np
import pytest
import torch

from xskill.config import SatParams
from xskill.models.sat import SkillAlignmentTransformer, sample_skill_indices, sample_skill_tokens
from xskill.train.sat import load_sat, save_sat


def test_long_list_gives_a_sorted_subset_without_repeats():
    rng = np.random.default_rng(0)
    for length in [10, 37, 500]:
        idx = sample_skill_indices(length, 10, rng)
        assert len(idx) == 10
        assert np.all(np.diff(idx) > 0)  # sorted, no repeats
        assert idx.min() >= 0 and idx.max() < length


def test_short_list_is_up_sampled_evenly_and_covered():
    rng = np.random.default_rng(1)
    idx = sample_skill_indices(7, 100, rng)
    assert len(idx) == 100
    assert np.all(np.diff(idx) >= 0)
    counts = np.bincount(idx, minlength=7)
    assert counts.min() >= 14 and counts.max() <= 15 and counts.sum() == 100  # 100 = 7 * 14 + 2
    assert sample_skill_indices(1, 5, rng).tolist() == [0] * 5


def test_tokens_are_redrawn_and_keep_time_order():
    z_list = np.arange(50, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    rng = np.random.default_rng(2)
    first, second = sample_skill_tokens(z_list, 8, rng), sample_skill_tokens(z_list, 8, rng)
    assert first.shape == (8, 3)
    assert np.all(np.diff(first[:, 0]) > 0)
    assert not np.array_equal(first, second)
    with pytest.raises(ValueError):
        sample_skill_indices(0, 4, rng)


def tiny_sat(obs_kind="state", shapes=None):
    params = SatParams(tokens=6, layers=2, heads=2, ff=32)
    return SkillAlignmentTransformer(
        obs_kind, shapes or {"qpos": (9,), "object_qpos": (21,)}, 8, params, feature_dim=16
    )


def test_sat_predicts_one_z_per_observation():
    sat = tiny_sat()
    obs = {"qpos": torch.randn(4, 9), "object_qpos": torch.randn(4, 21)}
    assert sat(obs, torch.randn(4, 6, 8)).shape == (4, 8)
    with pytest.raises(ValueError, match="6 skill tokens"):
        sat(obs, torch.randn(4, 5, 8))


def test_image_sat_encodes_the_camera_with_resnet():
    sat = tiny_sat("image+proprio", {"image": (32, 32, 3), "qpos": (9,)})
    obs = {"image": torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8), "qpos": torch.randn(2, 9)}
    assert sat.predict(obs, torch.randn(2, 6, 8)).shape == (2, 8)


def test_saved_sat_loads_with_weights_only(tmp_path):
    sat = tiny_sat()
    save_sat(tmp_path / "sat.pt", sat)
    assert torch.load(tmp_path / "sat.pt", weights_only=True)["config"]["params"]["layers"] == 2
    loaded = load_sat(tmp_path / "sat.pt")
    obs = {"qpos": torch.randn(3, 9), "object_qpos": torch.randn(3, 21)}
    tokens = torch.randn(3, 6, 8)
    assert torch.equal(loaded.predict(obs, tokens), sat.predict(obs, tokens))
