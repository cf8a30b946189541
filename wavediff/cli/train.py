"""``wavediff train generator|detail|detail-pairs|export`` and the reconstruction encoders."""

from __future__ import annotations

import json
from pathlib import Path

import typer

app = typer.Typer(help="Train the generator (+ encoder) and the detail predictor.", no_args_is_help=True,
                  rich_markup_mode=None)  # help printed as written (see wavediff/cli/__init__.py)


def _run(role: str, data: Path, out: Path, val_data: Path | None, init_from: Path | None, resume: bool,
         **settings: object) -> None:
    """One rank's run: under ``torchrun`` this process's rank, with its process group; else the only one.
    Only rank 0 prints; a rank whose peer stopped exits with status 1 and says why."""
    from dataclasses import replace

    from wavediff.models.training.distributed import PeerLost, process_group, world_from_env
    from wavediff.models.training.trainer import TrainConfig, Trainer

    cfg = TrainConfig(role=role, data=str(data), out=str(out), val_data=str(val_data) if val_data else None,
                      init_from=str(init_from) if init_from else None, **settings)  # type: ignore[arg-type]
    world = world_from_env()
    try:
        with process_group(world, cfg.device, cfg.dist_timeout) as device:
            result = Trainer(replace(cfg, device=device), resume=resume, world=world).train()
    except PeerLost as exc:
        typer.echo(f"wavediff train: {exc}", err=True)
        raise typer.Exit(1) from None
    if world.main:
        typer.echo(json.dumps(result))


_DATA = typer.Option(..., "--data", exists=True,
                     help="A folder made by `wavediff prepare`, or the authors' coefficient arrays: a folder of "
                          "{cat}_{clip}_{wavelet}_{level}_{pad}.npy files, or one coarse file (its detail beside it).")
_PRESET = typer.Option("cpu", "--preset", help="paper, cpu or tiny.")
_STEPS = typer.Option(10_000, "--steps", min=1)
_BATCH = typer.Option(8, "--batch-size", min=1, help="The global batch: under torchrun each rank takes its share.")
_CLIP = typer.Option(1.0, "--grad-clip", help="0 disables.")
_EMA = typer.Option(0.999, "--ema-decay")
_CKPT = typer.Option(500, "--ckpt-every", min=1)
_VAL = typer.Option(None, "--val-data", help="Held-out prepared set (or the authors' _testing.npy coarse file) "
                                             "for the raw-vs-EMA validation loss.")
_DEVICE = typer.Option("cpu", "--device")
_THREADS = typer.Option(0, "--threads", help="torch CPU threads (0 = torch default).")
_RESUME = typer.Option(False, "--resume", help="Continue from OUT/latest.")
_INIT = typer.Option(None, "--init-from", exists=True, file_okay=False,
                     help="Start a new run from the weights of a checkpoint folder (e.g. the bundled model).")
_AMP = typer.Option(True, "--amp/--no-amp", help="float16 mixed precision on CUDA (ignored on CPU).")
_PRECISION = typer.Option("auto", "--precision", help="CPU arithmetic: auto (bf16 where the CPU has AMX / AVX-512 "
                          "BF16, else fp32), bf16 autocast (weights stay fp32), fp32, or fp64 (float64: slow, "
                          "for checking that two runs agree).")
_CHANNELS_LAST = typer.Option(None, "--channels-last/--contiguous",
                              help="Memory layout of the 3-D volumes (default: the faster measured for the precision).")
_LR_SCHEDULE = typer.Option("constant", "--lr-schedule",
                            help="constant, or cosine (decays to 0 at --steps; a resumed run keeps its --steps).")
_COMPILE = typer.Option(False, "--compile", help="torch.compile each network (minutes of start-up).")
_DIST_TIMEOUT = typer.Option(600.0, "--dist-timeout", min=1.0,
                             help="Under torchrun: seconds a rank waits for the others before it stops.")


@app.command("generator")
def generator_cmd(data: Path = _DATA, preset: str = _PRESET,
                  out: Path = typer.Option(Path("runs/generator"), "--out"),
                  encoder: bool = typer.Option(False, "--encoder", help="Train the encoder jointly."),
                  steps: int = _STEPS, batch_size: int = _BATCH, lr: float = typer.Option(1e-4, "--lr"),
                  grad_clip: float = _CLIP, ema_decay: float = _EMA, ckpt_every: int = _CKPT,
                  sample_every: int = typer.Option(0, "--sample-every", help="Dump a sample GLB every K steps."),
                  val_data: Path | None = _VAL, seed: int = 0, device: str = _DEVICE, threads: int = _THREADS,
                  resume: bool = _RESUME, amp: bool = _AMP, init_from: Path | None = _INIT,
                  high_t_weight: float = typer.Option(
                      1.0, "--high-t-weight", min=1.0,
                      help="γ: weigh each t's ε-MSE by clip(1/SNR, 1, γ) (1 = the paper's uniform loss)."),
                  precision: str = _PRECISION, channels_last: bool | None = _CHANNELS_LAST,
                  compile: bool = _COMPILE, lr_schedule: str = _LR_SCHEDULE,
                  dist_timeout: float = _DIST_TIMEOUT) -> None:
    """Train the coarse-volume diffusion generator (ε-prediction MSE). Under ``torchrun`` each rank takes
    its share of the global --batch-size (docs/training.md)."""
    _run("generator", data, out, val_data, init_from, resume, preset=preset, encoder=encoder, steps=steps,
         batch_size=batch_size, lr=lr, grad_clip=grad_clip, ema_decay=ema_decay, ckpt_every=ckpt_every,
         sample_every=sample_every, seed=seed, device=device, threads=threads, amp=amp,
         high_t_weight=high_t_weight, precision=precision, channels_last=channels_last, compile=compile,
         lr_schedule=lr_schedule, dist_timeout=dist_timeout)


@app.command("detail")
def detail_cmd(data: Path = _DATA, preset: str = _PRESET, out: Path = typer.Option(Path("runs/detail"), "--out"),
               steps: int = _STEPS, batch_size: int = _BATCH, lr: float = typer.Option(5e-5, "--lr"),
               grad_clip: float = _CLIP, ema_decay: float = _EMA, ckpt_every: int = _CKPT,
               val_data: Path | None = _VAL, seed: int = 0, device: str = _DEVICE, threads: int = _THREADS,
               resume: bool = _RESUME, amp: bool = _AMP, init_from: Path | None = _INIT,
               precision: str = _PRECISION, channels_last: bool | None = _CHANNELS_LAST,
               compile: bool = _COMPILE, lr_schedule: str = _LR_SCHEDULE,
               dist_timeout: float = _DIST_TIMEOUT) -> None:
    """Train the detail predictor (MSE regression coarse → detail). Under ``torchrun`` each rank takes its
    share of the global --batch-size."""
    _run("detail", data, out, val_data, init_from, resume, preset=preset, steps=steps, batch_size=batch_size,
         lr=lr, grad_clip=grad_clip, ema_decay=ema_decay, ckpt_every=ckpt_every, seed=seed, device=device,
         threads=threads, amp=amp, precision=precision, channels_last=channels_last, compile=compile,
         lr_schedule=lr_schedule, dist_timeout=dist_timeout)


@app.command("detail-pairs")
def detail_pairs_cmd(model: Path = typer.Option(..., "--model", exists=True, file_okay=False,
                                                help="The model whose generator perturbs the coarse volumes."),
                     data: Path = _DATA, out: Path = typer.Option(..., "--out", file_okay=False),
                     t_min: int = typer.Option(50, "--t-min", min=1), t_max: int = typer.Option(300, "--t-max", min=1),
                     stride: int = typer.Option(50, "--stride", min=1, help="DDIM step size of the way back."),
                     copies: int = typer.Option(1, "--copies", min=1, help="Perturbed copies per shape."),
                     keep_exact: bool = typer.Option(True, "--keep-exact/--perturbed-only",
                                                     help="Also keep each shape's exact pair."),
                     seed: int = 0, threads: int = _THREADS,
                     limit: int | None = typer.Option(None, "--limit", min=1)) -> None:
    """Detail-predictor pairs whose coarse volumes went through the generator (noised to a t₀ between --t-min
    and --t-max, DDIM back), with the detail that decodes them to the exact shape
    (models/training/detail_pairs.py)."""
    from wavediff.models.training.detail_pairs import build_detail_pairs

    if t_min > t_max:
        raise typer.BadParameter("--t-min must not exceed --t-max", param_hint="--t-min")
    if threads:
        import torch

        torch.set_num_threads(threads)
    typer.echo(json.dumps(build_detail_pairs(model, data, out, (t_min, t_max), stride, copies, keep_exact,
                                             seed=seed, limit=limit)))


@app.command("export")
def export_cmd(generator: Path = typer.Option(..., "--generator", exists=True, file_okay=False,
                                             help="A generator training run, or a model folder whose generator, "
                                                  "encoder and prior are kept."),
               detail: Path = typer.Option(..., "--detail", exists=True, file_okay=False,
                                help="A detail training run, or a model folder whose detail predictor is kept."),
               out: Path = typer.Option(..., "--out"),
               weights: str = typer.Option("auto", "--weights", help="auto (lower val loss), ema or raw."),
               half: bool = typer.Option(True, "--half/--full", help="Store float16 weights."),
               category: str | None = typer.Option(None, "--category", help="The shapes' category (default: the "
                                                   "preset's)."),
               version: str | None = typer.Option(None, "--version", help="The model's version (its card's "
                                                  "changelog).")) -> None:
    """Assemble a servable model folder from a generator run and a detail run."""
    from wavediff.models.training.export import export_model

    typer.echo(json.dumps(export_model(generator, detail, out, weights=weights, half=half, category=category,
                                       version=version)))


@app.command("recon-data")
def recon_data_cmd(data: Path = _DATA, out: Path = typer.Option(..., "--out", file_okay=False),
                   points: int = typer.Option(8192, "--points", min=256, help="Surface points stored per shape."),
                   views: int = typer.Option(8, "--views", min=1, help="Renders per shape at random views."),
                   seed: int = 0, workers: int = typer.Option(1, "--workers", min=1)) -> None:
    """Points and renders of a prepared procedural set, beside its coarse volumes (reconstruction training)."""
    from wavediff.models.training.recon_data import build_recon_set

    meta = build_recon_set(data, out, points, views, seed=seed, workers=workers)
    typer.echo(json.dumps({k: v for k, v in meta.items() if k != "ids"} | {"shapes": len(meta["ids"])}))


@app.command("recon")
def recon_cmd(kind: str = typer.Option(..., "--kind", help="points or image."),
              data: Path = typer.Option(..., "--data", exists=True, file_okay=False,
                                        help="A folder made by `wavediff train recon-data`."),
              model: Path = typer.Option(..., "--model", exists=True, file_okay=False,
                                         help="The model folder whose coarse volumes the encoder predicts."),
              out: Path = typer.Option(Path("runs/recon"), "--out"),
              val_data: Path | None = typer.Option(None, "--val-data", exists=True, file_okay=False),
              steps: int = typer.Option(2000, "--steps", min=1), batch_size: int = typer.Option(16, "--batch-size"),
              lr: float = typer.Option(1e-3, "--lr"), width: int = typer.Option(8, "--width", min=1),
              ckpt_every: int = typer.Option(200, "--ckpt-every", min=1),
              noise_max: float = typer.Option(0.01, "--noise-max", help="Largest point jitter σ (× 1.8 × extent)."),
              seed: int = 0, threads: int = _THREADS, precision: str = _PRECISION, resume: bool = _RESUME) -> None:
    """Train a reconstruction encoder: a point cloud or one image → the model's coarse volume."""
    from wavediff.models.nn.recon import KINDS
    from wavediff.models.training.recon import ReconTrainConfig, ReconTrainer

    if kind not in KINDS:
        raise typer.BadParameter(f"{kind!r} is not one of {', '.join(KINDS)}", param_hint="--kind")
    cfg = ReconTrainConfig(kind=kind, data=str(data), model=str(model), out=str(out),
                           val_data=str(val_data) if val_data else None, steps=steps, batch_size=batch_size, lr=lr,
                           width=width, ckpt_every=ckpt_every, noise_max=noise_max, seed=seed, threads=threads,
                           precision=precision)
    typer.echo(json.dumps(ReconTrainer(cfg, resume=resume).train()))


@app.command("recon-export")
def recon_export_cmd(run: Path = typer.Option(..., "--run", exists=True, file_okay=False),
                     model: Path = typer.Option(..., "--model", exists=True, file_okay=False),
                     weights: str = typer.Option("auto", "--weights", help="auto, ema or raw.")) -> None:
    """Put a trained reconstruction encoder into a model folder (``recon_<kind>.safetensors``)."""
    from wavediff.models.training.recon import export_encoder

    typer.echo(json.dumps(export_encoder(run, model, weights)))
