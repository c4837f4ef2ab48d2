import numpy as np
import pytest
import torch

from xskill.config import PolicyParams
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.models.mlp_denoiser import MlpDenoiser
from xskill.models.obs_encoder import random_shift
from xskill.models.resnet import ResNet18
from xskill.models.unet1d import ConditionalUnet1D
from xskill.train.checkpoint import load_checkpoint
from xskill.train.policy import load_policy, save_policy

TINY = dict(
    down_dims=(16, 32), groups=4, pred_horizon=8, action_horizon=4, train_timesteps=20, inference_steps=5
)


def state_obs(batch, steps):
    return {"qpos": torch.randn(batch, steps, 9), "object_qpos": torch.randn(batch, steps, 21)}


def test_state_policy_predicts_action_chunks_of_the_executed_horizon():
    params = PolicyParams(obs="state", **TINY)
    policy = SkillConditionedDiffusionPolicy({"qpos": (9,), "object_qpos": (21,)}, 9, 6, params)
    obs, z = state_obs(3, params.obs_horizon), torch.randn(3, 6)
    loss = policy.compute_loss(obs, torch.randn(3, params.pred_horizon, 9), z)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert policy.predict_action(obs, z).shape == (3, params.action_horizon, 9)
    assert policy.predict_action(obs, z, inference_steps=2).shape == (3, params.action_horizon, 9)


def test_film_mlp_starts_as_the_plain_mlp_and_learns_its_modulation():
    torch.manual_seed(0)
    plain, film = MlpDenoiser(9, 8, 12, 32, 3), MlpDenoiser(9, 8, 12, 32, 3, film=True)
    missing = film.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(key.startswith("film.") for key in missing)  # the MLP's own weights keep their names
    sample, timestep, cond = torch.randn(4, 8, 9), torch.tensor([0, 5, 10, 99]), torch.randn(4, 12)
    torch.testing.assert_close(film(sample, timestep, cond), plain(sample, timestep, cond))
    (film(sample, timestep, cond) - sample).square().mean().backward()
    assert all(m.weight.grad.abs().sum() > 0 for m in film.film)  # every hidden layer's FiLM map trains
    params = PolicyParams(obs="state", network="mlp", mlp_width=32, mlp_depth=2, mlp_film=True, **TINY)
    policy = SkillConditionedDiffusionPolicy({"qpos": (9,), "object_qpos": (21,)}, 9, 6, params)
    assert len(policy.model.film) == 2
    assert policy.predict_action(state_obs(3, params.obs_horizon), torch.randn(3, 6)).shape == (3, params.action_horizon, 9)


def test_image_policy_takes_uint8_images_and_proprio():
    params = PolicyParams(obs="image+proprio", image_feature=8, **TINY)
    policy = SkillConditionedDiffusionPolicy({"image": (32, 32, 3), "qpos": (9,)}, 9, 4, params)
    obs = {
        "image": torch.randint(0, 256, (2, params.obs_horizon, 32, 32, 3), dtype=torch.uint8),
        "qpos": torch.randn(2, params.obs_horizon, 9),
    }
    assert policy.predict_action(obs, torch.randn(2, 4)).shape == (2, params.action_horizon, 9)
    loss = policy.compute_loss(obs, torch.randn(2, params.pred_horizon, 9), torch.randn(2, 4))
    loss.backward()
    assert policy.obs_encoder.image_net.stem[0].weight.grad is not None


def test_conv3_image_policy_learns_through_its_cnn_and_shifts_training_images_only():
    torch.manual_seed(0)
    params = PolicyParams(obs="image+proprio", image_encoder="conv3", image_shift=4, image_feature=8, **TINY)
    policy = SkillConditionedDiffusionPolicy({"image": (64, 64, 3), "qpos": (9,)}, 9, 4, params)
    assert not any(isinstance(m, ResNet18) for m in policy.modules())
    obs = {
        "image": torch.randint(0, 256, (2, params.obs_horizon, 64, 64, 3), dtype=torch.uint8),
        "qpos": torch.randn(2, params.obs_horizon, 9),
    }
    policy.compute_loss(obs, torch.randn(2, params.pred_horizon, 9), torch.randn(2, 4)).backward()
    assert policy.obs_encoder.image_net.net[0].weight.grad.abs().sum() > 0
    encoder = policy.obs_encoder
    encoder.eval()
    assert torch.equal(encoder(obs), encoder(obs))  # evaluation: the images as they are
    encoder.train()
    assert not torch.equal(encoder(obs), encoder(obs))  # training: a fresh shift each call


def test_random_shift_moves_each_image_by_its_own_offset_within_the_pad():
    torch.manual_seed(0)
    images = torch.arange(16 * 16, dtype=torch.float32).view(1, 1, 16, 16).repeat(32, 3, 1, 1)
    shifted = random_shift(images, 2)
    assert shifted.shape == images.shape
    # the centre pixel of an image moved by (dy, dx) is the original's at (8 + dy, 8 + dx)
    centre = shifted[:, 0, 8, 8]
    dy, dx = (centre // 16 - 8).long(), (centre % 16 - 8).long()
    assert dy.abs().max() <= 2 and dx.abs().max() <= 2
    assert len({(int(a), int(b)) for a, b in zip(dy, dx, strict=True)}) > 5  # offsets drawn per image
    for n in range(32):  # inside the frame, the whole image moved by the same offset, every channel
        expected = images[n, :, 2 + int(dy[n]) : 14 + int(dy[n]), 2 + int(dx[n]) : 14 + int(dx[n])]
        assert torch.equal(shifted[n, :, 2:14, 2:14], expected)


def test_resnet18_uses_group_norm_and_maps_to_out_dim():
    net = ResNet18(out_dim=5)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert net(torch.randn(2, 3, 112, 112)).shape == (2, 5)
    assert 11e6 < sum(p.numel() for p in net.parameters()) < 11.5e6  # ResNet18's size


def test_unet_rejects_a_horizon_it_cannot_halve():
    unet = ConditionalUnet1D(3, 4, (8, 16, 32), kernel=3, groups=4)
    assert unet(torch.randn(2, 8, 3), torch.tensor([1, 2]), torch.randn(2, 4)).shape == (2, 8, 3)
    with pytest.raises(ValueError, match="divisible"):
        unet(torch.randn(2, 6, 3), 1, torch.randn(2, 4))


def test_saved_policy_loads_with_weights_only_and_predicts_the_same(tmp_path):
    params = PolicyParams(obs="state", **TINY)
    policy = SkillConditionedDiffusionPolicy({"qpos": (9,), "object_qpos": (21,)}, 9, 6, params)
    rng = np.random.default_rng(0)
    policy.fit_normalizers(
        {"qpos": rng.normal(size=(50, 9)), "object_qpos": rng.normal(size=(50, 21))},
        rng.normal(size=(50, 9)) * 3,
    )
    save_policy(tmp_path / "policy.pt", policy)
    raw = torch.load(tmp_path / "policy.pt", weights_only=True)
    assert raw["config"]["params"]["down_dims"] == [16, 32]
    assert load_checkpoint(tmp_path / "policy.pt")["model"].keys() == policy.state_dict().keys()
    loaded = load_policy(tmp_path / "policy.pt")
    obs, z = state_obs(2, params.obs_horizon), torch.randn(2, 6)
    expected = policy.eval().predict_action(obs, z, generator=torch.Generator().manual_seed(1))
    actual = loaded.predict_action(obs, z, generator=torch.Generator().manual_seed(1))
    assert torch.equal(expected, actual)
