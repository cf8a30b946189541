"""The single ``wavediff`` entry point; each sub-command lives beside the code it drives.

Sub-command modules import nothing heavy at import time, so ``wavediff --help`` and the API
process (``wavediff serve``) never load torch.
"""

from __future__ import annotations

import typer

from models.cli import register as register_models

app = typer.Typer(help="Neural Wavelet-domain Diffusion: 3D shape generation, served.", no_args_is_help=True)
register_models(app)

try:  # optional command groups; each one registers itself when its package is present
    from models.cli_evaluate import app as evaluate_app

    app.add_typer(evaluate_app, name="evaluate", help="Measure generation and inversion quality.")
except ImportError:  # pragma: no cover - only while the module is absent
    pass

try:
    from server.cli import register as register_server

    register_server(app)
except ImportError:  # pragma: no cover
    pass

try:
    from worker.cli import register as register_worker

    register_worker(app)
except ImportError:  # pragma: no cover
    pass

if __name__ == "__main__":
    app()
