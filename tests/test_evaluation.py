"""Evaluation suite against hand-computed cases and independent brute-force re-implementations.

The references below are written from the formulas in docs/evaluation.md, not from the code under
test: full distance matrices by broadcasting, EMD by enumerating permutations (or scipy's Hungarian
solver, a different algorithm from the POT network simplex the suite uses), MMD/COV/1-NNA by loops.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.optimize import linear_sum_assignment

from wavediff.models.evaluation import (
    chamfer_distance,
    emd,
    generation_metrics,
    inversion_metrics,
    load_shape_folder,
    mmd_cov,
    normalize_points,
    one_nna,
    pairwise_chamfer,
    pairwise_emd,
    percentile_picks,
    sample_surface,
)
from wavediff.models.evaluation.io import file_seed, ply_face_count

# ---------------------------------------------------------------- independent references


def bf_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d = ((np.asarray(a, np.float64)[:, None, :] - np.asarray(b, np.float64)[None, :, :]) ** 2).sum(-1)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


def bf_emd_perm(a: np.ndarray, b: np.ndarray) -> float:
    """Minimum over all n! bijections of the mean Euclidean distance (tiny n only)."""
    n = len(a)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    perms = np.array(list(itertools.permutations(range(n))))
    return float(cost[np.arange(n), perms].sum(axis=1).min() / n)


def bf_emd_hungarian(a: np.ndarray, b: np.ndarray) -> float:
    cost = np.linalg.norm(np.asarray(a, np.float64)[:, None, :] - np.asarray(b, np.float64)[None], axis=-1)
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].mean())


def bf_generation(gen: list[np.ndarray], ref: list[np.ndarray], dist) -> dict[str, float]:  # noqa: ANN001
    """MMD / COV / 1-NNA by explicit loops; strict '<' keeps the first (lowest-index) minimum."""
    d = [[dist(g, r) for r in ref] for g in gen]
    mmd = sum(min(d[i][j] for i in range(len(gen))) for j in range(len(ref))) / len(ref)
    matched = set()
    for i in range(len(gen)):
        best = 0
        for j in range(1, len(ref)):
            if d[i][j] < d[i][best]:
                best = j
        matched.add(best)
    union = [(x, 1) for x in ref] + [(x, 0) for x in gen]
    correct = 0
    for i, (x, label) in enumerate(union):
        best_d, best_j = np.inf, -1
        for j, (y, _) in enumerate(union):
            if j != i and dist(x, y) < best_d:
                best_d, best_j = dist(x, y), j
        correct += union[best_j][1] == label
    return {"MMD": mmd, "COV": len(matched) / len(ref), "1-NNA": correct / len(union)}


def separated_grids(n_shapes: int, side: int = 3) -> np.ndarray:
    """Unit-spaced grids, shape k offset by 10·k along x: the nearest neighbours are never ambiguous."""
    g = np.stack(np.meshgrid(*[np.arange(float(side))] * 3, indexing="ij"), -1).reshape(-1, 3)
    return np.stack([g + [10.0 * k, 0.0, 0.0] for k in range(n_shapes)]).astype(np.float32)


@pytest.fixture(scope="module")
def small_meshes() -> list[trimesh.Trimesh]:
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.representation.meshing import volume_to_mesh

    return [volume_to_mesh(make_shape(fam, s).tsdf(24)) for fam in ("chair", "table") for s in (1, 2, 3)]


# ---------------------------------------------------------------- sampling and normalisation


def test_sampling_is_deterministic_by_seed() -> None:
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    a, b = sample_surface(box, 500, seed=3), sample_surface(box, 500, seed=3)
    c = sample_surface(box, 500, seed=4)
    assert a.shape == (500, 3) and a.dtype == np.float32
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # every point lies on the surface of the box: one coordinate at ±0.5, the others inside
    assert np.allclose(np.abs(a).max(axis=1), 0.5, atol=1e-6)


def test_sampling_is_area_weighted_and_uniform_inside_triangles() -> None:
    # two disjoint right triangles with areas 1/2 and 9/2 (ratio 1:9)
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 3, 0]], dtype=float)
    mesh = trimesh.Trimesh(verts, [[0, 1, 2], [3, 4, 5]], process=False)
    n = 40_000
    pts = sample_surface(mesh, n, seed=0).astype(np.float64)
    big = pts[:, 0] >= 4.0
    sigma = np.sqrt(0.9 * 0.1 / n)
    assert abs(big.mean() - 0.9) < 5 * sigma
    # uniform inside the big triangle: the corner sub-triangle x' + y' < 1.5 (x' = x - 5) holds 1/4 of it
    q = pts[big] - [5.0, 0.0, 0.0]
    assert ((q[:, 0] >= -1e-6) & (q[:, 1] >= -1e-6) & (q[:, 0] + q[:, 1] <= 3 + 1e-6)).all()
    frac = ((q[:, 0] + q[:, 1]) < 1.5).mean()
    assert abs(frac - 0.25) < 5 * np.sqrt(0.25 * 0.75 / big.sum())


def test_normalize_modes() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(2, 300, 3)) * [1.0, 2.0, 0.5] + [3.0, -1.0, 2.0]
    bb = normalize_points(pts, "bbox").astype(np.float64)
    lo, hi = bb.min(axis=1), bb.max(axis=1)
    assert np.allclose((lo + hi) / 2, 0, atol=1e-6) and np.allclose((hi - lo).max(axis=1), 2.0, atol=1e-6)
    sp = normalize_points(pts, "sphere").astype(np.float64)
    assert np.allclose(sp.mean(axis=1), 0, atol=1e-6)
    assert np.allclose(np.linalg.norm(sp, axis=2).max(axis=1), 1.0, atol=1e-6)
    assert np.allclose(normalize_points(pts, "none"), pts.astype(np.float32))
    # per shape: shape 0 alone normalises to the same result as inside the stack
    assert np.allclose(normalize_points(pts[0], "sphere"), sp[0], atol=1e-6)
    with pytest.raises(ValueError):
        normalize_points(pts, "unit")


# ---------------------------------------------------------------- distances


def test_known_shift_gives_known_cd_and_emd() -> None:
    grid = separated_grids(1)[0].astype(np.float64)
    delta = 0.1
    assert chamfer_distance(grid, grid + [delta, 0, 0]) == pytest.approx(2 * delta**2, abs=1e-12)
    assert emd(grid, grid + [0, delta, 0]) == pytest.approx(delta, abs=1e-12)
    assert chamfer_distance(grid, grid) == 0.0 and emd(grid, grid) == 0.0


@pytest.mark.parametrize("backend", ["kdtree", "torch"])
def test_pairwise_chamfer_matches_brute_force(backend: str) -> None:
    rng = np.random.default_rng(2)
    a = rng.random((5, 200, 3)).astype(np.float32)
    b = rng.random((4, 150, 3)).astype(np.float32)
    got = pairwise_chamfer(a, b, chunk=3, backend=backend)
    want = np.array([[bf_chamfer(x, y) for y in b] for x in a])
    assert got.shape == (5, 4)
    assert np.allclose(got, want, rtol=1e-6, atol=1e-9)
    sym = pairwise_chamfer(a, backend=backend)
    assert np.allclose(sym, [[bf_chamfer(x, y) for y in a] for x in a], rtol=1e-6, atol=1e-9)
    assert np.array_equal(sym, sym.T) and np.all(np.diag(sym) == 0)
    assert chamfer_distance(a[0], b[1]) == pytest.approx(want[0, 1], rel=1e-9)


def test_emd_matches_permutation_enumeration() -> None:
    rng = np.random.default_rng(3)
    for _ in range(4):
        a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
        assert emd(a, b) == pytest.approx(bf_emd_perm(a, b), rel=1e-9)
    a, b = rng.normal(size=(80, 3)), rng.normal(size=(80, 3)) + 0.3
    assert emd(a, b) == pytest.approx(bf_emd_hungarian(a, b), rel=1e-9)
    with pytest.raises(ValueError, match="equal-size"):
        emd(a, b[:50])


def test_pairwise_emd_workers_agree_with_reference(capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(4)
    a = rng.random((3, 40, 3)).astype(np.float32)
    b = rng.random((2, 40, 3)).astype(np.float32)
    serial = pairwise_emd(a, b, progress=True)
    assert "EMD" in capsys.readouterr().err  # the tqdm bar (with its ETA) goes to stderr
    assert np.allclose(serial, [[bf_emd_hungarian(x, y) for y in b] for x in a], rtol=1e-6)
    assert np.array_equal(pairwise_emd(a, b, workers=2), serial)  # spawn pool: same numbers
    sym = pairwise_emd(a)
    assert np.array_equal(sym, sym.T) and np.all(np.diag(sym) == 0)


# ---------------------------------------------------------------- generation metrics


def test_identical_distinct_sets_are_memorisation() -> None:
    """G = R: MMD 0 and COV 100%; every shape's nearest neighbour is its twin in the other set, so
    1-NNA is 0% (not 50%: 50% is the ideal for two independent samples of one distribution)."""
    ref = separated_grids(4)
    res = generation_metrics(ref.copy(), ref, ("cd", "emd"), normalize="none")
    assert res == {"MMD-CD": 0.0, "COV-CD": 1.0, "1-NNA-CD": 0.0, "MMD-EMD": 0.0, "COV-EMD": 1.0,
                   "1-NNA-EMD": 0.0}


def test_all_identical_shapes_follow_the_tie_rule() -> None:
    """Every distance 0: ties go to the lowest index, reference first, so reference shapes find a
    reference neighbour and generated shapes find reference 0: 1-NNA = |R|/(|R|+|G|) (0.5 when the sizes
    are equal; unequal sizes here pin the order), COV = 1/|R|."""
    one = separated_grids(1)
    res = generation_metrics(np.repeat(one, 5, axis=0), np.repeat(one, 3, axis=0), ("cd", "emd"), "none")
    for m in ("CD", "EMD"):
        assert res[f"MMD-{m}"] == 0.0 and res[f"COV-{m}"] == pytest.approx(1 / 3)
        assert res[f"1-NNA-{m}"] == pytest.approx(3 / 8)
    equal = generation_metrics(np.repeat(one, 4, axis=0), np.repeat(one, 4, axis=0), ("cd",), "none")
    assert equal["1-NNA-CD"] == 0.5


def test_disjoint_far_sets_are_fully_separable() -> None:
    ref = separated_grids(4)
    gen = ref + np.array([0.0, 1000.0, 0.0], dtype=np.float32)
    res = generation_metrics(gen, ref, ("cd", "emd"), normalize="none")
    assert res["1-NNA-CD"] == 1.0 and res["1-NNA-EMD"] == 1.0


def test_known_shift_gives_known_mmd() -> None:
    ref = separated_grids(5)
    delta = 0.2
    res = generation_metrics(ref + np.float32(delta), ref, ("cd", "emd"), normalize="none")
    # shift along (1,1,1)·δ: squared length 3δ², Euclidean length √3·δ; twins stay nearest
    assert res["MMD-CD"] == pytest.approx(2 * 3 * delta**2, rel=1e-5)
    assert res["MMD-EMD"] == pytest.approx(np.sqrt(3) * delta, rel=1e-5)
    assert res["COV-CD"] == 1.0 and res["COV-EMD"] == 1.0


@pytest.mark.parametrize("normalize", ["none", "sphere"])
def test_generation_metrics_match_brute_force(normalize: str) -> None:
    rng = np.random.default_rng(5)
    gen = rng.normal(size=(6, 24, 3)) * rng.uniform(0.5, 2.0, size=(6, 1, 3))
    ref = rng.normal(size=(5, 24, 3)) * rng.uniform(0.5, 2.0, size=(5, 1, 3))
    got = generation_metrics(gen, ref, ("cd", "emd"), normalize=normalize)

    def norm(p: np.ndarray) -> np.ndarray:  # independent re-statement of the sphere convention
        if normalize == "none":
            return p.astype(np.float32).astype(np.float64)
        c = p - p.mean(axis=0)
        return (c / np.linalg.norm(c, axis=1).max()).astype(np.float32).astype(np.float64)

    g, r = [norm(p) for p in gen], [norm(p) for p in ref]
    for name, dist in (("CD", bf_chamfer), ("EMD", bf_emd_hungarian)):
        want = bf_generation(g, r, dist)
        for k, v in want.items():
            assert got[f"{k}-{name}"] == pytest.approx(v, rel=1e-5, abs=1e-9), (k, name)


def test_bbox_normalisation_removes_scale_and_offset() -> None:
    rng = np.random.default_rng(6)
    gen, ref = rng.random((4, 64, 3)), rng.random((3, 64, 3))
    base = generation_metrics(gen, ref, ("cd",), normalize="bbox")
    moved = generation_metrics(gen * 7.0 - 3.0, ref, ("cd",), normalize="bbox")
    assert moved == pytest.approx(base, rel=1e-4)
    assert generation_metrics(gen * 7.0 - 3.0, ref, ("cd",), normalize="none")["MMD-CD"] > 10 * base["MMD-CD"]


def test_metric_helpers_validate_shapes() -> None:
    d = np.array([[0.1, 0.5], [0.2, 0.05], [0.3, 0.9]])  # 3 generated × 2 reference
    assert mmd_cov(d) == (pytest.approx((0.1 + 0.05) / 2), 1.0)
    with pytest.raises(ValueError):
        one_nna(np.zeros((2, 2)), d, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="unknown metrics"):
        generation_metrics(np.zeros((1, 4, 3)), np.zeros((1, 4, 3)), ("lfd",))


def test_inversion_metrics_pairs_by_index() -> None:
    ref = separated_grids(3)
    out = inversion_metrics(ref, ref + np.float32(0.1), normalize="none")
    assert np.allclose(out["CD"], 2 * 3 * 0.01, rtol=1e-5)
    assert np.allclose(out["EMD"], np.sqrt(3) * 0.1, rtol=1e-5)


def test_percentile_picks() -> None:
    d = np.arange(11.0)[::-1]  # distance 10 - k at index k
    assert percentile_picks(d) == {10: 9, 50: 5, 90: 1}


# ---------------------------------------------------------------- folders and CLI


def _write_folder(folder: Path, meshes: list[trimesh.Trimesh], names: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for mesh, name in zip(meshes, names, strict=True):
        mesh.export(folder / f"{name}.obj")
    return folder


def test_folder_reading_meshes_and_point_files(tmp_path: Path, small_meshes: list[trimesh.Trimesh]) -> None:
    rng = np.random.default_rng(7)
    cloud = rng.random((64, 3)).astype(np.float32)
    folder = _write_folder(tmp_path / "mix", small_meshes[:1], ["a_mesh"])
    np.save(folder / "b_cloud.npy", cloud)
    trimesh.PointCloud(cloud * 2).export(folder / "c_cloud.ply")
    small_meshes[1].export(folder / "d_mesh.ply")
    assert ply_face_count(folder / "c_cloud.ply") == 0 and ply_face_count(folder / "d_mesh.ply") > 0
    s = load_shape_folder(folder, n_points=64, seed=1)
    assert s.names == ["a_mesh", "b_cloud", "c_cloud", "d_mesh"] and s.sampled == [True, False, False, True]
    assert s.points.shape == (4, 64, 3)
    assert np.array_equal(s.points[1], cloud) and np.allclose(s.points[2], cloud * 2)  # used as stored
    want = sample_surface(small_meshes[0], 64, seed=np.random.default_rng(file_seed(1, 0, "a_mesh.obj")))
    assert np.allclose(s.points[0], want, atol=1e-6)
    # a file's sample does not depend on the other files; another stream gives another sample
    (folder / "d_mesh.ply").unlink()
    assert np.array_equal(load_shape_folder(folder, 64, seed=1).points[0], s.points[0])
    assert not np.allclose(load_shape_folder(folder, 64, seed=1, stream=1).points[0], s.points[0])
    np.save(folder / "e_cloud.npy", cloud[:32])
    with pytest.raises(ValueError, match="differ in size"):
        load_shape_folder(folder, 64)
    np.save(folder / "a_mesh.npy", cloud)
    with pytest.raises(ValueError, match="share the name"):
        load_shape_folder(folder, 64)


def test_cli_generation_inversion_novelty(tmp_path: Path, small_meshes: list[trimesh.Trimesh]) -> None:
    from typer.testing import CliRunner

    from wavediff.cli import app

    gen = _write_folder(tmp_path / "gen", small_meshes[:3], ["g0", "g1", "g2"])
    ref = _write_folder(tmp_path / "ref", small_meshes[3:], ["r0", "r1", "r2"])
    runner = CliRunner()
    out = tmp_path / "gen.json"
    res = runner.invoke(app, ["evaluate", "generation", "--generated", str(gen), "--reference", str(ref),
                              "--points", "128", "--metrics", "cd,emd", "--json", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    keys = ["MMD-CD", "COV-CD", "1-NNA-CD", "MMD-EMD", "COV-EMD", "1-NNA-EMD"]
    assert all(k in data for k in keys) and data["settings"]["points"] == 128
    assert all(0.0 <= data[k] <= 1.0 for k in keys if not k.startswith("MMD")) and data["MMD-EMD"] > 0
    assert "MMD" in res.output and "1-NNA (%)" in res.output
    g, r = load_shape_folder(gen, 128, 0, 0), load_shape_folder(ref, 128, 0, 1)
    assert data["MMD-CD"] == pytest.approx(generation_metrics(g.points, r.points)["MMD-CD"], rel=1e-12)

    # g1 is reconstructed perfectly (same mesh, independent sample); zz has no input
    outputs = _write_folder(tmp_path / "rec", [small_meshes[1], small_meshes[0]], ["g1", "zz"])
    res = runner.invoke(app, ["evaluate", "inversion", "--inputs", str(gen), "--outputs", str(outputs),
                              "--points", "128", "--json", str(tmp_path / "inv.json"), "--no-progress"])
    assert res.exit_code == 0, res.output
    inv = json.loads((tmp_path / "inv.json").read_text())
    assert list(inv["per_shape"]) == ["g1"]
    assert inv["unmatched"] == {"inputs": ["g0", "g2"], "outputs": ["zz"]}
    other = chamfer_distance(*normalize_points(g.points[:2], "bbox"))  # two different chairs
    assert 0 < inv["CD"] < other and inv["EMD"] > 0

    nov = tmp_path / "nov"
    res = runner.invoke(app, ["evaluate", "novelty", "--generated", str(gen), "--train", str(ref),
                              "--out", str(nov), "--points", "128", "--no-progress"])
    assert res.exit_code == 0, res.output
    report = json.loads((nov / "novelty.json").read_text())
    assert len(report["shapes"]) == 3 and set(report["percentile_pairs"]) == {"p10", "p50", "p90"}
    from PIL import Image

    assert Image.open(nov / "histogram.png").size == (720, 420)
    w, h = Image.open(nov / "percentile_pairs.png").size
    assert w == 2 * 224 and h > 3 * 224

    res = runner.invoke(app, ["evaluate", "generation", "--generated", str(gen), "--reference", str(ref),
                              "--metrics", "cd,ssim"])
    assert res.exit_code != 0 and "ssim" in res.output


FURNITURE = ("armchair", "bed_double_a", "cactus_large", "chair_desk_a", "lamp_standing", "mug_a")


def test_real_furniture_resampled_copies_are_memorisation(furniture_dir: Path) -> None:
    """Real GLBs: two independent samplings of one mesh are closer than any two different meshes, so a
    'generated' set of resampled references has COV 100% and 1-NNA 0%."""
    from wavediff.models.representation.mesh_io import load_mesh

    files = [furniture_dir / f"kaykit_{n}.glb" for n in FURNITURE]
    if not all(f.is_file() for f in files):
        pytest.skip("the furniture meshes this test names are not all present")
    meshes = [load_mesh(f) for f in files]
    ref = np.stack([sample_surface(m, 1024, seed=0) for m in meshes])
    gen = np.stack([sample_surface(m, 1024, seed=1) for m in meshes])
    res = generation_metrics(gen, ref, ("cd",), normalize="bbox")
    assert res["COV-CD"] == 1.0 and res["1-NNA-CD"] == 0.0
    a, b = normalize_points(gen[:2], "bbox"), normalize_points(ref[:2], "bbox")
    assert emd(a[0], b[0]) < emd(a[0], b[1])


def test_components_count_pieces_and_ignore_specks() -> None:
    import trimesh

    from wavediff.models.evaluation import components, one_piece_fractions

    seat = trimesh.creation.box()
    leg = trimesh.creation.box()
    leg.apply_translation([3.0, 0.0, 0.0])
    speck = trimesh.creation.icosphere(radius=0.05)
    speck.apply_translation([0.0, 5.0, 0.0])
    broken, dusty = trimesh.util.concatenate([seat, leg]), trimesh.util.concatenate([seat, speck])
    assert components(seat).count == 1
    assert (components(broken).count, components(broken).significant) == (2, 2)
    assert (components(dusty).count, components(dusty).significant) == (2, 1)
    fr = one_piece_fractions([seat, broken, dusty, seat])
    assert fr == {"one_piece": 0.5, "one_piece_ignoring_0.01": 0.75}
