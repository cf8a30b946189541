"""Gaussian diffusion: the schedule and its ε-loss, the samplers, and the Gaussian prior. Networks enter
only as callables ``eps(x_t, t)``; nothing here knows of wavelets or meshes."""
