"""Thresholds of `transdex check`, one frozen dataclass a lab sets in a JSON file or with ``--set``.

Each threshold is the largest (or smallest) value a clean recording of our rig shows with margin: the
shipped samples and the simulated sessions of tests/transdex/check measure well inside them (docs/check.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from formats.errors import ConfigError
from transdex.config import config_from_dict, config_to_dict
from transdex.pipeline.config import ConvertConfig


@dataclass(frozen=True)
class CheckConfig:
    """What `transdex check` measures and where it flags. Lengths in mm, times in ms, fractions in [0, 1]."""

    # The crops, depth range and stride of the conversion that will read the recording.
    convert: ConvertConfig = field(default_factory=ConvertConfig)
    frames: int = 24  # frames of a session the geometric checks sample, evenly over its valid frames
    seed: int = 0  # of the hand surface sample the clouds are compared with
    hand_surface_points: int = 6000  # points sampled over the hand's collision shapes
    # Camera points farther than this from the FK hand are not the hand's (object, table).
    hand_match_mm: float = 30.0
    hand_inlier_mm: float = (
        5.0  # a point the corrected calibration lays this close to the FK hand is the hand's
    )
    extrinsic_median_mm: float = 6.0  # median distance of a camera's hand points to the FK hand
    extrinsic_gain_mm: float = 2.0  # how much closer the correction may bring them before it is flagged
    max_lag_ms: float = 250.0  # window of lags the time offsets are searched in
    lag_ms: float = 30.0  # a device whose estimated offset is larger is flagged
    min_correlation: float = 0.5  # an offset is trusted (and flagged) only at a correlation peak this high
    object_clearance_mm: float = 6.0  # camera points this close to the FK hand are the hand, not the object
    surface_tolerance_mm: float = 10.0  # a camera sees a surface at a contact when its depth is this close
    min_seen_contacts: float = 0.5  # share of a pad's contacts on a surface the cameras see (or a hole)
    min_pad_contacts: int = 5  # contacting taxel-frames a pad needs before it is judged
    object_radius_mm: float = (
        20.0  # the object region: pixels this close to a contacting taxel (less the hand)
    )
    min_object_valid_depth: float = 0.1  # valid-depth fraction over the object region of each camera
    min_crop_kept: float = 0.8  # fraction of object points the workspace crop keeps
    min_hand_object_points: int = 100  # median points in the hand-object crop per frame, before FPS
    max_no_contact_fraction: float = 0.95  # of frames where no taxel registers a force
    max_dropped_fraction: float = 0.02  # samples lost in a stream's gaps, of the samples expected
    max_jitter_periods: float = 0.25  # std of a stream's sample steps, in nominal periods

    def __post_init__(self) -> None:
        if self.frames < 2:
            raise ConfigError("frames", f"{self.frames}, expected >= 2")
        if self.hand_surface_points < 100:
            raise ConfigError("hand_surface_points", f"{self.hand_surface_points}, expected >= 100")
        if self.max_lag_ms <= 0:
            raise ConfigError("max_lag_ms", f"{self.max_lag_ms}, expected > 0")

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> CheckConfig:
        return config_from_dict(cls, document)
