"""Shapes as data: mesh I/O and normalisation → TSDF (narrow band) → wavelet pyramid → marching cubes;
and the regions that manipulation masks by. Plain functions on arrays, tensors and Trimesh."""
