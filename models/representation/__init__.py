"""Shapes as data: mesh I/O and normalisation → TSDF (narrow band) → wavelet pyramid → marching cubes;
and the regions that manipulation masks by. Plain functions on arrays, tensors and Trimesh."""

from typing import Literal, get_args

# How a TSDF's inside treats faces hidden in the solid (compute_tsdf's ``interior``, a model's
# ``upload_interior``). Here, importing nothing, so that configs and the TSDF share it without a cycle.
Interior = Literal["faces", "visible"]
INTERIORS: tuple[str, ...] = get_args(Interior)
