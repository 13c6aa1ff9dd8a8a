"""`transdex serve`: the policy server a robot's control loop calls (docs/deploy.md)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import Json, Precision, print_json, reported_errors, stderr, stdout

TOKEN_ENV = "TRANSDEX_SERVE_TOKEN"  # the token without putting it on a command line (ps shows those)


def serve(
    policy: Annotated[Path, typer.Option(exists=True, dir_okay=False, help="policy.pt of a policy run.")],
    dataset: Annotated[
        Path | None,
        typer.Option(
            exists=True, file_okay=False, help="Dataset zarr for the rig and conversion; default: trained on."
        ),
    ] = None,
    host: Annotated[
        str, typer.Option(help="Address to listen on; loopback unless told otherwise (then use --token).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=0, max=65535, help="Port; 0: any free one (printed).")] = 50051,
    device: Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1.")] = "cpu",
    json_log: Annotated[
        Path | None, typer.Option(dir_okay=False, help="Append one JSON line per call and session event.")
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(envvar=TOKEN_ENV, help=f"Shared token every call must carry (or ${TOKEN_ENV})."),
    ] = None,
    session_timeout: Annotated[
        float, typer.Option(min=0.1, help="Seconds without a call after which a session is freed.")
    ] = 30.0,
    max_sessions: Annotated[int, typer.Option(min=1, help="Sessions open at once.")] = 16,
    max_message_mb: Annotated[float, typer.Option(min=0.1, help="Largest message either way, MiB.")] = 16.0,
    threads: Annotated[
        int,
        typer.Option(min=1, help="torch CPU threads; 1 leaves the other cores to gRPC and the clients."),
    ] = 1,
    precision: Annotated[
        Precision, typer.Option(help="int8: quantised weights, faster on the CPU (docs/policies.md).")
    ] = Precision("fp32"),
    json_output: Json = False,
) -> None:
    """Serve a trained policy over gRPC until SIGTERM or Ctrl-C (then drain running calls and exit 0).

    A client (transdex.client.RemotePolicy) sends either the policy's observation frames or raw readings:
    depth (and colour) per camera, joint positions, taxel forces; the server builds the observation as
    convert does. Prints where it listens on stderr, and a summary at exit (one JSON object with --json).

    Examples:

        transdex serve --policy runs/pour/policy.pt

        transdex serve --policy runs/pour/policy.pt --port 0 --json-log serve.jsonl --json

        transdex serve --policy runs/pour/policy.pt --threads 4    # a machine with cores to spare

        transdex serve --policy runs/pour/policy.pt --precision int8

        TRANSDEX_SERVE_TOKEN=secret transdex serve --policy runs/pour/policy.pt --host 0.0.0.0
    """
    import torch

    from transdex.serving.server import PolicyServer, ServeConfig
    from transdex.serving.session import ServedPolicy

    # Measured on 2 cores (docs/deploy.md): two torch threads contend with gRPC's threads and the client,
    # and the p99 overhead over in-process is 74-80 ms; with one it is 6-7 ms.
    torch.set_num_threads(threads)

    with reported_errors():
        config = ServeConfig(
            host=host,
            port=port,
            token=token or None,
            max_message_bytes=int(max_message_mb * 2**20),
            session_timeout_s=session_timeout,
            max_sessions=max_sessions,
        )
        server = PolicyServer(ServedPolicy.load(policy, dataset, device, precision.value), config, json_log)
        server.start()
    address = f"{host}:{server.port}"
    # On stderr, so that --json's stdout stays the one summary object; the port matters with --port 0.
    stderr.print(f"serving {server.served.name} on {address} (pid {os.getpid()}); SIGTERM or Ctrl-C stops")
    _wait_for_signal()
    summary = {"address": address, "policy": server.served.name, **server.stop()}
    if json_output:
        print_json(summary)
    else:
        refused = sum(n for code, n in summary["calls"].items() if code != "OK")
        stdout.print(
            f"stopped: {summary['frames']} frames answered, {summary['dropped']} dropped, {refused} calls refused"
        )


def _wait_for_signal() -> None:
    stop = threading.Event()
    for number in (signal.SIGTERM, signal.SIGINT):
        signal.signal(number, lambda *_: stop.set())
    while not stop.wait(0.5):  # a timed wait: the handler runs between the waits
        pass
