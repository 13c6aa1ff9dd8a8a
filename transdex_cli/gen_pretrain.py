"""`transdex gen-pretrain`: the synthetic pre-training corpus of hand-object interaction clouds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import Json, print_json, progress_bars, reported_errors, stdout


def gen_pretrain(
    out: Annotated[Path, typer.Option(file_okay=False, help="Corpus to write or join (zarr folder).")],
    num_grasps: Annotated[int, typer.Option(min=1, help="Accepted grasps in the whole corpus.")],
    variants_per_grasp: Annotated[int, typer.Option(min=1, help="Noisy samples per grasp.")] = 4,
    seed: Annotated[
        int, typer.Option(help="Seed: the same seed gives the same bytes, whatever the workers or shards.")
    ] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Processes on this machine.")] = 1,
    shard_index: Annotated[
        int, typer.Option(min=0, help="This machine's shard (e.g. $SLURM_ARRAY_TASK_ID).")
    ] = 0,
    num_shards: Annotated[int, typer.Option(min=1, help="Machines building the corpus together.")] = 1,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue an interrupted run: done chunks are kept.")
    ] = False,
    depth_view: Annotated[
        bool,
        typer.Option(
            "--depth-view",
            help="Object points from a rendered depth view through "
            "the simulated D435 instead of surface sampling plus point noise.",
        ),
    ] = False,
    json_output: Json = False,
) -> None:
    """Generate the pre-training corpus: simulated hand grasps of glassware, noisy clouds, ground truth.

    Examples:

        transdex gen-pretrain --out out/corpus.zarr --num-grasps 64 --workers 2

        transdex gen-pretrain --out corpus.zarr --num-grasps 25000 --shard-index 3 --num-shards 8 --resume

        transdex gen-pretrain --out out/corpus-depth.zarr --num-grasps 64 --depth-view
    """
    from dataclasses import replace

    from transdex.corpus.depth_view import DepthViewConfig
    from transdex.corpus.generate import CorpusConfig, generate_corpus

    with reported_errors(), progress_bars(enabled=not json_output) as progress:
        config = replace(
            CorpusConfig(),
            variants_per_grasp=variants_per_grasp,
            depth_view=DepthViewConfig(enabled=depth_view),
        )
        done = {"grasps": 0}

        def advance(grasps: int) -> None:
            done["grasps"] += grasps
            progress("grasps", done["grasps"], num_grasps)

        summary = generate_corpus(
            out,
            config,
            num_grasps,
            seed=seed,
            workers=workers,
            shard_index=shard_index,
            num_shards=num_shards,
            resume=resume,
            progress=advance,
        )
    result = summary.to_dict()
    if json_output:
        print_json(result)
        return
    stdout.print(
        f"{out}: {summary.accepted_grasps} grasps accepted of {summary.attempts} attempts "
        f"({summary.acceptance_rate:.0%}), {summary.samples_written} samples in {summary.total_s:.1f} s "
        f"(physics {summary.physics_s:.1f} s, sampling {summary.sampling_s:.1f} s, noise {summary.noise_s:.1f} s, "
        f"writing {summary.writing_s:.1f} s)"
    )
