"""Grasp synthesis on a cup: accepted grasps touch it with fingers; sampling is exact and area-weighted."""

import numpy as np
import pytest
import trimesh

from formats.rig import FINGERS, load_default_rig
from transdex.corpus.grasps import (
    AttemptStats,
    ClearanceSpheres,
    GraspConfig,
    GraspSimulator,
    HandModel,
    ProfileDistance,
    synthesize_grasp,
)
from transdex.corpus.sampling import LinkSurfacePool, SurfaceMesh
from transdex.sim.glassware import glass_mesh, sample_glass


@pytest.fixture(scope="module")
def hand_setup():
    rig = load_default_rig()
    hand = HandModel.from_rig(rig)
    return hand, ClearanceSpheres.from_hand(hand, rig)


def test_cup_grasps_are_accepted_with_finger_contacts(hand_setup):
    hand, spheres = hand_setup
    config = GraspConfig()
    stats = AttemptStats()
    with GraspSimulator(hand, config) as sim:
        grasps = [
            synthesize_grasp(sim, spheres, sample_glass("water_cup", i, 0), 0, i, stats) for i in range(2)
        ]
    for grasp in grasps:
        fingers = [part for part in grasp.fingers_in_contact if part in FINGERS]
        assert len(fingers) >= config.min_fingers
        assert grasp.contacts >= config.min_contacts
        assert grasp.penetration_m <= config.max_penetration_m
        assert np.isfinite(grasp.q_hand).all() and grasp.q_hand.shape == (16,)
    assert stats.accepted == 2
    assert 0 < stats.accepted / stats.attempts <= 1
    assert stats.attempts == stats.accepted + sum(stats.rejected.values())


def test_grasp_is_a_function_of_seed_and_index(hand_setup):
    hand, spheres = hand_setup
    spec = sample_glass("water_cup", 3, 0)
    with GraspSimulator(hand, GraspConfig()) as sim:
        first = synthesize_grasp(sim, spheres, spec, 7, 5)
        synthesize_grasp(sim, spheres, sample_glass("beaker", 1, 0), 7, 6)  # history in between
        sim.reset()
        second = synthesize_grasp(sim, spheres, spec, 7, 5)
    assert first.attempts == second.attempts
    np.testing.assert_array_equal(first.q_hand, second.q_hand)
    np.testing.assert_array_equal(first.palm_from_object, second.palm_from_object)


def test_a_world_without_visual_meshes_grasps_the_same(hand_setup):
    hand, spheres = hand_setup
    spec = sample_glass("wine_glass", 2, 0)
    grasps = []
    for visuals in (True, False):
        with GraspSimulator(hand, GraspConfig(), visuals=visuals) as sim:
            grasps.append(synthesize_grasp(sim, spheres, spec, 3, 1))
            urdf = sim.glass_urdf_path(spec)
            assert ("<visual>" in urdf.read_text()) == visuals
            assert urdf.with_suffix(".obj").exists() == visuals
    assert grasps[0].attempts == grasps[1].attempts
    np.testing.assert_array_equal(grasps[0].q_hand, grasps[1].q_hand)
    np.testing.assert_array_equal(grasps[0].palm_from_object, grasps[1].palm_from_object)


def test_profile_distance_sign_and_value():
    spec = sample_glass("water_cup", 0, 0)
    distance = ProfileDistance.from_spec(spec)
    outer = spec.outer_profile[-1][0]
    points = np.array([[outer + 0.01, 0.0, 0.05], [0.0, 0.0, -0.02], [0.0, 0.0, spec.cavity_floor_m / 2]])
    d = distance(points)
    assert d[0] == pytest.approx(0.01, abs=2e-3)  # beside the wall
    assert d[1] == pytest.approx(0.02, abs=1e-9)  # under the foot
    assert d[2] < 0  # inside the solid bottom


def test_profile_distance_is_exact_near_and_a_lower_bound_far():
    spec = sample_glass("wine_glass", 1, 0)
    distance = ProfileDistance.from_spec(spec)
    points = np.random.default_rng(0).uniform([-0.15, -0.15, -0.1], [0.15, 0.15, 0.35], (4000, 3))
    exact, bounded = distance(points), distance(points, exact_within=0.02)
    near = exact < 0.02
    np.testing.assert_array_equal(bounded[near], exact[near])
    assert (bounded[~near] >= 0.02).all() and (bounded[~near] <= exact[~near] + 1e-12).all()
    assert near.any() and (~near).any()


def test_surface_sampling_is_exact_count_and_area_weighted():
    box = SurfaceMesh.from_trimesh(trimesh.creation.box(extents=(1.0, 2.0, 3.0)))
    points, _ = box.sample(60000, np.random.default_rng(0))
    assert points.shape == (60000, 3)
    # Faces normal to x have area 2x3, to y 1x3, to z 1x2: 6 : 3 : 2 of the points.
    on_face = np.abs(np.abs(points) - np.array([0.5, 1.0, 1.5])) < 1e-9
    share = on_face.sum(axis=0) / len(points)
    np.testing.assert_allclose(share, np.array([6.0, 3.0, 2.0]) / 11.0, atol=0.01)
    again, _ = box.sample(60000, np.random.default_rng(0))
    np.testing.assert_array_equal(points, again)


def test_hand_pool_follows_link_poses(hand_setup):
    hand, _ = hand_setup
    links = [hand.urdf.link(name) for name in hand.tree.link_names]
    pool = LinkSurfacePool.build(links, 5000, np.random.default_rng(1))
    assert len(pool.points) == 5000
    identity = hand.link_poses(np.zeros((1, 16)))[0]
    moved = identity.copy()
    moved[:, :3, 3] += [0.1, 0.0, 0.0]
    a = pool.sample(identity, 1000, np.random.default_rng(2))
    b = pool.sample(moved, 1000, np.random.default_rng(2))
    np.testing.assert_allclose(b - a, np.tile([0.1, 0.0, 0.0], (1000, 1)), atol=1e-12)
    cup = SurfaceMesh.from_trimesh(glass_mesh(sample_glass("water_cup", 0, 0)))
    assert cup.sample(777, np.random.default_rng(0))[0].shape == (777, 3)
