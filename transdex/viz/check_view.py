"""Rerun view of a check's worst frames: each camera's cloud (placed by its calibration) coloured by its
distance to the hand posed by FK, the FK hand surface, the taxels that register a force, and the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from transdex.check.frames import SessionFrames
from transdex.check.report import CheckReport
from transdex.check.run import worst_samples
from transdex.viz.blueprints import check_blueprint
from transdex.viz.recording import open_recording, recording_id, set_time

FAR_MM = 30.0  # distances are coloured from green (on the hand) to red (this far or more)


def write_check_view(report: CheckReport, frames: SessionFrames, out_rrd: str | Path) -> Path:
    """Write the view of a session's check to ``out_rrd``; the frames are its worst ones (all, if none)."""
    episode = report.episodes[0]
    samples = worst_samples(frames, episode) or list(range(len(frames.frames)))
    threshold = frames.config.convert.tactile_threshold_n
    with open_recording(out_rrd, recording_id("check", report.path, len(samples)), check_blueprint()):
        rr.log("report", rr.TextDocument(report.to_markdown(), media_type=rr.MediaType.MARKDOWN), static=True)
        for s in samples:
            set_time(frame=int(frames.frames[s]), session_time_s=float(frames.t_s[s]))
            rr.log("world/hand_fk", rr.Points3D(frames.hand_points[s], colors=[200, 200, 255], radii=0.001))
            for name, camera in frames.cameras.items():
                points = camera.points[s]
                box = frames.hand_box_points(name, s)
                distance = frames.hand_distances(box, s) * 1000
                shade = np.clip(distance / FAR_MM, 0.0, 1.0)[:, None]
                colors = (255 * (shade * [1.0, 0.0, 0.0] + (1 - shade) * [0.0, 1.0, 0.0])).astype(np.uint8)
                rr.log(f"world/camera/{name}/all", rr.Points3D(points, colors=[120, 120, 120], radii=0.0007))
                rr.log(f"world/camera/{name}/hand_box", rr.Points3D(box, colors=colors, radii=0.0015))
            pressed = frames.forces[s, :, 2] > threshold
            rr.log(
                "world/taxels_in_contact",
                rr.Points3D(frames.taxel_positions[s, pressed], colors=[255, 0, 255], radii=0.002),
            )
    return Path(out_rrd)
