"""Training runs (generator with its encoder, detail predictor) and their export to a model folder."""
