"""The authors' processed episode layout (``LFGfg/TransDex``): ``epNNN/meta.npz`` plus one PCD/PNG per frame.

Example::

    from formats.authors_layout import is_authors_episode, read_authors_episode
    if is_authors_episode("data/pour/ep000"):
        episode = read_authors_episode("data/pour/ep000")
        episode.joint_positions.shape     # (T, 23) rad
        episode.global_clouds[0].shape    # (N_0, 6): xyz m + rgb in [0, 1], the red tactile points removed

The shapes and the PNG encoding are not public; the reading chosen here, and why, is in
docs/formats/authors-layout.md. Every assumption is checked: a file that does not fit raises a
one-line FormatError naming the file.
"""

from __future__ import annotations

import hashlib
import logging
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d

from formats.errors import FormatError
from formats.rig import ARM_JOINT_COUNT, FORCE_IMAGE_COLS, FORCE_IMAGE_ROWS, HAND_JOINT_COUNT, JOINT_COUNT
from formats.timeseries import check_unit_quaternions

logger = logging.getLogger(__name__)

META_NAME = "meta.npz"
GLOBAL_CLOUD_DIR = "point_cloud"  # global cloud, tactile points coloured pure red
HAND_OBJECT_CLOUD_DIR = "point_cloud2"  # hand-object crop
FORCE_IMAGE_DIR = "tactile_image"
FRAME_DIRS = ((GLOBAL_CLOUD_DIR, ".pcd"), (HAND_OBJECT_CLOUD_DIR, ".pcd"), (FORCE_IMAGE_DIR, ".png"))
REQUIRED_KEYS = ("timestamp", "robot_arm_joint", "end_state_pose", "end_target_pose")
HAND_JOINT_KEY = "hand_joint"  # optional: hand joints when robot_arm_joint holds the 7 arm joints only
SUCCESS_KEY = "success"  # optional scalar bool; absent means the demonstration succeeded
# Fx, Fy, Fz ranges (N) of the authors' force image, mapped linearly onto 0..2**bits - 1.
FORCE_RANGES_N = np.array([[-15.0, 15.0], [-15.0, 15.0], [0.0, 25.0]])
RED_TOLERANCE = 0.5 / 255.0  # "pure red" within half an 8-bit level, whatever the PCD's colour encoding
_FRAME_NAME = re.compile(r"[0-9]+")
_EPISODE_FOLDER = "an authors' episode folder (meta.npz, point_cloud/, point_cloud2/, tactile_image/)"


@dataclass(frozen=True)
class AuthorsEpisode:
    """One episode of the authors' layout, validated. T frames; lengths in m, angles in rad, forces in N.

    Poses are the file's own representation, kept so the importer converts them once: (T, 6) position
    + rotation vector, or (T, 7) position + unit quaternion xyzw, both ``base_from_ee``.
    """

    root: Path
    timestamp_s: npt.NDArray[np.float64]  # (T,) strictly increasing, as recorded
    joint_positions: npt.NDArray[np.float64]  # (T, 23) 7 arm + 16 hand joints, the rig's joint order
    end_state_pose: npt.NDArray[np.float64]  # (T, 6) or (T, 7): measured EE pose
    end_target_pose: npt.NDArray[np.float64]  # (T, 6) or (T, 7): commanded EE pose
    global_clouds: tuple[npt.NDArray[np.float32], ...]  # T x (N_t, 6) xyz + rgb in [0, 1], red points removed
    tactile_points: tuple[npt.NDArray[np.float32], ...]  # T x (K_t, 3) the red points, file order
    hand_object_clouds: tuple[npt.NDArray[np.float32], ...]  # T x (M_t, 3)
    force_image: npt.NDArray[np.float32]  # (T, 22, 30, 3) Fx, Fy, Fz decoded from the PNGs
    force_image_bits: int  # 8 or 16: the PNG depth, hence the quantisation step of force_image
    frame_names: tuple[str, ...]  # (T,) file stems, e.g. "0000"
    success: bool

    @property
    def num_frames(self) -> int:
        return int(self.timestamp_s.shape[0])


def is_authors_episode(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding the authors' ``meta.npz`` (nothing else is checked)."""
    path = Path(path)
    return path.is_dir() and (path / META_NAME).is_file()


def read_authors_episode(path: str | Path) -> AuthorsEpisode:
    """Read and validate one ``epNNN/`` folder; the first fault raises a one-line FormatError."""
    root = Path(path)
    if not is_authors_episode(root):
        raise FormatError(root, None, f"no {META_NAME}", _EPISODE_FOLDER)
    meta = _read_meta(root / META_NAME)
    timestamp = meta["timestamp"]
    frames = _frame_files(root, timestamp.shape[0])
    names = tuple(p.stem for p in frames[GLOBAL_CLOUD_DIR])
    global_clouds, tactile_points = [], []
    for file in frames[GLOBAL_CLOUD_DIR]:
        xyz, rgb = _read_pcd(root, file, need_colours=True)
        red = (rgb[:, 0] >= 1.0 - RED_TOLERANCE) & np.all(rgb[:, 1:] <= RED_TOLERANCE, axis=1)
        global_clouds.append(np.concatenate([xyz[~red], rgb[~red]], axis=1))
        tactile_points.append(np.ascontiguousarray(xyz[red]))
    hand_object_clouds = tuple(
        _read_pcd(root, file, need_colours=False)[0] for file in frames[HAND_OBJECT_CLOUD_DIR]
    )
    images, bits = _read_force_images(root, frames[FORCE_IMAGE_DIR])
    logger.info("%s: %d frames, %d-bit force images", root.name, len(names), bits)
    return AuthorsEpisode(
        root=root,
        timestamp_s=timestamp,
        joint_positions=meta["joint_positions"],
        end_state_pose=meta["end_state_pose"],
        end_target_pose=meta["end_target_pose"],
        global_clouds=tuple(global_clouds),
        tactile_points=tuple(tactile_points),
        hand_object_clouds=hand_object_clouds,
        force_image=images,
        force_image_bits=bits,
        frame_names=names,
        success=bool(meta["success"]),
    )


def authors_episode_checksum(path: str | Path) -> str:
    """SHA-256 over meta.npz and every frame file (relative path, then bytes; sorted): the episode's identity."""
    root = Path(path)
    if not is_authors_episode(root):
        raise FormatError(root, None, f"no {META_NAME}", _EPISODE_FOLDER)
    files = [root / META_NAME] + sorted(
        (p for folder, suffix in FRAME_DIRS for p in (root / folder).glob(f"*{suffix}")),
        key=lambda p: p.relative_to(root),
    )
    digest = hashlib.sha256()
    for file in files:
        digest.update(file.relative_to(root).as_posix().encode())
        with file.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return "sha256:" + digest.hexdigest()


def decode_force_image(pixels: npt.NDArray[np.integer], bits: int) -> npt.NDArray[np.float32]:
    """Forces (..., 3) N from PNG levels (..., 3): F = lo + level / (2**bits - 1) * (hi - lo), per channel."""
    scale = (FORCE_RANGES_N[:, 1] - FORCE_RANGES_N[:, 0]) / float(2**bits - 1)
    return (FORCE_RANGES_N[:, 0] + pixels.astype(np.float64) * scale).astype(np.float32)


def encode_force_image(forces: npt.ArrayLike, bits: int) -> npt.NDArray[np.integer]:
    """PNG levels (..., 3) from forces (..., 3) N, clipped to the ranges: the inverse of decode_force_image."""
    levels = float(2**bits - 1)
    unit = (np.asarray(forces, dtype=np.float64) - FORCE_RANGES_N[:, 0]) / (
        FORCE_RANGES_N[:, 1] - FORCE_RANGES_N[:, 0]
    )
    return np.rint(np.clip(unit, 0.0, 1.0) * levels).astype(np.uint8 if bits == 8 else np.uint16)


# --- Validation at the boundary -------------------------------------------------------------------


def _read_meta(path: Path) -> dict[str, np.ndarray]:
    """The validated contents of meta.npz: timestamp, joint_positions (T, 23), the two poses, success."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise FormatError(
            path, None, f"cannot be read ({error})", "a numpy .npz archive without pickled objects"
        ) from None
    for key in REQUIRED_KEYS:
        if key not in raw:
            raise FormatError(path, key, "missing", f"keys {', '.join(REQUIRED_KEYS)}")
    timestamp = _numeric(path, "timestamp", raw["timestamp"])
    if sum(n > 1 for n in timestamp.shape) > 1 or timestamp.size < 1:
        raise FormatError(
            path, "timestamp", f"shape {timestamp.shape}", "(T,), (T, 1) or (1, T) with T >= 1, seconds"
        )
    timestamp = timestamp.reshape(-1)  # the authors' loader flattens it, so (T, 1) and (1, T) mean (T,)
    count = timestamp.shape[0]
    _finite(path, "timestamp", timestamp)
    steps = np.diff(timestamp)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise FormatError(
            path,
            f"timestamp[{i}]",
            f"{float(timestamp[i])} after {float(timestamp[i - 1])}",
            "increasing time",
        )

    joints = _numeric(path, "robot_arm_joint", raw["robot_arm_joint"])
    if joints.shape == (count, ARM_JOINT_COUNT):
        if HAND_JOINT_KEY not in raw:
            raise FormatError(
                path,
                "robot_arm_joint",
                f"shape {joints.shape} holds the arm joints only and there is no {HAND_JOINT_KEY!r} key",
                f"({count}, {JOINT_COUNT}) arm + hand joints, or a "
                f"({count}, {HAND_JOINT_COUNT}) {HAND_JOINT_KEY!r} key",
            )
        hand = _numeric(path, HAND_JOINT_KEY, raw[HAND_JOINT_KEY])
        if hand.shape != (count, HAND_JOINT_COUNT):
            raise FormatError(
                path, HAND_JOINT_KEY, f"shape {hand.shape}", f"({count}, {HAND_JOINT_COUNT}) hand joints, rad"
            )
        _finite(path, HAND_JOINT_KEY, hand)
        joints = np.concatenate([joints, hand], axis=1)
    elif joints.shape != (count, JOINT_COUNT):
        raise FormatError(
            path,
            "robot_arm_joint",
            f"shape {joints.shape}",
            f"({count}, {JOINT_COUNT}) 7 arm + 16 hand "
            f"joints, or ({count}, {ARM_JOINT_COUNT}) with a {HAND_JOINT_KEY!r} key",
        )
    _finite(path, "robot_arm_joint", joints)

    meta = {"timestamp": timestamp, "joint_positions": joints}
    for key in ("end_state_pose", "end_target_pose"):
        pose = _numeric(path, key, raw[key])
        if pose.shape not in ((count, 6), (count, 7)):
            raise FormatError(
                path,
                key,
                f"shape {pose.shape}",
                f"({count}, 6) position + rotation vector or ({count}, 7) position + quaternion xyzw",
            )
        _finite(path, key, pose)
        if pose.shape[1] == 7:
            check_unit_quaternions(path, pose[:, 3:], lambda row, key=key: f"{key}[{row}]")
        meta[key] = pose
    meta["success"] = True
    if SUCCESS_KEY in raw:
        success = raw[SUCCESS_KEY]
        if success.shape != () or success.dtype != np.bool_:
            raise FormatError(
                path, SUCCESS_KEY, f"{success.dtype} array of shape {success.shape}", "a scalar bool"
            )
        meta["success"] = bool(success)
    return meta


def _numeric(path: Path, key: str, value: np.ndarray) -> npt.NDArray[np.float64]:
    if value.dtype.kind not in "iuf":
        raise FormatError(path, key, f"dtype {value.dtype}", "an integer or float array")
    return value.astype(np.float64)


def _finite(path: Path, key: str, value: np.ndarray) -> None:
    finite = np.isfinite(value)
    if not finite.all():
        index = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise FormatError(path, key, f"non-finite value {value[index]} at index {index}", "finite values")


def _frame_files(root: Path, count: int) -> dict[str, list[Path]]:
    """The frame files of each folder in frame order; every folder has ``count`` of them, with the same names."""
    frames: dict[str, list[Path]] = {}
    for folder, suffix in FRAME_DIRS:
        directory = root / folder
        if not directory.is_dir():
            raise FormatError(
                root,
                f"{folder}/",
                "no such folder",
                f"{', '.join(f + '/' for f, _ in FRAME_DIRS)} beside {META_NAME}",
            )
        files = list(directory.glob(f"*{suffix}"))
        for file in files:
            if not _FRAME_NAME.fullmatch(file.stem):
                raise FormatError(
                    root, f"{folder}/{file.name}", "not a frame number", f"names like 0000{suffix}"
                )
        if len(files) != count:
            raise FormatError(
                root, f"{folder}/", f"{len(files)} {suffix} files", f"{count}, one per {META_NAME} timestamp"
            )
        frames[folder] = sorted(files, key=lambda p: int(p.stem))
    reference = [int(p.stem) for p in frames[GLOBAL_CLOUD_DIR]]
    for folder, _ in FRAME_DIRS[1:]:
        for expected, file in zip(reference, frames[folder]):
            if int(file.stem) != expected:
                raise FormatError(
                    root,
                    f"{folder}/{file.name}",
                    f"frame {int(file.stem)}",
                    f"frame {expected} as in {GLOBAL_CLOUD_DIR}/ (the same frame numbers in every folder)",
                )
    return frames


def _read_pcd(
    root: Path, file: Path, need_colours: bool
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """xyz (N, 3) and rgb (N, 3) in [0, 1] (zeros without colours) of one PCD file."""
    where = f"{file.parent.name}/{file.name}"
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(str(file), format="pcd")
    xyz = np.asarray(cloud.points, dtype=np.float32)
    if xyz.shape[0] == 0:
        if _declared_points(file) == 0:
            raise FormatError(root, where, "no points", "a non-empty cloud")
        raise FormatError(root, where, "cannot be read as a PCD file", "a PCD point cloud (open3d)")
    _finite(root, where, xyz)
    if not cloud.has_colors():
        if need_colours:
            raise FormatError(root, where, "no colours", "xyz + rgb (the tactile points coloured pure red)")
        return xyz, np.zeros_like(xyz)
    return xyz, np.asarray(cloud.colors, dtype=np.float32)


def _declared_points(file: Path) -> int | None:
    """The POINTS count of a PCD header, or None when there is no readable header."""
    try:
        head = file.read_bytes()[:4096].decode("ascii", errors="replace")
    except OSError:
        return None
    match = re.search(r"^POINTS\s+(\d+)", head, flags=re.MULTILINE)
    return None if match is None else int(match.group(1))


def _read_force_images(root: Path, files: list[Path]) -> tuple[npt.NDArray[np.float32], int]:
    """Decoded force images (T, 22, 30, 3) N and their common PNG bit depth."""
    images, bits = [], None
    for file in files:
        where = f"{file.parent.name}/{file.name}"
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pixels = np.asarray(o3d.io.read_image(str(file)))
        if pixels.size == 0:
            raise FormatError(root, where, "cannot be read as a PNG image", "an 8- or 16-bit RGB PNG")
        expected = (FORCE_IMAGE_ROWS, FORCE_IMAGE_COLS, 3)
        if pixels.shape != expected:
            raise FormatError(root, where, f"shape {pixels.shape}", f"{expected} (rows, columns, Fx Fy Fz)")
        depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(pixels.dtype)
        if depth is None:
            raise FormatError(root, where, f"dtype {pixels.dtype}", "an 8- or 16-bit RGB PNG")
        if bits is not None and depth != bits:
            raise FormatError(
                root, where, f"{depth}-bit", f"{bits}-bit as {files[0].parent.name}/{files[0].name}"
            )
        bits = depth
        images.append(decode_force_image(pixels, depth))
    return np.stack(images), int(bits)
