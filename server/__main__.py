"""``python -m wavediff.server ...``: the ``wavediff serve`` command without the rest of the CLI."""

import typer

from wavediff.server.cli import serve_cmd

if __name__ == "__main__":
    typer.run(serve_cmd)
