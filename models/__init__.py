"""Numerical core of wavediff: mesh → TSDF → wavelet pyramid → networks → sampler → mesh.

Importing the package is cheap on purpose (no torch): heavy modules are imported where used.
"""
