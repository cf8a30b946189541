"""Light Field Distance (Chen, Tian, Shen, Ouhyoung 2003), the metric of the paper's inversion and novelty rows.

Descriptors come from the field's own C tool, ``3DAlignment`` v1.8, as packaged in PyPI
``light-field-distance`` 0.0.9 and built by ``scripts/build_lfd.sh``: it normalises the mesh, renders
10 light fields of 10 silhouettes each (256², views on a dodecahedron) and writes, per silhouette, 35
Zernike moments, 10 Fourier descriptors, circularity and eccentricity, 8-bit quantised. A look-alike in
Python would differ in rendering and moments, so the descriptor step is never re-created here.

Matching is re-implemented in numpy from the original ``GroundTruth`` v1.8 matcher: per pair of light
fields and per view pair, cost = Σ table[art] + 2 Σ table[fd] + 2 table[cir] + table[ecc] (``q8_table``),
and LFD = the minimum over 10 × 10 light-field pairs and 60 rotations (``align10.txt``) of the sum over
the 10 aligned views. The PyPI package's ``Distance`` binary never reads the second shape's eccentricity
(its array stays zero), so it adds Σ table[ecc_a, 0]: a box against itself scores 831, not 0. This module
reads both, as the original does; ``lfd_distance(..., pypi_compat=True)`` reproduces the binary exactly,
which is how the tests pin the rest of the matcher to it.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

ANGLES, CAMERAS, ART, FD = 10, 10, 35, 10
CAMERA_FILES = [f"12_{k}.obj" for k in range(ANGLES)]
DATA_FILES = [*CAMERA_FILES, "align10.txt", "q8_table"]
BUILD_HINT = "build it with scripts/build_lfd.sh (or `make lfd`), or point WAVEDIFF_LFD_HOME at a build"


class LFDUnavailable(RuntimeError):
    """The descriptor tool or a display for it is missing; the message says how to get it."""


@dataclass(frozen=True)
class Descriptor:
    """One shape's quantised light-field descriptor, as ``3DAlignment`` writes it."""

    art: np.ndarray  # (10 light fields, 10 views, 35) uint8 Zernike moments
    fd: np.ndarray  # (10, 10, 10) uint8 Fourier descriptors
    cir: np.ndarray  # (10, 10) uint8 circularity
    ecc: np.ndarray  # (10, 10) uint8 eccentricity


def default_home() -> Path:
    """``$WAVEDIFF_LFD_HOME``, else the running environment's ``share/wavediff-lfd``."""
    env = os.environ.get("WAVEDIFF_LFD_HOME")
    return Path(env) if env else Path(sys.prefix) / "share" / "wavediff-lfd"


@dataclass(frozen=True)
class LFDTool:
    """A built ``3DAlignment`` with its camera set and tables."""

    home: Path

    @classmethod
    def find(cls, home: str | Path | None = None) -> LFDTool:
        tool = cls(Path(home) if home else default_home())
        missing = [n for n in ("3DAlignment", *DATA_FILES) if not (tool.home / n).is_file()]
        if missing:
            raise LFDUnavailable(f"LFD tool not found in {tool.home} (missing {', '.join(missing[:3])}); "
                                 f"{BUILD_HINT}")
        return tool

    @cached_property
    def table(self) -> np.ndarray:
        """(256, 256) cost of a pair of quantised coefficients."""
        return np.fromfile(self.home / "q8_table", dtype=np.uint8).reshape(256, 256).astype(np.int64)

    @cached_property
    def align(self) -> np.ndarray:
        """(60, 10) view permutations: rotation j maps view align[0, m] to align[j, m]."""
        return np.fromfile(self.home / "align10.txt", dtype=np.uint8).reshape(60, 2 * CAMERAS)[:, :CAMERAS]


@contextmanager
def virtual_display(timeout_s: float = 15.0) -> Iterator[dict[str, str]]:
    """An environment with a ``DISPLAY`` for the tool: the caller's own, else a private Xvfb for the block.

    ``3DAlignment`` draws with GLUT into a hidden window, so it needs an X server even though nothing is
    shown; Xvfb picks a free display number itself (``-displayfd``), so concurrent runs never collide.
    """
    if os.environ.get("DISPLAY"):
        yield dict(os.environ)
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise LFDUnavailable("LFD needs an X display and Xvfb is not installed (Debian: apt-get install xvfb)")
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(write_fd), "-screen", "0", "640x480x24", "-nolisten",
                             "tcp", "-noreset"], pass_fds=(write_fd,), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        number = b""
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([read_fd], [], [], timeout_s)
            chunk = os.read(read_fd, 16) if ready else b""
            if not chunk:
                raise LFDUnavailable(f"Xvfb did not start within {timeout_s:.0f} s (exit code {proc.poll()})")
            number += chunk
        yield {**os.environ, "DISPLAY": f":{number.decode().strip()}"}
    finally:
        os.close(read_fd)
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def stage(work: Path, tool: LFDTool) -> None:
    """Link the tool's camera set and tables into ``work``: it reads them from, and writes its ``all_*``
    files into, its working folder, so every run gets a folder of its own."""
    for name in DATA_FILES:
        (work / name).symlink_to(tool.home / name)


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Plain ``v``/``f`` OBJ, the subset the tool's reader parses (1-based indices)."""
    with open(path, "w") as fh:
        np.savetxt(fh, vertices, fmt="v %.7g %.7g %.7g")
        np.savetxt(fh, faces + 1, fmt="f %d %d %d")


def _read(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    data = np.fromfile(path, dtype=np.uint8)
    if data.size != int(np.prod(shape)):
        raise RuntimeError(f"{path.name}: expected {int(np.prod(shape))} bytes, found {data.size}")
    return data.reshape(shape)


def describe(vertices: np.ndarray, faces: np.ndarray, env: dict[str, str], tool: LFDTool | None = None,
             timeout_s: float = 300.0) -> Descriptor:
    """Run ``3DAlignment`` on one triangle mesh (any pose and scale: the tool normalises it)."""
    tool = tool or LFDTool.find()
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0 or vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise ValueError("LFD needs a non-empty triangle mesh with finite vertices")
    with tempfile.TemporaryDirectory(prefix="lfd-") as tmp:
        work = Path(tmp)
        stage(work, tool)
        _write_obj(work / "m.obj", vertices, faces)
        run = subprocess.run([str(tool.home / "3DAlignment"), "m"], cwd=work, env=env, capture_output=True,
                             timeout=timeout_s, check=False)
        if run.returncode != 0 or not (work / "m_q8_v1.8.ecc").is_file():
            tail = (run.stderr or run.stdout).decode(errors="replace").strip()[-300:]
            raise RuntimeError(f"3DAlignment failed (exit {run.returncode}): {tail or 'no output'}")
        return Descriptor(art=_read(work / "m_q8_v1.8.art", (ANGLES, CAMERAS, ART)),
                          fd=_read(work / "m_q8_v1.8.fd", (ANGLES, CAMERAS, FD)),
                          cir=_read(work / "m_q8_v1.8.cir", (ANGLES, CAMERAS)),
                          ecc=_read(work / "m_q8_v1.8.ecc", (ANGLES, CAMERAS)))


def describe_meshes(meshes: Sequence[object], *, workers: int = 1, tool: LFDTool | None = None,
                    progress: bool = False) -> list[Descriptor]:
    """Descriptors of trimesh-like meshes (``.vertices``, ``.faces``), ``workers`` tool runs at a time."""
    from tqdm import tqdm

    tool = tool or LFDTool.find()
    with virtual_display() as env, ThreadPoolExecutor(max(1, workers)) as pool:
        jobs = [pool.submit(describe, m.vertices, m.faces, env, tool) for m in meshes]  # type: ignore[attr-defined]
        return [j.result() for j in tqdm(jobs, desc="LFD descriptors", unit="shape", disable=not progress)]


def describe_files(paths: Sequence[Path], *, workers: int = 1, tool: LFDTool | None = None,
                   progress: bool = False) -> list[Descriptor]:
    """Descriptors of mesh files (scene transforms applied); a point cloud has no light field and is refused."""
    from wavediff.models.evaluation.io import is_point_file
    from wavediff.models.representation.mesh_io import load_mesh

    points = [p.name for p in paths if is_point_file(p)]
    if points:
        raise ValueError(f"LFD compares rendered silhouettes and needs meshes; {', '.join(points[:3])} "
                         f"{'is a point cloud' if len(points) == 1 else 'are point clouds'}")
    return describe_meshes([load_mesh(p) for p in paths], workers=workers, tool=tool, progress=progress)


def _views_cost(a: Descriptor, b: Descriptor, table: np.ndarray, pypi_compat: bool) -> np.ndarray:
    """cost[s, d, i, j]: view i of a's light field d against view j of b's light field s."""
    def pair(x: np.ndarray, y: np.ndarray) -> np.ndarray:  # x indexed [d, i, ...], y [s, j, ...]
        return table[x[None, :, :, None], y[:, None, None, :]]

    b_ecc = np.zeros_like(b.ecc) if pypi_compat else b.ecc
    return (pair(a.art, b.art).sum(-1) + 2 * pair(a.fd, b.fd).sum(-1) + 2 * pair(a.cir, b.cir)
            + pair(a.ecc, b_ecc))


def lfd_distance(a: Descriptor, b: Descriptor, tool: LFDTool | None = None, *, pypi_compat: bool = False) -> int:
    """LFD between two descriptors: 0 for identical ones; an integer, as in the original tool.

    ``pypi_compat`` leaves b's eccentricity out as PyPI's ``Distance`` binary does (tests only).
    """
    tool = tool or LFDTool.find()
    cost = _views_cost(a, b, tool.table, pypi_compat)  # (S, D, I, J)
    aligned = cost[:, :, tool.align, tool.align[0][None, :]]  # (S, D, 60 rotations, 10 views)
    return int(aligned.sum(-1).min())


def pairwise_lfd(a: Sequence[Descriptor], b: Sequence[Descriptor] | None = None,
                 tool: LFDTool | None = None) -> np.ndarray:
    """(|a|, |b|) LFD matrix (float64); ``b=None`` gives a's symmetric self-matrix with a zero diagonal."""
    tool = tool or LFDTool.find()
    if b is None:
        out = np.zeros((len(a), len(a)))
        for i in range(len(a)):
            for j in range(i + 1, len(a)):
                out[i, j] = out[j, i] = lfd_distance(a[i], a[j], tool)
        return out
    return np.array([[lfd_distance(x, y, tool) for y in b] for x in a], dtype=np.float64).reshape(len(a), len(b))
