"""Factories for the Rerun view tests: a tiny raw session, a tiny dataset and corpus, small checkpoints,
and readers of what an ``.rrd`` holds.

Everything is written with the project's own writers under ``tmp_path``; nothing is mocked.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import torch

from formats.dataset_zarr import DatasetWriter, EpisodeInfo
from formats.manus_csv import MANUS_CHANNELS, GloveLog, write_manus_csv
from formats.motive_csv import MotiveTake, RigidBodyTrack, write_motive_csv
from formats.realsense_bag import CameraIntrinsics, RealSenseBagWriter
from formats.rig import default_rig_path, load_default_rig
from formats.robot_csv import RobotLog, write_robot_csv
from formats.session import manifest_document, write_manifest
from formats.tactile_log import TactileLogWriter
from transdex import keys

IMAGE_WIDTH, IMAGE_HEIGHT = 32, 24
CLOCK_OFFSET_S = {
    "robot": 0.0,
    "glove": 0.01,
    "mocap": -0.02,
    "tactile": 0.005,
    "camera/wrist": 0.0,
    "camera/table": 0.003,
}
OCCLUDED_MOCAP_FRAMES = slice(4, 7)


def entity_paths(path: Path) -> set[str]:
    """Every entity path of the recording stored in the ``.rrd`` at ``path``."""
    from rerun.chunk import RrdReader

    return {chunk.entity_path for chunk in RrdReader(path).store().stream()}


def read_column(path: Path, entity: str, column: str, static: bool = False) -> list:
    """Values of ``column`` (a timeline or ``Archetype:field``) over the rows of ``entity``, in chunk order;
    durations come back as int64 nanoseconds."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    values: list = []
    for chunk in RrdReader(path).store().stream():
        if chunk.entity_path != f"/{entity}" or chunk.is_static != static:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            array = batch.column(column)
            values += (array.cast(pa.int64()) if pa.types.is_duration(array.type) else array).to_pylist()
    return values


def write_session(root: Path, seed: int = 0, frames: int = 3) -> Path:
    """A session with every stream: robot (20 steps), two cameras (``frames`` 32x24 images each), glove,
    mocap (frames 4-6 occluded) and tactile (6 frames), the default rig copied in."""
    rng = np.random.default_rng(seed)
    rig = load_default_rig()
    root.mkdir(parents=True)
    shutil.copyfile(default_rig_path(), root / "rig.yaml")
    streams = {}

    def stream(name: str, kind: str, path: str, rate_hz: float) -> None:
        streams[name] = {
            "kind": kind,
            "path": path,
            "clock_offset_s": CLOCK_OFFSET_S[name],
            "rate_hz": rate_hz,
        }

    steps = 20
    t = np.arange(steps) / 100.0
    q = np.clip(0.3 * np.sin(t[:, None] * 5 + np.arange(23)), rig.joint_lower, rig.joint_upper)
    hand = q[:, rig.hand_action_indices]
    target_ee = np.column_stack([0.5 + 0.01 * t, np.zeros(steps), 0.3 + 0.02 * t, np.zeros((steps, 3))])
    write_robot_csv(
        root / "robot.csv", RobotLog(t, rig.joint_names, q, target_ee, rig.hand_action_joints, hand)
    )
    stream("robot", "robot_csv", "robot.csv", 100.0)

    intrinsics = CameraIntrinsics(IMAGE_WIDTH, IMAGE_HEIGHT, 30.0, 30.0, 16.0, 12.0)
    (root / "cameras").mkdir()
    for name in ("wrist", "table"):
        with RealSenseBagWriter.create(root / "cameras" / f"{name}.bag", intrinsics) as bag:
            for i in range(frames):
                depth = rng.integers(300, 1200, (IMAGE_HEIGHT, IMAGE_WIDTH)).astype(np.uint16)
                color = rng.integers(0, 256, (IMAGE_HEIGHT, IMAGE_WIDTH, 3)).astype(np.uint8)
                bag.add_frame(i / 30.0, depth, color)
        stream(f"camera/{name}", "realsense_bag", f"cameras/{name}.bag", 30.0)

    glove_t = np.arange(10) / 50.0
    write_manus_csv(
        root / "glove.csv",
        GloveLog(
            np.arange(10),
            glove_t,
            tuple(f"12:00:{i:02d}" for i in range(10)),
            MANUS_CHANNELS,
            rng.uniform(0, 60, (10, 20)),
        ),
    )
    stream("glove", "manus_csv", "glove.csv", 50.0)

    mocap_frames = 12
    position = np.column_stack(
        [np.linspace(0.4, 0.5, mocap_frames), np.full(mocap_frames, 0.3), np.zeros(mocap_frames)]
    )
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (mocap_frames, 1))
    position[OCCLUDED_MOCAP_FRAMES] = np.nan
    quat[OCCLUDED_MOCAP_FRAMES] = np.nan
    body = RigidBodyTrack(rig.mocap.rigid_body, "1", position, quat, None)
    take = MotiveTake(
        "1.23",
        "take",
        120.0,
        120.0,
        "2026-01-31 12.00.00.000 PM",
        mocap_frames,
        "Quaternion",
        "Meters",
        np.arange(mocap_frames),
        np.arange(mocap_frames) / 120.0,
        {body.name: body},
        {},
    )
    write_motive_csv(root / "mocap.csv", take)
    stream("mocap", "motive_csv", "mocap.csv", 120.0)

    pads = rig.tactile.pads
    with TactileLogWriter.create(
        root / "hand.tactile", [p.name for p in pads], [p.taxel_count for p in pads]
    ) as log:
        for i in range(6):
            log.add_frame(i / 30.0, rng.uniform(-2, 5, (rig.tactile.taxel_count, 3)).astype(np.float32))
    stream("tactile", "tactile_log", "hand.tactile", 30.0)

    write_manifest(
        root,
        manifest_document(
            rig="rig.yaml",
            task="pour",
            operator="tester",
            success=True,
            start_time="2026-01-31T12:00:00Z",
            streams=streams,
        ),
    )
    return root


def write_dataset(path: Path, episodes: tuple[int, ...] = (6, 5), points: int = 64, seed: int = 0) -> Path:
    """A dataset in the converter's key layout (clouds of ``points`` points) with episodes of these lengths."""
    rng = np.random.default_rng(seed)
    rig = load_default_rig()
    taxels = rig.tactile.taxel_count
    shape_meta = {
        keys.GLOBAL_CLOUD_ZARR: ((points, 6), "float32"),
        keys.HAND_OBJECT_CLOUD: ((points, 3), "float32"),
        keys.TACTILE_POINTS: ((50, 3), "float32"),
        keys.TACTILE_POINTS_MASK: ((50,), "bool"),
        keys.TACTILE_POINT_FORCES: ((50, 3), "float32"),
        keys.TACTILE_FORCES: ((taxels, 3), "float32"),
        keys.TAXEL_POSITIONS: ((taxels, 3), "float32"),
        keys.FORCE_IMAGE: ((22, 30, 3), "float32"),
        keys.STATE: ((22,), "float32"),
        keys.JOINT_POSITIONS: ((23,), "float32"),
        keys.ARM_ACTION: ((6,), "float32"),
        keys.HAND_ACTION: ((16,), "float32"),
        keys.ACTION: ((22,), "float32"),
        keys.GLOVE: ((20,), "float32"),
        keys.GLOVE_VALID: ((), "bool"),
        keys.MOCAP: ((7,), "float32"),
        keys.MOCAP_VALID: ((), "bool"),
        keys.TIMESTAMP: ((), "float64"),
    }
    with DatasetWriter.create(path, shape_meta, rig.document) as writer:
        for index, length in enumerate(episodes):
            mask = rng.random((length, 50)) < 0.3
            arm = np.column_stack(
                [
                    np.linspace(0.5, 0.55, length),
                    np.zeros(length),
                    np.full(length, 0.2),
                    np.zeros((length, 3)),
                ]
            )
            hand = rng.uniform(0, 0.5, (length, 16))
            arrays = {
                keys.GLOBAL_CLOUD_ZARR: np.concatenate(
                    [rng.normal(0.6, 0.1, (length, points, 3)), rng.random((length, points, 3))], axis=-1
                ),
                keys.HAND_OBJECT_CLOUD: rng.normal([0.6, 0.0, 0.1], 0.03, (length, points, 3)),
                keys.TACTILE_POINTS: rng.normal(0.6, 0.02, (length, 50, 3)) * mask[..., None],
                keys.TACTILE_POINTS_MASK: mask,
                keys.TACTILE_POINT_FORCES: rng.uniform(0, 10, (length, 50, 3)) * mask[..., None],
                keys.TACTILE_FORCES: rng.uniform(-1, 5, (length, taxels, 3)),
                keys.TAXEL_POSITIONS: rng.normal(0.6, 0.05, (length, taxels, 3)),
                keys.FORCE_IMAGE: rng.uniform(-1, 5, (length, 22, 30, 3)),
                keys.STATE: np.concatenate([arm, hand], axis=1),
                keys.JOINT_POSITIONS: rng.uniform(-0.3, 0.3, (length, 23)),
                keys.ARM_ACTION: arm,
                keys.HAND_ACTION: hand,
                keys.ACTION: np.concatenate([arm, hand], axis=1),
                keys.GLOVE: rng.uniform(0, 60, (length, 20)),
                keys.GLOVE_VALID: np.ones(length, bool),
                keys.MOCAP: np.tile([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0], (length, 1)),
                keys.MOCAP_VALID: np.ones(length, bool),
                keys.TIMESTAMP: 10.0 * index + np.arange(length) / 10.0,
            }
            dtypes = {key: np.dtype(dtype) for key, (_, dtype) in shape_meta.items()}
            writer.add_episode(
                {key: value.astype(dtypes[key]) for key, value in arrays.items()},
                EpisodeInfo(f"session_{index:02d}", "pour", True, f"sha256:{index:064d}"),
            )
    return path


def write_policy_checkpoint(path: Path, dataset: Path) -> Path:
    """A tiny TransDex policy (random weights, normalizer fitted on ``dataset``) saved as a checkpoint."""
    from formats.dataset_zarr import DatasetReader
    from transdex.inference import save_policy
    from transdex.models.registry import build_policy, policy_config

    model = build_policy("transdex", policy_config("transdex", "tiny"), torch.Generator().manual_seed(0))
    model.set_normalizer(DatasetReader.open(dataset).stats)
    save_policy(path, "transdex", model)
    return path


def train_pretrain_checkpoint(corpus: Path, run_dir: Path, steps: int = 8) -> Path:
    """A pre-training run of a few-thousand-parameter network for ``steps`` steps; returns its checkpoint."""
    from transdex.corpus.queries import QueryConfig
    from transdex.models.reconstruction import ReconstructionConfig
    from transdex.training.corpus_dataset import CorpusDataConfig
    from transdex.training.loop import LoopConfig, OptimConfig
    from transdex.training.pretrain import PretrainConfig, train_pretrain

    config = PretrainConfig(
        model=ReconstructionConfig(
            num_points=64,
            num_groups=8,
            group_size=8,
            embed_dim=32,
            depth=1,
            num_heads=2,
            pre_encoder_width=32,
        ),
        data=CorpusDataConfig(num_input_points=64, queries=QueryConfig(num_positive=32, num_negative=96)),
        optim=OptimConfig(lr=1e-3, warmup_steps=2),
        loop=LoopConfig(total_steps=steps, batch_size=4, log_every=1, checkpoint_every=100, seed=3),
    )
    return train_pretrain(config, corpus, run_dir).checkpoint_path
