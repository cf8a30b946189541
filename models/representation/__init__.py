"""Shapes as data: mesh I/O and normalisation → TSDF (narrow band) → wavelet pyramid → marching cubes;
and the regions that manipulation masks by. Plain functions on arrays, tensors and Trimesh."""

from typing import Literal, get_args

# How a TSDF's inside treats faces hidden in the solid (compute_tsdf's ``interior``, a model's
# ``upload_interior``). Here, importing nothing, so that configs and the TSDF share it without a cycle.
Interior = Literal["faces", "visible"]
INTERIORS: tuple[str, ...] = get_args(Interior)

# Most times finer than its grid that a surface is taken from a field's cubic spline (meshing's upsample):
# 64³ → 253³, about 16 M voxels; 4× measured no closer than 3× (docs/inversion_real.md).
MAX_UPSAMPLE = 4
