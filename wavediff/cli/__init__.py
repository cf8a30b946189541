"""The single ``wavediff`` entry point, outside the numerical core: one module per command group.

Command modules import nothing heavy at import time (each command imports what it drives inside its
body), so ``wavediff --help`` is instant and ``wavediff serve`` (the API process) never loads torch.
"""

from __future__ import annotations

import typer

from wavediff.cli import convert, evaluate, generate, representation, train
from wavediff.server.cli import register as register_server
from wavediff.worker.cli import register as register_worker

# rich_markup_mode=None: help texts are printed as written. Rich markup would turn text such as
# "synth:FAMILY:N" into an emoji (:family:) and drop "[...]" that look like tags, and no escape exists for
# the emoji; the sub-apps below inherit this setting (tests/test_cli_help.py checks every help text).
app = typer.Typer(help="Neural Wavelet-domain Diffusion: 3D shape generation, served.", no_args_is_help=True,
                  rich_markup_mode=None)
representation.register(app)
app.command("generate")(generate.generate_cmd)
app.command("export-onnx")(generate.export_onnx_cmd)
app.command("import-nwd")(convert.import_nwd_cmd)
app.add_typer(train.app, name="train")
app.add_typer(evaluate.app, name="evaluate", help="Measure generation and inversion quality.")
register_server(app)
register_worker(app)

if __name__ == "__main__":
    app()
