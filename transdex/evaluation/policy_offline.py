"""Offline evaluation of a trained policy: its predicted action chunks against the recorded ones.

Examples (through the CLI):
    transdex eval policy --checkpoint runs/pour/policy.pt --dataset out/samples.zarr --split val
    transdex eval policy --checkpoint runs/pour/policy.pt --dataset out/samples.zarr --split all --json

Every window of the split's episodes (the training sampler's windows: obs_T frames ending at the current
frame) gets one chunk of pred_T actions from ``predict_action``; each executed step k is compared with the
recorded action at the current frame + k (the episode's last frame repeated past its end, as in training):

- arm position error: Euclidean distance of the predicted and recorded end-effector positions, mm;
- arm rotation error: the angle between the two end-effector rotations, deg. Each 6-D pose is turned back into
  a rotation with the rig's ``ee_reference`` from the dataset's rig document (``matrix_from_pose6``), so the
  angle is the geodesic one, not a difference of rotation vectors;
- hand joint error: mean absolute error over the 16 hand joints, deg.

Means over all samples, per prediction step and per task. With ``precision`` "int8" the quantised policy is
scored, and its actions are also compared with the fp32 policy's for the same windows and sampling noise
(``against_fp32``: mean and max of the same three errors). ``split``: ``val`` or ``train`` (the episodes the
run held out / trained on, recorded in ``policy.pt``) or ``all``. Outputs beside the checkpoint, in
``offline_<split>/`` (``offline_<split>_int8/`` for int8): ``report.md``, ``report.json`` and ``per_step.png``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from formats.atomic import write_bytes_atomic, write_text_atomic
from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, FormatError
from transdex import keys
from transdex.checkpoint import load_checkpoint
from transdex.geometry.transforms import matrix_from_pose6, matrix_from_quat, rotation_angle_between
from transdex.inference import POLICY_KIND, for_inference, load_policy
from transdex.training.metrics import new_figure, png_bytes
from transdex.training.policy_dataset import PolicyWindows, WindowSpec, observation_keys, open_arrays
from transdex.training.sampler import EPISODE_SPLITS

logger = logging.getLogger(__name__)

METRICS = ("arm_position_mm", "arm_rotation_deg", "hand_joint_deg")


@dataclass(frozen=True)
class ErrorSummary:
    """Mean errors of a group of samples: over samples and steps, and per prediction step (pred_T,)."""

    count: int
    arm_position_mm: float
    arm_rotation_deg: float
    hand_joint_deg: float
    arm_position_mm_per_step: list[float]
    arm_rotation_deg_per_step: list[float]
    hand_joint_deg_per_step: list[float]


@dataclass(frozen=True)
class OfflineReport:
    """What ``evaluate_policy_offline`` measured; ``to_dict`` is the CLI's ``--json`` object."""

    checkpoint: Path
    dataset: Path
    policy: str
    split: str
    steps_trained: int
    pred_T: int
    episodes: list[int]
    num_samples: int
    overall: ErrorSummary
    per_task: dict[str, ErrorSummary]
    precision: str = "fp32"
    against_fp32: dict[str, float] | None = None  # int8: {metric_mean, metric_max} against the fp32 actions
    report_path: Path | None = None
    json_path: Path | None = None
    plot_path: Path | None = None
    errors: dict[str, npt.NDArray[np.float64]] = field(
        default_factory=dict, repr=False
    )  # (N, pred_T) per metric

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("errors")
        return json.loads(json.dumps(out, default=str))


def ee_reference(reader: DatasetReader) -> npt.NDArray[np.float64]:
    """The rig's ``ee_reference`` rotation (3, 3) from the dataset's rig document."""
    entry = reader.rig_document.get("ee_reference")
    quat = entry.get("quat_xyzw") if isinstance(entry, dict) else None
    if not (isinstance(quat, list) and len(quat) == 4 and all(isinstance(v, (int, float)) for v in quat)):
        raise FormatError(reader.path, "rig.ee_reference.quat_xyzw", f"{quat!r}", "4 numbers (x, y, z, w)")
    return matrix_from_quat(quat)


def action_errors(
    predicted: npt.ArrayLike, recorded: npt.ArrayLike, reference: npt.ArrayLike, arm_dim: int = 6
) -> dict[str, npt.NDArray[np.float64]]:
    """Per-step errors (...) between actions (..., 22): arm position mm, arm rotation deg, hand joints deg."""
    p, r = np.asarray(predicted, dtype=np.float64), np.asarray(recorded, dtype=np.float64)
    rotation_p = matrix_from_pose6(p[..., :arm_dim], reference)[..., :3, :3]
    rotation_r = matrix_from_pose6(r[..., :arm_dim], reference)[..., :3, :3]
    return {
        "arm_position_mm": 1000 * np.linalg.norm(p[..., :3] - r[..., :3], axis=-1),
        "arm_rotation_deg": np.degrees(rotation_angle_between(rotation_p, rotation_r)),
        "hand_joint_deg": np.degrees(np.abs(p[..., arm_dim:] - r[..., arm_dim:]).mean(axis=-1)),
    }


def _summary(errors: dict[str, np.ndarray], where: np.ndarray) -> ErrorSummary:
    values = {name: errors[name][where] for name in METRICS}  # (n, pred_T) each
    return ErrorSummary(
        count=int(where.sum()),
        **{name: float(v.mean()) for name, v in values.items()},
        **{f"{name}_per_step": v.mean(axis=0).tolist() for name, v in values.items()},
    )


def _extremes(values: dict[str, list[np.ndarray]]) -> dict[str, float]:
    joined = {name: np.concatenate(values[name]) for name in METRICS}
    return {
        f"{name}_{stat}": float(getattr(v, stat)()) for name, v in joined.items() for stat in ("mean", "max")
    }


def _episode_mask(
    split: str, training: dict[str, Any] | None, reader: DatasetReader, checkpoint: Path
) -> npt.NDArray[np.bool_]:
    if split not in EPISODE_SPLITS:
        raise ConfigError("split", f"{split!r}, expected one of {', '.join(EPISODE_SPLITS)}")
    mask = np.zeros(reader.num_episodes, dtype=bool)
    if split == "all":
        return ~mask
    if training is None:
        raise ConfigError("split", f"{split!r}: {checkpoint.name} records no training split, expected 'all'")
    sessions = [info.source_session for info in reader.episodes]
    if sessions != training["episode_sessions"]:
        raise FormatError(
            reader.path,
            "episodes",
            "not the episodes the policy was trained on",
            f"the training dataset ({training['dataset']}) or --split all",
        )
    mask[training[f"{split}_episodes"]] = True
    if not mask.any():
        raise ConfigError(
            "split", f"{split!r} has no episodes in this run (data.val_ratio 0?), expected 'train' or 'all'"
        )
    return mask


def evaluate_policy_offline(
    checkpoint: str | Path,
    dataset_path: str | Path,
    split: str = "val",
    *,
    batch_size: int = 32,
    seed: int = 0,
    max_samples: int | None = None,
    out_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    device: str = "cpu",
    precision: str = "fp32",
) -> OfflineReport:
    """Score the action chunks of the policy in ``checkpoint`` (``policy.pt``) on the windows of ``split``.

    The diffusion heads sample from one ``torch.Generator`` seeded with ``seed``, batch after batch, so the
    same (seed, batch_size) gives the same report. ``max_samples`` keeps evenly spaced windows (quick looks).
    """
    checkpoint = Path(checkpoint)
    if batch_size < 1:
        raise ConfigError("batch_size", f"{batch_size}, expected >= 1")
    name, model = load_policy(checkpoint, device)
    fp32_model = None if precision == "fp32" else model  # the reference the quantised copy is scored against
    model = for_inference(model, device, precision)
    stored = load_checkpoint(checkpoint, kind=POLICY_KIND)
    reader = DatasetReader.open(dataset_path)
    reference = ee_reference(reader)
    mask = _episode_mask(split, stored.config.get("training"), reader, checkpoint)
    config = model.config
    windows = PolicyWindows.build(
        reader,
        open_arrays(reader, observation_keys(config)),
        WindowSpec.for_policy(config),
        mask,
        config.arm_dim,
    )
    samples = windows.evenly_spaced(max_samples)
    logger.info("evaluating %s on %d windows of %d %s episodes", name, len(samples), int(mask.sum()), split)
    generator = torch.Generator(device).manual_seed(seed)
    fp32_generator = torch.Generator(device)
    offset, pred_T = config.action_offset, config.pred_T
    chunks: dict[str, list[np.ndarray]] = {metric: [] for metric in METRICS}
    deviations: dict[str, list[np.ndarray]] = {metric: [] for metric in METRICS}
    with torch.inference_mode():
        for first in range(0, len(samples), batch_size):
            batch = {
                key: value.to(device)
                for key, value in windows.batch(samples[first : first + batch_size]).items()
            }
            noise = generator.get_state()
            predicted = model.predict_action(batch, generator).action.cpu().numpy()  # (B, pred_T, 22)
            if fp32_model is not None:  # the same windows and noise through the fp32 weights
                fp32 = fp32_model.predict_action(batch, fp32_generator.set_state(noise)).action.cpu().numpy()
                for metric, value in action_errors(predicted, fp32, reference, config.arm_dim).items():
                    deviations[metric].append(value)
            recorded = batch[keys.ACTION][:, offset : offset + pred_T].cpu().numpy()
            for metric, value in action_errors(predicted, recorded, reference, config.arm_dim).items():
                chunks[metric].append(value)
            if progress is not None:
                progress(min(first + batch_size, len(samples)), len(samples))
    errors = {metric: np.concatenate(values) for metric, values in chunks.items()}  # (N, pred_T)
    tasks = np.array([reader.episodes[e].task for e in windows.sample_episodes[samples]])
    report = OfflineReport(
        checkpoint=checkpoint,
        dataset=reader.path,
        policy=name,
        split=split,
        steps_trained=stored.step,
        pred_T=pred_T,
        episodes=np.flatnonzero(mask).tolist(),
        num_samples=len(samples),
        overall=_summary(errors, np.ones(len(samples), dtype=bool)),
        per_task={task: _summary(errors, tasks == task) for task in sorted(set(tasks.tolist()))},
        precision=precision,
        against_fp32=None if fp32_model is None else _extremes(deviations),
        errors=errors,
    )
    suffix = "" if precision == "fp32" else f"_{precision}"  # beside the fp32 report, not over it
    out = Path(out_dir) if out_dir is not None else checkpoint.parent / f"offline_{split}{suffix}"
    out.mkdir(parents=True, exist_ok=True)
    report = replace(
        report, report_path=out / "report.md", json_path=out / "report.json", plot_path=out / "per_step.png"
    )
    write_bytes_atomic(report.plot_path, _per_step_png(report))
    write_text_atomic(report.report_path, render_markdown(report))
    write_text_atomic(report.json_path, json.dumps(report.to_dict(), indent=2) + "\n")
    logger.info(
        "arm %.1f mm / %.2f deg, hand %.2f deg over %d windows",
        report.overall.arm_position_mm,
        report.overall.arm_rotation_deg,
        report.overall.hand_joint_deg,
        len(samples),
    )
    return report


def render_markdown(report: OfflineReport) -> str:
    """The Markdown report: overall and per-task means, then the per-step table and plot."""

    def row(name: str, s: ErrorSummary) -> str:
        return f"| {name} | {s.count} | {s.arm_position_mm:.1f} | {s.arm_rotation_deg:.2f} | {s.hand_joint_deg:.2f} |"

    lines = [
        f"# Offline evaluation: {report.policy} ({report.precision}), {report.split} split",
        "",
        f"Checkpoint `{report.checkpoint}` ({report.steps_trained} steps), dataset `{report.dataset}`, "
        f"episodes {report.episodes}, {report.num_samples} windows, {report.pred_T} predicted steps each.",
        "",
        "| group | windows | arm position (mm) | arm rotation (deg) | hand joints (deg) |",
        "|---|---|---|---|---|",
        row("all", report.overall),
    ]
    lines += [row(task, s) for task, s in report.per_task.items()]
    if report.against_fp32 is not None:
        d = report.against_fp32
        lines += [
            "",
            f"{report.precision} against fp32 (same windows and noise), mean / max: arm "
            f"{d['arm_position_mm_mean']:.2f} / {d['arm_position_mm_max']:.2f} mm, "
            f"{d['arm_rotation_deg_mean']:.3f} / {d['arm_rotation_deg_max']:.3f} deg; hand "
            f"{d['hand_joint_deg_mean']:.3f} / {d['hand_joint_deg_max']:.3f} deg.",
        ]
    lines += [
        "",
        "## Per prediction step (all windows)",
        "",
        "| step | arm position (mm) | arm rotation (deg) | hand joints (deg) |",
        "|---|---|---|---|",
    ]
    o = report.overall
    lines += [
        f"| {k} | {o.arm_position_mm_per_step[k]:.1f} | {o.arm_rotation_deg_per_step[k]:.2f} | "
        f"{o.hand_joint_deg_per_step[k]:.2f} |"
        for k in range(report.pred_T)
    ]
    lines += ["", "![errors per prediction step](per_step.png)"]
    return "\n".join(lines) + "\n"


def _per_step_png(report: OfflineReport) -> bytes:
    figure = new_figure(12, 3)
    titles = {
        "arm_position_mm": "arm position (mm)",
        "arm_rotation_deg": "arm rotation (deg)",
        "hand_joint_deg": "hand joints (deg)",
    }
    groups = (
        {"all": report.overall, **report.per_task} if len(report.per_task) > 1 else {"all": report.overall}
    )
    for i, metric in enumerate(METRICS):
        axis = figure.add_subplot(1, 3, i + 1)
        for group, summary in groups.items():
            axis.plot(range(report.pred_T), getattr(summary, f"{metric}_per_step"), marker="o", label=group)
        axis.set_xlabel("prediction step")
        axis.set_title(titles[metric])
        if len(groups) > 1:
            axis.legend(fontsize="small")
    figure.subplots_adjust(wspace=0.3, bottom=0.18)
    return png_bytes(figure)
