"""Serving-side composition: the pipeline (noise → C → D → TSDF → mesh), inversion, shape codes,
manipulation, and the detail predictor in onnxruntime."""
