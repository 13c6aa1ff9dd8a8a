"""Tests of transdex/config.py: JSON round trips, unknown keys, types, overrides, records with every key."""

from __future__ import annotations

import pytest
from factories import tiny_pretrain_config

from formats.errors import ConfigError
from transdex.config import apply_overrides, config_from_dict, config_to_dict, load_config, save_config
from transdex.training.pretrain import PretrainConfig


def test_config_round_trips_through_json_and_rejects_unknown_keys(tmp_path):
    config = tiny_pretrain_config()
    save_config(config, tmp_path / "config.json")
    assert load_config(PretrainConfig, tmp_path / "config.json") == config
    data = config_to_dict(config)
    data["optim"]["learning_rate"] = 1.0
    with pytest.raises(ConfigError, match=r"^config: optim\.learning_rate: unknown key"):
        config_from_dict(PretrainConfig, data)
    data = config_to_dict(config)
    data["loop"]["batch_size"] = "8"
    with pytest.raises(ConfigError, match=r"^config: loop\.batch_size: got '8', expected an integer"):
        config_from_dict(PretrainConfig, data)


def test_overrides_are_typed_and_name_the_field():
    config = apply_overrides(
        tiny_pretrain_config(),
        [
            "optim.lr=1e-4",
            "model.contrastive=moco",
            "model.mask_ratio_range=[0.1, 0.5]",
            "model.mask_ratio=null",
        ],
    )
    assert config.optim.lr == 1e-4 and config.model.contrastive == "moco"
    assert config.model.mask_ratio_range == (0.1, 0.5) and config.model.mask_ratio is None
    with pytest.raises(ConfigError, match=r"^config: optim\.lrr: unknown key"):
        apply_overrides(config, ["optim.lrr=1"])
    with pytest.raises(ConfigError, match=r"model\.contrastive: 'simclr' is not allowed"):
        apply_overrides(config, ["model.contrastive=simclr"])
    with pytest.raises(ConfigError, match=r"model\.num_points: 128 != data\.num_input_points=64"):
        apply_overrides(config, ["data.num_input_points=64"])


def test_records_stored_with_data_use_the_codec():
    from transdex.pipeline.config import ConvertConfig

    config = ConvertConfig(fps=5.0, workspace_lo=(0.1, -0.4, 0.02))
    assert ConvertConfig.from_dict(config_to_dict(config)) == config
    with pytest.raises(ConfigError, match=r"^config: workspace_lo\[2\]: got 'low', expected a number$"):
        ConvertConfig.from_dict({"workspace_lo": [0.1, -0.4, "low"]})
    with pytest.raises(ConfigError, match=r"^config: icp_evry: unknown key, expected one of fps, "):
        ConvertConfig.from_dict({"icp_evry": 3})
