"""Tests of transdex/training/feature_cache.py and the ``cpu`` presets, on the two-episode ``hold_dataset``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from factories import tiny_encoder

from formats.dataset_zarr import DatasetReader
from transdex import keys
from transdex.models.reconstruction import ReconstructionEncoder
from transdex.models.registry import POLICIES, build_policy, policy_config
from transdex.training.feature_cache import cache_frozen_features
from transdex.training.policy_dataset import (
    PolicyWindows,
    WindowSpec,
    dataset_stats,
    observation_keys,
    open_arrays,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _windows(reader: DatasetReader, model: torch.nn.Module, cached: bool) -> PolicyWindows:
    arrays = open_arrays(reader, observation_keys(model.config))
    if cached:
        arrays = cache_frozen_features(model, arrays, batch_size=5)
    return PolicyWindows.build(reader, arrays, WindowSpec.for_policy(model.config))


def test_cached_frozen_features_give_the_same_loss_and_actions(hold_dataset: Path, tmp_path: Path):
    reader = DatasetReader.open(hold_dataset)
    model = build_policy("transdex", policy_config("transdex", "tiny"), torch.Generator().manual_seed(0))
    model.set_normalizer(reader.stats)
    model.load_pretrained_encoder(str(tiny_encoder(tmp_path / "encoder.pt")))
    model.eval()
    assert model.frozen_features() == {keys.HAND_OBJECT_CLOUD: keys.HAND_OBJECT_CLS}
    raw, cached = _windows(reader, model, False), _windows(reader, model, True)
    assert keys.HAND_OBJECT_CLOUD not in cached.arrays and cached.arrays[keys.HAND_OBJECT_CLS].shape == (
        reader.episode_ends[-1],
        model.config.encoder.embed_dim,
    )
    samples = [0, 4, len(raw) - 1]
    raw_batch, cached_batch = raw.batch(samples), cached.batch(samples)
    with torch.no_grad():
        raw_loss = model.compute_loss(raw_batch, torch.Generator().manual_seed(1)).loss
        cached_loss = model.compute_loss(cached_batch, torch.Generator().manual_seed(1)).loss
        raw_action = model.predict_action(raw_batch, torch.Generator().manual_seed(2)).action
        cached_action = model.predict_action(cached_batch, torch.Generator().manual_seed(2)).action
    torch.testing.assert_close(cached_loss, raw_loss, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(cached_action, raw_action, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["transdex_no_pretrain", "dp3"])
def test_policies_without_a_frozen_encoder_keep_their_arrays(name: str, hold_dataset: Path):
    reader = DatasetReader.open(hold_dataset)
    model = build_policy(name, policy_config(name, "tiny"), torch.Generator().manual_seed(0))
    arrays = open_arrays(reader, observation_keys(model.config))
    assert model.frozen_features() == {}
    assert cache_frozen_features(model, arrays, batch_size=5).keys() == arrays.keys()


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_has_a_cpu_preset_that_trains(name: str, hold_dataset: Path, tmp_path: Path):
    reader = DatasetReader.open(hold_dataset)
    config = policy_config(name, "cpu")
    model = build_policy(name, config, torch.Generator().manual_seed(0))
    arrays = open_arrays(reader, observation_keys(config))
    model.set_normalizer(dataset_stats(reader, arrays))
    if getattr(config, "pretrained_encoder", False):
        path = tmp_path / "encoder.pt"
        ReconstructionEncoder(config.encoder).save(path)
        model.load_pretrained_encoder(str(path))
    arrays = cache_frozen_features(model, arrays, batch_size=5)
    batch = PolicyWindows.build(reader, arrays, WindowSpec.for_policy(config)).batch([0, 7])
    loss = model.compute_loss(batch, torch.Generator().manual_seed(0)).loss
    loss.backward()
    assert torch.isfinite(loss)
    trained = [p for p in model.parameters() if p.requires_grad]
    assert all(p.grad is not None for p in trained if p.ndim > 1)
    assert np.isfinite(model.predict_action(batch).action.detach().numpy()).all()
