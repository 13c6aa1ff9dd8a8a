"""Factories of tiny real test data (rigs, sessions, corpora, configs, runs) and checks shared by the suite;
fixtures in conftest.py use them."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from formats.rig import default_rig_path, scale_cameras
from transdex.corpus.queries import QueryConfig
from transdex.models.reconstruction import ReconstructionConfig, ReconstructionEncoder
from transdex.models.registry import policy_config
from transdex.sim.experts.base import Command, Outcome, SceneObject
from transdex.sim.glass_body import create_glass_body
from transdex.sim.glassware import sample_glass
from transdex.sim.scene import RigScene, SceneConfig, home_configuration
from transdex.training.corpus_dataset import CorpusDataConfig
from transdex.training.loop import LoopConfig, OptimConfig
from transdex.training.policy import PolicyDataConfig, PolicyTrainConfig, policy_train_config, train_policy
from transdex.training.pretrain import PretrainConfig

SMALL_CAMERA_SCALE = 8  # 640x480 -> 80x60: same optics, 64x fewer pixels to render and convert


def write_small_rig(path: Path) -> Path:
    """The default rig with its cameras scaled down (same field of view), for fast tests."""
    document = scale_cameras(
        yaml.safe_load(default_rig_path().read_text()), SMALL_CAMERA_SCALE, "transdex-small-cameras"
    )
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


class HoldExpert:
    """A real controller for recorder and converter tests: a water cup on the table, the arm holding
    its home pose and the hand half closed, for ``duration_s``."""

    task = "pour"

    def __init__(self, duration_s: float = 1.0):
        self.duration_s = duration_s
        self.objects: list[SceneObject] = []
        self.scene_config = SceneConfig()

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        q = home_configuration(scene.rig)
        scene.reset_joints(q)
        index = int(rng.integers(0, 10))
        spec = sample_glass("water_cup", index, 0)
        y = float(rng.uniform(-0.05, 0.05))
        body = create_glass_body(scene.client, spec, [0.62, y, 0.0])
        description = {"object_id": spec.object_id, "category": "water_cup", "shape_index": index}
        self.objects = [
            SceneObject(body, "glass", True, description | {"x_m": 0.62, "y_m": y, "yaw_rad": 0.0})
        ]
        self.target = scene.ee_pose()
        self.hand = np.full(16, 0.3)

    def command(self, t_s: float, scene: RigScene) -> Command:
        return Command(self.target, self.hand)

    def observe(self, t_s: float, scene: RigScene) -> None:
        return None

    def outcome(self, scene: RigScene) -> Outcome:
        return Outcome(True, "held", 1.0, {})


def record_hold_session(out: Path, rig: Path, seed: int = 0, seconds: float = 1.0, **config: object) -> Path:
    """Record a HoldExpert session with the small-camera rig (cameras at 10 Hz); ``config``: more
    RecordConfig fields."""
    from transdex.sim.recorder import RecordConfig, record_session

    record = RecordConfig(camera_rate_hz=10.0, **config)
    record_session("pour", out, seed, record, rig, expert=HoldExpert(seconds))
    return out


def tiny_encoder(path: Path) -> Path:
    """A randomly initialised encoder.pt of the tiny TransDex preset's encoder (what pre-training exports)."""
    if not path.exists():
        ReconstructionEncoder(policy_config("transdex", "tiny").encoder).save(path)
    return path


def tiny_run_config(name: str, encoder: Path, total_steps: int = 20, **loop: int) -> PolicyTrainConfig:
    uses_encoder = getattr(policy_config(name, "tiny"), "pretrained_encoder", False)
    config = policy_train_config(name, "tiny", encoder if uses_encoder else None)
    return dataclasses.replace(config, loop=dataclasses.replace(config.loop, total_steps=total_steps, **loop))


OVERFIT_STEPS = 100


def overfit_run(root: Path, dataset: Path) -> Path:
    """``transdex`` tiny trained for OVERFIT_STEPS on both episodes (no validation split); done once per session."""
    run = root / "policy-overfit"
    if not (run / "policy.pt").exists():
        config = dataclasses.replace(
            tiny_run_config(
                "transdex",
                tiny_encoder(root / "encoder.pt"),
                OVERFIT_STEPS,
                log_every=1,
                checkpoint_every=OVERFIT_STEPS,
            ),
            data=PolicyDataConfig(val_ratio=0.0),
        )
        train_policy(config, dataset, run)
    return run


def preset_policy(path: Path, dataset: Path, name: str = "dp3", preset: str = "tiny") -> Path:
    """A policy.pt of ``name`` at ``preset``, weights drawn from seed 0 and normalised by ``dataset``'s stats
    (no training: serving and closed-loop tests need a real policy, not a good one)."""
    import torch

    from formats.dataset_zarr import DatasetReader
    from transdex.inference import save_policy
    from transdex.models.registry import build_policy

    model = build_policy(name, policy_config(name, preset), torch.Generator().manual_seed(0))
    model.set_normalizer(DatasetReader.open(dataset).stats)
    save_policy(path, name, model)
    return path


def tiny_pretrain_config(total_steps: int = 6, contrastive: str = "ntxent") -> PretrainConfig:
    """A network of a few thousand parameters: 8 patches of 16 points, 32-d, 1 block."""
    return PretrainConfig(
        model=ReconstructionConfig(
            num_points=128,
            num_groups=8,
            group_size=16,
            embed_dim=32,
            depth=1,
            num_heads=2,
            pre_encoder_width=32,
            contrastive=contrastive,
            moco_queue=8,
        ),
        data=CorpusDataConfig(num_input_points=128, queries=QueryConfig(num_positive=32, num_negative=96)),
        optim=OptimConfig(lr=1e-3, warmup_steps=2),
        loop=LoopConfig(total_steps=total_steps, batch_size=4, log_every=1, checkpoint_every=100, seed=3),
    )


TOY_CATEGORIES = ("sphere", "cylinder")  # cylinders are the held-out category


def _toy_surface(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "sphere":
        v = rng.normal(size=(n, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    angle, height = rng.uniform(0, 2 * np.pi, n), rng.uniform(-1, 1, n)
    return np.stack([np.cos(angle), np.sin(angle), height], axis=1)


def write_toy_corpus(
    path: Path,
    num_samples: int = 16,
    n: int = 256,
    m: int = 256,
    seed: int = 0,
    splits: list[int] | None = None,
) -> Path:
    """A corpus.zarr written by the corpus format's own writer (``formats.corpus_zarr``), one sample per
    grasp: spheres and cylinders (noisy object points) held by a slab of "hand" points. ``splits`` gives
    each row's split code; by default row 0 is val, row 2 test_unseen_shapes and the cylinders among the
    last 4 rows test_unseen_category."""
    from formats.corpus_zarr import SPLITS, CorpusLayout, create_corpus, sample_arrays, write_chunk

    rng = np.random.default_rng(seed)
    columns: dict[str, list] = {
        name: [] for name in ("input_points", "input_is_object", "object_points", "category")
    }
    for i in range(num_samples):
        kind = TOY_CATEGORIES[i % 2]
        size, centre = rng.uniform(0.03, 0.06), rng.uniform(-0.1, 0.1, 3)
        num_hand = n // 4
        noisy = (
            centre + size * _toy_surface(kind, n - num_hand, rng) + rng.normal(0, 0.002, (n - num_hand, 3))
        )
        hand = centre + np.array([size * 1.5, 0, 0]) + rng.uniform(-0.02, 0.02, (num_hand, 3)) * [0.2, 1, 1]
        columns["input_points"].append(np.concatenate([hand, noisy]))
        columns["input_is_object"].append(np.arange(n) >= num_hand)
        columns["object_points"].append(centre + size * _toy_surface(kind, m, rng))
        columns["category"].append(i % 2)
    if splits is None:
        splits = [
            3 if i % 2 and i >= num_samples - 4 else 1 if i == 0 else 2 if i == 2 else 0
            for i in range(num_samples)
        ]
    columns.update(shape_index=list(range(num_samples)), grasp_index=list(range(num_samples)), split=splits)
    layout = CorpusLayout(
        num_grasps=num_samples, variants_per_grasp=1, chunk_grasps=4, num_input_points=n, num_object_points=m
    )
    meta = {
        "format_version": 1,
        "categories": list(TOY_CATEGORIES),
        "held_out_category": "cylinder",
        "num_samples": num_samples,
        "num_grasps": num_samples,
        "variants_per_grasp": 1,
        "chunk_grasps": 4,
        "num_input_points": n,
        "num_object_points": m,
        "seed": seed,
        "config": {"toy": True},
        "splits": {name: splits.count(code) for code, name in enumerate(SPLITS)},
    }
    create_corpus(path, layout, meta)
    for chunk in range(layout.num_chunks):
        rows = layout.chunk_grasp_range(chunk)
        write_chunk(
            path,
            layout,
            chunk,
            {
                name: np.asarray(columns[name][rows.start : rows.stop], dtype=dtype)
                for name, (dtype, _) in sample_arrays(n, m).items()
            },
        )
    return path


def rrd_verify(path: Path) -> subprocess.CompletedProcess[str]:
    """``rerun rrd verify FILE`` in a subprocess (the Rerun checker, independent of the SDK that wrote it)."""
    return subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def strict_json(text: str):
    """Parse as RFC 8259 JSON: NaN and Infinity, which Python's json accepts by default, are errors."""

    def reject(constant: str):
        raise ValueError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=reject)
