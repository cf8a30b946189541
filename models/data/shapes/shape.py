"""A procedural shape: named analytic parts, normalised as the paper normalises meshes.

Frame: y up, front toward +z, floor at y = 0 before normalisation. Every shape is deterministic per
(family, seed) and records its part layout (part name → bounding box in the normalised frame), which
part replacement and the part-manipulation benchmarks use as regions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wavediff.models.data.shapes.primitives import Primitive

HALF_EXTENT = 0.9


@dataclass
class ProceduralShape:
    family: str
    seed: int
    parts: list[tuple[str, Primitive]]
    attributes: dict[str, object] = field(default_factory=dict)

    def raw_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        los, his = zip(*(p.bounds() for _, p in self.parts), strict=True)
        return np.min(los, axis=0), np.max(his, axis=0)

    def normalisation(self) -> tuple[np.ndarray, float]:
        """(centre, scale) mapping raw → normalised: x_n = (x − centre)·scale (authors' convention)."""
        lo, hi = self.raw_bounds()
        return (lo + hi) / 2.0, 2.0 * HALF_EXTENT / float((hi - lo).max())

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance in the normalised frame at (M, 3) points."""
        centre, scale = self.normalisation()
        q = points / scale + centre
        d = np.full(len(points), np.inf)
        for _, prim in self.parts:
            d = np.minimum(d, prim.sdf(q))
        return d * scale

    def tsdf(self, resolution: int, clip: float = 0.1) -> np.ndarray:
        """(N,N,N) float32 TSDF on linspace(-1,1,N)³ 'ij', computed in slabs to bound memory."""
        g = np.linspace(-1.0, 1.0, resolution)
        out = np.empty((resolution,) * 3, dtype=np.float32)
        yz = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        for i, x in enumerate(g):
            pts = np.concatenate([np.full((len(yz), 1), x), yz], axis=1)
            out[i] = np.clip(self.sdf(pts), -clip, clip).reshape(resolution, resolution)
        return out

    def part_boxes(self) -> dict[str, list[list[float]]]:
        """Part name → [min, max] of the union of its primitives, in the normalised frame."""
        centre, scale = self.normalisation()
        boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, prim in self.parts:
            lo, hi = prim.bounds()
            if name in boxes:
                lo, hi = np.minimum(lo, boxes[name][0]), np.maximum(hi, boxes[name][1])
            boxes[name] = (lo, hi)
        return {k: [((lo - centre) * scale).round(5).tolist(), ((hi - centre) * scale).round(5).tolist()]
                for k, (lo, hi) in boxes.items()}
