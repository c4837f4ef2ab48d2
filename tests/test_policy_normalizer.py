import numpy as np
import torch

from xskill.models.normalizer import MinMaxNormalizer


def test_maps_the_data_range_to_minus_one_one_and_back():
    data = np.random.default_rng(0).normal(size=(200, 4)) * [1.0, 10.0, 0.01, 3.0] + [0.0, 5.0, -2.0, 100.0]
    norm = MinMaxNormalizer(4).fit(data)
    x = torch.as_tensor(data, dtype=torch.float32)
    y = norm.normalize(x)
    assert torch.allclose(y.min(dim=0).values, torch.full((4,), -1.0), atol=1e-5)
    assert torch.allclose(y.max(dim=0).values, torch.full((4,), 1.0), atol=1e-5)
    assert torch.allclose(norm.unnormalize(y), x, rtol=1e-5, atol=1e-4)


def test_constant_dimension_maps_to_zero_and_round_trips():
    data = np.stack([np.linspace(0, 1, 10), np.full(10, 3.5)], axis=1)
    norm = MinMaxNormalizer(2).fit(data)
    y = norm.normalize(torch.as_tensor(data, dtype=torch.float32))
    assert torch.isfinite(y).all()
    assert torch.allclose(y[:, 1], torch.zeros(10))
    assert torch.allclose(norm.unnormalize(y)[:, 1], torch.full((10,), 3.5))


def test_fitted_range_travels_in_the_state_dict():
    norm = MinMaxNormalizer(3).fit(np.arange(12.0).reshape(4, 3))
    fresh = MinMaxNormalizer(3)
    fresh.load_state_dict(norm.state_dict())
    x = torch.randn(5, 3)
    assert torch.equal(fresh.normalize(x), norm.normalize(x))
