"""``python -m wavediff.worker ...``: the ``wavediff worker`` command without the rest of the CLI."""

import typer

from wavediff.worker.cli import worker_cmd

if __name__ == "__main__":
    typer.run(worker_cmd)
