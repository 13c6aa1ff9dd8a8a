"""Commands whose issues have not landed yet: each says so in one line and exits 2."""

from __future__ import annotations

import typer

from transdex_cli.common import not_landed

# name -> (summary, tracking issue)
PENDING = {
    "viz": ("Write Rerun views of reconstructions, episodes and sessions.", 8),
}


def register(app: typer.Typer) -> None:
    """Add one placeholder command per pending name that refuses to run."""
    for name, (summary, issue) in PENDING.items():

        def command(ctx: typer.Context, _name: str = name, _issue: int = issue) -> None:
            not_landed(_name, _issue)

        command.__doc__ = f"{summary} (not available yet: issue #{issue})"
        app.command(
            name,
            context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
            add_help_option=True,
        )(command)
