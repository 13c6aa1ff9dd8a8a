import numpy as np
import pytest
import torch

from transdex.models.normalizer import Normalizer

STATS = {
    "action": {
        "min": np.arange(22.0) - 5,
        "max": np.arange(22.0) * 2 + 1,
        "mean": np.arange(22.0) / 3,
        "std": np.linspace(0.5, 3.0, 22),
        "q01": np.zeros(22),
    },
    "state": {"min": np.full(22, -2.0), "max": np.full(22, 3.0), "mean": np.zeros(22), "std": np.ones(22)},
}


def test_min_max_maps_the_range_to_minus_one_one_and_back():
    normalizer = Normalizer({"action": (22, "min_max")})
    normalizer.fit(STATS)
    low, high = torch.tensor(STATS["action"]["min"]).float(), torch.tensor(STATS["action"]["max"]).float()
    torch.testing.assert_close(normalizer.normalize("action", low), -torch.ones(22))
    torch.testing.assert_close(normalizer.normalize("action", high), torch.ones(22))
    x = torch.randn(4, 8, 22, generator=torch.Generator().manual_seed(0)) * 10
    torch.testing.assert_close(
        normalizer.unnormalize("action", normalizer.normalize("action", x)), x, atol=1e-5, rtol=1e-6
    )


def test_mean_std_round_trip():
    normalizer = Normalizer({"action": (22, "mean_std")})
    normalizer.fit(STATS)
    x = torch.randn(100, 22, generator=torch.Generator().manual_seed(1))
    y = normalizer.normalize(
        "action",
        x * torch.tensor(STATS["action"]["std"]).float() + torch.tensor(STATS["action"]["mean"]).float(),
    )
    torch.testing.assert_close(y, x, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(
        normalizer.unnormalize("action", normalizer.normalize("action", x)), x, atol=1e-6, rtol=1e-6
    )


def test_arm_and_hand_statistics_are_cut_from_action():
    normalizer = Normalizer({"arm_action": (6, "min_max"), "hand_action": (16, "min_max")})
    normalizer.fit(STATS)
    assert normalizer.fields["hand_action"].min.tolist() == (np.arange(22.0) - 5)[6:].tolist()


def test_state_dict_carries_the_statistics():
    fitted = Normalizer({"action": (22, "min_max"), "state": (22, "min_max")})
    fitted.fit(STATS)
    fresh = Normalizer({"action": (22, "min_max"), "state": (22, "min_max")})
    assert not fresh.fitted
    fresh.load_state_dict(fitted.state_dict())
    assert fresh.fitted
    x = torch.randn(3, 22, generator=torch.Generator().manual_seed(2))
    assert torch.equal(fresh.normalize("state", x), fitted.normalize("state", x))
    assert {"fields.action.min", "fields.action.max", "fields.action.mean", "fields.action.std"} <= set(
        fitted.state_dict()
    )


def test_constant_channel_is_centred_not_divided_by_zero():
    normalizer = Normalizer({"state": (2, "min_max")})
    normalizer.fit(
        {
            "state": {
                "min": np.array([1.0, 0.0]),
                "max": np.array([1.0, 2.0]),
                "mean": np.zeros(2),
                "std": np.zeros(2),
            }
        }
    )
    y = normalizer.normalize("state", torch.tensor([1.0, 2.0]))
    assert y.tolist() == [0.0, 1.0]


def test_missing_statistics_name_the_key():
    with pytest.raises(KeyError, match="force_image"):
        Normalizer({"force_image": (3, "min_max")}).fit(STATS)
