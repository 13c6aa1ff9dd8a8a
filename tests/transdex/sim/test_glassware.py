"""Glassware: sampled profiles, watertight meshes, the compound pybullet body and its particles."""

import json

import numpy as np
import pybullet
import pytest

from formats.errors import ConfigError
from transdex.sim import glass_body, glassware
from transdex.sim.glassware import CATEGORIES, GlassSpec, sample_glass

# Ranges documented in docs/sim/glassware.md: (max diameter m, rim height m).
SIZE_RANGES = {
    "water_cup": ((0.060, 0.090), (0.080, 0.120)),
    "wine_glass": ((0.065, 0.085), (0.120, 0.195)),
    "conical_flask_narrow": ((0.060, 0.085), (0.100, 0.150)),
    "conical_flask_wide": ((0.065, 0.090), (0.090, 0.130)),
    "beaker": ((0.050, 0.089), (0.065, 0.120)),
    "vase": ((0.060, 0.090), (0.120, 0.200)),
    "bottle": ((0.055, 0.080), (0.120, 0.220)),
}


@pytest.fixture
def world():
    """A DIRECT pybullet world with gravity and a ground plane at z = 0."""
    client = pybullet.connect(pybullet.DIRECT)
    pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
    plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=client)
    pybullet.createMultiBody(0, plane, physicsClientId=client)
    yield client
    pybullet.disconnect(client)


@pytest.mark.parametrize("category", CATEGORIES)
def test_meshes_are_watertight_and_in_range(category):
    (d_low, d_high), (h_low, h_high) = SIZE_RANGES[category]
    for shape_index in range(12):
        spec = sample_glass(category, shape_index, seed=3)
        mesh = glassware.glass_mesh(spec)
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0
        assert d_low - 1e-9 <= 2 * glassware.max_radius(spec) <= d_high + 1e-9
        assert h_low - 1e-9 <= glassware.rim_height(spec) <= h_high + 1e-9
        assert 0 < glassware.mouth_radius(spec) < glassware.max_radius(spec)
        assert 0 < glassware.inner_cavity_height(spec) < glassware.rim_height(spec)
        bounds = mesh.bounds
        assert bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
        assert bounds[1, 2] == pytest.approx(glassware.rim_height(spec))


def test_sampling_is_deterministic_and_indices_differ():
    for category in CATEGORIES:
        first = sample_glass(category, 7, seed=11)
        again = sample_glass(category, 7, seed=11)
        assert first == again
        assert first.object_id == f"{category}-0007"
        assert (
            glassware.glass_mesh(first).vertices.tobytes() == glassware.glass_mesh(again).vertices.tobytes()
        )
        assert sample_glass(category, 8, seed=11).outer_profile != first.outer_profile
        assert sample_glass(category, 7, seed=12).outer_profile != first.outer_profile


def test_spec_round_trips_through_json():
    spec = sample_glass("wine_glass", 2, seed=0)
    back = GlassSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec


def test_spec_rejects_unknown_key_and_bad_wall():
    data = sample_glass("beaker", 0, seed=0).to_dict()
    with pytest.raises(ConfigError, match="^config: colour: unknown key, expected one of object_id, "):
        GlassSpec.from_dict({**data, "colour": "red"})
    with pytest.raises(ConfigError, match="^config: seed: missing, expected every field to be given$"):
        GlassSpec.from_dict({k: v for k, v in data.items() if k != "seed"})
    with pytest.raises(ConfigError, match=r"^config: parameters\[0\]\[1\]: got 'wide', expected a number$"):
        GlassSpec.from_dict({**data, "parameters": {"a": "wide"}})
    with pytest.raises(ConfigError, match="config: wall_thickness_m"):
        GlassSpec.from_dict({**data, "wall_thickness_m": 0.5})
    with pytest.raises(ConfigError, match="config: category"):
        sample_glass("teapot", 0, seed=0)


@pytest.mark.parametrize("category", CATEGORIES)
def test_body_rests_upright_for_one_second(world, category):
    spec = sample_glass(category, 1, seed=0)
    position = np.array([0.1, -0.05, 0.002])
    body = glass_body.create_glass_body(world, spec, position)
    np.testing.assert_allclose(glass_body.base_from_glass(world, body)[:3, 3], position, atol=1e-9)
    mass = pybullet.getDynamicsInfo(body, -1, physicsClientId=world)[0]
    assert mass == pytest.approx(glassware.glass_mass_kg(spec), rel=1e-6)
    for _ in range(240):
        pybullet.stepSimulation(physicsClientId=world)
    pose = glass_body.base_from_glass(world, body)
    assert pose[2, 2] > np.cos(np.radians(1.0))  # still upright
    assert abs(pose[2, 3]) < 1e-3  # standing on the plane, not sunk or floating
    np.testing.assert_allclose(pose[:2, 3], position[:2], atol=1e-3)


@pytest.mark.parametrize("category", ["water_cup", "beaker", "conical_flask_wide"])
def test_particles_stay_inside_upright_glass(world, category):
    spec = sample_glass(category, 0, seed=0)
    body = glass_body.create_glass_body(world, spec, [0.0, 0.0, 0.0])
    particles = glass_body.add_particles(world, body, spec, 20, 0.005, np.random.default_rng(0))
    assert len(particles) == 20
    for _ in range(240):
        pybullet.stepSimulation(physicsClientId=world)
    pose = glass_body.base_from_glass(world, body)
    centres = np.array(
        [pybullet.getBasePositionAndOrientation(p, physicsClientId=world)[0] for p in particles]
    )
    local = (centres - pose[:3, 3]) @ pose[:3, :3]
    radial = np.hypot(local[:, 0], local[:, 1])
    assert np.all(radial < glassware.inner_radius_at(spec, local[:, 2]))
    if category != "conical_flask_wide":  # a flask's body is wider than its mouth
        assert np.all(radial < glassware.mouth_radius(spec))
    assert np.all(local[:, 2] < glassware.rim_height(spec))
    assert np.all(local[:, 2] > spec.cavity_floor_m)


def test_particles_that_do_not_fit_are_rejected(world):
    spec = sample_glass("conical_flask_narrow", 0, seed=0)
    body = glass_body.create_glass_body(world, spec, [0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="config: count: 5000 particles"):
        glass_body.add_particles(world, body, spec, 5000, 0.005, np.random.default_rng(0))
