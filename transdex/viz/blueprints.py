"""The layouts of the three views: which entity goes in which 3-D view, image, or plot.

Each function returns a ``rerun.blueprint.Blueprint``; the view's entry function builds it from what
it is about to log and saves it as the recording's default blueprint.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from transdex import keys
from transdex.viz.recording import FRAME_TIMELINE, SESSION_TIMELINE

CAMERA_ROOT = "world/camera"
# Side panels folded away so the views get the window; the time panel keeps its play bar.
PANELS = (rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
TACTILE_ROOT = "tactile"  # force image of each pad: tactile/<pad>
SERIES_ROOT = "series"
COLUMN_CENTRE = 2.5  # x of the middle column of a reconstruction sample (recon_view.COLUMN_SPACING)


def _camera_views(camera_names: Sequence[str]) -> list[rrb.View]:
    views: list[rrb.View] = []
    for name in camera_names:
        origin = f"{CAMERA_ROOT}/{name}"
        views.append(rrb.Spatial2DView(origin=origin, contents="$origin/color", name=f"{name} color"))
        views.append(rrb.Spatial2DView(origin=origin, contents="$origin/depth", name=f"{name} depth"))
    return views


def _pad_views(pad_names: Sequence[str]) -> rrb.Grid:
    return rrb.Grid(
        *[rrb.Spatial2DView(origin=f"{TACTILE_ROOT}/{pad}", name=pad) for pad in pad_names],
        grid_columns=5,
        name="force image per pad",
    )


def _series(
    entity: str, name: str | None = None, contents: Sequence[str] | None = None
) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=f"{SERIES_ROOT}/{entity}",
        name=name or entity,
        contents=list(contents) if contents is not None else "$origin/**",
    )


def session_blueprint(
    camera_names: Sequence[str], pad_names: Sequence[str], series: Sequence[str]
) -> rrb.Blueprint:
    """3-D scene and camera images on the left; series tabs and the pads' force images on the right."""
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="world", name="robot base frame"),
        rrb.Grid(*_camera_views(camera_names), grid_columns=2),
        row_shares=[3, 2],
    )
    right = rrb.Vertical(
        rrb.Tabs(*[_series(entity) for entity in series]), _pad_views(pad_names), row_shares=[3, 2]
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3, 2]),
        *PANELS,
        rrb.TimePanel(timeline=SESSION_TIMELINE, state="collapsed"),
    )


def episode_blueprint(pad_names: Sequence[str], with_policy: bool) -> rrb.Blueprint:
    """3-D scene (clouds, tactile points, robot, predicted chunks) beside the series and force images."""
    series = [_series(keys.JOINT_POSITIONS), _series(keys.STATE)]
    for action in (keys.ARM_ACTION, keys.HAND_ACTION):
        if with_policy:
            contents = [f"{SERIES_ROOT}/{action}", f"{SERIES_ROOT}/policy/{action}"]
            series.append(
                rrb.TimeSeriesView(
                    origin=SERIES_ROOT, contents=contents, name=f"{action}: recorded and policy"
                )
            )
        else:
            series.append(_series(action))
    right = rrb.Vertical(rrb.Tabs(*series), _pad_views(pad_names), row_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="robot base frame"), right, column_shares=[3, 2]
        ),
        *PANELS,
        rrb.TimePanel(timeline=FRAME_TIMELINE, state="collapsed"),
    )


def recon_blueprint(
    sample_entities: Sequence[str], titles: Sequence[str], with_scores: bool
) -> rrb.Blueprint:
    """One 3-D view per sample, side by side, titled with its CD-L2; the score table and bar chart below."""
    # Looking at the middle column from the front, far enough back to see all three.
    eye = rrb.EyeControls3D(position=[COLUMN_CENTRE, -9.0, 4.0], look_target=[COLUMN_CENTRE, 0.0, 0.0])
    views = [
        rrb.Spatial3DView(origin=entity, name=title, eye_controls=eye)
        for entity, title in zip(sample_entities, titles, strict=True)
    ]
    columns = min(len(views), 3)
    rows: list[rrb.Container | rrb.View] = [rrb.Grid(*views, grid_columns=columns)]
    if with_scores:
        rows.append(
            rrb.Horizontal(
                rrb.TextDocumentView(origin="scores/table", name="CD-L2 per sample"),
                rrb.BarChartView(origin="scores/cd_l2", name="CD-L2"),
            )
        )
    return rrb.Blueprint(rrb.Vertical(*rows, row_shares=[3, 1][: len(rows)]), collapse_panels=True)


def check_blueprint() -> rrb.Blueprint:
    """The worst frames of a check: the 3-D scene (each camera's cloud, the FK hand, contacting taxels)
    beside the report."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="worst frames: clouds against the FK hand"),
            rrb.TextDocumentView(origin="report", name="report"),
            column_shares=[3, 2],
        ),
        *PANELS,
    )
