"""Training of the generator (optionally with the jointly trained encoder) and the detail predictor.

A run folder holds ``train.json`` (the run's settings), ``log.csv`` (losses, it/s, validation loss of
the raw and the EMA weights — the measurement that decides which weights ship), ``latest/`` (a
checkpoint folder plus ``train_state.pt`` for ``--resume``) and ``samples/step_XXXXXX.glb``.

Determinism: batch order comes from (seed, epoch) permutations, and the timestep, noise and latent dropout
of the sample at position j of global batch k from a CPU generator seeded with (seed, k, j), so a resumed
run sees the same batches and noise as an uninterrupted one, on any device.

Data parallel (``torchrun``, :mod:`.distributed`): ``batch_size`` is the global batch; each rank reads
its own positions of it and draws their noise from the same (seed, k, j), and DistributedDataParallel
averages the gradients. The loss of a rank's share is scaled so that the average is the global batch's
mean loss, so N ranks take the steps one process would (float reduction order aside; tests/test_ddp.py),
and a run may resume with another number of ranks.
"""

from __future__ import annotations

import copy
import csv
import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from wavediff.models.config import Preset, get_preset
from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.diffusion.schedule import Generators, Schedule, draw_uniform, training_loss
from wavediff.models.nn.checkpoint import build_networks, load_state, save_state
from wavediff.models.nn.networks import detail_input
from wavediff.models.precision import resolve_precision
from wavediff.models.training.distributed import World, peer_lost

ROLES = ("generator", "detail")
LR_SCHEDULES = ("constant", "cosine")


def scheduled_lr(base: float, schedule: str, step: int, steps: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) of a run of ``steps``."""
    if schedule == "cosine":
        return base * 0.5 * (1.0 + float(np.cos(np.pi * min(1.0, step / max(1, steps)))))
    return base


@dataclass
class TrainConfig:
    role: str
    data: str
    out: str
    preset: str = "cpu"
    encoder: bool = False
    steps: int = 10_000
    batch_size: int = 8
    lr: float = 1e-4
    # "constant", or "cosine": lr · ½(1 + cos(π·step/steps)), down to 0 at ``steps``. A warm start from
    # bundled weights ends where a constant rate would keep hopping around the minimum it found.
    lr_schedule: str = "constant"
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    ckpt_every: int = 500
    sample_every: int = 0
    val_data: str | None = None
    val_size: int = 16
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    # Warm start: a checkpoint folder (e.g. an exported model) whose weights initialise the networks of a
    # new run; the optimiser starts fresh. Ignored when resuming (the run's own state wins).
    init_from: str | None = None
    # γ of Schedule.loss_weights: 1 = the paper's uniform ε-MSE; > 1 moves weight to t where x_t has lost
    # the shape, the only steps where the jointly trained code can lower the loss. Validation stays uniform.
    high_t_weight: float = 1.0
    # float16 autocast + GradScaler on CUDA (ignored on CPU, where ``precision`` decides).
    amp: bool = True
    # CPU arithmetic: "bf16" runs forward and backward under bfloat16 autocast (AMX / AVX-512 BF16 CPUs;
    # weights, Adam state and the loss stay fp32); "auto" is bf16 where bf16_supported, else fp32. bf16 is
    # 1.83x the fp32 step here with the held-out loss within 3% of fp32's (docs/training.md). "fp64" is for
    # checks only: weights and data in float64, so that two ways of computing the same steps (N ranks and
    # one process) can be compared beyond float32's reduction-order noise (tests/test_ddp.py).
    precision: str = "auto"
    # Memory layout: channels-last 3-D or contiguous; None = the faster one measured for the precision
    # (channels-last in fp32, contiguous in bf16). torch.compile of each network on top.
    channels_last: bool | None = None
    compile: bool = False
    # Data parallel: seconds a rank waits in a collective for the others before it gives up (a peer that
    # died is noticed at once on gloo; the timeout covers a hung or unreachable one).
    dist_timeout: float = 600.0


def _step_generator(seed: int, step: int) -> torch.Generator:
    """One CPU generator for a fixed batch (validation): the same draws on every device."""
    g = torch.Generator(device="cpu")
    g.manual_seed(seed * 1_000_003 + step)
    return g


def sample_generators(seed: int, step: int, positions: np.ndarray | list[int]) -> list[torch.Generator]:
    """CPU generators of the samples at ``positions`` of global batch ``step``: a sample's t, noise and
    latent dropout depend on (seed, step, position), not on the rank that holds it or on the device."""
    gens = []
    for j in positions:
        g = torch.Generator(device="cpu")
        g.manual_seed(int(np.random.SeedSequence([seed, step, int(j)]).generate_state(1, np.uint64)[0]))
        gens.append(g)
    return gens


class Trainer:
    """One rank's training run (the only one without ``torchrun``). ``world`` is this process's place among
    the ranks; a distributed world needs its process group made first
    (:func:`~wavediff.models.training.distributed.process_group`), and ``cfg.device`` is then this rank's."""

    def __init__(self, cfg: TrainConfig, resume: bool = False, world: World | None = None):
        if cfg.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}")
        if cfg.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}")
        self.cfg = cfg
        self.world = world or World()
        self.out = Path(cfg.out)
        self.device = cfg.device
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.preset: Preset = get_preset(cfg.preset)
        if cfg.role == "generator" and cfg.encoder and self.preset.encoder is None:
            raise ValueError(f"preset {cfg.preset} has no encoder")
        nets = build_networks(self.preset)
        names = ["generator"] + (["encoder"] if cfg.encoder else []) if cfg.role == "generator" else ["detail"]
        on_cuda = self.device.startswith("cuda")
        self.dtype = torch.float64 if cfg.precision == "fp64" else torch.float32
        self.bf16 = (not on_cuda and self.dtype == torch.float32  # CUDA: --amp decides (fp16 + GradScaler)
                     and resolve_precision(cfg.precision, "cpu") == "bf16")
        channels_last = cfg.channels_last if cfg.channels_last is not None else not self.bf16
        self.memory_format = torch.channels_last_3d if channels_last else torch.contiguous_format
        self.nets: dict[str, nn.Module] = {n: nets[n].to(self.device, self.dtype, memory_format=self.memory_format)
                                           for n in names}
        resuming = resume and (self.out / "latest" / "train_state.pt").exists()
        if cfg.init_from and not resuming:
            self._init_from(Path(cfg.init_from))
        self.ema = {n: copy.deepcopy(m).eval().requires_grad_(False) for n, m in self.nets.items()}
        params = [p for m in self.nets.values() for p in m.parameters()]
        self.opt = torch.optim.Adam(params, lr=cfg.lr)
        self.amp = cfg.amp and on_cuda and self.dtype == torch.float32
        # the step's modules (DDP-wrapped, compiled) share the parameters of self.nets, so checkpoints keep
        # their keys and validation runs the plain modules
        self.step_nets = self._step_modules()
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.schedule = Schedule(self.preset.timesteps, self.preset.beta_start, self.preset.beta_end)
        self.t_weights = torch.as_tensor(self.schedule.loss_weights(cfg.high_t_weight), dtype=torch.float32,
                                         device=self.device)
        self.data = CoefficientDataset(cfg.data)
        self._check_data(self.data)
        self.prior = None
        if cfg.role == "generator" and self.preset.gaussian_prior:
            from wavediff.models.diffusion.prior import GaussianPrior

            self.prior = GaussianPrior.from_dataset(self.data, self.preset.coarse_scale).to(self.device, self.dtype)
        self.step = 0
        if resuming:
            self._load_state()
        elif self.out.exists() and (self.out / "log.csv").exists() and not resume:
            raise FileExistsError(f"{self.out} already holds a run; pass --resume or another --out")
        if min(cfg.batch_size, len(self.data)) < self.world.size:
            raise ValueError(f"a global batch of {min(cfg.batch_size, len(self.data))} cannot give each of "
                             f"{self.world.size} ranks a sample")
        self._check_ranks_agree()
        if self.world.main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "train.json").write_text(json.dumps({**asdict(cfg), "world_size": self.world.size},
                                                            indent=1))
            (self.out / "config.json").write_text(self.preset.to_json())
        self.val = self._val_batch()

    def _step_modules(self) -> dict[str, nn.Module]:
        """The modules the step calls: DistributedDataParallel around each network in a distributed world
        (its bucketed all-reduce overlaps the backward pass), then torch.compile where asked."""
        mods: dict[str, nn.Module] = dict(self.nets)
        if self.world.distributed:
            cuda = torch.device(self.device).type == "cuda"
            # An imported NWD generator runs its conditional or unconditional U-Net per row, so a rank's
            # share may leave one of them without gradients.
            unused = self.preset.family == "nwd"
            # A 1×1×1 kernel is the same memory channels-last or not; DDP's copy into its bucket is the same
            # either way, so its stride warning (once per rank) says nothing here.
            warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
            mods = {n: DistributedDataParallel(m, device_ids=[torch.device(self.device).index] if cuda else None,
                                               find_unused_parameters=unused) for n, m in mods.items()}
        if self.cfg.compile:
            mods = {n: torch.compile(m) for n, m in mods.items()}  # type: ignore[misc]
        return mods

    def _check_ranks_agree(self) -> None:
        """Every rank starts at the same step: a resume needs ``--out`` where all ranks see it (one file
        system), else the others would start over while rank 0 resumes. Ends with all ranks past their
        checks, so that rank 0's first writes cannot make another rank's check fail."""
        if not self.world.distributed:
            return
        steps = torch.tensor([self.step, -self.step], dtype=torch.int64, device=self.device)
        dist.all_reduce(steps, op=dist.ReduceOp.MAX)
        if int(steps[0]) != -int(steps[1]):
            raise RuntimeError(f"ranks start at different steps ({-int(steps[1])} to {int(steps[0])}): resuming "
                               f"needs {self.out} on a file system that every rank shares")

    def _check_data(self, ds: CoefficientDataset) -> None:
        c = ds.config
        if (c["coarse_size"], c["detail_size"]) != (self.preset.coarse_size, self.preset.detail_size):
            raise ValueError(f"dataset sizes {c['coarse_size']}/{c['detail_size']} do not match preset "
                             f"{self.preset.name} ({self.preset.coarse_size}/{self.preset.detail_size})")

    # -- losses -------------------------------------------------------------------------------
    def loss(self, nets: dict[str, nn.Module], coarse: torch.Tensor, detail: torch.Tensor | None,
             g: Generators, latent_drop: float | None = None, weighted: bool = True) -> torch.Tensor:
        """The batch's mean loss; ``g`` is one generator for the batch or one per sample. ``latent_drop``
        overrides the preset's (1 = every z dropped, 0 = none) for validation; ``weighted=False`` gives the
        uniform ε-MSE whatever ``high_t_weight`` is (comparable validation)."""
        p = self.preset
        drop = p.latent_drop if latent_drop is None else latent_drop
        x0 = coarse * p.coarse_scale
        if self.cfg.role == "detail":
            pred = nets["detail"](detail_input(x0, p.detail_size))
            return torch.mean((pred - detail * p.detail_scale) ** 2)
        z = nets["encoder"](x0) if "encoder" in nets else None

        def eps_model(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            # latent dropout comes from g after t and ε, so a run's draws match its resumed twin's
            z_mask = None if z is None else (draw_uniform(g, x0.shape[0], x0.device) >= drop).float()
            eps = nets["generator"](x_t, t, z, z_mask)
            if self.prior is not None:
                eps = eps + self.prior.eps(x_t, t, self.schedule)
            return eps

        return training_loss(eps_model, x0, self.schedule, generator=g,
                             t_weights=self.t_weights if weighted else None)

    def _val_batch(self) -> tuple[torch.Tensor, torch.Tensor]:
        ds = CoefficientDataset(self.cfg.val_data) if self.cfg.val_data else self.data
        n = min(self.cfg.val_size, len(ds))
        items = [ds[i] for i in range(n)]
        c = torch.from_numpy(np.stack([i[0] for i in items]))[:, None].to(self.device, self.dtype)
        d = torch.from_numpy(np.stack([i[1] for i in items]))[:, None].to(self.device, self.dtype)
        return c, d

    @torch.no_grad()
    def validate(self, nets: dict[str, nn.Module], latent_drop: float | None = None) -> float:
        """Loss on a fixed held-out batch with fixed noise and t (comparable across steps and weights)."""
        for m in nets.values():
            m.eval()
        g = _step_generator(self.cfg.seed + 7777, 0)
        value = float(self.loss(nets, *self.val, g, latent_drop, weighted=False))
        for m in self.nets.values():
            m.train()
        return value

    def code_gain_cells(self) -> list[str]:
        """Log cells: EMA validation loss with every z dropped and with none (blank without an encoder).

        The gap is what the code carries; a collapsed encoder shows up as a gap near zero.
        """
        if "encoder" not in self.nets:
            return ["", ""]
        return [f"{self.validate(self.ema, drop):.6f}" for drop in (1.0, 0.0)]

    # -- state --------------------------------------------------------------------------------
    def save(self) -> Path:
        ck = self.out / "latest"
        tmp = self.out / "latest.tmp"
        tmp.mkdir(parents=True, exist_ok=True)
        (tmp / "config.json").write_text(self.preset.to_json())
        for n in self.nets:
            save_state(self.nets[n], tmp / f"{n}.safetensors")
            save_state(self.ema[n], tmp / f"{n}_ema.safetensors")
        if self.prior is not None:  # fixed statistics: the same file serves raw and EMA weights
            save_state(self.prior, tmp / "prior.safetensors")
        torch.save({"step": self.step, "opt": self.opt.state_dict(), "scaler": self.scaler.state_dict()},
                   tmp / "train_state.pt")
        if ck.exists():
            old = self.out / "latest.old"
            ck.rename(old)
            tmp.rename(ck)
            for f in old.iterdir():
                f.unlink()
            old.rmdir()
        else:
            tmp.rename(ck)
        return ck

    def _init_from(self, folder: Path) -> None:
        other = Preset.load(folder / "config.json")
        for n in self.nets:
            spec = getattr(other, n)
            if spec != getattr(self.preset, n):
                hint = ""
                if n == "encoder" and spec is not None and spec.head != self.preset.encoder.head:
                    # Measured before chair v2: a generator trained with a collapsed code pulls a fresh
                    # encoder back to one code within 200 steps, even with its latent weights zeroed.
                    hint = (f" (its encoder has the {spec.head!r} head; train from scratch: a generator "
                            f"warm-started from a collapsed code keeps the new encoder collapsed)")
                raise ValueError(f"{folder}: {n} architecture differs from preset {self.preset.name}{hint}")
            f = folder / f"{n}.safetensors"
            if not f.is_file():
                raise FileNotFoundError(f"{folder} has no {n}.safetensors to start from")
            load_state(self.nets[n], f)

    def _load_state(self) -> None:
        ck = self.out / "latest"
        for n in self.nets:
            load_state(self.nets[n], ck / f"{n}.safetensors")
            load_state(self.ema[n], ck / f"{n}_ema.safetensors")
        state = torch.load(ck / "train_state.pt", map_location=self.device, weights_only=True)
        self.opt.load_state_dict(state["opt"])
        self.scaler.load_state_dict(state["scaler"])
        self.step = int(state["step"])

    # -- loop ---------------------------------------------------------------------------------
    def _update_ema(self) -> None:
        d = self.cfg.ema_decay
        with torch.no_grad():
            for n, m in self.nets.items():
                for pe, pm in zip(self.ema[n].parameters(), m.parameters(), strict=True):
                    pe.lerp_(pm, 1 - d)

    def _dump_sample(self) -> None:
        from wavediff.models.inference.pipeline import Pipeline

        if self.cfg.role != "generator":
            return
        nets = {"generator": self.ema["generator"], **({"prior": self.prior} if self.prior is not None else {})}
        pipe = Pipeline(self.preset, nets, device=self.device)
        try:
            shape = pipe.generate([0], sampler="ddim", steps=20)[0]
        except Exception as exc:  # an untrained model may have no surface yet
            tqdm.write(f"sample at step {self.step}: {exc}")
            return
        (self.out / "samples").mkdir(exist_ok=True)
        shape.mesh.export(self.out / "samples" / f"step_{self.step:06d}.glb")

    def train_step(self, coarse: torch.Tensor, detail: torch.Tensor | None,
                   positions: np.ndarray | list[int] | None = None, batch_total: int | None = None) -> torch.Tensor:
        """One optimiser step (forward, backward, clip, Adam, EMA) on this rank's share of the global batch:
        ``positions`` are the share's places in it (default: all of ``coarse``), ``batch_total`` its size
        (default: ``len(coarse)``). The step counter is the caller's: sample j's noise comes from (seed,
        ``self.step``, j). Returns the share's mean loss, detached on the device (reading it is a sync)."""
        n = coarse.shape[0]
        positions = np.arange(n) if positions is None else positions
        batch_total = n if batch_total is None else batch_total
        coarse = coarse.to(self.device, self.dtype, memory_format=self.memory_format)
        detail = detail.to(self.device, self.dtype) if detail is not None else None
        gens = sample_generators(self.cfg.seed, self.step, positions)
        for group in self.opt.param_groups:
            group["lr"] = scheduled_lr(self.cfg.lr, self.cfg.lr_schedule, self.step, self.cfg.steps)
        with (torch.autocast("cuda", dtype=torch.float16, enabled=self.amp),
              torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16)):
            loss = self.loss(self.step_nets, coarse, detail, gens).float()
        # DDP averages the ranks' gradients; a share of n samples of the B in the global batch weighs
        # n·W/B, so that the average is the gradient of the global batch's mean loss (1 for equal shares).
        weight = n * self.world.size / batch_total
        self.opt.zero_grad(set_to_none=True)
        self.scaler.scale(loss if weight == 1 else loss * weight).backward()
        self.scaler.unscale_(self.opt)
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_([p for m in self.nets.values() for p in m.parameters()], self.cfg.grad_clip)
        self.scaler.step(self.opt)
        self.scaler.update()
        if self.world.main:  # only rank 0 keeps (and writes) the EMA weights
            self._update_ema()
        return loss.detach()

    def share_of_batch(self, step: int) -> tuple[torch.Tensor, torch.Tensor | None, np.ndarray, int]:
        """This rank's share of global batch ``step``: coarse, detail (detail role), the share's positions in
        the global batch and the global batch's size. Only the share is read from disk."""
        idx = self.data.batch_indices(self.cfg.batch_size, self.cfg.seed, step)
        positions = self.world.share(len(idx))
        items = [self.data[int(i)] for i in idx[positions]]
        coarse = torch.from_numpy(np.stack([it[0] for it in items]))[:, None]
        detail = torch.from_numpy(np.stack([it[1] for it in items]))[:, None] if self.cfg.role == "detail" else None
        return coarse, detail, positions, len(idx)

    def _global_mean(self, total: float, count: int) -> float:
        """Σ of the ranks' ``total`` / ``count`` (every rank calls it at the same step)."""
        if self.world.distributed:
            summed = torch.tensor([total], dtype=torch.float64, device=self.device)
            dist.all_reduce(summed)
            total = float(summed[0])
        return total / max(count, 1)

    def train(self, steps: int | None = None) -> dict:
        """Run to ``steps`` (default ``cfg.steps``). A rank whose peer stopped raises
        :class:`~wavediff.models.training.distributed.PeerLost`."""
        cfg = self.cfg
        total = steps if steps is not None else cfg.steps
        main = self.world.main
        log, writer = None, None
        if main:
            log_path = self.out / "log.csv"
            new_log = not log_path.exists()
            log = open(log_path, "a", newline="")  # noqa: SIM115 - kept open for the whole loop
            writer = csv.writer(log)
            if new_log:
                writer.writerow(["step", "loss", "it_per_s", "val_loss", "val_loss_ema", "wall_s",
                                 "val_uncond_ema", "val_cond_ema"])
        for m in self.nets.values():
            m.train()
        bar = tqdm(total=total, initial=self.step, desc=f"train {cfg.role}", unit="it", disable=not main)
        t_start = time.perf_counter()
        loss_sum, seen = 0.0, 0  # this rank's Σ share loss × share size, and the global samples, since the last row
        last = {"loss": float("nan")}
        try:
            while self.step < total:
                coarse, detail, positions, batch_total = self.share_of_batch(self.step)
                loss = float(self.train_step(coarse, detail, positions, batch_total))
                self.step += 1
                loss_sum, seen = loss_sum + loss * len(positions), seen + batch_total
                bar.update(1)
                if main:
                    bar.set_postfix(loss=f"{loss:.4f}")
                if self.step % cfg.ckpt_every == 0 or self.step == total:
                    mean_loss = self._global_mean(loss_sum, seen)
                    loss_sum, seen = 0.0, 0
                    if writer is not None and log is not None:
                        rate = bar.format_dict.get("rate") or 0.0
                        v, ve = self.validate(self.nets), self.validate(self.ema)
                        writer.writerow([self.step, f"{mean_loss:.6f}", f"{rate:.3f}", f"{v:.6f}", f"{ve:.6f}",
                                         f"{time.perf_counter() - t_start:.1f}", *self.code_gain_cells()])
                        log.flush()
                        last = {"loss": mean_loss, "val_loss": v, "val_loss_ema": ve}
                        self.save()
                if main and cfg.sample_every and self.step % cfg.sample_every == 0:
                    self._dump_sample()
            if self.world.distributed:
                dist.barrier()  # the others end once rank 0's last checkpoint is written
        except Exception as exc:
            lost = peer_lost(exc, self.world, self.step) if self.world.distributed else None
            if lost is not None:
                raise lost from exc
            raise
        finally:
            bar.close()
            if log is not None:
                log.close()
        return {"step": self.step, **last, "out": str(self.out), "world_size": self.world.size}
