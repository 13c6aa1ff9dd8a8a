"""The `transdex` command line: thin Typer commands that parse, call the library, report."""
