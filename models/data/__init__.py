"""Training data: procedural shape families, their meshes, and wavelet-coefficient datasets on disk."""
