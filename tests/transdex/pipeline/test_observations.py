"""The observation builder's wrist-camera registration: the first waited for, the later ones in a thread that a
frame never waits on, each collected at the next frame whatever its timing."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import transdex.pipeline.observations as observations
from formats.rig import read_rig
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.live import LiveObservations
from transdex.pipeline.observations import CameraFrame, ObservationBuilder
from transdex.robot.assembly import RobotModel
from transdex.sim.experts.registry import make_expert
from transdex.sim.recorder import seed_streams
from transdex.sim.scene import RigScene
from transdex.sim.sensors import RigSensors, SensorConfig

FRAMES = 23  # three registrations at the default icp_every of 10


@pytest.fixture(scope="module")
def readings(small_rig: Path) -> list[tuple[list[CameraFrame], np.ndarray, np.ndarray, np.ndarray]]:
    """A pour scene seen FRAMES times (new sensor noise each time): images, link poses, taxels, forces."""
    rig, expert, rngs = read_rig(small_rig), make_expert("pour"), seed_streams(0)
    live = LiveObservations(rig, RobotModel.from_rig(rig), ConvertConfig())
    frames = []
    with RigScene(rig, expert.scene_config) as scene:
        expert.setup(scene, rngs["expert"])
        transparent = tuple(o.body for o in expert.objects if o.transparent)
        sensors = RigSensors(scene, transparent, SensorConfig(), rngs["tactile"], rngs["depth"])
        link_poses, taxels = live.kinematics(scene.joint_positions())
        for _ in range(FRAMES):
            images = [CameraFrame(c.name, *sensors.camera_frame(c)) for c in rig.cameras]
            frames.append((images, link_poses, taxels, sensors.tactile_forces(link_poses, taxels)))
    return frames


def build(small_rig: Path, readings: list) -> list[observations.CloudFrame]:
    rig = read_rig(small_rig)
    builder = ObservationBuilder(rig, RobotModel.from_rig(rig), ConvertConfig())
    return [builder.clouds(*reading) for reading in readings]


def patched_icp(monkeypatch: pytest.MonkeyPatch, before: Callable[[int], None]) -> list[str]:
    """Wrap the real ICP so that ``before(call)`` runs first; returns the names of the threads it ran in."""
    real, threads = observations.register_icp, []

    def icp(*args: object, **kwargs: object) -> object:
        threads.append(threading.current_thread().name)
        before(len(threads))
        return real(*args, **kwargs)

    monkeypatch.setattr(observations, "register_icp", icp)
    return threads


def wrist_poses(frames: list[observations.CloudFrame], rig_path: Path) -> np.ndarray:
    wrist = next(c.name for c in read_rig(rig_path).cameras if c.parent != observations.BASE)
    return np.stack([f.camera_poses[wrist] for f in frames])


def test_a_later_registration_corrects_the_frames_after_its_own(small_rig, readings, monkeypatch):
    threads = patched_icp(monkeypatch, lambda call: None)
    poses = wrist_poses(build(small_rig, readings), small_rig)
    assert threads[0] == threading.current_thread().name and threads[1:] == ["icp", "icp"]
    # The correction of frame 0 holds to frame 10, frame 10's from frame 11 on, frame 20's from 21.
    for first, last in ((0, 10), (11, 20), (21, FRAMES - 1)):
        assert (poses[first : last + 1] == poses[first]).all()
    assert not np.array_equal(poses[10], poses[11]) and not np.array_equal(poses[20], poses[21])


def test_the_output_does_not_depend_on_how_long_a_registration_takes(small_rig, readings, monkeypatch):
    fast = build(small_rig, readings)
    patched_icp(monkeypatch, lambda call: threading.Event().wait(0.3 if call > 1 else 0.0))
    slow = build(small_rig, readings)
    for a, b in zip(fast, slow):
        assert np.array_equal(a.global_cloud, b.global_cloud)
        assert np.array_equal(a.hand_object_cloud, b.hand_object_cloud)


def test_a_frame_does_not_wait_for_its_registration(small_rig, readings, monkeypatch):
    gate = threading.Event()
    patched_icp(monkeypatch, lambda call: call > 1 and gate.wait(60))
    rig = read_rig(small_rig)
    builder = ObservationBuilder(rig, RobotModel.from_rig(rig), ConvertConfig())
    for reading in readings[:10]:
        builder.clouds(*reading)
    frame_10 = threading.Thread(target=builder.clouds, args=readings[10])
    frame_10.start()
    frame_10.join(20)
    waiting = frame_10.is_alive()
    gate.set()  # the registration of frame 10 may finish now
    frame_10.join()
    assert not waiting, "frame 10 waited for its own registration"
    builder.clouds(*readings[11])  # collects it


def test_an_error_in_the_registration_thread_is_raised_at_the_next_frame(small_rig, readings, monkeypatch):
    def fail(call: int) -> None:
        if call > 1:
            raise RuntimeError("icp failed")

    patched_icp(monkeypatch, fail)
    rig = read_rig(small_rig)
    builder = ObservationBuilder(rig, RobotModel.from_rig(rig), ConvertConfig())
    for reading in readings[:11]:
        builder.clouds(*reading)
    with pytest.raises(RuntimeError, match="icp failed"):
        builder.clouds(*readings[11])
