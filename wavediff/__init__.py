"""wavediff: Neural Wavelet-domain Diffusion shape generation, served."""

__version__ = "0.1.0"
