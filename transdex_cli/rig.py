"""`transdex rig`: validate a rig profile, print its summary, export its combined URDF."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import Json, print_json, reported_errors, stdout

app = typer.Typer(help="Rig profiles: validate, summarise, export the robot URDF.", no_args_is_help=True)


@app.command("show")
def show(
    rig: Annotated[
        Path | None, typer.Argument(exists=True, dir_okay=False, help="Rig YAML; default: the shipped rig.")
    ] = None,
    json_output: Json = False,
) -> None:
    """Validate a rig profile and print its joints, pads and cameras.

    Examples:

        transdex rig show

        transdex rig show my_rig.yaml --json
    """
    from formats.rig import default_rig_path, read_rig
    from transdex.robot.assembly import RobotModel

    with reported_errors():
        profile = read_rig(rig or default_rig_path())
        model = RobotModel.from_rig(profile)
    result = {
        "name": profile.name,
        "path": str(profile.source_path),
        "joints": list(profile.joint_names),
        "hand_action_joints": list(profile.hand_action_joints),
        "links": list(model.link_names),
        "pads": {p.name: {"link": p.link, "taxels": p.taxel_count} for p in profile.tactile.pads},
        "taxels": profile.tactile.taxel_count,
        "cameras": {
            c.name: {
                "parent": c.parent,
                "size": [c.intrinsics.width, c.intrinsics.height],
                "rate_hz": c.rate_hz,
            }
            for c in profile.cameras
        },
    }
    if json_output:
        print_json(result)
        return
    stdout.print(f"rig {profile.name} ({profile.source_path}): valid")
    stdout.print(
        f"  {len(profile.joint_names)} joints, {len(model.link_names)} links, {result['taxels']} taxels on "
        f"{len(profile.tactile.pads)} pads, cameras: {', '.join(result['cameras'])}"
    )


@app.command("urdf")
def urdf(
    out_dir: Annotated[Path, typer.Argument(file_okay=False, help="Folder to write <rig name>.urdf into.")],
    rig: Annotated[
        Path | None, typer.Option(exists=True, dir_okay=False, help="Rig YAML; default: the shipped rig.")
    ] = None,
) -> None:
    """Write the rig's arm + hand as one URDF (for pybullet, Rerun or Foxglove).

    Examples:

        transdex rig urdf out/
    """
    from formats.rig import default_rig_path, read_rig
    from transdex.robot.assembly import RobotModel

    with reported_errors():
        path = RobotModel.from_rig(read_rig(rig or default_rig_path())).write_combined_urdf(out_dir)
    stdout.print(str(path))
