"""The networks (generator U-Net, detail predictor, encoder) and the checkpoint folders that hold them."""
