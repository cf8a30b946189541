"""``python -m wavediff.server ...``: the ``wavediff serve`` command without the rest of the CLI."""

import typer

from wavediff.server.cli import serve_cmd

if __name__ == "__main__":  # typer.run, with help printed as written (see wavediff/cli/__init__.py)
    app = typer.Typer(add_completion=False, rich_markup_mode=None)
    app.command()(serve_cmd)
    app()
