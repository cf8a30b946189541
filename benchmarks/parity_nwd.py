"""Numerical parity of the re-implemented NWD networks (``wavediff.models.nn.nwd``) with the authors' modules.

    .venv/bin/pip install -e '.[parity]'
    .venv/bin/python benchmarks/parity_nwd.py --official-src WG_DIR --inversion-src WI_DIR --json OUT [--threads N]
    .venv/bin/python benchmarks/parity_nwd.py --official-src WG_DIR --inversion-src WI_DIR --dump-names PATH

WG_DIR / WI_DIR are clones of Wavelet-Generation and Wavelet-Inversion. Their modules are imported at run
time (nothing of theirs is vendored here); the packages they import but these networks never use (spconv,
h5py, ...) are stood in by empty modules. Their four networks are built at the paper's configuration with
every parameter randomised (a trained model has no zero layers, so neither may the test: with the
authors' zero-initialised output convs the comparison would be trivially 0 = 0), saved as their trainer
saves them (``nn.DataParallel(net).state_dict()``), converted with ``import_nwd`` and loaded with
``Pipeline.load``: the whole import path is under test, not just the modules. Both sides then get the
same fp32 inputs. The inverse wavelet is compared on a clipped box/sphere TSDF at 256³ against their
``DWTInverse3d_Laplacian`` (and our ``decompose`` against their forward transform).

``--dump-names`` writes the authors' state_dict names and shapes (no ``module.`` prefix) to
``tests/data/nwd_state_dicts.json``, so that the unit tests can check the architecture without their code.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.resources
import importlib.util
import json
import math
import re
import sys
import tempfile
import time
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np
import pywt
import torch
import torch.nn.functional as F
from torch import nn

from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.nn.networks import detail_input
from wavediff.models.nn.nwd_import import import_nwd
from wavediff.models.representation.wavelet import decompose, reconstruct

_T = TypeVar("_T")
TOL = 1e-4
TIMESTEPS = (0, 250, 500, 999)
RESOLUTION, WAVELET, LEVELS, CLIP = 256, "bior6.8", 3, 0.1
# The paper's configuration (WG trainer/trainer.py + configs/config.py, WI eval_con_diffusion.py + configs/config.py).
UNET: dict[str, Any] = dict(in_channels=1, model_channels=64, out_channels=1, num_res_blocks=3,
                            attention_resolutions=[], dropout=0, channel_mult=(1, 2, 2, 2), dims=3)
DETAIL: dict[str, Any] = dict(UNET, channel_mult=(1, 1, 2, 4))  # + spatial_size 76
AE: dict[str, Any] = dict(ae_ef_dim=32, ae_z_dim=256, ae_input_channel=1, negative_slope=0.02, use_trans3d=True)
_THEIR_TOPS = ("models", "configs", "utils", "data", "trainer")  # top-level packages of both clones (they clash)
# Imported at module level by their files but unused by the networks and the dense Laplacian transform:
# spconv is CUDA-only (WI models/network.py), h5py is for IM-NET data (WI models/network_ae.py).
_STUBBED = ("spconv", "spconv.core", "spconv.pytorch", "spconv.pytorch.hash", "h5py")


# -- importing the authors' code -------------------------------------------------------------------------
class _Stub(types.ModuleType):
    """A module whose every attribute is a placeholder class (``from spconv.core import ConvAlgo`` works)."""

    def __getattr__(self, name: str) -> object:
        if name.startswith("__"):
            raise AttributeError(name)
        return type(name, (), {})


def _pkg_resources_standin() -> types.ModuleType:
    """pytorch_wavelets 1.3's DTCWT imports ``pkg_resources.resource_stream`` at import time; setuptools ≥ 81
    no longer ships ``pkg_resources``. The DWT code used here never calls it; this stand-in still works."""
    mod = types.ModuleType("pkg_resources")

    def resource_stream(package: str, name: str) -> IO[bytes]:
        return importlib.resources.files(package).joinpath(name).open("rb")

    mod.resource_stream = resource_stream  # type: ignore[attr-defined]
    return mod


@contextlib.contextmanager
def authors_tree(src: Path) -> Iterator[None]:
    """Import from one clone: its folder first on ``sys.path``, the other clone's ``models``/``configs`` evicted
    from ``sys.modules`` (both repositories use the same top-level names), stubs for what they can't import,
    and no ``__pycache__`` written into the clone."""
    src = Path(src).resolve()
    if not (src / "models" / "module" / "diffusion_network.py").is_file():
        raise SystemExit(f"{src}: not a Wavelet-Generation / Wavelet-Inversion clone (no models/module/)")

    def evict() -> dict[str, types.ModuleType]:
        return {k: sys.modules.pop(k) for k in list(sys.modules) if k.split(".")[0] in _THEIR_TOPS}

    saved = evict()
    added: dict[str, types.ModuleType] = {}
    for name in _STUBBED:
        top = name.split(".")[0]
        if top in added or (top not in sys.modules and importlib.util.find_spec(top) is None):
            added[name] = sys.modules[name] = _Stub(name)
    if "pkg_resources" not in sys.modules and importlib.util.find_spec("pkg_resources") is None:
        added["pkg_resources"] = sys.modules["pkg_resources"] = _pkg_resources_standin()
    write_bytecode, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    sys.path.insert(0, str(src))
    try:
        yield
    finally:
        sys.path.remove(str(src))
        sys.dont_write_bytecode = write_bytecode
        evict()
        sys.modules.update(saved)
        for name in added:
            sys.modules.pop(name, None)


def load_authors(wg: Path, wi: Path) -> types.SimpleNamespace:
    """The authors' classes: WG's generator, detail predictor and Laplacian DWT; WI's conditional U-Net,
    voxel autoencoder and the config it is built from."""
    with authors_tree(wg):
        wg_net = importlib.import_module("models.module.diffusion_network")
        wg_dwt = importlib.import_module("models.module.dwt")
    with authors_tree(wi):
        wi_net = importlib.import_module("models.module.diffusion_network")
        wi_ae = importlib.import_module("models.network_ae")
        wi_cfg = importlib.import_module("configs.config")
    for key, want in AE.items():
        if getattr(wi_cfg, key) != want:
            raise SystemExit(f"WI configs/config.py: {key} = {getattr(wi_cfg, key)!r}, expected {want!r}")
    for key, attr in (("model_channels", "unet_model_channels"), ("num_res_blocks", "unet_num_res_blocks"),
                      ("channel_mult", "unet_channel_mult_low")):
        if tuple(np.atleast_1d(getattr(wi_cfg, attr))) != tuple(np.atleast_1d(UNET[key])):
            raise SystemExit(f"WI configs/config.py: {attr} = {getattr(wi_cfg, attr)!r}, expected {UNET[key]!r}")
    return types.SimpleNamespace(UNetModel=wg_net.UNetModel, MyUNetModel=wg_net.MyUNetModel,
                                 Con_UNetModel=wi_net.Con_UNetModel, VoxelAutoEncoder=wi_ae.VoxelAutoEncoder,
                                 config=wi_cfg, DWTForward=wg_dwt.DWTForward3d_Laplacian,
                                 DWTInverse=wg_dwt.DWTInverse3d_Laplacian)


def pyramid_sizes() -> list[int]:
    sizes = [RESOLUTION]
    for _ in range(LEVELS):
        sizes.append(pywt.dwt_coeff_len(sizes[-1], pywt.Wavelet(WAVELET).dec_len, "zero"))
    return sizes  # [256, 136, 76, 46]


def build_authors(a: types.SimpleNamespace) -> dict[str, nn.Module]:
    """Their four networks as their scripts build them (WG network_gen.py, WI eval_con_diffusion.py)."""
    with contextlib.redirect_stdout(sys.stderr):  # VoxelAutoEncoder prints which decoder it uses
        nets = {
            "generator": a.UNetModel(**UNET),
            "conditional_generator": a.Con_UNetModel(**UNET, use_scale_shift_norm=True),
            "detail": a.MyUNetModel(**DETAIL, spatial_size=pyramid_sizes()[2]),
            "autoencoder": a.VoxelAutoEncoder(a.config),
        }
    return {k: v.eval() for k, v in nets.items()}


def randomise(net: nn.Module, seed: int) -> None:
    """Every parameter random, none zero: conv/linear weights N(0, 1/fan_in) (activations stay O(1) through
    the residual stacks), biases N(0, 0.02²), norm affines 1 + N(0, 0.1²) and N(0, 0.1²) (LayerNorm's
    per-voxel ones too). Raises if a parameter belongs to a layer kind not covered here."""
    g = torch.Generator().manual_seed(seed)
    done: set[int] = set()
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, (nn.Conv1d, nn.Conv3d, nn.Linear)):
                module.weight.normal_(0.0, 1.0 / math.sqrt(module.weight[0].numel()), generator=g)
            elif isinstance(module, nn.ConvTranspose3d):  # weight (in, out, k...): fan-in per output is in·k³/s³
                module.weight.normal_(0.0, 1.0 / math.sqrt(module.weight[:, 0].numel()), generator=g)
            elif isinstance(module, (nn.GroupNorm, nn.LayerNorm, nn.InstanceNorm3d)):
                if module.weight is not None:
                    module.weight.normal_(1.0, 0.1, generator=g)
                if module.bias is not None:
                    module.bias.normal_(0.0, 0.1, generator=g)
                done.update(id(p) for p in module.parameters(recurse=False))
                continue
            else:
                continue
            if module.bias is not None:
                module.bias.normal_(0.0, 0.02, generator=g)
            done.update(id(p) for p in module.parameters(recurse=False))
    left = [n for n, p in net.named_parameters() if id(p) not in done]
    if left:
        raise RuntimeError(f"parameters not randomised: {left[:5]}")
    zero = [n for n, p in net.named_parameters() if not p.any()]
    if zero:
        raise RuntimeError(f"parameters still all zero: {zero[:5]}")


def dump_names(nets: dict[str, nn.Module], path: Path) -> None:
    names = {k: {n: list(t.shape) for n, t in net.state_dict().items()} for k, net in nets.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    blocks = [f' "{k}": {{\n' + ",\n".join(f"  {json.dumps(n)}: {json.dumps(s)}" for n, s in v.items()) + "\n }"
              for k, v in names.items()]
    path.write_text("{\n" + ",\n".join(blocks) + "\n}\n")  # one tensor a line: diffs stay readable
    print(f"wrote {path}: " + ", ".join(f"{k} {len(v)} tensors" for k, v in names.items()))


# -- inputs ---------------------------------------------------------------------------------------------
def tsdf_batch() -> torch.Tensor:
    """(2,1,256³): a box and a sphere, signed distances on the authors' grid (linspace(-1, 1, 256), 'ij'),
    clipped to ±0.1 as their convert_wavelet.py does."""
    ax = torch.linspace(-1.0, 1.0, RESOLUTION, dtype=torch.float64)
    x, y, z = torch.meshgrid(ax, ax, ax, indexing="ij")
    sphere = torch.sqrt((x - 0.05) ** 2 + (y + 0.1) ** 2 + z**2) - 0.6
    q = torch.stack([(x.abs() - 0.5), (y.abs() - 0.7), (z.abs() - 0.3)])
    box = q.clamp(min=0).norm(dim=0) + q.max(dim=0).values.clamp(max=0)
    return torch.stack([box, sphere])[:, None].clamp(-CLIP, CLIP).float()


def compare(ours: torch.Tensor, ref: torch.Tensor) -> dict:
    ours, ref = ours.detach().double(), ref.detach().double()
    if ours.shape != ref.shape:
        return {"shape_ours": list(ours.shape), "shape_ref": list(ref.shape), "max_abs_diff": float("inf"),
                "pass": False}
    diff = float((ours - ref).abs().max())
    std = float(ref.std())
    return {"max_abs_diff": diff, "ref_std": std, "ours_std": float(ours.std()),
            "ref_max_abs": float(ref.abs().max()), "rel_to_std": diff / std if std else None,
            "shape": list(ref.shape), "pass": diff <= TOL}


def timed(fn: Callable[[], _T]) -> tuple[_T, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _same_weights(a: nn.Module, b: nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# -- the run --------------------------------------------------------------------------------------------
@torch.no_grad()
def run(a: types.SimpleNamespace, theirs: dict[str, nn.Module], repeats: int, seed: int) -> dict:
    res: dict = {}
    timings: dict = {"repeats": repeats}
    sizes = pyramid_sizes()

    # Wavelet first: its coarse volumes are the detail predictor's and the encoder's inputs.
    sdf = tsdf_batch()
    fwd, inv = a.DWTForward(J=LEVELS, wave=WAVELET, mode="zero"), a.DWTInverse(J=LEVELS, wave=WAVELET, mode="zero")
    (low, highs), t_fwd = timed(lambda: fwd(sdf))
    kept = [torch.zeros_like(highs[0]), torch.zeros_like(highs[1]), highs[2]]
    vol_ref, t_inv_ref = timed(lambda: inv((low, kept)))
    vol_ours, t_inv_ours = timed(lambda: reconstruct(low, {2: highs[2]}, sizes, WAVELET))
    pyr, t_dec = timed(lambda: decompose(sdf, LEVELS, WAVELET))
    full_ref = inv((low, list(highs)))
    res["inverse_wavelet"] = {**compare(vol_ours, vol_ref), "sizes": sizes, "inputs": "box and sphere TSDF 256³ "
                              "clipped ±0.1; their coarse (46³) + level-2 detail (76³), finer details zero",
                              "sign_agreement": float(((vol_ours > 0) == (vol_ref > 0)).double().mean())}
    res["forward_wavelet"] = {"coarse": compare(pyr.coarse, low),
                              **{f"detail_{j}": compare(pyr.details[j], highs[j]) for j in range(LEVELS)},
                              "their_full_pyramid_reconstruction_error": float((full_ref - sdf).abs().max())}
    res["forward_wavelet"]["pass"] = all(v["pass"] for v in res["forward_wavelet"].values() if isinstance(v, dict))
    timings["wavelet_s"] = {"ref_forward": t_fwd, "ours_decompose": t_dec, "ref_inverse": t_inv_ref,
                            "ours_reconstruct": t_inv_ours}
    _log(f"wavelet: inverse max|Δ| {res['inverse_wavelet']['max_abs_diff']:.2e}")

    with tempfile.TemporaryDirectory(prefix="parity_nwd_") as tmp:
        d = Path(tmp)
        files = {}
        for k, net in theirs.items():  # as their trainer saves: DataParallel's "module." on every key
            files[k] = d / f"{k}.pth"
            torch.save(nn.DataParallel(net).state_dict(), files[k])
        rep_wg = import_nwd(files["generator"], files["detail"], d / "wg")
        rep_wi = import_nwd(files["conditional_generator"], files["detail"], d / "wi", encoder=files["autoencoder"],
                            unconditional=files["generator"])
        wg, wi = Pipeline.load(d / "wg"), Pipeline.load(d / "wi")
    gen_wg, gen_wi = wg.nets["generator"], wi.nets["generator"]
    ae: Any = theirs["autoencoder"]
    res["import"] = {
        "wg": {k: rep_wg[k] for k in ("conditional", "unconditional")},
        "wi": {k: rep_wi[k] for k in ("conditional", "unconditional")}, "wi_ignored": rep_wi["ignored"],
        "weights_identical": {
            "generator": _same_weights(gen_wg.unconditional, theirs["generator"]),
            "generator_in_wi_folder": _same_weights(gen_wi.unconditional, theirs["generator"]),
            "conditional_generator": _same_weights(gen_wi.conditional, theirs["conditional_generator"]),
            "detail": _same_weights(wg.nets["detail"], theirs["detail"]),
            "encoder": _same_weights(wi.nets["encoder"], ae.encoder)},
        "dtypes": sorted({str(p.dtype) for pipe in (wg, wi) for n in pipe.nets.values() for p in n.parameters()})}

    # Encoder: theirs gets the coarse volume padded by 9 (as eval_con_diffusion.py); ours pads itself.
    z_ref = ae.encoder(F.pad(low, (9,) * 6))
    z_ours = wi.nets["encoder"](low)
    res["encoder"] = {**compare(z_ours, z_ref.flatten(1)), "inputs": "the two TSDFs' coarse volumes (46³)",
                      "ref_shape": list(z_ref.shape), "ref_rows_differ": float((z_ref[0] - z_ref[1]).abs().max())}
    _log(f"encoder: max|Δ| {res['encoder']['max_abs_diff']:.2e}")

    g = torch.Generator().manual_seed(seed)
    x = torch.randn(2, 1, sizes[-1], sizes[-1], sizes[-1], generator=g)
    outputs: dict[str, dict[int, torch.Tensor]] = {}
    for name, ours_fn, ref_fn in (
        ("generator", lambda t: gen_wg(x, t), lambda t: theirs["generator"](x, t)),
        ("conditional_generator", lambda t: gen_wi(x, t, z=z_ref.flatten(1)),
         lambda t: theirs["conditional_generator"](x, t, z_sem=z_ref)),
    ):
        per_t: dict[str, dict] = {}
        worst: dict = {}
        refs = outputs.setdefault(name, {})
        for step in TIMESTEPS:
            t = torch.full((2,), step, dtype=torch.long)
            refs[step] = ref_fn(t)
            c = compare(ours_fn(t), refs[step])
            per_t[str(step)] = {k: c[k] for k in ("max_abs_diff", "ref_std", "ours_std")}
            worst = c if not worst or c["max_abs_diff"] > worst["max_abs_diff"] else worst
            _log(f"{name} t={step}: max|Δ| {c['max_abs_diff']:.2e} (ref std {c['ref_std']:.3f})")
        res[name] = {**worst, "per_t": per_t, "inputs": "x ~ N(0,1), batch 2 at 46³" +
                     (", z from their encoder on the two coarse volumes" if "conditional" in name else ""),
                     # how far the reference moves with t: a side that ignored t would fail by this much
                     "ref_t_sensitivity": float((refs[TIMESTEPS[0]] - refs[TIMESTEPS[-1]]).abs().max())}
    # ... and with z (the rows' codes swapped): a side that ignored z would fail by this much.
    t = torch.full((2,), 500, dtype=torch.long)
    swapped = theirs["conditional_generator"](x, t, z_sem=z_ref.flip(0))
    res["conditional_generator"]["ref_z_sensitivity"] = float(
        (swapped - outputs["conditional_generator"][500]).abs().max())
    # Inversion's path: free per-block projections instead of z (eval_con_diffusion.py optimises linear_sem_b(z)
    # and passes them as z_sem={"my_opt": ...}). Perturbed, so that a side still using linear_sem(z) would fail.
    cond: Any = theirs["conditional_generator"]
    feats: dict[str, list[torch.Tensor]] = {"input_block": [], "middle_block": [], "output_block": []}
    for key, blocks in (("input_block", cond.input_blocks), ("middle_block", [[m] for m in cond.middle_block]),
                        ("output_block", cond.output_blocks)):
        for block in blocks:
            if hasattr(block[0], "linear_sem"):
                proj = block[0].linear_sem(z_ref[:, :, 0, 0, 0])
                feats[key].append(proj + 0.5 * proj.std() * torch.randn(proj.shape, generator=g))
    z_proj = [*feats["input_block"], *feats["middle_block"], *feats["output_block"]]
    res["conditional_generator_z_proj"] = {
        **compare(gen_wi(x, t, z_proj=z_proj), cond(x, t, z_sem={"my_opt": feats})),
        "blocks": len(z_proj), "inputs": "t=500, the 30 per-block projections of z, perturbed (as after "
        "inversion's optimisation), given as z_proj / their z_sem={'my_opt': ...}"}
    # The WI folder's NWDGenerator with mixed rows: z_mask routes row 0 to the conditional U-Net, row 1 to the
    # unconditional one.
    t = torch.full((2,), 500, dtype=torch.long)
    mixed = gen_wi(x, t, z=z_ref.flatten(1), z_mask=torch.tensor([1.0, 0.0]))
    ref_rows = torch.cat([theirs["conditional_generator"](x[:1], t[:1], z_sem=z_ref[:1]),
                          theirs["generator"](x[1:], t[1:])])
    res["mixed_rows"] = {**compare(mixed, ref_rows), "inputs": "t=500, row 0 with z (conditional), row 1 "
                         "without (the WI folder's unconditional U-Net)"}

    # Detail predictor: the first TSDF's coarse volume, upsampled (nearest) to 76³ by each side's own code.
    up_ref = F.interpolate(low[:1], sizes[2])  # eval_con_diffusion.py / network_gen.py: default mode, nearest
    up_ours = detail_input(low[:1], sizes[2])
    res["detail_input"] = compare(up_ours, up_ref)
    d_ref, t_d_ref = timed(lambda: theirs["detail"](up_ref))
    d_ours, t_d_ours = timed(lambda: wg.nets["detail"](up_ours))
    res["detail"] = {**compare(d_ours, d_ref), "inputs": "the box TSDF's coarse volume, nearest-upsampled to 76³"}
    _log(f"detail: max|Δ| {res['detail']['max_abs_diff']:.2e}")

    # Side-by-side per-call times (batch 1), alternating sides so that load on the machine hits both alike.
    x1, t1 = x[:1], torch.full((1,), 500, dtype=torch.long)
    calls = {"generator": (lambda: gen_wg(x1, t1), lambda: theirs["generator"](x1, t1)),
             "detail": (lambda: wg.nets["detail"](up_ours), lambda: theirs["detail"](up_ref))}
    for name, (ours_call, ref_call) in calls.items():
        ours_s, ref_s = ([t_d_ours], [t_d_ref]) if name == "detail" else ([], [])
        while len(ours_s) < repeats:
            ref_s.append(timed(ref_call)[1])
            ours_s.append(timed(ours_call)[1])
        timings[f"{name}_s"] = {"ref": ref_s, "ours": ours_s, "ref_min": min(ref_s), "ours_min": min(ours_s),
                                "batch": 1}
        _log(f"timing {name}: ref {min(ref_s):.2f} s, ours {min(ours_s):.2f} s")
    res["timings"] = timings
    return res


KEYS = ("generator", "conditional_generator", "conditional_generator_z_proj", "mixed_rows", "detail", "detail_input",
        "encoder", "inverse_wavelet")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--official-src", type=Path, required=True, help="clone of edward1997104/Wavelet-Generation")
    ap.add_argument("--inversion-src", type=Path, required=True, help="clone of hujingyucd/Wavelet-Inversion")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--dump-names", type=Path, help="write the authors' state_dict names and shapes here")
    ap.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per side (batch 1)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.json is None and args.dump_names is None:
        ap.error("give --json and/or --dump-names")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_default_dtype(torch.float32)
    authors = load_authors(args.official_src, args.inversion_src)
    theirs = build_authors(authors)
    if args.dump_names:
        dump_names(theirs, args.dump_names)
    if args.json is None:
        return
    for i, net in enumerate(theirs.values()):
        randomise(net, args.seed + 1 + i)
    res = run(authors, theirs, max(1, args.repeats), args.seed)
    res.update(torch=torch.__version__, threads=torch.get_num_threads(), tolerance=TOL,
               all_pass=all(res[k]["pass"] for k in KEYS) and res["forward_wavelet"]["pass"]
               and all(res["import"]["weights_identical"].values()))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(res, indent=1)  # number lists (shapes, timings) on one line
    args.json.write_text(re.sub(r"\[\s+([-+.\deE,\s]+?)\s+\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text)
                         + "\n")
    print(f"{'':30s}{'max|Δ|':>10s}{'ref std':>10s}  pass")
    fw = res["forward_wavelet"]
    rows = {**{k: res[k] for k in KEYS}, **{f"forward_wavelet.{k}": v for k, v in fw.items() if isinstance(v, dict)}}
    for k, r in rows.items():
        print(f"{k:30s}{r['max_abs_diff']:10.2e}{r['ref_std']:10.4f}  {r['pass']}")
    tm = res["timings"]
    for k in ("generator", "detail"):
        print(f"{k + ' s/call (b=1)':30s} ref {tm[k + '_s']['ref_min']:.2f}  ours {tm[k + '_s']['ours_min']:.2f}")
    print(f"weights identical after import: {res['import']['weights_identical']}; all pass: {res['all_pass']}")
    raise SystemExit(0 if res["all_pass"] else 1)


if __name__ == "__main__":
    main()
