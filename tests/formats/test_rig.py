"""formats/rig.py: the default rig reads, and each kind of fault is rejected with its one-line message."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from formats.errors import ConfigError, FormatError
from formats.rig import (
    FINGERS,
    TAXEL_COUNT,
    default_rig_path,
    load_default_rig,
    read_rig,
    rig_camera,
    rig_from_document,
    scale_cameras,
)


@pytest.fixture
def document() -> dict[str, Any]:
    """The default rig as a plain dict, to be broken one field at a time."""
    return yaml.safe_load(default_rig_path().read_text(encoding="utf-8"))


def write(tmp_path: Path, document: dict[str, Any]) -> Path:
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    return path


def rejected(tmp_path: Path, document: dict[str, Any]) -> str:
    with pytest.raises(FormatError) as error:
        read_rig(write(tmp_path, document))
    return str(error.value)


def test_default_rig_reads_with_the_papers_shapes() -> None:
    rig = load_default_rig()
    assert len(rig.joint_names) == 23 and rig.joint_lower.shape == rig.joint_upper.shape == (23,)
    assert rig.joint_names[:7] == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    assert rig.hand_action_joints == rig.joint_names[7:]
    assert rig.tactile.taxel_count == TAXEL_COUNT and len(rig.tactile.pads) == 10
    assert tuple(pad.finger for pad in rig.tactile.pads[:5]) == FINGERS
    np.testing.assert_allclose(rig.tactile.force_ranges, [[-15, 15], [-15, 15], [0, 25]])
    np.testing.assert_allclose(rig.ee_reference @ rig.ee_reference.T, np.eye(3), atol=1e-12)
    wrist = rig_camera(rig, "wrist")
    assert (wrist.intrinsics.width, wrist.intrinsics.height, wrist.depth_scale_m) == (640, 480, 0.001)
    assert rig.glove.joint_positions(np.zeros((2, 20))).shape == (2, 16)
    assert rig.document["name"] == rig.name == "transdex-default"


def test_round_trip_through_yaml_gives_the_same_rig(tmp_path: Path, document: dict[str, Any]) -> None:
    rig = read_rig(write(tmp_path, document))
    assert rig.document == document
    assert rig.joint_names == load_default_rig().joint_names


def test_missing_field(tmp_path: Path, document: dict[str, Any]) -> None:
    del document["ee_link"]
    assert rejected(tmp_path, document) == "rig.yaml: (top level): 'ee_link' is a required property"


def test_unknown_key(tmp_path: Path, document: dict[str, Any]) -> None:
    document["cameras"][0]["zoom"] = 2
    assert rejected(tmp_path, document) == (
        "rig.yaml: cameras.0: Additional properties are not allowed ('zoom' was unexpected)"
    )


def test_wrong_joint_count(tmp_path: Path, document: dict[str, Any]) -> None:
    document["joints"].pop()
    assert rejected(tmp_path, document) == "rig.yaml: joints: 22 joints, expected 23 (7 arm + 16 hand)"


def test_hand_action_joint_not_in_joints(tmp_path: Path, document: dict[str, Any]) -> None:
    document["hand_action_joints"][3] = "thumb_tip_flex"
    assert rejected(tmp_path, document) == (
        "rig.yaml: hand_action_joints.3: 'thumb_tip_flex' is not in joints, expected a joint of q"
    )


def test_overlapping_pad_placement(tmp_path: Path, document: dict[str, Any]) -> None:
    document["tactile"]["pads"][1]["image_col"] = 3
    assert rejected(tmp_path, document) == (
        "rig.yaml: tactile.pads.1: pad 'index_tip' overlaps pad 'thumb_tip' in the force image, "
        "expected pads on disjoint image pixels"
    )


def test_pad_outside_the_force_image(tmp_path: Path, document: dict[str, Any]) -> None:
    document["tactile"]["pads"][9]["image_col"] = 27
    assert rejected(tmp_path, document) == (
        "rig.yaml: tactile.pads.9: pad 'pinky_pad' covers rows 12-21, columns 27-32, "
        "expected a placement inside the 22x30 force image"
    )


def test_bad_pose_quaternion(tmp_path: Path, document: dict[str, Any]) -> None:
    document["hand"]["arm_tip_from_hand"]["quat_xyzw"] = [0.0, 0.0, 0.0, 2.0]
    assert (
        rejected(tmp_path, document)
        == "rig.yaml: hand.arm_tip_from_hand.quat_xyzw: norm 2, expected a unit quaternion"
    )


def test_glove_mapping_joint_not_in_joints(tmp_path: Path, document: dict[str, Any]) -> None:
    document["glove"]["mapping"][0]["joint"] = "wrist_roll"
    assert (
        rejected(tmp_path, document)
        == "rig.yaml: glove.mapping.0.joint: 'wrist_roll' is not in joints, expected a joint of q"
    )


def test_unreadable_yaml(tmp_path: Path) -> None:
    path = tmp_path / "rig.yaml"
    path.write_text("name: [unclosed\n", encoding="utf-8")
    with pytest.raises(FormatError, match=r"^rig.yaml: line 2: "):
        read_rig(path)


def test_scaled_cameras_keep_their_field_of_view(document: dict[str, Any]) -> None:
    scaled = scale_cameras(document, 4, "quarter")
    camera, original = scaled["cameras"][0], document["cameras"][0]
    assert (camera["width"], camera["height"]) == (original["width"] // 4, original["height"] // 4)
    assert camera["fx"] / camera["width"] == pytest.approx(original["fx"] / original["width"])
    assert scaled["name"] == "quarter" and document["name"] == "transdex-default"  # the original is untouched


def test_a_rig_kept_as_a_document_validates_like_its_file(document: dict[str, Any]) -> None:
    assert rig_from_document(document, "dataset.zarr/rig.yaml").joint_names == load_default_rig().joint_names
    del document["cameras"]
    with pytest.raises(FormatError, match="^rig.yaml: .*'cameras' is a required property"):
        rig_from_document(document, "dataset.zarr/rig.yaml")


def test_errors_cross_process_boundaries_intact() -> None:
    error = FormatError("/data/rig.yaml", "cameras", "missing", "two cameras")
    copy = pickle.loads(pickle.dumps(error))
    assert (
        type(copy) is FormatError
        and str(copy) == str(error) == "rig.yaml: cameras: missing, expected two cameras"
    )
    config = pickle.loads(pickle.dumps(ConfigError("fps", "0, expected > 0")))
    assert str(config) == "config: fps: 0, expected > 0"


def test_rejects_a_rig_file_that_is_not_utf8(tmp_path: Path):
    path = tmp_path / "rig.yaml"
    path.write_bytes(default_rig_path().read_bytes().replace(b"name:", b"n\xe4me:", 1))
    with pytest.raises(FormatError) as error:
        read_rig(path)
    line = default_rig_path().read_bytes().split(b"name:")[0].count(b"\n") + 1
    assert str(error.value).startswith(f"rig.yaml: line {line}: byte ")
    assert str(error.value).endswith(" is not UTF-8, expected a UTF-8 rig YAML file")


def test_rejects_a_number_past_float64(tmp_path: Path, document: dict[str, Any]):
    document["table_top_z_m"] = 10**400
    assert (
        rejected(tmp_path, document)
        == "rig.yaml: table_top_z_m: number an integer of 401 digits, expected a finite float64 number"
    )
