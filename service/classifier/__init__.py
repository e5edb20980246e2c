"""The adaptive RBF classifier (Sec. 3-5): network, normalisation, on-line step, model files,
training."""
