"""`transdex sim`: the simulated rig (record sessions, check the scripted experts)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import Json, Task, print_json, progress_bars, reported_errors, stdout

BagFormat = StrEnum("BagFormat", {"ros1": "ros1", "ros2": "ros2"})
Ros2Storage = StrEnum("Ros2Storage", {"mcap": "mcap", "sqlite3": "sqlite3"})
RobotTactileFormat = StrEnum("RobotTactileFormat", {"log": "log", "ros2": "ros2"})

app = typer.Typer(
    help="The simulated rig: record real-format sessions of the scripted experts.", no_args_is_help=True
)


@app.command("record")
def record(
    task: Annotated[Task, typer.Option(help="The scripted expert's task.")],
    out: Annotated[
        Path, typer.Option(file_okay=False, help="Session folder to write (replaced if it exists).")
    ],
    seed: Annotated[int, typer.Option(help="Seed of the object, pose, timing and every sensor's noise.")] = 0,
    seconds: Annotated[
        float | None,
        typer.Option(min=0.1, help="Sim time to record; default: --time-limit x the expert's duration."),
    ] = None,
    time_limit: Annotated[
        float,
        typer.Option(
            min=1.0,
            help="Without --seconds: sim time over the expert's own duration; 1.5 keeps recording the expert's "
            "hold for as long as `eval policy --sim` runs an episode.",
        ),
    ] = 1.0,
    camera_rate: Annotated[
        float | None, typer.Option(min=0.1, help="Camera rate (Hz); default: the rig's 30 Hz.")
    ] = None,
    rig: Annotated[
        Path | None, typer.Option(exists=True, dir_okay=False, help="Rig profile; default: the shipped rig.")
    ] = None,
    bag_compression: Annotated[
        str, typer.Option(help="Camera bag chunk compression: lz4, bz2 or none (ROS1 bags).")
    ] = "lz4",
    bag_format: Annotated[
        BagFormat,
        typer.Option(
            help="Camera bags: ros1 (librealsense .bag files) or ros2 (rosbag2 folders as the "
            "RealSense ROS 2 wrapper records them)."
        ),
    ] = BagFormat.ros1,
    robot_tactile_format: Annotated[
        RobotTactileFormat,
        typer.Option(
            help="Robot and tactile streams: log (robot.csv, tactile.tactile) or ros2 (rosbag2 folders: "
            "JointState and PoseStamped topics, taxel forces as Float32MultiArray)."
        ),
    ] = RobotTactileFormat.log,
    ros2_storage: Annotated[
        Ros2Storage, typer.Option(help="rosbag2 storage of the ros2 formats: mcap or sqlite3.")
    ] = Ros2Storage.mcap,
    perturb: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="DART recoveries: std (m) of a smooth offset pushed onto the "
            "executed EE position; the expert's commands are recorded. "
            "Simulation only.",
        ),
    ] = 0.0,
    json_output: Json = False,
) -> None:
    """Record one session of a scripted expert in raw session format v1.

    Examples:

        transdex sim record --task pour --out out/pour-seed0 --seed 0

        transdex sim record --task rotate --out out/rotate-seed3 --seed 3 --camera-rate 10 --json

        transdex sim record --task pour --out out/pour-dart-seed5 --seed 5 --perturb 0.01

        transdex sim record --task shake --out out/shake-seed2 --seed 2 --time-limit 1.5

        transdex sim record --task shake --out out/shake-ros2 --bag-format ros2 --ros2-storage sqlite3

        transdex sim record --task pour --out out/pour-all-ros2 --bag-format ros2 --robot-tactile-format ros2
    """
    from transdex.sim.perturbation import PerturbationConfig
    from transdex.sim.recorder import RecordConfig, record_session

    with reported_errors(), progress_bars(enabled=not json_output) as progress:
        summary = record_session(
            task.value,
            out,
            seed,
            RecordConfig(
                seconds=seconds,
                time_limit=time_limit,
                camera_rate_hz=camera_rate,
                bag_compression=None if bag_compression == "none" else bag_compression,
                bag_format=bag_format.value,
                robot_tactile_format=robot_tactile_format.value,
                ros2_storage=ros2_storage.value,
                perturbation=PerturbationConfig(position_std_m=perturb) if perturb > 0 else None,
            ),
            rig,
            progress=lambda t, total: progress(f"{task} seed {seed} (sim s)", round(t, 1), total),
        )
    result = summary.to_dict()
    if json_output:
        print_json(result)
        return
    verdict = "success" if summary.outcome.success else f"failure ({summary.outcome.reason})"
    stdout.print(
        f"recorded {task} seed {seed} -> {summary.session_dir}: {verdict}, {summary.sim_seconds:.1f} sim s "
        f"in {summary.wall_seconds:.1f} s"
    )


@app.command("experts")
def experts(
    task: Annotated[Task, typer.Option(help="The scripted expert's task.")],
    seeds: Annotated[int, typer.Option(min=1, help="Evaluate seeds 0..N-1.")] = 20,
    json_output: Json = False,
) -> None:
    """Run a scripted expert over many seeds without sensors and report its success rate.

    Examples:

        transdex sim experts --task pour --seeds 20
    """
    from transdex.sim.recorder import evaluate_experts

    with reported_errors(), progress_bars(enabled=not json_output) as progress:
        report = evaluate_experts(
            task.value, seeds, lambda done, total: progress(f"{task} seeds", done, total)
        )
    if json_output:
        print_json(report.to_dict())
        return
    reasons = sorted({o.reason for o in report.outcomes if not o.success})
    stdout.print(
        f"{task}: {report.successes}/{seeds} successes"
        + (f" (failures: {', '.join(reasons)})" if reasons else "")
    )
