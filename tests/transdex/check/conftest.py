"""Sessions of the check tests, recorded once per module run: a calibration exercise (no object, cheap)
and a short pour, each with a quarter-size-camera rig, and the same pour with severe glass corruption."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from faults import ExerciseExpert

from formats.rig import default_rig_path, scale_cameras
from transdex.check.config import CheckConfig
from transdex.pipeline.config import ConvertConfig
from transdex.sim.depth_model import TransparentCorruptionConfig
from transdex.sim.recorder import RecordConfig, record_session
from transdex.sim.sensors import SensorConfig

# Fewer frames and lags than the defaults, every other pixel: enough to measure, quick to run.
TEST_CONFIG = CheckConfig(frames=12, max_lag_ms=150.0, convert=ConvertConfig(depth_stride=2))
SEVERE_GLASS = SensorConfig(corruption=TransparentCorruptionConfig(hole_share=1.0, severity_range=(1.0, 1.0)))


@pytest.fixture(scope="session")
def quarter_rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default rig with 160x120 cameras (same optics): the extrinsic check needs the hand's pixels."""
    path = tmp_path_factory.mktemp("check-rig") / "rig.yaml"
    document = scale_cameras(yaml.safe_load(default_rig_path().read_text()), 4, "transdex-quarter-cameras")
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def exercise_session(tmp_path_factory: pytest.TempPathFactory, quarter_rig: Path) -> Path:
    out = tmp_path_factory.mktemp("check-sessions") / "exercise"
    record_session("pour", out, 0, RecordConfig(camera_rate_hz=10.0), quarter_rig, expert=ExerciseExpert(2.0))
    return out


def _pour(root: Path, rig: Path, name: str, sensors: SensorConfig) -> Path:
    config = RecordConfig(seconds=3.0, camera_rate_hz=5.0, sensors=sensors)
    record_session("pour", root / name, 0, config, rig)
    return root / name


@pytest.fixture(scope="session")
def pour_session(tmp_path_factory: pytest.TempPathFactory, quarter_rig: Path) -> Path:
    """Three seconds of the pour expert: reach, grasp, the first contacts."""
    return _pour(tmp_path_factory.mktemp("check-pour"), quarter_rig, "pour", SensorConfig())


@pytest.fixture(scope="session")
def severe_pour_session(tmp_path_factory: pytest.TempPathFactory, quarter_rig: Path) -> Path:
    """The same pour with every glass pixel a hole: the D435 on glass at its worst."""
    return _pour(tmp_path_factory.mktemp("check-severe"), quarter_rig, "severe", SEVERE_GLASS)
