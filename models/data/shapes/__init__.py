"""Procedural shape families built as analytic SDF compositions (exact TSDF at any resolution)."""

from wavediff.models.data.shapes.families import FAMILIES, ProceduralShape, make_shape

__all__ = ["FAMILIES", "ProceduralShape", "make_shape"]
