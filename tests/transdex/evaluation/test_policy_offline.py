"""Tests of transdex/evaluation/policy_offline.py: the error measures, the report, trained vs untrained."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import overfit_run, tiny_encoder

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError
from transdex.evaluation.policy_offline import METRICS, action_errors, evaluate_policy_offline
from transdex.geometry.transforms import matrix_from_quat, matrix_from_rotvec, rotvec_from_matrix
from transdex.inference import save_policy
from transdex.models.registry import build_policy, policy_config

pytestmark = pytest.mark.usefixtures("one_thread")


def test_action_errors_measure_mm_geodesic_degrees_and_joint_degrees():
    reference = matrix_from_quat([0.5, 0.5, 0.5, 0.5])
    recorded = np.zeros(22)
    recorded[:3], recorded[3:6], recorded[6:] = [0.5, 0.1, 0.3], [0.2, -0.1, 0.3], 0.4
    predicted = recorded.copy()
    predicted[:3] += [0.003, 0.0, -0.004]  # 5 mm
    turn = matrix_from_rotvec(np.radians(10) * np.array([0.0, 0.6, 0.8]))  # 10 deg about a unit axis
    predicted[3:6] = rotvec_from_matrix(matrix_from_rotvec(recorded[3:6]) @ turn)
    predicted[6:] += np.radians(2.0)
    errors = action_errors(predicted[None], recorded[None], reference)
    assert set(errors) == set(METRICS)
    np.testing.assert_allclose(errors["arm_position_mm"], [5.0], atol=1e-9)
    np.testing.assert_allclose(errors["arm_rotation_deg"], [10.0], atol=1e-6)
    np.testing.assert_allclose(errors["hand_joint_deg"], [2.0], atol=1e-9)


@pytest.fixture
def overfit(hold_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return overfit_run(tmp_path_factory.getbasetemp(), hold_dataset)


def test_report_fields_files_and_determinism(overfit: Path, hold_dataset: Path, tmp_path: Path):
    report = evaluate_policy_offline(overfit / "policy.pt", hold_dataset, "train", out_dir=tmp_path)
    pred_T = policy_config("transdex", "tiny").pred_T
    assert report.policy == "transdex" and report.split == "train" and report.episodes == [0, 1]
    assert (
        report.steps_trained == 100
        and report.pred_T == pred_T
        and report.num_samples == report.overall.count > 0
    )
    assert set(report.per_task) == {"pour"} and report.per_task["pour"].count == report.num_samples
    for summary in (report.overall, report.per_task["pour"]):
        for metric in METRICS:
            assert np.isfinite(getattr(summary, metric))
            per_step = getattr(summary, f"{metric}_per_step")
            assert len(per_step) == pred_T and np.isfinite(per_step).all()
    document = json.loads(report.json_path.read_text())
    assert (
        document == report.to_dict()
        and document["overall"]["arm_position_mm"] == report.overall.arm_position_mm
    )
    assert "| step |" in report.report_path.read_text() and report.plot_path.read_bytes()[:4] == b"\x89PNG"
    again = evaluate_policy_offline(overfit / "policy.pt", hold_dataset, "all", out_dir=tmp_path / "again")
    assert (
        again.overall == report.overall
    )  # the same windows (val_ratio 0: all are training episodes), same seed
    with pytest.raises(ConfigError, match="'val' has no episodes"):
        evaluate_policy_offline(overfit / "policy.pt", hold_dataset, "val", out_dir=tmp_path)
    with pytest.raises(ConfigError, match="split"):
        evaluate_policy_offline(overfit / "policy.pt", hold_dataset, "test", out_dir=tmp_path)


def test_overfit_policy_beats_an_untrained_one_on_its_training_episodes(
    overfit: Path, hold_dataset: Path, tmp_path: Path
):
    config = policy_config("transdex", "tiny")
    untrained = build_policy("transdex", config, torch.Generator().manual_seed(0))
    untrained.set_normalizer(DatasetReader.open(hold_dataset).stats)
    untrained.load_pretrained_encoder(str(tiny_encoder(overfit.parent / "encoder.pt")))  # the run's encoder
    save_policy(tmp_path / "untrained.pt", "transdex", untrained)  # no training split recorded: only "all"
    with pytest.raises(ConfigError, match="records no training split"):
        evaluate_policy_offline(tmp_path / "untrained.pt", hold_dataset, "train")
    before = evaluate_policy_offline(tmp_path / "untrained.pt", hold_dataset, "all")
    after = evaluate_policy_offline(overfit / "policy.pt", hold_dataset, "train", out_dir=tmp_path / "after")
    assert after.overall.arm_position_mm < 0.5 * before.overall.arm_position_mm
    assert after.overall.arm_rotation_deg < before.overall.arm_rotation_deg
