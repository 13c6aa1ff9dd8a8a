"""Joins the command modules into the `transdex` application."""

from __future__ import annotations

from typing import Annotated

import typer

from transdex import __version__
from transdex_cli import check, convert, gen_pretrain, inspect, rig, serve, sim, train, viz
from transdex_cli import eval as eval_cmd
from transdex_cli.common import setup_logging

app = typer.Typer(
    name="transdex",
    help="Visuo-tactile dexterous manipulation toolkit: recordings -> datasets -> TransDex models.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"transdex {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="Log one line per stage on stderr.")
    ] = False,
) -> None:
    """Visuo-tactile dexterous manipulation toolkit: recordings -> datasets -> TransDex models."""
    setup_logging(verbose)


app.command("convert")(convert.convert)
app.command("inspect")(inspect.inspect)
app.command("check")(check.check)
app.command("gen-pretrain")(gen_pretrain.gen_pretrain)
app.add_typer(sim.app, name="sim")
app.add_typer(rig.app, name="rig")
app.add_typer(train.app, name="train")
app.add_typer(eval_cmd.app, name="eval")
app.add_typer(viz.app, name="viz")
app.command("serve")(serve.serve)


def main() -> None:
    """Console-script entry point."""
    app()
