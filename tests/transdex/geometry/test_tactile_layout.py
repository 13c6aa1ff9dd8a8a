"""transdex/geometry/tactile.py: taxels follow their links, sit on the gripping surfaces, and the force
image is an exact, correctly placed reshaping of the 660 forces."""

from __future__ import annotations

import numpy as np
import pytest

from formats.rig import load_default_rig
from transdex.geometry.tactile import forces_to_image, image_to_forces
from transdex.geometry.transforms import invert_pose, transform_points
from transdex.robot import RobotModel


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_rig(load_default_rig())


def pad_slice(model: RobotModel, name: str) -> slice:
    start = 0
    for pad in model.rig.tactile.pads:
        if pad.name == name:
            return slice(start, start + pad.taxel_count)
        start += pad.taxel_count
    raise KeyError(name)


def test_taxels_have_660_unit_normals(model: RobotModel) -> None:
    rig = model.rig
    q = np.random.default_rng(0).uniform(rig.joint_lower, rig.joint_upper, (5, 23))
    positions, normals = model.taxels(q)
    assert positions.shape == normals.shape == (5, 660, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-12)


def test_taxels_move_with_their_links(model: RobotModel) -> None:
    rig = model.rig
    q = np.random.default_rng(1).uniform(rig.joint_lower, rig.joint_upper, (3, 23))
    positions, normals = model.taxels(q)
    for pad in rig.tactile.pads:
        link = model.link_pose(q, pad.link)
        taxels = pad_slice(model, pad.name)
        local = transform_points(invert_pose(link), positions[:, taxels])
        np.testing.assert_allclose(local, np.broadcast_to(local[0], local.shape), atol=1e-12)
        expected_normal = link[:, :3, :3] @ pad.link_from_pad.matrix()[:3, 2]
        np.testing.assert_allclose(normals[:, taxels.start], expected_normal, atol=1e-12)


def test_index_tip_at_zero_pose(model: RobotModel) -> None:
    q = np.zeros((1, 23))
    positions, normals = model.taxels(q)
    palm = model.link_pose(q, "palm")
    in_palm = transform_points(invert_pose(palm), positions[:, pad_slice(model, "index_tip")])[0]
    # Index base (0, 34.5, 110) mm + 50 mm proximal + tip pad centre 20 mm along the distal link, on the
    # module face 9.5 + 1.5 mm out of the palmar side; rows run from the fingertip towards the palm.
    np.testing.assert_allclose(in_palm.mean(axis=0), [0.011, 0.0345, 0.180], atol=1e-12)
    np.testing.assert_allclose(in_palm[0] - in_palm[6], [0.0, 0.0, 0.0025], atol=1e-12)  # row 0 is distal
    np.testing.assert_allclose(
        in_palm[1] - in_palm[0], [0.0, 0.0025, 0.0], atol=1e-12
    )  # columns towards the thumb
    np.testing.assert_allclose(
        palm[0, :3, :3].T @ normals[0, pad_slice(model, "index_tip")][0], [1.0, 0.0, 0.0], atol=1e-12
    )


def test_pads_lie_on_their_links_gripping_surface(model: RobotModel) -> None:
    # Each pad's taxels lie on the outer face of the flat tactile box of its link, inside its footprint.
    geometries = model.link_geometries()
    q = np.zeros((1, 23))
    positions, _ = model.taxels(q)
    for pad in model.rig.tactile.pads:
        (box,) = [g for g in geometries[pad.link] if g.kind == "box"]
        link = model.link_pose(q, pad.link)
        in_box = transform_points(
            invert_pose(link @ box.link_from_geometry), positions[:, pad_slice(model, pad.name)]
        )[0]
        half = np.array(box.size) / 2.0
        np.testing.assert_allclose(in_box[:, 0], half[0], atol=1e-9)
        assert np.all(np.abs(in_box[:, 1:]) <= half[1:] - pad.pitch_m / 2.0 + 1e-9)


def test_thumb_pinches_index_and_middle(model: RobotModel) -> None:
    # Configurations found by minimising tip-pad distance and normal alignment within the joint limits.
    names = model.rig.joint_names
    pinches = {
        "index": [1.15, -0.108, -0.126, -0.161, -0.3, 1.128, -0.049],
        "middle": [1.36, -0.133, -0.153, -0.2, -0.309, 1.315, -0.1],
    }
    for finger, angles in pinches.items():
        joints = [n for n in names if n.startswith("thumb_")] + [
            n for n in names if n.startswith(f"{finger}_")
        ]
        q = np.zeros((1, 23))
        q[0, [names.index(n) for n in joints]] = angles
        assert np.all(q[0] >= model.rig.joint_lower) and np.all(q[0] <= model.rig.joint_upper)
        positions, normals = model.taxels(q)
        thumb, other = pad_slice(model, "thumb_tip"), pad_slice(model, f"{finger}_tip")
        assert np.linalg.norm(positions[0, thumb].mean(0) - positions[0, other].mean(0)) < 0.01
        assert normals[0, thumb.start] @ normals[0, other.start] < -0.95


def test_force_image_round_trip_is_exact() -> None:
    layout = load_default_rig().tactile
    forces = np.random.default_rng(2).uniform(-15, 25, (4, 660, 3)).astype(np.float32)
    image = forces_to_image(forces, layout)
    assert image.shape == (4, 22, 30, 3) and image.dtype == np.float32
    np.testing.assert_array_equal(image_to_forces(image, layout), forces)
    np.testing.assert_array_equal(forces_to_image(image_to_forces(image, layout), layout), image)


def test_force_on_index_tip_taxel_lands_at_its_pixel(model: RobotModel) -> None:
    layout = model.rig.tactile
    row, col = 7, 4
    forces = np.zeros((1, 660, 3))
    forces[0, pad_slice(model, "index_tip").start + row * 6 + col] = [1.0, -2.0, 3.0]
    image = forces_to_image(forces, layout)
    assert np.count_nonzero(image) == 3
    np.testing.assert_array_equal(image[0, row, 6 + col], [1.0, -2.0, 3.0])
    forces[:] = 0.0
    forces[0, pad_slice(model, "pinky_pad").start] = [0.0, 0.0, 5.0]
    assert forces_to_image(forces, layout)[0, 12, 24, 2] == 5.0


def test_force_image_rejects_wrong_shapes() -> None:
    layout = load_default_rig().tactile
    with pytest.raises(ValueError, match=r"expected \(F, 660, 3\)"):
        forces_to_image(np.zeros((2, 600, 3)), layout)
    with pytest.raises(ValueError, match=r"expected \(F, 22, 30, 3\)"):
        image_to_forces(np.zeros((2, 30, 22, 3)), layout)
